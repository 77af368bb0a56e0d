"""Vehicle dynamics: single integrator and unicycle tracking piecewise-linear plans.

Seed Section VI: the planner produces a piecewise-linear approximation of the -∇η flow
(the path of :func:`desim.flow.flow_path`), and a low-level controller follows it.
Two models:

* ``single_integrator``: ṗ = u, ||u|| <= v_max, u points at the plan's next vertex; the
  distance budget of a step is carried across vertices so speed is exact along the path.
* ``unicycle``: (ẋ, ẏ, θ̇) = (v cos θ, v sin θ, ω), |v| <= v_max, |ω| <= ω_max, with the
  classic feedback linearization of the point p + ℓ(cos θ, sin θ) ahead of the axle: the
  point's velocity u is assigned and (v, ω) = [[cos θ, sin θ], [-sin θ/ℓ, cos θ/ℓ]] u.

The dynamics of different vehicles are decoupled given their plans (avoidance lives in
the planner), so one vectorized step of the whole fleet is exactly the same as one step
per vehicle; it is what makes 1000-vehicle runs affordable.  Pure numpy, no SimPy.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from desim.sizes import SCALAR_MOTION

#: Default rest distance (region units): a plan shorter than this leaves the vehicle at
#: rest.  The world uses the navigation's goal tolerance ("at the goal" for the planner).
REST = 1e-4

__all__ = [
    "REST",
    "Plans",
    "advance_single_integrator",
    "clamp_list",
    "clamp_to_region",
    "nearest_in_region",
    "step_single_integrator",
    "step_unicycle",
]


class Plans:
    """The current plan (polyline) of every vehicle and the vertex it is heading for.

    ``target[i]`` is the vertex vehicle ``i`` heads for; ``active[i]`` is False when the
    plan is exhausted (the vehicle is at its goal).
    """

    def __init__(self, n: int, rest: float = REST) -> None:
        self.rest = rest
        self.paths: list[np.ndarray] = [np.zeros((0, 2)) for _ in range(n)]
        self.index = np.zeros(n, dtype=np.int64)
        self.target = np.zeros((n, 2))
        self.active = np.zeros(n, dtype=bool)
        self.partial = np.zeros(n, dtype=bool)
        #: ``extend(i)`` returns the full plan of which vehicle i's partial plan is the
        #: start (the world recomputes it); called only if the vehicle would run out.
        self.extend: Callable[[int], np.ndarray] | None = None

    def set(self, i: int, path: np.ndarray, partial: bool = False) -> None:
        """Replace vehicle ``i``'s plan; ``path[0]`` is where it was planned from.

        ``partial``: ``path`` is only the start of the plan (a flow path cut at a
        horizon); should the vehicle reach its end, :attr:`extend` gives the rest.
        """
        self.paths[i] = path
        self.partial[i] = partial
        # A plan shorter than `rest` is "at the goal": holding still keeps positions (and
        # so the shared tessellation and every plan) unchanged once the fleet has settled,
        # instead of creeping through Lloyd's asymptotic tail forever.
        if len(path) < 2:
            self.active[i] = False
            return
        if len(path) == 2:
            (x0, y0), (x1, y1) = path.tolist()
            if max(abs(x1 - x0), abs(y1 - y0)) < self.rest:
                self.active[i] = False
                return
        self.index[i] = 1
        self.target[i] = path[1]
        self.active[i] = True

    def _complete(self, i: int) -> np.ndarray:
        """Swap a partial plan for the full one it starts (same index, same target)."""
        if self.partial[i] and self.extend is not None:
            self.partial[i] = False
            self.paths[i] = self.extend(i)
        return self.paths[i]

    def at_last_vertex(self, i: int) -> bool:
        """Whether vehicle ``i`` heads for its plan's final vertex (of the full plan)."""
        if self.index[i] >= len(self.paths[i]) - 1:
            self._complete(i)
        return bool(self.index[i] >= len(self.paths[i]) - 1)

    def advance(self, i: int) -> bool:
        """Move vehicle ``i`` to its next vertex; False when the plan is exhausted."""
        k = int(self.index[i]) + 1
        path = self.paths[i]
        if k >= len(path):
            path = self._complete(i)
        if k >= len(path):
            self.active[i] = False
            return False
        self.index[i] = k
        self.target[i] = path[k]
        return True


def step_single_integrator(
    pos: np.ndarray, plans: Plans, moving: np.ndarray, v_max: float, dt: float
) -> bool:
    """Advance every moving vehicle by ``v_max * dt`` along its plan (in place).

    Returns whether any vehicle moved.

    pos : (n, 2) positions, updated in place.  moving : (n,) bool mask.
    Segments join points inside the convex region, so the motion never leaves it.
    """
    idx = np.flatnonzero(moving & plans.active)
    if idx.size == 0:
        return False
    budget = v_max * dt
    if idx.size <= _SMALL:
        # Few vehicles: scalar Python beats numpy's per-call overhead (measured ~3x).
        for i in idx.tolist():
            _advance_scalar(pos, plans, i, budget)
        return True
    delta = plans.target[idx] - pos[idx]
    dist = np.sqrt(np.einsum("ij,ij->i", delta, delta))
    far = dist > budget
    f = idx[far]
    if f.size:
        pos[f] += delta[far] * (budget / dist[far])[:, None]
    # Vehicles reaching their vertex: carry the remaining budget along the polyline.
    for i in idx[~far].tolist():
        _advance_scalar(pos, plans, i, budget)
    return True


_SMALL = SCALAR_MOTION  # up to this many moving vehicles: scalar Python (desim.sizes)


def advance_single_integrator(
    pos: np.ndarray, plans: Plans, moving: np.ndarray, v_max: float, dt: float, steps: int
) -> bool:
    """``steps`` consecutive :func:`step_single_integrator` steps (in place).

    The dynamics are decoupled given the plans, so a few vehicles can take their steps one
    vehicle at a time, on Python floats, with the very operations of ``steps`` fleet-wide
    steps (each step's distance budget ends at the step: a vertex reached mid-step passes
    only the rest of *that* step's budget on).  Returns whether any vehicle moved.
    """
    idx = np.flatnonzero(moving & plans.active)
    if idx.size == 0 or steps <= 0:
        return False
    if idx.size > _SMALL:
        for _ in range(steps):
            if not step_single_integrator(pos, plans, moving, v_max, dt):
                break
        return True
    budget = v_max * dt
    for i in idx.tolist():
        x, y = float(pos[i, 0]), float(pos[i, 1])
        tx, ty = float(plans.target[i, 0]), float(plans.target[i, 1])
        for _ in range(steps):
            x, y, tx, ty, more = _walk(plans, i, x, y, tx, ty, budget)
            if not more:
                break
        pos[i, 0] = x
        pos[i, 1] = y
    return True


def _walk(plans: Plans, i: int, x: float, y: float, tx: float, ty: float, left: float):
    """Move (x, y) by distance ``left`` along vehicle i's plan, heading for (tx, ty).

    Returns the new point and target and whether the plan goes on (False: exhausted).
    A vertex reached with no distance left is passed on the next call.
    """
    while True:
        dx, dy = tx - x, ty - y
        L = math.hypot(dx, dy)
        if L > left:
            return x + dx * (left / L), y + dy * (left / L), tx, ty, True
        x, y = tx, ty
        left -= L
        if left <= 0.0:
            return x, y, tx, ty, True
        if not plans.advance(i):
            return x, y, tx, ty, False
        tx, ty = float(plans.target[i, 0]), float(plans.target[i, 1])


def _advance_scalar(pos: np.ndarray, plans: Plans, i: int, left: float) -> None:
    """Move vehicle i by distance ``left`` along its plan, across vertices."""
    x, y = float(pos[i, 0]), float(pos[i, 1])
    tx, ty = float(plans.target[i, 0]), float(plans.target[i, 1])
    pos[i, 0], pos[i, 1], *_ = _walk(plans, i, x, y, tx, ty, left)


def step_unicycle(
    pos: np.ndarray,
    heading: np.ndarray,
    plans: Plans,
    moving: np.ndarray,
    v_max: float,
    w_max: float,
    ell: float,
    dt: float,
) -> bool:
    """One feedback-linearized unicycle step toward each plan's vertex (in place).

    Returns whether any vehicle moved.

    The controlled point q = p + ℓ(cos θ, sin θ) is driven at speed v_max toward the
    target vertex (slowing within one step of it); an intermediate vertex is passed once
    q is within ``2 ℓ`` of it, so the body tracks the polyline with an error of order ℓ
    and comes to rest within ℓ of the plan's end.
    pos : (n, 2), heading : (n,), both updated in place.
    """
    idx = np.flatnonzero(moving & plans.active)
    if idx.size == 0:
        return False
    c, s = np.cos(heading[idx]), np.sin(heading[idx])
    q = pos[idx] + ell * np.stack([c, s], axis=1)
    # Pass vertices the controlled point has reached (few per step; Python loop is fine).
    err = plans.target[idx] - q
    near = np.einsum("ij,ij->i", err, err) < (2 * ell) ** 2
    for i in idx[near].tolist():
        # The final vertex is tracked to the end (the controlled point converges on it
        # and the body rests within ℓ of the goal); only intermediate ones are passed.
        if not plans.at_last_vertex(i):
            plans.advance(i)
    err = plans.target[idx] - q
    dist = np.sqrt(np.einsum("ij,ij->i", err, err))
    speed = np.minimum(v_max, dist / dt)
    u = err * (speed / np.maximum(dist, 1e-12))[:, None]
    v = c * u[:, 0] + s * u[:, 1]
    w = (-s * u[:, 0] + c * u[:, 1]) / ell
    v = np.clip(v, -v_max, v_max)
    w = np.clip(w, -w_max, w_max)
    heading[idx] = heading[idx] + w * dt
    pos[idx, 0] += v * np.cos(heading[idx]) * dt
    pos[idx, 1] += v * np.sin(heading[idx]) * dt
    return True


def clamp_to_region(pos: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> None:
    """Project points outside a convex region back onto it (in place).

    The region is ``{q : normals @ q <= offsets}`` (m half-planes, in boundary order).
    Vehicles never leave Q (docs/reading.md 3.2); the planner keeps plans inside, this only
    removes numerical overshoot: up to 4 passes of projection on the violated half-planes
    (exact for one violated edge and at right-angled corners), then, for a point still
    outside (an acute corner, where the passes converge only geometrically), its exact
    nearest point of Q (:func:`nearest_in_region`).
    """
    for _ in range(4):
        viol = pos @ normals.T - offsets  # (n, m)
        bad = viol > 0
        if not bad.any():
            return
        rows, cols = np.nonzero(bad)
        for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
            excess = normals[c] @ pos[r] - offsets[c]
            if excess > 0:
                pos[r] -= excess * normals[c]
    out = np.flatnonzero((pos @ normals.T - offsets > 0).any(axis=1))
    if len(out):
        hp = list(
            zip(normals[:, 0].tolist(), normals[:, 1].tolist(), offsets.tolist(), strict=True)
        )
        for r in out.tolist():
            x, y = pos[r].tolist()
            pos[r] = nearest_in_region(x, y, hp)


def clamp_list(P: list, halfplanes: list) -> None:
    """:func:`clamp_to_region` on a list of ``[x, y]`` (in place), same passes.

    ``halfplanes`` lists ``(nx, ny, offset)`` per edge.  For a few points plain Python
    beats numpy's per-call overhead (a sensing tick clamps its noisy measurement).
    """
    for _ in range(4):
        bad = [
            (r, nx, ny, off)
            for r, (x, y) in enumerate(P)
            for nx, ny, off in halfplanes
            if nx * x + ny * y - off > 0
        ]
        if not bad:
            return
        for r, nx, ny, off in bad:
            x, y = P[r]
            excess = nx * x + ny * y - off
            if excess > 0:
                P[r] = [x - excess * nx, y - excess * ny]
    for r, (x, y) in enumerate(P):
        if any(nx * x + ny * y - off > 0 for nx, ny, off in halfplanes):
            P[r] = list(nearest_in_region(x, y, halfplanes))


def nearest_in_region(x: float, y: float, halfplanes: list) -> tuple[float, float]:
    """The point of the convex region ``{q : n_k · q <= o_k}`` nearest to ``(x, y)``.

    ``halfplanes`` lists ``(nx, ny, offset)`` in boundary order (unit normals).  The
    nearest point of a convex polygon is the projection on one edge's line, if that lies
    in the region, or a vertex (the meeting point of two consecutive edge lines); the
    result is moved onto the region's side of every half-plane it misses by rounding.
    """
    if all(nx * x + ny * y - off <= 0 for nx, ny, off in halfplanes):
        return x, y  # inside (as this arithmetic rounds): its own nearest point
    m = len(halfplanes)
    best, bx, by = math.inf, x, y
    tol = 1e-12 * (1.0 + max(abs(o) for _, _, o in halfplanes))
    for k, (nx, ny, off) in enumerate(halfplanes):
        e = nx * x + ny * y - off
        if e > 0:  # projection on edge k's line, kept if inside the other half-planes
            px, py = x - e * nx, y - e * ny
            if all(ax * px + ay * py - ao <= tol for ax, ay, ao in halfplanes):
                d = e * e
                if d < best:
                    best, bx, by = d, px, py
        ax, ay, ao = halfplanes[(k + 1) % m]
        det = nx * ay - ny * ax
        if det != 0.0:  # vertex where edges k and k + 1 meet
            vx, vy = (off * ay - ny * ao) / det, (nx * ao - off * ax) / det
            d = (vx - x) ** 2 + (vy - y) ** 2
            if d < best:
                best, bx, by = d, vx, vy
    for nx, ny, off in halfplanes:  # rounding of the vertex solve: onto Q's side
        e = nx * bx + ny * by - off
        if e > 0:
            bx, by = bx - e * nx, by - e * ny
    return bx, by
