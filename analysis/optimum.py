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
regret ``final_cost / best - 1`` it gives is a lower bound on the real regret.
"""

from __future__ import annotations

import ast
import hashlib
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
import pyarrow.dataset as pds

from desim.density import GaussianMixture, Uniform
from desim.geometry import UNIT_SQUARE, project_outside_discs, tessellate, validate_region

if TYPE_CHECKING:
    from analysis.load import Dataset

__all__ = [
    "BestConfiguration",
    "RunProblem",
    "best_configuration",
    "dataset_best_costs",
    "lloyd",
    "run_best_costs",
    "run_problem",
]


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
    idx = np.flatnonzero(mask)

    def evaluate(X: np.ndarray):
        """J at X and the Lloyd image G(X) of the free rows (None if X is infeasible)."""
        try:
            tess = tessellate(X, reg, density)
        except ValueError:  # coincident points after an extrapolated step
            return None
        g = tess.centroid[idx].copy()
        for k in range(len(g) if len(radii) else 0):
            q = project_outside_discs(g[k], centres, radii)
            # A projection leaving Q would strand the vehicle: keep the centroid then.
            g[k] = q if _inside(reg, q[None])[0] else g[k]
        return tess.total_cost, g

    evals = 1
    J, g = evaluate(P)
    best_P, best_J = P.copy(), J
    dX: list[np.ndarray] = []
    dF: list[np.ndarray] = []
    x, f = P[idx].ravel(), (g - P[idx]).ravel()
    for _ in range(max_iter):
        if len(idx) == 0 or float(np.max(np.linalg.norm(f.reshape(-1, 2), axis=1))) <= tol * diam:
            return best_P, best_J, evals, True
        plain = x + f
        cand = plain
        if memory and dF:
            A = np.stack(dF, axis=1)
            gamma = np.linalg.lstsq(A, f, rcond=None)[0]
            cand = plain - (np.stack(dX, axis=1) + A) @ gamma
            pts = cand.reshape(-1, 2)
            ok = bool(np.all(_inside(reg, pts)))
            ok = ok and bool(np.all(_clear(pts, centres, radii)))
            if not ok:
                cand = plain
        X = P.copy()
        X[idx] = cand.reshape(-1, 2)
        res = evaluate(X)
        evals += 1
        if cand is not plain and (res is None or res[0] > J):
            dX.clear()
            dF.clear()
            cand = plain
            X[idx] = plain.reshape(-1, 2)
            res = evaluate(X)
            evals += 1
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


# ------------------------------------------------------------------ from a dataset


@dataclass(frozen=True, eq=False)
class RunProblem:
    """The best-configuration problem of one run, rebuilt from its dataset rows.

    Attributes
    ----------
    region : (k, 2) Q. density : φ. obstacles : (centres (o, 2), radii (o,)) inflated by
    the vehicle radius. fixed : (m,) vehicle ids fixed (a navigation/stuck fault active
    at the end). free : (f,) ids free. dead : ids under a total failure (left out of I).
    positions : (n, 2) final positions (last timeseries sample).
    """

    region: np.ndarray
    density: object
    obstacles: tuple[np.ndarray, np.ndarray]
    fixed: np.ndarray
    free: np.ndarray
    dead: np.ndarray
    positions: np.ndarray

    def key(self) -> bytes:
        """Digest of everything the random multi-start depends on (not ``positions`` of
        the free vehicles), so runs sharing a problem share its answer."""
        h = hashlib.sha256()
        for arr in (self.region, *self.obstacles, self.positions[self.fixed]):
            h.update(np.ascontiguousarray(arr, float).tobytes())
            h.update(b"|")
        h.update(repr(self.density).encode())
        h.update(str(len(self.free)).encode())
        return h.digest()


def _literal(value: object) -> Any:
    if isinstance(value, str):
        return ast.literal_eval(value)
    return value


def _density(row: pd.Series) -> object:
    kind = row.get("density.kind", "uniform")
    if kind in (None, "uniform") or (isinstance(kind, float) and math.isnan(kind)):
        return Uniform()
    if kind != "gaussian_mixture":
        raise ValueError(f"density.kind must be uniform or gaussian_mixture, got {kind!r}")
    return GaussianMixture(
        np.asarray(_literal(row["density.weights"]), float),
        np.asarray(_literal(row["density.means"]), float),
        np.asarray(_literal(row["density.covariances"]), float),
    )


def _faults_at_end(row: pd.Series, events: pd.DataFrame | None) -> dict[int, str]:
    """Vehicle -> fault kind in force at the end of the run.

    Without events the schedule in the ``faults`` column is read; a fault with
    ``trigger = "waypoint"`` is left out there (when it began is known from the events
    only, and it may never have begun).
    """
    active: dict[int, str] = {}
    if events is not None and len(events):
        ev = events[events["kind"].isin(["fault_injected", "fault_cleared"])]
        for r in ev.sort_values("seq").itertuples(index=False):
            if r.kind == "fault_injected":
                active[int(r.vehicle)] = str(r.detail)
            else:
                active.pop(int(r.vehicle), None)
        return active
    duration = float(row.get("timing.duration", math.inf))
    for f in _literal(row.get("faults", "[]")) or []:
        if f.get("trigger", "time") != "time":
            continue
        end = f.get("end")
        if f["start"] < duration and (end is None or end >= duration):
            active[int(f["vehicle"])] = f["kind"]
    return active


def run_problem(
    row: pd.Series, timeseries: pd.DataFrame, events: pd.DataFrame | None = None
) -> RunProblem:
    """Rebuild one run's problem from its `runs` row, timeseries and (optional) events.

    Which vehicles failed comes from the events (``fault_injected``/``fault_cleared``)
    when given, else from the ``faults`` schedule column; a ``dead`` state in the last
    timeseries sample also marks a total failure.
    """
    if not len(timeseries):
        raise ValueError(f"run {row.get('run_id')}: no timeseries rows (recording off?)")
    region = validate_region(np.asarray(_literal(row.get("region.vertices")), float))
    obs = _literal(row.get("obstacles", "[]")) or []
    clearance = float(row.get("fleet.radius", 0.0) or 0.0)
    centres = np.array([o["center"] for o in obs], float).reshape(-1, 2)
    radii = np.array([o["radius"] for o in obs], float) + clearance
    last = timeseries[timeseries["t"] == timeseries["t"].max()].sort_values("vehicle")
    n = int(row.get("n_vehicles", len(last)))
    if len(last) != n or not np.array_equal(last["vehicle"].to_numpy(), np.arange(n)):
        raise ValueError(f"run {row.get('run_id')}: last timeseries sample lacks vehicles")
    pos = last[["x", "y"]].to_numpy(float)
    faults = _faults_at_end(row, events)
    dead = {v for v, k in faults.items() if k == "total"}
    dead |= set(np.flatnonzero((last["state"] == "dead").to_numpy()).tolist())
    fixed = sorted(v for v, k in faults.items() if k != "total" and v not in dead)
    free = sorted(set(range(n)) - dead - set(fixed))
    return RunProblem(
        region, _density(row), (centres, radii),
        np.array(fixed, int), np.array(free, int), np.array(sorted(dead), int), pos,
    )  # fmt: skip


def run_best_costs(
    runs: pd.DataFrame,
    timeseries: pd.DataFrame,
    events: pd.DataFrame | None = None,
    *,
    seed: int = 0,
    starts: int = 8,
    max_iter: int = 500,
) -> pd.DataFrame:
    """Best reachable cost of every run (module docstring) as a tidy frame.

    The random starts of a problem are drawn from ``SeedSequence(seed, spawn_key=<digest
    of the problem>)``, so the answer does not depend on run order, and runs sharing a
    problem (same fixed positions, region, density, fleet size) share the random part.

    Returns
    -------
    DataFrame with columns run_id, best_cost, n_fixed, n_free, n_dead, note (why
    best_cost is NaN, else None).
    """
    rows = []
    cache: dict[bytes, BestConfiguration] = {}
    ts_by_run = dict(tuple(timeseries.groupby("run_id"))) if len(timeseries) else {}
    ev_by_run = dict(tuple(events.groupby("run_id"))) if events is not None and len(events) else {}
    for _, row in runs.sort_values("run_id").iterrows():
        rid = int(row["run_id"])
        out = {"run_id": rid, "best_cost": math.nan, "n_fixed": pd.NA, "n_free": pd.NA,
               "n_dead": pd.NA, "note": None}  # fmt: skip
        ts = ts_by_run.get(rid)
        if ts is None:
            out["note"] = "no timeseries"
            rows.append(out)
            continue
        ev = ev_by_run.get(rid, events.iloc[:0] if events is not None else None)
        try:
            prob = run_problem(row, ts, ev)
        except (ValueError, SyntaxError, KeyError, TypeError) as exc:
            out["note"] = str(exc)
            rows.append(out)
            continue
        key = prob.key()
        fixed_pos = prob.positions[prob.fixed]
        common: dict[str, Any] = {"obstacles": prob.obstacles, "max_iter": max_iter}
        if key not in cache:
            digest = np.frombuffer(key[:16], dtype=np.uint32).tolist()
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=tuple(digest)))
            if len(prob.free):
                cache[key] = best_configuration(
                    fixed_pos, len(prob.free), prob.region, prob.density,
                    rng=rng, starts=starts, **common,
                )  # fmt: skip
        own = best_configuration(
            fixed_pos, len(prob.free), prob.region, prob.density,
            rng=np.random.default_rng(0), starts=0, init=prob.positions[prob.free], **common,
        )  # fmt: skip
        best = min(own.cost, cache[key].cost) if key in cache else own.cost
        out.update(best_cost=best, n_fixed=len(prob.fixed), n_free=len(prob.free),
                   n_dead=len(prob.dead))  # fmt: skip
        rows.append(out)
    df = pd.DataFrame(rows, columns=["run_id", "best_cost", "n_fixed", "n_free", "n_dead", "note"])
    for c in ("n_fixed", "n_free", "n_dead"):
        df[c] = df[c].astype("Int64")
    return df


def _tail_filter(runs: pd.DataFrame) -> pds.Expression | None:
    """Rows of the last two sampling intervals of each run: all a problem needs, so a
    large sweep's timeseries is not read whole."""
    need = ("run_id", "timing.duration", "recording.interval")
    if not len(runs) or any(c not in runs.columns for c in need):
        return None
    expr = None
    for (dur, dt), g in runs.groupby(["timing.duration", "recording.interval"]):
        term = pds.field("run_id").isin(g["run_id"].tolist()) & (
            pds.field("t") >= float(dur) - 2.0 * float(dt)
        )
        expr = term if expr is None else expr | term
    return expr


def dataset_best_costs(
    dataset: Dataset, *, seed: int = 0, starts: int = 8, max_iter: int = 500
) -> pd.DataFrame:
    """:func:`run_best_costs` of every run of a dataset, reading only what it needs: the
    last timeseries samples and the fault events."""
    runs = dataset.runs
    if "status" in runs.columns:
        runs = runs[runs["status"].astype(str) != "error"]
    ts = dataset.read(
        "timeseries", ["run_id", "t", "vehicle", "x", "y", "state"], _tail_filter(runs)
    )
    ev = dataset.read(
        "events",
        ["run_id", "seq", "t", "vehicle", "kind", "detail"],
        [("kind", "in", ["fault_injected", "fault_cleared"])],
    )
    return run_best_costs(runs, ts, ev, seed=seed, starts=starts, max_iter=max_iter)
