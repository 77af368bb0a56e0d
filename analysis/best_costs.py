"""The best reachable cost of every run of a dataset: the regret baseline's driver.

Each run's problem (:class:`RunProblem`) is rebuilt from its rows alone: Q, φ and the
static obstacles (radii inflated by the vehicle radius) from the `runs` row, the final
positions from the last timeseries sample, and which vehicles failed from the fault
events, else from the ``faults`` schedule (docs/reading.md 5). The problem is solved by
:func:`analysis.optimum.best_configuration`, from the run's own final positions and from
random starts shared by every run with the same problem.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
import pyarrow.dataset as pds

from analysis.optimum import BestConfiguration, best_configuration
from desim.density import GaussianMixture, Uniform
from desim.region import validate_region

if TYPE_CHECKING:
    from analysis.load import Dataset

__all__ = ["RunProblem", "dataset_best_costs", "run_best_costs", "run_problem"]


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
    """A nested parameter as the runs table stores it (JSON text) back as Python."""
    if isinstance(value, str):
        return json.loads(value)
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
    """Best reachable cost of every run (:mod:`analysis.optimum`) as a tidy frame.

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
