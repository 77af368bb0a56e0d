"""The length of the -∇η flow path S_i from a vehicle to its goal (seed Section V.B).

The navigation function η and its gradient are :mod:`desim.navigation`'s.
:func:`flow_path` integrates the unit-speed flow dq/ds = -∇η/||∇η|| (arc-length
parametrisation, so the integrated parameter *is* the path length S_i of Section V.B):

* where β ≡ 1 on the straight segment to the goal (no obstacle zone ρ_j + d crosses it),
  the flow is exactly that segment, so it is taken in one jump; outside all zones the
  flow is straight until the first zone entry, which is also jumped to exactly;
* inside zones: Heun (explicit trapezoid, RK2) on the unit direction with step h ≤
  ``config.step``.  A step is rejected and h halved when the direction reverses over
  the trial step (a critical point lies within h), turns by more than 20° over the
  step (a sharp bend near a saddle), or a point is in collision; h doubles back after
  an accepted step, and a step must decrease η (no progress: h halves).  Global error
  O(h²): halving h divides it by ~4.  At the default h = 0.01, over 144 random
  converged paths with 2 obstacles in range, the length error against an h = 5e-5
  reference had median 3e-4 and maximum 3.8e-3 (absolute, region units: ≈ 40 h²),
  relative median 5e-4, maximum 1.3e-2 (the worst relative cases are short paths
  hugging an obstacle).  tests/desim/test_navigation.py checks |error| <= 40 h²;
* stop at the goal (snapped to when within one step and not behind an obstacle), at a
  stall (h < h_min = min(step, goal_tolerance)/100: a critical point ≠ goal within
  h_min, the seed's p̃*_i ≠ p*_i), or after ``max_steps`` accepted steps.

Cost: O(1) (one segment test) when no zone meets the segment to the goal, else
~3 µs per step with a few obstacles; above 8 obstacles a numpy pre-filter keeps only

One concept: the integrator and the exact obstacle filters (:class:`_Local`,
:func:`_reachable`) it relies on for speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from desim.navigation import (
    MANY_OBSTACLES,
    NavigationConfig,
    check_obstacles,
    check_point,
    convex_polygon,
    field_at,
    obstacle_tuples,
)

__all__ = ["FlowPath", "flow_core", "flow_path", "region_edges"]

# Reject a step that turns more than 20°: refines sharp bends (saddle approaches) that a
# fixed step would cut, at ~5% more steps on typical paths.
_COS_TURN = math.cos(math.radians(20.0))
_END = 1.0 - 1e-9  # a segment touching a disc only at its end (goal on a boundary) is clear


@dataclass(frozen=True)
class FlowPath:
    """The -∇η flow path S_i from a start to where it ends (seed Section V.B).

    Attributes
    ----------
    points : ndarray, shape (s, 2)
        Polyline from the start (first row) to ``end`` (last row), read-only.
    length : float
        Sum of the polyline's segment lengths (the S_i of Section V.B).
    end : ndarray, shape (2,)
        Last point: the goal, a stall point, or where max_steps ran out.
    converged : bool
        ``end`` is within ``goal_tolerance`` of the goal.
    stalled : bool
        Stopped at a critical point (or pinned against the region boundary) that is
        not the goal: the local minimum p̃*_i ≠ p*_i of the seed.  Neither flag is set
        when ``max_steps`` ran out.
    steps : int
        Accepted integration steps (0 for a pure straight-line jump).
    goal : ndarray, shape (2,), optional
        The goal the flow was run towards (after projection onto the region).
    partial : bool
        The integration stopped at a ``horizon`` (see :func:`flow_core`): ``points`` is
        the start of the flow path, exactly, and nothing is known past ``end``.
    """

    points: np.ndarray
    length: float
    end: np.ndarray
    converged: bool
    stalled: bool
    steps: int = 0
    goal: np.ndarray | None = None
    partial: bool = False

    @property
    def length_to_goal(self) -> float:
        """``length`` plus the straight distance from ``end`` to the goal.

        Equal to ``length`` when the flow converged.  Use it as the detector distance
        when traps matter: a vehicle sitting in a trap has S_i = ``length`` ≈ 0, below
        any distance threshold, so with ``length`` alone it is never declared faulty.
        A partial path has no S_i: asking raises ``ValueError``.
        """
        if self.partial:
            raise ValueError("a partial flow path (stopped at its horizon) has no S_i")
        if self.goal is None:
            return self.length
        return self.length + math.hypot(
            float(self.end[0] - self.goal[0]), float(self.end[1] - self.goal[1])
        )


# ---------------------------------------------------------------- flow path


def _edges(poly: list[tuple[float, float]]) -> list[tuple[float, ...]]:
    """Edges of a CCW polygon as (ax, ay, ex, ey, 1/|e|², -ey, ex, offset) tuples, so that
    "inside" is n·p <= offset for every edge's outward normal n = (ey, -ex)."""
    out: list[tuple[float, ...]] = []
    for i, (ax, ay) in enumerate(poly):
        bx, by = poly[(i + 1) % len(poly)]
        ex, ey = bx - ax, by - ay
        out.append((ax, ay, ex, ey, 1.0 / (ex * ex + ey * ey), ey, -ex, ey * ax - ex * ay))
    return out


_last_region: tuple[bytes, list[tuple[float, ...]]] = (b"", [])


def region_edges(region: object) -> list[tuple[float, ...]]:
    """Validated edges of the region; the engine passes the same Q on every call, so the
    last one is remembered (keyed by its bytes, so a mutated array is re-validated)."""
    global _last_region
    a = np.ascontiguousarray(region, dtype=float)
    key = repr(a.shape).encode() + a.tobytes()
    if key != _last_region[0] or not key:
        _last_region = (key, _edges(convex_polygon(region)))
    return _last_region[1]


def _project(edges, x, y):
    """Nearest point of the convex polygon to (x, y) (identity inside)."""
    for e in edges:
        if e[5] * x + e[6] * y > e[7]:
            break
    else:
        return x, y
    best, px, py = math.inf, x, y
    for ax, ay, ex, ey, inv, _, _, _ in edges:
        t = ((x - ax) * ex + (y - ay) * ey) * inv
        t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
        cx, cy = ax + t * ex, ay + t * ey
        dd = (cx - x) ** 2 + (cy - y) ** 2
        if dd < best:
            best, px, py = dd, cx, cy
    return px, py


def _first_entry(qx, qy, gx, gy, obs, pad):
    """Smallest t in [0, 1] where q + t (goal - q) enters a disc of radius ρ_j + pad."""
    vx, vy = gx - qx, gy - qy
    a = vx * vx + vy * vy
    t_min = math.inf
    for cx, cy, rho, _ in obs:
        wx, wy = qx - cx, qy - cy
        big = rho + pad
        c0 = wx * wx + wy * wy - big * big
        b = wx * vx + wy * vy
        if c0 <= 0.0:  # already inside (or on) the disc
            if b < 0.0 or c0 < 0.0:
                return 0.0
            continue
        disc = b * b - a * c0
        if disc <= 0.0 or b >= 0.0:  # misses, or heads away from the disc
            continue
        t = (-b - math.sqrt(disc)) / a
        if t < t_min:
            t_min = t
    return t_min if t_min <= 1.0 else math.inf


class _Local:
    """Obstacles that may matter near the current point (exact, not a heuristic).

    For many obstacles, the ones whose zone lies farther than ``margin`` from the
    centre point cannot influence η within ``margin`` of it, so they are dropped until
    the path has moved ``margin`` away, then the set is rebuilt.
    """

    def __init__(self, c, rho, d, margin, tuples=None):
        self.c, self.rho, self.d, self.margin = c, rho, d, margin
        self.many = len(rho) > MANY_OBSTACLES
        # Tuples only for what is used: with many obstacles, for the local subset (building
        # them for all of a 1000-vehicle fleet at every call dominated the run time).
        if self.many:
            self.all = None
        else:
            self.all = tuples if tuples is not None else obstacle_tuples(c, rho, d)
        self.cx = self.cy = math.inf
        self.obs = self.all

    def at(self, x, y):
        if self.many and math.hypot(x - self.cx, y - self.cy) > self.margin:
            gap = np.hypot(self.c[:, 0] - x, self.c[:, 1] - y) - self.rho
            idx = np.flatnonzero(gap < self.d + 2.0 * self.margin)
            self.obs = obstacle_tuples(self.c[idx], self.rho[idx], self.d)
            self.cx, self.cy = x, y
        return self.obs

    def first_entry(self, qx, qy, gx, gy):
        """:func:`_first_entry` of the segment q -> goal into any zone (all obstacles)."""
        if not self.many:
            return _first_entry(qx, qy, gx, gy, self.all, self.d)
        # Same algebra as _first_entry, vectorised over the obstacles.
        v = np.array([gx - qx, gy - qy])
        w = np.array([qx, qy]) - self.c
        a = float(v @ v)
        big = self.rho + self.d
        c0 = np.einsum("ij,ij->i", w, w) - big * big
        b = w @ v
        if ((c0 < 0.0) | ((c0 == 0.0) & (b < 0.0))).any():
            return 0.0
        disc = b * b - a * c0
        hit = (disc > 0.0) & (b < 0.0)
        if not hit.any():
            return math.inf
        t = float(np.min((-b[hit] - np.sqrt(disc[hit])) / a))
        return t if t <= 1.0 else math.inf


def _reachable(sx, sy, gx, gy, c, rho, k, d, margin):
    """Obstacles whose influence zone the flow from ``start`` can reach (exact filter).

    η never increases along the -∇η flow, and η(q) >= f(γ(q)) with f(γ) = γ/(γ^k+1)^(1/k)
    (β <= 1).  So the whole path lies in γ <= f^-1(η(start)), the disc around the goal of
    radius R with R^(2k) = η_s^k / (1 - η_s^k); an obstacle whose zone (ρ + d) misses that
    disc has β_j = 1 along the path and can be dropped (multiplying by 1.0 is exact).
    With hundreds of vehicles this removes nearly all of them before the kernels run.
    """
    r = np.hypot(c[:, 0] - sx, c[:, 1] - sy) - rho  # clearances at the start
    zone = r < d
    beta = 1.0
    if zone.any():
        s2 = (r[zone] ** 2 - d * d) ** 2
        beta = float(np.prod(1.0 - (1.0 + d**4) / d**4 * s2 / (s2 + 1.0)))
    gk = ((sx - gx) ** 2 + (sy - gy) ** 2) ** k
    ek = gk / (gk + beta) if gk + beta > 0 else 1.0  # η(start)^k
    if not ek < 1.0 - 1e-12 or (r <= 0).any():
        return c, rho
    radius = (ek / (1.0 - ek)) ** (1.0 / (2.0 * k))
    gap = np.hypot(c[:, 0] - gx, c[:, 1] - gy) - rho - d
    keep = gap < radius + margin
    return c[keep], rho[keep]


def flow_path(start, goal, centres, radii, config: NavigationConfig, region=None) -> FlowPath:
    """Integrate the -∇η flow from ``start`` to its local minimum (seed Section V.B).

    Parameters
    ----------
    start, goal : array_like, shape (2,)
    centres : array_like, shape (o, 2)
    radii : array_like, shape (o,)
        Effective radii ρ_j (see :func:`eta`).
    config : NavigationConfig
    region : array_like, shape (m, 2), optional
        Convex polygon Q.  The start and the goal are first projected onto it (the
        start's projection move is part of the path), and every step is projected.

    Returns
    -------
    FlowPath
        ``points[0]`` is ``start`` exactly (even when it lies outside the region or in
        collision); the moves that fix those are the first segments of the path.

    Notes
    -----
    Integration method and accuracy: see the module docstring.  A start in collision
    (r_j <= 0) first moves straight away from the deepest obstacle's centre (towards
    the goal if exactly at the centre) to clearance min(step, d)/2; that segment is part
    of the path.  If overlapping obstacles leave it in collision after o + 1 such
    moves, the path ends there with ``stalled=True``.
    """
    if not isinstance(config, NavigationConfig):
        raise ValueError(f"config must be a NavigationConfig, got {type(config).__name__}")
    sx, sy = check_point(start, "start").tolist()
    gx, gy = check_point(goal, "goal").tolist()
    c, rho = check_obstacles(centres, radii)
    poly = region_edges(region) if region is not None else None
    return flow_core(sx, sy, gx, gy, c, rho, config, poly)


def flow_core(sx, sy, gx, gy, c, rho, config, poly, tuples=None, horizon=math.inf) -> FlowPath:
    """:func:`flow_path` on inputs already validated (the engine's per-tick entry).

    ``c (o, 2)``, ``rho (o,)`` are float arrays, ``poly`` is ``region_edges(Q)`` or
    None; ``tuples``, when given, is ``obstacle_tuples(c, rho, config.d)`` prebuilt by the
    caller (o <= 8 only), sparing the array round trip.  No checks: garbage in, garbage
    out; everything outside the engine calls :func:`flow_path`.

    ``horizon``: stop, with ``partial=True``, at the first vertex at least this far
    (Euclidean) from the start.  The vertices up to there are exactly those of the full
    path (the same steps in the same order), so a vehicle that replans before it can
    travel ``horizon`` follows the very same trajectory (the engine's ticks between
    detector samples, which do not need S_i).

    Three parts: project start and goal onto Q, step radially out of any collision
    (:func:`_escape`), then follow the flow (:func:`_integrate`).
    """
    d, h_max = config.d, config.step
    short = _short_jump(sx, sy, gx, gy, c, rho, config, poly, tuples)
    if short is not None:
        return short
    if len(rho) > MANY_OBSTACLES:
        c, rho = _reachable(sx, sy, gx, gy, c, rho, config.k, d, margin=4.0 * h_max)
        tuples = None
    local = _Local(c, rho, d, max(4.0 * h_max, 0.25 * d), tuples)
    path = _Path(sx, sy)
    if poly is not None:
        gx, gy = _project(poly, gx, gy)
        px, py = _project(poly, sx, sy)
        if (px, py) != (sx, sy):
            path.move(px, py)
    if not _escape(path, local, gx, gy, poly, 0.5 * min(h_max, d), len(rho) + 1):
        return path.done(gx, gy, config.goal_tolerance, True, 0)
    return _integrate(path, local, gx, gy, config, poly, horizon * horizon)


def _short_jump(sx, sy, gx, gy, c, rho, config, poly, tuples) -> FlowPath | None:
    """The path :func:`flow_core` returns for a goal within one step and within
    ``goal_tolerance`` of a start that is inside Q and clear of every obstacle, or None.

    There the escape does nothing and the integrator's first test jumps straight to
    the goal, so the result is ``[start, goal]``, bit for bit, without building the
    obstacle filters.  A settling fleet plans mostly such moves (every vehicle, every
    sensing tick, once anyone moved), which made them most of its CPU.
    """
    tol = config.goal_tolerance
    if poly is not None:
        if _project(poly, sx, sy) != (sx, sy):
            return None
        gx, gy = _project(poly, gx, gy)
    dg = math.hypot(gx - sx, gy - sy)
    if dg > config.step or dg > tol:
        return None
    # Clear: the escape's test (distance minus radius > 0); a near-contact margin for the
    # array test keeps rounding differences with that scalar test out of the decision.
    if tuples is not None:
        if any(math.hypot(sx - cx, sy - cy) - p <= 0.0 for cx, cy, p, _ in tuples):
            return None
    elif len(rho) and float((np.hypot(c[:, 0] - sx, c[:, 1] - sy) - rho).min()) <= 1e-9:
        return None
    path = _Path(sx, sy)
    if dg > 0.0:
        path.move(gx, gy)
    return path.done(gx, gy, tol, False, 0)


class _Path:
    """The polyline built so far and its length."""

    __slots__ = ("length", "pts")

    def __init__(self, sx: float, sy: float) -> None:
        self.pts = [(sx, sy)]
        self.length = 0.0

    def move(self, x: float, y: float) -> None:
        self.length += math.hypot(x - self.pts[-1][0], y - self.pts[-1][1])
        self.pts.append((x, y))

    def _frozen(self) -> tuple[np.ndarray, np.ndarray]:
        arr = np.array(self.pts)
        arr.flags.writeable = False
        end = arr[-1].copy()
        end.flags.writeable = False
        return arr, end

    def done(self, gx: float, gy: float, tol: float, stalled: bool, steps: int) -> FlowPath:
        """The finished path (converged iff it ends within ``tol`` of the goal)."""
        arr, end = self._frozen()
        conv = math.hypot(end[0] - gx, end[1] - gy) <= tol
        goal_arr = np.array([gx, gy])
        goal_arr.flags.writeable = False
        return FlowPath(arr, self.length, end, conv, bool(stalled and not conv), steps, goal_arr)

    def cut(self, steps: int) -> FlowPath:
        """The path's start, stopped at the horizon."""
        arr, end = self._frozen()
        return FlowPath(arr, self.length, end, False, False, steps, None, partial=True)


def _escape(path: _Path, local: _Local, gx, gy, poly, clear: float, tries: int) -> bool:
    """Start in collision: step radially out (η is flat there, so the flow says nothing).

    Moves out of the deepest obstacle to clearance ``clear``, at most ``tries`` times;
    False if still in collision after that.
    """
    qx, qy = path.pts[-1]
    for _ in range(tries):
        worst, j = 0.0, -1
        for i, (cx, cy, p, _) in enumerate(local.at(qx, qy)):
            r = math.hypot(qx - cx, qy - cy) - p
            if r <= worst:
                worst, j = r, i
        if j < 0:
            return True
        cx, cy, p, _ = local.at(qx, qy)[j]
        ux, uy = qx - cx, qy - cy
        n = math.hypot(ux, uy)
        if n == 0.0:
            ux, uy = gx - cx, gy - cy
            n = math.hypot(ux, uy)
            if n == 0.0:
                ux, uy, n = 1.0, 0.0, 1.0
        qx, qy = cx + ux / n * (p + clear), cy + uy / n * (p + clear)
        if poly is not None:
            qx, qy = _project(poly, qx, qy)
        path.move(qx, qy)
    return False


def _integrate(path: _Path, local: _Local, gx, gy, config, poly, hz2: float) -> FlowPath:
    """Follow the unit -∇η flow from the path's last point (see the module docstring).

    Straight jumps where β ≡ 1, Heun steps in obstacle zones with step-size control,
    until the goal, a stall, the step budget, or the horizon (squared distance ``hz2``
    from the start).
    """
    k, d, h_max = config.k, config.d, config.step
    kinv, d2, lam = 1.0 / k, d * d, (1.0 + d**4) / d**4
    tol = config.goal_tolerance
    h_min = min(h_max, tol) * 1e-2
    pts = path.pts
    sx, sy = pts[0]
    qx, qy = pts[-1]
    h = h_max
    steps = 0
    budget = 2 * config.max_steps + 64  # rejections are bounded by accepts + log2 halvings
    many = local.many
    obs = local.at(qx, qy)
    fx, fy, crit, in_zone, _, lvl = field_at(qx, qy, gx, gy, obs, kinv, d, d2, lam)
    while budget > 0:
        budget -= 1
        dg = math.hypot(gx - qx, gy - qy)
        if dg <= h and (dg <= tol or _first_entry(qx, qy, gx, gy, obs, 0.0) >= _END):
            if dg > 0.0:
                path.move(gx, gy)
            return path.done(gx, gy, tol, False, steps)
        if not in_zone:
            # β ≡ 1 around q: the flow is the straight line until it meets a zone.
            t = local.first_entry(qx, qy, gx, gy)
            if t == math.inf:
                path.move(gx, gy)
                return path.done(gx, gy, tol, False, steps)
            if t * dg > h_min:
                qx, qy = qx + t * (gx - qx), qy + t * (gy - qy)
                path.move(qx, qy)
                if (qx - sx) ** 2 + (qy - sy) ** 2 >= hz2:
                    return path.cut(steps)
                obs = local.at(qx, qy)
                fx, fy, crit, in_zone, _, lvl = field_at(qx, qy, gx, gy, obs, kinv, d, d2, lam)
                continue
        if crit:
            return path.done(gx, gy, tol, True, steps)
        if steps >= config.max_steps:
            return path.done(gx, gy, tol, False, steps)
        # Heun: Euler trial point, then the trapezoid average of the two unit directions.
        n1 = math.hypot(fx, fy)
        u1x, u1y = -fx / n1, -fy / n1
        ax, ay = qx + h * u1x, qy + h * u1y
        if poly is not None:  # keeps the projected step a descent step along an edge
            ax, ay = _project(poly, ax, ay)
        f2x, f2y, crit2, _, col2, _ = field_at(ax, ay, gx, gy, obs, kinv, d, d2, lam)
        if not (crit2 or col2) and f2x * fx + f2y * fy > 0.0:  # no critical point within h
            n2 = math.hypot(f2x, f2y)
            bx, by = qx + 0.5 * h * (u1x - f2x / n2), qy + 0.5 * h * (u1y - f2y / n2)
            if poly is not None:
                bx, by = _project(poly, bx, by)
            obs_b = local.at(bx, by) if many else obs
            fbx, fby, critb, zone_b, colb, lvl_b = field_at(bx, by, gx, gy, obs_b, kinv, d, d2, lam)
            if (
                not colb
                and lvl_b > lvl  # η decreased: progress (fails when pinned on the boundary)
                and fbx * fx + fby * fy > _COS_TURN * n1 * math.hypot(fbx, fby)
            ):
                step_len = math.hypot(bx - qx, by - qy)
                if step_len < 0.5 * h_min:  # pinned against the region boundary
                    return path.done(gx, gy, tol, True, steps)
                path.length += step_len
                pts.append((bx, by))
                qx, qy, obs = bx, by, obs_b
                fx, fy, crit, in_zone, lvl = fbx, fby, critb, zone_b, lvl_b
                steps += 1
                if (qx - sx) ** 2 + (qy - sy) ** 2 >= hz2:
                    return path.cut(steps)
                if h < h_max:
                    h = min(h_max, 2.0 * h)
                continue
        # Rejected: a critical point (or a collision) lies within h; look closer.
        h *= 0.5
        if h < h_min:
            return path.done(gx, gy, tol, True, steps)
    return path.done(gx, gy, tol, False, steps)
