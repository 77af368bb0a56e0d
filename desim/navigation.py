"""Navigation function and the length of its gradient-flow path (seed Sections II.D, V.B).

The seed's formula is garbled in the extracted text; docs/reading.md 3.2 fixes the reading we use,
the Tanner / Koditschek-Rimon form with range [0, 1]::

    η(q)  = γ / (γ^k + β)^(1/k),         γ = ||q - goal||²,   β = Π_j β_j
    r_j   = ||q - c_j|| - ρ_j             (clearance; ρ_j is the caller's effective radius)
    s_j   = r_j² - d²
    β_j   = 1 - λ s_j² / (s_j² + 1)  if r_j < d, else 1,        λ = (1 + d⁴) / d⁴

so η = 0 at the goal, η = 1 at contact (β = 0) and β_j rises monotonically from 0 at
contact to 1 at range d with zero slope at both ends (C¹ in r).  Inside an obstacle
(r_j < 0) we clamp r_j to 0: η ≡ 1 there and its gradient vanishes, which keeps every
function NaN-free; :func:`flow_path` steps out radially instead of following it.

Differentiating, ∇η = (γ^k + β)^(-1/k - 1) [β ∇γ - (γ/k) ∇β]; the prefactor is positive,
so the descent *direction* only needs the bracket (no fractional power per step).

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
the obstacles that can matter near the current point (exactly, not approximately).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from math import sqrt as _sqrt

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "FlowPath",
    "NavigationConfig",
    "descent_direction",
    "eta",
    "eta_gradient",
    "flow_core",
    "flow_path",
    "project_goal",
    "region_edges",
]

_SMALL = 8  # above this many obstacles, a numpy pre-filter picks the nearby ones
# Reject a step that turns more than 20°: refines sharp bends (saddle approaches) that a
# fixed step would cut, at ~5% more steps on typical paths.
_COS_TURN = math.cos(math.radians(20.0))
_END = 1.0 - 1e-9  # a segment touching a disc only at its end (goal on a boundary) is clear
_CRIT_EPS2 = 1e-24  # ||G||² below this fraction of its parts' scale: a critical point


class NavigationConfig(BaseModel):
    """Parameters of the navigation function (docs/reading.md 3.2) and of its flow integration."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    k: float = Field(2.0, gt=0, allow_inf_nan=False, description="shape parameter k")
    d: float = Field(0.15, gt=0, allow_inf_nan=False, description="obstacle range d")
    step: float = Field(0.01, gt=0, allow_inf_nan=False, description="max flow step")
    goal_tolerance: float = Field(1e-3, gt=0, allow_inf_nan=False)
    max_steps: int = Field(2000, ge=1)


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


# ---------------------------------------------------------------- validation


def _point(x: object, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (2,) or not (math.isfinite(a[0]) and math.isfinite(a[1])):
        raise ValueError(f"{name} must be a finite point of shape (2,), got {x!r}")
    return a


def _points(x: object) -> tuple[np.ndarray, bool]:
    a = np.asarray(x, dtype=float)
    if a.shape[-1:] != (2,) or a.ndim > 2 or not np.isfinite(a).all():
        raise ValueError(f"q must be finite with shape (2,) or (m, 2), got shape {a.shape}")
    return a.reshape(-1, 2), a.ndim == 1


def _obstacles(centres: object, radii: object) -> tuple[np.ndarray, np.ndarray]:
    c = np.asarray(centres, dtype=float)
    r = np.asarray(radii, dtype=float)
    if c.size == 0:
        c = c.reshape(0, 2)
    if c.ndim != 2 or c.shape[1] != 2 or not np.isfinite(c).all():
        raise ValueError(f"centres must be a finite (o, 2) array, got shape {c.shape}")
    if r.shape != (c.shape[0],) or not np.isfinite(r).all() or (r < 0).any():
        raise ValueError(f"radii must be {c.shape[0]} finite values >= 0, got {radii!r}")
    return c, r


def _shape(k: float, d: float) -> None:
    if not (math.isfinite(k) and k > 0):
        raise ValueError(f"k must be finite and > 0, got {k!r}")
    if not (math.isfinite(d) and d > 0):
        raise ValueError(f"d must be finite and > 0, got {d!r}")


def _polygon(region: object) -> list[tuple[float, float]]:
    """Validate a convex polygon; return its vertices counter-clockwise (pure Python:
    a region has a handful of vertices and this runs on every call)."""
    p = np.asarray(region, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3 or not np.isfinite(p).all():
        raise ValueError(f"region must be a finite (m >= 3, 2) array, got shape {p.shape}")
    v = [(float(x), float(y)) for x, y in p.tolist()]
    m = len(v)
    area2 = sum(v[i][0] * v[(i + 1) % m][1] - v[(i + 1) % m][0] * v[i][1] for i in range(m))
    if area2 < 0:  # accept clockwise input; everything below assumes CCW
        v.reverse()
    scale = max(abs(a - b) for (a, _), (b, _) in zip(v, v[1:] + v[:1], strict=True)) + max(
        abs(a - b) for (_, a), (_, b) in zip(v, v[1:] + v[:1], strict=True)
    )
    for i in range(m):
        (ax, ay), (bx, by), (cx, cy) = v[i], v[(i + 1) % m], v[(i + 2) % m]
        if (bx - ax) * (cy - by) - (by - ay) * (cx - bx) < -1e-12 * scale * scale:
            raise ValueError("region must be a convex polygon")
    if abs(area2) <= 1e-12 * scale * scale:
        raise ValueError("region must have non-zero area")
    return v


# ---------------------------------------------------------------- vectorised η and ∇η


def _terms(q: np.ndarray, goal: np.ndarray, c: np.ndarray, rho: np.ndarray, k: float, d: float):
    """Shared pieces of η and ∇η for q of shape (m, 2)."""
    lam = (1.0 + d**4) / d**4
    diff = q[:, None, :] - c[None, :, :]  # (m, o, 2)
    dist = np.hypot(diff[..., 0], diff[..., 1])  # (m, o)
    r = np.clip(dist - rho[None, :], 0.0, None)  # inside an obstacle: treated as contact
    near = r < d
    s = r * r - d * d
    s2 = s * s
    bj = np.where(near, 1.0 - lam * s2 / (s2 + 1.0), 1.0)
    dbj = np.where(near, -4.0 * lam * r * s / (s2 + 1.0) ** 2, 0.0)  # dβ_j/dr
    e = q - goal[None, :]
    gamma = np.einsum("ij,ij->i", e, e)
    return diff, dist, bj, dbj, e, gamma


def eta(q, goal, centres, radii, k: float, d: float) -> float | np.ndarray:
    """Navigation function η(q) of docs/reading.md 3.2 (seed Section II.D).

    Parameters
    ----------
    q : array_like, shape (2,) or (m, 2)
    goal : array_like, shape (2,)
    centres : array_like, shape (o, 2)
        Obstacle centres (other vehicles, static discs).
    radii : array_like, shape (o,)
        Effective radii ρ_j: clearance is r_j = ||q - c_j|| - ρ_j.
    k, d : float
        Shape parameter and obstacle range.

    Returns
    -------
    float or ndarray, shape (m,)
        Values in [0, 1]; 0 at the goal, 1 at (and inside) contact.
    """
    qa, single = _points(q)
    g = _point(goal, "goal")
    c, rho = _obstacles(centres, radii)
    _shape(k, d)
    _, _, bj, _, _, gamma = _terms(qa, g, c, rho, k, d)
    beta = np.prod(bj, axis=1)
    den = (gamma**k + beta) ** (1.0 / k)
    # γ = 0: η = 0 even if β = 0 too (a goal projected onto an obstacle boundary).
    out = np.where(gamma > 0, gamma / np.where(den > 0, den, 1.0), 0.0)
    return float(out[0]) if single else out


def eta_gradient(q, goal, centres, radii, k: float, d: float) -> np.ndarray:
    """Analytic gradient ∇η(q) (docs/reading.md 3.2); arguments as in :func:`eta`.

    Returns
    -------
    ndarray, shape (2,) or (m, 2)
        Zero at the goal and inside obstacles (where η is clamped to 1).
    """
    qa, single = _points(q)
    g = _point(goal, "goal")
    c, rho = _obstacles(centres, radii)
    _shape(k, d)
    diff, dist, bj, dbj, e, gamma = _terms(qa, g, c, rho, k, d)
    m, o = bj.shape
    # Π_{l≠j} β_l from prefix/suffix products: exact even when some β_l = 0.
    ones = np.ones((m, 1))
    pre = np.cumprod(np.hstack([ones, bj]), axis=1)[:, :o]
    suf = np.cumprod(np.hstack([ones, bj[:, ::-1]]), axis=1)[:, :o][:, ::-1]
    unit = diff / np.where(dist > 0, dist, 1.0)[..., None]
    grad_beta = np.einsum("mo,mop->mp", dbj * pre * suf, unit)
    beta = np.prod(bj, axis=1)
    base = gamma**k + beta
    fac = np.where(base > 0, np.where(base > 0, base, 1.0) ** (-1.0 / k - 1.0), 0.0)
    out = fac[:, None] * (beta[:, None] * 2.0 * e - (gamma / k)[:, None] * grad_beta)
    return out[0] if single else out


# ---------------------------------------------------------------- scalar kernel


def _tuples(c: np.ndarray, rho: np.ndarray, d: float) -> list[tuple[float, float, float, float]]:
    """Obstacles as (cx, cy, ρ, (ρ + d)²) tuples for the scalar kernels."""
    return [(x, y, p, (p + d) ** 2) for (x, y), p in zip(c.tolist(), rho.tolist(), strict=True)]


def _field(qx, qy, gx, gy, obs, kinv, d, d2, lam):
    """Bracket G = β∇γ - (γ/k)∇β at one point (pure Python: faster for few obstacles).

    Returns (Gx, Gy, critical, in_zone, colliding, level) where level = β / γ^k orders
    points like -η (η^k = 1 / (1 + β/γ^k)) without the fractional power.
    """
    ex = qx - gx
    ey = qy - gy
    beta = 1.0
    bx = by = 0.0
    in_zone = colliding = False
    for cx, cy, rho, zone2 in obs:
        dx = qx - cx
        dy = qy - cy
        dist2 = dx * dx + dy * dy
        if dist2 >= zone2:  # r >= d: β_j = 1, skip the square root
            continue
        in_zone = True
        dist = _sqrt(dist2)
        r = dist - rho
        if r <= 0.0:
            colliding = True
            beta = bx = by = 0.0
            continue
        s = r * r - d2
        s2 = s * s
        den = s2 + 1.0
        bj = 1.0 - lam * s2 / den
        w = -4.0 * lam * r * s / (den * den * dist)  # (dβ_j/dr) / dist
        # running product rule: ∇(β_1..β_j) = ∇(β_1..β_{j-1}) β_j + (β_1..β_{j-1}) ∇β_j
        bx = bx * bj + beta * w * dx
        by = by * bj + beta * w * dy
        beta *= bj
    gamma = ex * ex + ey * ey
    ax = 2.0 * beta * ex
    ay = 2.0 * beta * ey
    cxv = gamma * kinv * bx
    cyv = gamma * kinv * by
    gxv = ax - cxv
    gyv = ay - cyv
    g2 = gxv * gxv + gyv * gyv
    critical = g2 <= _CRIT_EPS2 * (ax * ax + ay * ay + cxv * cxv + cyv * cyv) or g2 == 0.0
    gk = gamma ** (1.0 / kinv)
    level = beta / gk if gk > 0.0 else math.inf  # gk may underflow next to the goal
    return gxv, gyv, critical, in_zone, colliding, level


def descent_direction(q, goal, centres, radii, k: float, d: float) -> np.ndarray:
    """Unit vector along -∇η at q (scalar fast path of :func:`eta_gradient`).

    Returns
    -------
    ndarray, shape (2,)
        Zero at the goal, at a critical point, and inside an obstacle.
    """
    qx, qy = _point(q, "q").tolist()
    gx, gy = _point(goal, "goal").tolist()
    c, rho = _obstacles(centres, radii)
    _shape(k, d)
    obs = _tuples(c, rho, d)
    gxv, gyv, critical, _, _, _ = _field(qx, qy, gx, gy, obs, 1.0 / k, d, d * d, (1 + d**4) / d**4)
    if critical:
        return np.zeros(2)
    n = math.hypot(gxv, gyv)
    return np.array([-gxv / n, -gyv / n])


def project_goal(goal, centres, radii) -> np.ndarray:
    """Move a goal lying strictly inside an obstacle onto its boundary (seed II.D).

    Each disc (centre c_j, radius ρ_j) containing the goal pushes it radially onto its
    circle; with overlapping discs this is repeated (at most o + 1 passes), so the result
    may still be inside a disc only when the discs enclose a region.  A goal exactly at a
    centre is pushed along +x (a deterministic choice).

    Returns
    -------
    ndarray, shape (2,)
    """
    g = _point(goal, "goal").copy()
    c, rho = _obstacles(centres, radii)
    for _ in range(c.shape[0] + 1):
        diff = g[None, :] - c
        dist = np.hypot(diff[:, 0], diff[:, 1])
        inside = dist < rho
        if not inside.any():
            break
        j = int(np.argmax(rho - dist))  # deepest first
        u = diff[j] / dist[j] if dist[j] > 0 else np.array([1.0, 0.0])
        g = c[j] + rho[j] * u
    return g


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
        _last_region = (key, _edges(_polygon(region)))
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
        self.many = len(rho) > _SMALL
        # Tuples only for what is used: with many obstacles, for the local subset (building
        # them for all of a 1000-vehicle fleet at every call dominated the run time).
        if self.many:
            self.all = None
        else:
            self.all = tuples if tuples is not None else _tuples(c, rho, d)
        self.cx = self.cy = math.inf
        self.obs = self.all

    def at(self, x, y):
        if self.many and math.hypot(x - self.cx, y - self.cy) > self.margin:
            gap = np.hypot(self.c[:, 0] - x, self.c[:, 1] - y) - self.rho
            idx = np.flatnonzero(gap < self.d + 2.0 * self.margin)
            self.obs = _tuples(self.c[idx], self.rho[idx], self.d)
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
    sx, sy = _point(start, "start").tolist()
    gx, gy = _point(goal, "goal").tolist()
    c, rho = _obstacles(centres, radii)
    poly = region_edges(region) if region is not None else None
    return flow_core(sx, sy, gx, gy, c, rho, config, poly)


def flow_core(sx, sy, gx, gy, c, rho, config, poly, tuples=None, horizon=math.inf) -> FlowPath:
    """:func:`flow_path` on inputs already validated (the engine's per-tick entry).

    ``c (o, 2)``, ``rho (o,)`` are float arrays, ``poly`` is ``region_edges(Q)`` or
    None; ``tuples``, when given, is ``_tuples(c, rho, config.d)`` prebuilt by the caller
    (o <= 8 only), sparing the array round trip.  No checks: garbage in, garbage out;
    everything outside the engine calls :func:`flow_path`.

    ``horizon``: stop, with ``partial=True``, at the first vertex at least this far
    (Euclidean) from the start.  The vertices up to there are exactly those of the full
    path (the same steps in the same order), so a vehicle that replans before it can
    travel ``horizon`` follows the very same trajectory (the engine's ticks between
    detector samples, which do not need S_i).
    """
    k, d, h_max = config.k, config.d, config.step
    if len(rho) > _SMALL:
        c, rho = _reachable(sx, sy, gx, gy, c, rho, k, d, margin=4.0 * h_max)
        tuples = None
    kinv, d2, lam = 1.0 / k, d * d, (1.0 + d**4) / d**4
    tol = config.goal_tolerance
    h_min = min(h_max, tol) * 1e-2
    local = _Local(c, rho, d, max(4.0 * h_max, 0.25 * d), tuples)

    pts = [(sx, sy)]
    length = 0.0
    hz2 = horizon * horizon

    def move(x, y):
        nonlocal length
        length += math.hypot(x - pts[-1][0], y - pts[-1][1])
        pts.append((x, y))

    def done(stalled, steps):
        arr = np.array(pts)
        arr.flags.writeable = False
        end = arr[-1].copy()
        end.flags.writeable = False
        conv = math.hypot(end[0] - gx, end[1] - gy) <= tol
        goal_arr = np.array([gx, gy])
        goal_arr.flags.writeable = False
        return FlowPath(arr, length, end, conv, bool(stalled and not conv), steps, goal_arr)

    def cut(steps):
        arr = np.array(pts)
        arr.flags.writeable = False
        end = arr[-1].copy()
        end.flags.writeable = False
        return FlowPath(arr, length, end, False, False, steps, None, partial=True)

    if poly is not None:
        gx, gy = _project(poly, gx, gy)
        px, py = _project(poly, sx, sy)
        if (px, py) != (sx, sy):
            move(px, py)
    qx, qy = pts[-1]

    # Start in collision: step radially out (η is flat there, so the flow says nothing).
    clear = 0.5 * min(h_max, d)
    for _ in range(len(rho) + 1):
        worst, j = 0.0, -1
        for i, (cx, cy, p, _) in enumerate(local.at(qx, qy)):
            r = math.hypot(qx - cx, qy - cy) - p
            if r <= worst:
                worst, j = r, i
        if j < 0:
            break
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
        move(qx, qy)
    else:
        return done(True, 0)

    h = h_max
    steps = 0
    budget = 2 * config.max_steps + 64  # rejections are bounded by accepts + log2 halvings
    many = local.many
    obs = local.at(qx, qy)
    fx, fy, crit, in_zone, _, lvl = _field(qx, qy, gx, gy, obs, kinv, d, d2, lam)
    while budget > 0:
        budget -= 1
        dg = math.hypot(gx - qx, gy - qy)
        if dg <= h and (dg <= tol or _first_entry(qx, qy, gx, gy, obs, 0.0) >= _END):
            if dg > 0.0:
                move(gx, gy)
            return done(False, steps)
        if not in_zone:
            # β ≡ 1 around q: the flow is the straight line until it meets a zone.
            t = local.first_entry(qx, qy, gx, gy)
            if t == math.inf:
                move(gx, gy)
                return done(False, steps)
            if t * dg > h_min:
                qx, qy = qx + t * (gx - qx), qy + t * (gy - qy)
                move(qx, qy)
                if (qx - sx) ** 2 + (qy - sy) ** 2 >= hz2:
                    return cut(steps)
                obs = local.at(qx, qy)
                fx, fy, crit, in_zone, _, lvl = _field(qx, qy, gx, gy, obs, kinv, d, d2, lam)
                continue
        if crit:
            return done(True, steps)
        if steps >= config.max_steps:
            return done(False, steps)
        # Heun: Euler trial point, then the trapezoid average of the two unit directions.
        n1 = math.hypot(fx, fy)
        u1x, u1y = -fx / n1, -fy / n1
        ax, ay = qx + h * u1x, qy + h * u1y
        if poly is not None:  # keeps the projected step a descent step along an edge
            ax, ay = _project(poly, ax, ay)
        f2x, f2y, crit2, _, col2, _ = _field(ax, ay, gx, gy, obs, kinv, d, d2, lam)
        if not (crit2 or col2) and f2x * fx + f2y * fy > 0.0:  # no critical point within h
            n2 = math.hypot(f2x, f2y)
            bx, by = qx + 0.5 * h * (u1x - f2x / n2), qy + 0.5 * h * (u1y - f2y / n2)
            if poly is not None:
                bx, by = _project(poly, bx, by)
            obs_b = local.at(bx, by) if many else obs
            fbx, fby, critb, zone_b, colb, lvl_b = _field(bx, by, gx, gy, obs_b, kinv, d, d2, lam)
            if (
                not colb
                and lvl_b > lvl  # η decreased: progress (fails when pinned on the boundary)
                and fbx * fx + fby * fy > _COS_TURN * n1 * math.hypot(fbx, fby)
            ):
                step_len = math.hypot(bx - qx, by - qy)
                if step_len < 0.5 * h_min:  # pinned against the region boundary
                    return done(True, steps)
                length += step_len
                pts.append((bx, by))
                qx, qy, obs = bx, by, obs_b
                fx, fy, crit, in_zone, lvl = fbx, fby, critb, zone_b, lvl_b
                steps += 1
                if (qx - sx) ** 2 + (qy - sy) ** 2 >= hz2:
                    return cut(steps)
                if h < h_max:
                    h = min(h_max, 2.0 * h)
                continue
        # Rejected: a critical point (or a collision) lies within h; look closer.
        h *= 0.5
        if h < h_min:
            return done(True, steps)
    return done(False, steps)
