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

The integrator is compiled (:func:`desim.kernels.flow.flow`, one call per path, array
in, array out); the Python code it replaced is the tests' reference
(``tests/desim/flow_reference.py``).  Cost: one segment test when no zone meets the
segment to the goal, else ~0.1 µs per field evaluation with a few obstacles; above
``MANY_OBSTACLES`` the obstacles the flow cannot reach are dropped first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from desim.kernels import flow as _k
from desim.navigation import (
    MANY_OBSTACLES,
    NavigationConfig,
    check_obstacles,
    check_point,
    convex_polygon,
)

__all__ = ["FlowPath", "flow_core", "flow_path", "region_edges"]

_NO_REGION = np.zeros((0, 8))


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


def _edges(poly: list[tuple[float, float]]) -> np.ndarray:
    """Edges of a CCW polygon as rows (ax, ay, ex, ey, 1/|e|², -ey, ex, offset), so that
    "inside" is n·p <= offset for every edge's outward normal n = (ey, -ex)."""
    out = []
    for i, (ax, ay) in enumerate(poly):
        bx, by = poly[(i + 1) % len(poly)]
        ex, ey = bx - ax, by - ay
        out.append((ax, ay, ex, ey, 1.0 / (ex * ex + ey * ey), ey, -ex, ey * ax - ex * ay))
    arr = np.array(out, dtype=float)
    arr.flags.writeable = False
    return arr


_last_region: tuple[bytes, np.ndarray] = (b"", _NO_REGION)


def region_edges(region: object) -> np.ndarray:
    """Validated edges of the region, shape (m, 8); the engine passes the same Q on every
    call, so the last one is remembered (keyed by its bytes: a mutated array is
    re-validated)."""
    global _last_region
    a = np.ascontiguousarray(region, dtype=float)
    key = repr(a.shape).encode() + a.tobytes()
    if key != _last_region[0] or not key:
        _last_region = (key, _edges(convex_polygon(region)))
    return _last_region[1]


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


def flow_arrays(sx, sy, gx, gy, c, rho, config, poly, horizon=math.inf):
    """The compiled flow as the kernel returns it: ``(points, length, status, steps, gx,
    gy)`` (:func:`desim.kernels.flow.flow`), no :class:`FlowPath` built.

    Arguments as in :func:`flow_core`, with ``c`` a float array (o, 2) and ``rho`` (o,).
    """
    _, k, d, lam, step, tol, max_steps = _params(config)
    return _k.flow(
        float(sx), float(sy), float(gx), float(gy), c, rho, k, d, lam, step, tol, max_steps,
        _NO_REGION if poly is None else poly, len(rho) > MANY_OBSTACLES, horizon * horizon,
    )  # fmt: skip


_last_params: tuple = (None,)


def _params(config: NavigationConfig) -> tuple:
    """The kernel's scalars of ``config``; the engine passes one config per run, so the
    last one is remembered (pydantic attribute reads cost more than the kernel call)."""
    global _last_params
    p = _last_params
    if p[0] is not config:
        d = config.d
        lam = (1.0 + d**4) / d**4  # here, not in numba: its d**4 multiplies, pow rounds once
        p = (config, config.k, d, lam, config.step, config.goal_tolerance, config.max_steps)
        _last_params = p
    return p


_new = object.__new__


def _make(points, length, end, converged, stalled, steps, goal, partial) -> FlowPath:
    # FlowPath is a frozen dataclass, whose __init__ sets every field through
    # object.__setattr__ (1.5 us a path, per tick); filling __dict__ at once is the same.
    p = _new(FlowPath)
    p.__dict__.update(points=points, length=length, end=end, converged=converged,
                      stalled=stalled, steps=steps, goal=goal, partial=partial)  # fmt: skip
    return p


def as_flow_path(res: tuple, tol: float) -> FlowPath:
    """The :class:`FlowPath` of a :func:`flow_arrays` result (``tol``: goal tolerance)."""
    pts, length, status, steps, gx, gy = res
    pts.flags.writeable = False
    end = pts[-1]
    if status == _k.CUT:
        return _make(pts, length, end, False, False, steps, None, True)
    ex, ey = end.tolist()
    conv = math.hypot(ex - gx, ey - gy) <= tol
    goal = np.array([gx, gy])
    goal.flags.writeable = False
    return _make(pts, length, end, conv, status == _k.STALLED and not conv, steps, goal, False)


def flow_core(sx, sy, gx, gy, c, rho, config, poly, tuples=None, horizon=math.inf) -> FlowPath:
    """:func:`flow_path` on inputs already validated (the engine's per-tick entry).

    ``c (o, 2)``, ``rho (o,)`` are float arrays (``c`` may be None when ``tuples`` is
    given), ``poly`` is ``region_edges(Q)`` or None; ``tuples``, when given, is the
    obstacles as (cx, cy, ρ, (ρ + d)²) rows.  No checks: garbage in, garbage out;
    everything outside the engine calls :func:`flow_path`.

    ``horizon``: stop, with ``partial=True``, at the first vertex at least this far
    (Euclidean) from the start.  The vertices up to there are exactly those of the full
    path (the same steps in the same order), so a vehicle that replans before it can
    travel ``horizon`` follows the very same trajectory (the engine's ticks between
    detector samples, which do not need S_i).

    Three parts, in :func:`desim.kernels.flow.flow`: project start and goal onto Q, step
    radially out of any collision, then follow the flow.
    """
    if c is None:
        rows = np.array(tuples, dtype=float).reshape(-1, 4)
        c, rho = rows[:, :2], rows[:, 2].copy()
    res = flow_arrays(sx, sy, gx, gy, np.asarray(c, float).reshape(-1, 2),
                      np.asarray(rho, float), config, poly, horizon)  # fmt: skip
    return as_flow_path(res, config.goal_tolerance)
