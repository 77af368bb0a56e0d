"""The best configuration reachable with the failed vehicles fixed: a central baseline.

The decentralized protocol (seed Sections III-IV) can only move healthy vehicles, one
offer at a time, and only when the local eq. (5) test says so; the seed itself notes
(Section VI.A.2) that its Figure 5 run ends in a configuration that "is not the best
configuration that can be reached with vehicle 1 being blocked". To measure how far a
run ends from that best, this module minimizes the coverage cost J (eq. 2) centrally:

    min over p_free  J([p_fixed, p_free], I)

with the failed vehicles fixed at their final positions and vehicles under a total
failure left out of I (peers ignore them, docs/reading.md 3.6). It runs *constrained Lloyd
iterations* (each free vehicle jumps to the centroid C_{V_i} of its cell, Section II.C;
the fixed ones stay), which never increase J, from several starts: the run's own final
positions (so the answer is never worse than where the protocol stopped, up to the
sampling of the timeseries) and uniform random points of Q. A centroid inside a static
obstacle is projected onto the obstacle's boundary inflated by the vehicle radius, as the
engine does for goals (Section II.D); that step may raise J, so the lowest J seen is kept.

The answer is the best local minimum found, an upper bound on the true optimum: the
regret ``final_cost / best - 1`` it gives is a lower bound on the real regret. Rebuilding
each run's problem from a dataset and solving it is :mod:`analysis.best_costs`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from desim.geometry import project_outside_discs, tessellate
from desim.region import UNIT_SQUARE, validate_region

__all__ = ["BestConfiguration", "best_configuration", "lloyd"]


@dataclass(frozen=True, eq=False)
class BestConfiguration:
    """Result of :func:`best_configuration`.

    Attributes
    ----------
    positions : (m + f, 2) the m fixed positions first, then the f free ones.
    cost : J of ``positions`` (eq. 2).
    start_costs : (s,) the lowest J reached from each start, in start order (the ``init``
        start first when one was given).
    iterations : tessellations computed, summed over starts.
    converged : whether the start that gave ``cost`` met the tolerance.
    """

    positions: np.ndarray
    cost: float
    start_costs: np.ndarray
    iterations: int
    converged: bool


def _obstacles(obstacles: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
    """Validated (centres (o, 2), radii (o,)); none: empty arrays."""
    if obstacles is None:
        return np.zeros((0, 2)), np.zeros(0)
    c = np.asarray(obstacles[0], float).reshape(-1, 2)
    r = np.asarray(obstacles[1], float).reshape(-1)
    if len(c) != len(r) or np.any(~np.isfinite(r)) or np.any(r <= 0):
        raise ValueError(f"obstacles must be (centres (o, 2), radii (o,) > 0), got radii {r}")
    return c, r


def _inside(region: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Mask of rows of ``q (k, 2)`` inside the CCW convex ``region`` (boundary included)."""
    e = np.roll(region, -1, axis=0) - region
    cross = e[None, :, 0] * (q[:, None, 1] - region[None, :, 1]) - e[None, :, 1] * (
        q[:, None, 0] - region[None, :, 0]
    )
    return np.all(cross >= -1e-12, axis=1)


def _clear(q: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Mask of rows of ``q (k, 2)`` outside every disc (centres (o, 2), radii (o,))."""
    if not len(radii):
        return np.ones(len(q), dtype=bool)
    d = np.linalg.norm(q[:, None, :] - centres[None, :, :], axis=2)
    return np.all(d >= radii[None, :], axis=1)


def lloyd(
    points: np.ndarray,
    free: np.ndarray,
    region: np.ndarray = UNIT_SQUARE,
    density: object = None,
    *,
    obstacles: tuple[np.ndarray, np.ndarray] | None = None,
    max_iter: int = 500,
    tol: float = 1e-7,
    memory: int = 5,
) -> tuple[np.ndarray, float, int, bool]:
    """Constrained Lloyd iterations: free rows move to their cell centroids (Section II.C).

    Plain Lloyd converges linearly and slowly along soft modes (hundreds of steps for
    nine vehicles); the fixed-point map ``G(P) = centroids`` is therefore accelerated by
    Anderson mixing over the last ``memory`` steps (``memory=0``: plain Lloyd). An
    accelerated point is accepted only if it lies in Q, outside the obstacles, and does
    not raise J above the current iterate; otherwise the plain Lloyd step is taken and
    the history is dropped, so J still decreases monotonically (without obstacles).

    Parameters
    ----------
    points : (n, 2) all active generators.
    free : (n,) bool, the rows allowed to move.
    region, density : Q and φ as :func:`desim.geometry.tessellate` takes them.
    obstacles : (centres (o, 2), radii (o,)) discs the free vehicles must stay out of
        (radii already inflated by the vehicle radius).
    max_iter : budget of iterations (an accelerated step that is rejected costs two
        tessellations).
    tol : stop when the Lloyd step of every free point is below ``tol * diam(Q)``.
    memory : Anderson history length (0 disables acceleration).

    Returns
    -------
    positions (n, 2) with the lowest J seen, that J, tessellations computed, converged flag.
    """
    reg = validate_region(region)
    P = np.array(points, dtype=float)
    mask = np.asarray(free, dtype=bool)
    if P.ndim != 2 or P.shape[1] != 2 or mask.shape != (len(P),):
        raise ValueError(f"points must be (n, 2) and free (n,), got {P.shape} and {mask.shape}")
    centres, radii = _obstacles(obstacles)
    diam = float(np.max(np.linalg.norm(reg[:, None] - reg[None], axis=2)))
    lloyd_map = _LloydMap(reg, density, np.flatnonzero(mask), centres, radii)
    return _iterate(lloyd_map, P, max_iter=max_iter, step_tol=tol * diam, memory=memory)


@dataclass(frozen=True, eq=False)
class _LloydMap:
    """The constrained Lloyd map G of one problem: free rows to their cell centroids."""

    region: np.ndarray
    density: object
    idx: np.ndarray  # the free rows
    centres: np.ndarray
    radii: np.ndarray

    def __call__(self, X: np.ndarray):
        """J at X and the Lloyd image G(X) of the free rows (None if X is infeasible)."""
        try:
            tess = tessellate(X, self.region, self.density)
        except ValueError:  # coincident points after an extrapolated step
            return None
        g = tess.centroid[self.idx].copy()
        for k in range(len(g) if len(self.radii) else 0):
            q = project_outside_discs(g[k], self.centres, self.radii)
            # A projection leaving Q would strand the vehicle: keep the centroid then.
            g[k] = q if _inside(self.region, q[None])[0] else g[k]
        return tess.total_cost, g

    def admits(self, pts: np.ndarray) -> bool:
        """Whether the rows of ``pts (k, 2)`` all lie in Q and outside every obstacle."""
        ok = bool(np.all(_inside(self.region, pts)))
        return ok and bool(np.all(_clear(pts, self.centres, self.radii)))


def _iterate(
    lloyd_map: _LloydMap, P: np.ndarray, *, max_iter: int, step_tol: float, memory: int
) -> tuple[np.ndarray, float, int, bool]:
    """The iterations of :func:`lloyd` from ``P``, keeping the lowest J seen."""
    idx = lloyd_map.idx
    evals = 1
    J, g = lloyd_map(P)
    best_P, best_J = P.copy(), J
    dX: list[np.ndarray] = []
    dF: list[np.ndarray] = []
    x, f = P[idx].ravel(), (g - P[idx]).ravel()
    for _ in range(max_iter):
        if len(idx) == 0 or float(np.max(np.linalg.norm(f.reshape(-1, 2), axis=1))) <= step_tol:
            return best_P, best_J, evals, True
        X, cand, res, used = _step(lloyd_map, P, x, f, J, dX, dF, memory)
        evals += used
        if res is None:  # only if a plain step made two points coincide: give up here
            return best_P, best_J, evals, False
        J_new, g_new = res
        f_new = (g_new - X[idx]).ravel()
        dX.append(cand - x)
        dF.append(f_new - f)
        if len(dX) > memory:
            dX.pop(0)
            dF.pop(0)
        P, x, f, J = X, cand, f_new, J_new
        if J < best_J:
            best_P, best_J = P.copy(), J
    return best_P, best_J, evals, False


def _step(
    lloyd_map: _LloydMap,
    P: np.ndarray,
    x: np.ndarray,
    f: np.ndarray,
    J: float,
    dX: list[np.ndarray],
    dF: list[np.ndarray],
    memory: int,
) -> tuple[np.ndarray, np.ndarray, tuple[float, np.ndarray] | None, int]:
    """One iteration from ``P`` (free rows ``x``, Lloyd step ``f``, cost ``J``).

    The Anderson-mixed point is taken if it is feasible and does not raise J; otherwise
    the history ``dX``, ``dF`` is cleared and the plain Lloyd step ``x + f`` is taken.
    Returns the new iterate X, its free rows (flat), G(X) and the tessellations used.
    """
    plain = x + f
    cand = plain
    if memory and dF:
        cand = _anderson(plain, f, dX, dF)
        if not lloyd_map.admits(cand.reshape(-1, 2)):
            cand = plain
    X = P.copy()
    X[lloyd_map.idx] = cand.reshape(-1, 2)
    res = lloyd_map(X)
    if cand is not plain and (res is None or res[0] > J):
        dX.clear()
        dF.clear()
        X[lloyd_map.idx] = plain.reshape(-1, 2)
        return X, plain, lloyd_map(X), 2
    return X, cand, res, 1


def _anderson(
    plain: np.ndarray, f: np.ndarray, dX: list[np.ndarray], dF: list[np.ndarray]
) -> np.ndarray:
    """Anderson mixing of the plain step over the last steps ``dX`` and residual changes ``dF``."""
    A = np.stack(dF, axis=1)
    gamma = np.linalg.lstsq(A, f, rcond=None)[0]
    return plain - (np.stack(dX, axis=1) + A) @ gamma


def _random_points(
    region: np.ndarray, k: int, rng: np.random.Generator, centres: np.ndarray, radii: np.ndarray
) -> np.ndarray:
    """``k`` uniform points of Q outside the obstacles (rejection from the bounding box)."""
    lo, hi = region.min(axis=0), region.max(axis=0)
    out = np.zeros((0, 2))
    for _ in range(1000):
        q = lo + (hi - lo) * rng.random((max(4 * k, 16), 2))
        ok = _inside(region, q)
        ok &= _clear(q, centres, radii)
        out = np.vstack([out, q[ok]])
        if len(out) >= k:
            return out[:k]
    raise ValueError("obstacles leave no room in the region to place a vehicle")


def best_configuration(
    fixed: np.ndarray,
    n_free: int,
    region: np.ndarray = UNIT_SQUARE,
    density: object = None,
    *,
    rng: np.random.Generator,
    starts: int = 8,
    init: np.ndarray | None = None,
    obstacles: tuple[np.ndarray, np.ndarray] | None = None,
    max_iter: int = 500,
    tol: float = 1e-7,
) -> BestConfiguration:
    """Lowest coverage cost J (eq. 2) with ``fixed`` vehicles fixed and ``n_free`` free.

    Multi-start constrained Lloyd (module docstring): ``init`` (if given) and ``starts``
    uniform random starts drawn from ``rng``.

    Parameters
    ----------
    fixed : (m, 2) positions that do not move (m may be 0).
    n_free : number of free vehicles (>= 0).
    region, density : Q (k, 2) and φ (anything :func:`desim.density.as_density` takes).
    rng : the source of the random starts.
    starts : number of random starts (>= 0; at least one start overall).
    init : (n_free, 2) an extra start, e.g. the run's final positions of the free vehicles.
    obstacles : (centres (o, 2), radii (o,)) discs, radii inflated by the vehicle radius.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if isinstance(n_free, bool) or not isinstance(n_free, int | np.integer) or n_free < 0:
        raise ValueError(f"n_free must be an integer >= 0, got {n_free!r}")
    if isinstance(starts, bool) or not isinstance(starts, int | np.integer) or starts < 0:
        raise ValueError(f"starts must be an integer >= 0, got {starts!r}")
    F = np.asarray(fixed, dtype=float).reshape(-1, 2)
    if len(F) + n_free == 0:
        raise ValueError("fixed and n_free give no vehicle at all")
    reg = validate_region(region)
    centres, radii = _obstacles(obstacles)
    free = np.r_[np.zeros(len(F), bool), np.ones(n_free, bool)]
    inits = []
    if init is not None:
        I0 = np.asarray(init, dtype=float)
        if I0.shape != (n_free, 2):
            raise ValueError(f"init must have shape ({n_free}, 2), got {I0.shape}")
        inits.append(I0)
    if n_free == 0:
        inits = [np.zeros((0, 2))]  # nothing moves: one evaluation is the answer
    else:
        if not inits and starts == 0:
            raise ValueError("starts must be >= 1 when no init is given")
        inits += [_random_points(reg, n_free, rng, centres, radii) for _ in range(starts)]
    best: tuple[np.ndarray, float, bool] | None = None
    costs, total_it = [], 0
    for start in inits:
        P, J, it, conv = lloyd(
            np.vstack([F, start]), free, reg, density,
            obstacles=obstacles, max_iter=max_iter, tol=tol,
        )  # fmt: skip
        costs.append(J)
        total_it += it
        if best is None or J < best[1]:
            best = (P, J, conv)
    assert best is not None
    P, J, conv = best
    P.setflags(write=False)
    arr = np.array(costs)
    arr.setflags(write=False)
    return BestConfiguration(P, float(J), arr, total_it, conv)
