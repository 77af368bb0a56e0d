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

:func:`desim.flow.flow_path` integrates the flow of -∇η (seed Section V.B).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from desim.sizes import MANY_OBSTACLES

__all__ = [
    "MANY_OBSTACLES",
    "MAX_FLOW_STEPS",
    "MAX_K",
    "MIN_K",
    "SETTLE_KAPPA",
    "NavigationConfig",
    "check_obstacles",
    "check_point",
    "convex_polygon",
    "descent_direction",
    "eta",
    "eta_gradient",
    "project_goal",
    "rest_distance",
]


#: Bounds of the shape parameter k.  The flow evaluates γ^k and, with many obstacles,
#: (η^k / (1 - η^k))^(1/2k) in Python floats, which raise OverflowError outside the
#: floats: γ <= diam(Q)² <= 1e13 (desim.scenario.MAX_COORDINATE) keeps γ^k finite up to
#: k = 20, and k >= 1 (Koditschek-Rimon navigation functions, docs/reading.md 3.2) keeps
#: the 1/2k power of a ratio up to 1e12 finite.  The seed's value is 2.
MIN_K, MAX_K = 1.0, 20.0
#: Largest ``max_steps``: a plan costs up to 2 max_steps + 64 field evaluations (a few µs
#: each), so 10^6 steps (the resolution of the accuracy benchmark) is a second per plan.
MAX_FLOW_STEPS = 1_000_000


class NavigationConfig(BaseModel):
    """Parameters of the navigation function (docs/reading.md 3.2) and of its flow integration.

    The lengths ``d``, ``step`` and ``goal_tolerance`` are bounded relative to the
    region's diameter by :class:`desim.scenario.Scenario`, which knows the region.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    k: float = Field(
        2.0, strict=True, ge=MIN_K, le=MAX_K, allow_inf_nan=False, description="shape parameter k"
    )
    d: float = Field(0.15, strict=True, gt=0, allow_inf_nan=False, description="obstacle range d")
    step: float = Field(0.01, strict=True, gt=0, allow_inf_nan=False, description="max flow step")
    goal_tolerance: float = Field(1e-3, strict=True, gt=0, allow_inf_nan=False)
    max_steps: int = Field(2000, strict=True, ge=1, le=MAX_FLOW_STEPS)
    #: The rest distance, under which a vehicle holds still (:func:`rest_distance`):
    #: ``"fixed"`` is ``goal_tolerance``; ``"fleet"`` shrinks it with the cell size.
    settle: Literal["fixed", "fleet"] = "fleet"


#: κ of the ``"fleet"`` settling rule, rest = min(goal_tolerance, κ √|Q| / n): 2e-4 at
#: n = 100 on the unit square, the largest rest distance measured to end within 0.5 % of
#: the best configuration there (README, "Convergence"; ``benchmarks/convergence.py``).
SETTLE_KAPPA = 0.02


def rest_distance(config: NavigationConfig, area: float, n: int) -> float:
    """The distance under which a vehicle at its goal holds still (desim.vehicles.Plans).

    A fleet whose every goal is nearer than this freezes.  Near a centroidal
    configuration Lloyd's map contracts its slowest modes by 1 - O(1/n) a step, so the
    fleet freezes where the offsets, (1 - λ) times the distance to the fixed point, fall
    under the rest distance r: about r n from it, at an excess cost that grows as
    (r n)², relative to J ~ |Q|² / n (README, "What we found": convergence).  Holding
    that excess fixed needs r ∝ mean cell area / √|Q| = √|Q| / n, not r ∝ √(cell area).
    ``"fixed"`` keeps ``goal_tolerance`` whatever n; ``"fleet"`` uses κ √|Q| / n
    (:data:`SETTLE_KAPPA`), capped at ``goal_tolerance`` (small fleets, among them the
    seed's three-vehicle figures, are unchanged) and floored at 1e-6 √|Q| (the
    navigation lengths' floor).  Every vehicle knows n and Q, so the rule needs no
    measurement.
    """
    if config.settle == "fixed":
        return config.goal_tolerance
    root = math.sqrt(area)
    return min(config.goal_tolerance, max(SETTLE_KAPPA * root / max(n, 1), 1e-6 * root))


# ---------------------------------------------------------------- validation


def check_point(x: object, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (2,) or not (math.isfinite(a[0]) and math.isfinite(a[1])):
        raise ValueError(f"{name} must be a finite point of shape (2,), got {x!r}")
    return a


def _points(x: object) -> tuple[np.ndarray, bool]:
    a = np.asarray(x, dtype=float)
    if a.shape[-1:] != (2,) or a.ndim > 2 or not np.isfinite(a).all():
        raise ValueError(f"q must be finite with shape (2,) or (m, 2), got shape {a.shape}")
    return a.reshape(-1, 2), a.ndim == 1


def check_obstacles(centres: object, radii: object) -> tuple[np.ndarray, np.ndarray]:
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


def convex_polygon(region: object) -> list[tuple[float, float]]:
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
    g = check_point(goal, "goal")
    c, rho = check_obstacles(centres, radii)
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
    g = check_point(goal, "goal")
    c, rho = check_obstacles(centres, radii)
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


def descent_direction(q, goal, centres, radii, k: float, d: float) -> np.ndarray:
    """Unit vector along -∇η at q (the flow's compiled field, :func:`eta_gradient`'s
    direction).

    Returns
    -------
    ndarray, shape (2,)
        Zero at the goal, at a critical point, and inside an obstacle.
    """
    qx, qy = check_point(q, "q").tolist()
    gx, gy = check_point(goal, "goal").tolist()
    c, rho = check_obstacles(centres, radii)
    _shape(k, d)
    from desim.kernels.flow import field

    zone, lam = (rho + d) ** 2, (1 + d**4) / d**4
    cx, cy = c[:, 0].copy(), c[:, 1].copy()
    gxv, gyv, critical, _, _, _ = field(qx, qy, gx, gy, cx, cy, rho, zone, len(rho), 1.0 / k,
                                        d * d, lam)  # fmt: skip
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
    g = check_point(goal, "goal").copy()
    c, rho = check_obstacles(centres, radii)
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
