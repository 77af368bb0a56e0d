"""Metrics of a dataset as tidy DataFrames, grouped by any parameter columns.

Every function takes the `runs` table (docs/reading.md 5) and ``by``, a list of columns
(typically :func:`analysis.load.param_columns`); it returns one row per group with the
``by`` columns first (one row for all runs when ``by`` is empty). Runs whose status is
``error`` have no outcome figures and are left out (:func:`analysis.report` lists them).

* :func:`detection_metrics`: sign-test detection latency (seed Section V) median and
  90th percentile with percentile-bootstrap confidence intervals (distribution-free
  order-statistic ones from 1,000 latencies on), never-detected and
  missed faults, false alarms per vehicle-hour with an exact Poisson interval (the
  intervals are :mod:`analysis.intervals`).
* :func:`run_costs` / :func:`cost_metrics`: final cost J (eq. 2) against the no-help
  baseline of the same seed (``final / no_help - 1``) and against the best configuration
  reachable with the failed vehicles fixed (:mod:`analysis.optimum`; ``regret = final /
  best - 1``).
* :func:`protocol_metrics` and :func:`violation_metrics`: help episodes (Section IV) and
  invariant violations per property.
* :func:`network_metrics`: messages by fate, from the `messages` table or the counters.

Columns a dataset lacks (protocol counters are newer than some datasets) are skipped and
named in ``frame.attrs["missing"]``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd

from analysis.intervals import binomial_ci, bootstrap_ci, poisson_ci, quantile_ci
from desim.network import FATES

__all__ = [
    "FATES",
    "PROTOCOL_COLUMNS",
    "cost_metrics",
    "detection_metrics",
    "flatten_latencies",
    "network_metrics",
    "protocol_metrics",
    "run_costs",
    "violation_metrics",
]

PROTOCOL_COLUMNS = (
    "episodes_started",
    "episodes_succeeded",
    "episodes_declined",
    "episodes_timed_out",
    "helpers_elected",
    "time_to_resolution_mean",
    "messages_per_episode",
)


#: From this many latencies on, quantile intervals are order-statistic ones (exact and
#: cheap: a bootstrap sorts the whole sample once per resample).
_ORDER_STATISTICS = 1000


def _check_by(runs: pd.DataFrame, by: Sequence[str] | str | None) -> list[str]:
    if not isinstance(runs, pd.DataFrame):
        raise ValueError(f"runs must be a DataFrame, got {type(runs).__name__}")
    cols = [by] if isinstance(by, str) else list(by or [])
    bad = [c for c in cols if c not in runs.columns]
    if bad:
        raise ValueError(f"by: no column {bad[0]!r} in runs")
    return cols


def _usable(runs: pd.DataFrame) -> pd.DataFrame:
    if "status" in runs.columns:
        return runs[runs["status"].astype(str) != "error"]
    return runs


def _groups(runs: pd.DataFrame, by: list[str]):
    """(key dict, group frame) pairs in sorted key order; one group if ``by`` is empty."""
    if not by:
        yield {}, runs
        return
    keyed = runs.copy()
    for c in by:  # lists (e.g. detection_latencies-like cells) cannot be group keys
        if keyed[c].map(lambda v: isinstance(v, list | np.ndarray | dict)).any():
            keyed[c] = keyed[c].map(repr)
    for key, g in keyed.groupby(by, dropna=False, sort=True):
        key = key if isinstance(key, tuple) else (key,)
        yield dict(zip(by, key, strict=True)), runs.loc[g.index]


def _frame(rows: list[dict], by: list[str], missing: list[str] | None = None) -> pd.DataFrame:
    df = pd.DataFrame(rows)
    if not len(df):
        df = pd.DataFrame(columns=by)
    df.attrs["missing"] = list(missing or [])
    return df


def flatten_latencies(series: pd.Series) -> np.ndarray:
    """Flatten the list column ``detection_latencies`` (seconds; NaN = never detected)."""
    parts = [np.asarray(v, dtype=float).ravel() for v in series if v is not None]
    return np.concatenate(parts) if parts else np.zeros(0)


def _quantile(q: float) -> Callable[[np.ndarray], np.ndarray]:
    return lambda a: np.quantile(a, q, axis=1)


def detection_metrics(
    runs: pd.DataFrame,
    by: Sequence[str] | str | None = None,
    *,
    rng: np.random.Generator | None = None,
    confidence: float = 0.95,
    n_resamples: int = 2000,
) -> pd.DataFrame:
    """Detection latency, misses and false alarms per group (seed Section V).

    ``rng`` drives the bootstrap (default ``numpy.random.default_rng(0)``, so a report is
    reproducible); groups consume it in sorted key order.

    Returns
    -------
    DataFrame: by..., runs, faults, detected, never_detected, detected_fraction (of the
    injected faults, with _lo/_hi exact binomial interval), missed_detections,
    latency_median, latency_median_lo, latency_median_hi, latency_p90, latency_p90_lo,
    latency_p90_hi (seconds), false_alarms, vehicle_hours, false_alarm_rate (per
    vehicle-hour: false_alarms / (n_vehicles * timing.duration / 3600)),
    false_alarm_rate_lo, false_alarm_rate_hi.
    """
    cols = _check_by(runs, by)
    rng = np.random.default_rng(0) if rng is None else rng
    need = ["detection_latencies", "false_alarms", "n_vehicles", "timing.duration"]
    missing = [c for c in need if c not in runs.columns]
    rows = []
    for key, g in _groups(_usable(runs), cols):
        row: dict[str, object] = {**key, "runs": len(g)}
        if "faults_injected" in g:
            row["faults"] = int(g["faults_injected"].sum())
        if "detection_latencies" in g:
            lat = flatten_latencies(g["detection_latencies"])
            fin = lat[np.isfinite(lat)]
            row["detected"] = len(fin)
            row["never_detected"] = int(np.sum(~np.isfinite(lat)))
            lo, hi = binomial_ci(len(fin), len(lat), confidence)
            row |= {"detected_fraction": len(fin) / len(lat) if len(lat) else math.nan,
                    "detected_fraction_lo": lo, "detected_fraction_hi": hi}  # fmt: skip
            for name, q in (("median", 0.5), ("p90", 0.9)):
                if len(fin) >= _ORDER_STATISTICS:
                    est, lo, hi = quantile_ci(fin, q, confidence)
                else:
                    est, lo, hi = bootstrap_ci(
                        fin, _quantile(q), rng, confidence=confidence, n_resamples=n_resamples
                    )
                row |= {f"latency_{name}": est, f"latency_{name}_lo": lo,
                        f"latency_{name}_hi": hi}  # fmt: skip
        if "missed_detections" in g:
            row["missed_detections"] = int(g["missed_detections"].sum())
        if "false_alarms" in g:
            fa = float(g["false_alarms"].sum())
            row["false_alarms"] = int(fa)
            if "n_vehicles" in g and "timing.duration" in g:
                vh = float((g["n_vehicles"] * g["timing.duration"]).sum()) / 3600.0
                lo, hi = poisson_ci(fa, vh, confidence)
                row |= {"vehicle_hours": vh, "false_alarm_rate": fa / vh if vh > 0 else math.nan,
                        "false_alarm_rate_lo": lo, "false_alarm_rate_hi": hi}  # fmt: skip
        rows.append(row)
    return _frame(rows, cols, missing)


def run_costs(
    runs: pd.DataFrame, best: pd.DataFrame | None = None, by: Sequence[str] | str | None = None
) -> pd.DataFrame:
    """Per-run cost figures (eq. 2): one row per usable run.

    Parameters
    ----------
    runs : the `runs` table.
    best : :func:`analysis.best_costs.run_best_costs` output (run_id, best_cost), optional.
    by : extra `runs` columns to carry along.

    Returns
    -------
    DataFrame: run_id, seed, by..., initial_cost, final_cost, no_help_final_cost,
    cost_vs_no_help (final / no_help - 1; < 0 means the protocol helped), best_cost and
    regret (final / best - 1; >= 0 up to the solver's tolerance) when ``best`` is given.
    """
    cols = _check_by(runs, by)
    r = _usable(runs)
    keep = ["run_id", "seed", *[c for c in cols if c not in ("run_id", "seed")]]
    keep += [c for c in ("initial_cost", "final_cost", "no_help_final_cost") if c in r]
    out = r[[c for c in dict.fromkeys(keep) if c in r]].copy()
    if "final_cost" in out and "no_help_final_cost" in out:
        out["cost_vs_no_help"] = out["final_cost"] / out["no_help_final_cost"] - 1.0
    if best is not None:
        out = out.merge(best[["run_id", "best_cost"]], on="run_id", how="left")
        out["regret"] = out["final_cost"] / out["best_cost"] - 1.0
    return out.reset_index(drop=True)


def _mean_ci(x: np.ndarray, rng: np.random.Generator, confidence: float, n: int):
    x = x[np.isfinite(x)]
    return bootstrap_ci(x, lambda a: a.mean(axis=1), rng, confidence=confidence, n_resamples=n)


def cost_metrics(
    runs: pd.DataFrame,
    by: Sequence[str] | str | None = None,
    *,
    best: pd.DataFrame | None = None,
    rng: np.random.Generator | None = None,
    confidence: float = 0.95,
    n_resamples: int = 2000,
) -> pd.DataFrame:
    """Final cost per group, against the no-help baseline and the best configuration.

    Returns
    -------
    DataFrame: by..., runs, final_cost_mean, final_cost_median, cost_vs_no_help_mean (with
    _lo/_hi bootstrap interval of the mean), cost_vs_no_help_median, improved_fraction
    (runs ending below their no-help baseline), worsened_fraction; with ``best``:
    regret_mean (+ _lo/_hi), regret_median, regret_max.
    """
    cols = _check_by(runs, by)
    rng = np.random.default_rng(0) if rng is None else rng
    per = run_costs(runs, best, cols)
    missing = [c for c in ("final_cost", "no_help_final_cost") if c not in runs.columns]
    rows = []
    for key, g in _groups(per, cols):
        row: dict[str, object] = {**key, "runs": len(g)}
        if "final_cost" in g:
            row["final_cost_mean"] = float(g["final_cost"].mean())
            row["final_cost_median"] = float(g["final_cost"].median())
        if "cost_vs_no_help" in g:
            c = g["cost_vs_no_help"].to_numpy(float)
            est, lo, hi = _mean_ci(c, rng, confidence, n_resamples)
            fin = c[np.isfinite(c)]
            row |= {
                "cost_vs_no_help_mean": est, "cost_vs_no_help_lo": lo, "cost_vs_no_help_hi": hi,
                "cost_vs_no_help_median": float(np.median(fin)) if len(fin) else math.nan,
                # a relative tolerance: the same seed without help reproduces J to ~1e-12
                "improved_fraction": float(np.mean(fin < -1e-9)) if len(fin) else math.nan,
                "worsened_fraction": float(np.mean(fin > 1e-9)) if len(fin) else math.nan,
            }  # fmt: skip
        if "regret" in g:
            x = g["regret"].to_numpy(float)
            est, lo, hi = _mean_ci(x, rng, confidence, n_resamples)
            fin = x[np.isfinite(x)]
            row |= {
                "regret_mean": est, "regret_lo": lo, "regret_hi": hi,
                "regret_median": float(np.median(fin)) if len(fin) else math.nan,
                "regret_max": float(np.max(fin)) if len(fin) else math.nan,
            }  # fmt: skip
        rows.append(row)
    return _frame(rows, cols, missing)


def _weighted(values: pd.Series, weights: pd.Series | None) -> float:
    v = values.to_numpy(float)
    w = np.ones_like(v) if weights is None else weights.to_numpy(float)
    ok = np.isfinite(v) & np.isfinite(w) & (w > 0)
    return float(np.average(v[ok], weights=w[ok])) if ok.any() else math.nan


def protocol_metrics(runs: pd.DataFrame, by: Sequence[str] | str | None = None) -> pd.DataFrame:
    """Help-protocol outcomes per group (seed Section IV, docs/reading.md 3.4).

    Returns
    -------
    DataFrame: by..., runs, every ``episodes_*`` counter summed (started, succeeded,
    declined, timed_out, no_candidate...), episodes_per_run, success_rate (succeeded /
    started), helpers_elected, max_helpers_per_episode, time_to_resolution_mean (s) and
    messages_per_episode (run means weighted by started episodes), violations (all
    properties).
    Counters the dataset lacks are skipped and listed in ``attrs["missing"]``.
    """
    cols = _check_by(runs, by)
    have = [c for c in PROTOCOL_COLUMNS if c in runs.columns]
    missing = [c for c in PROTOCOL_COLUMNS if c not in runs.columns]
    vcols = [c for c in runs.columns if c.startswith("violations_")]
    extra = {c for c in runs.columns if c.startswith("episodes_")}  # e.g. episodes_no_candidate
    rows = []
    for key, g in _groups(_usable(runs), cols):
        row: dict[str, object] = {**key, "runs": len(g)}
        for c in [*have, *sorted(extra - set(have))]:
            if c.startswith("episodes_") or c == "helpers_elected":
                row[c] = int(g[c].fillna(0).sum())
        if "max_helpers_per_episode" in g:
            row["max_helpers_per_episode"] = int(g["max_helpers_per_episode"].max())
        if "episodes_started" in have:
            started = int(g["episodes_started"].fillna(0).sum())
            row["episodes_per_run"] = started / len(g) if len(g) else math.nan
            if "episodes_succeeded" in have:
                ok = int(g["episodes_succeeded"].fillna(0).sum())
                row["success_rate"] = ok / started if started else math.nan
        if "time_to_resolution_mean" in have:
            # the engine averages over every resolved episode (succeeded or not)
            w = g["episodes_started"] if "episodes_started" in have else None
            row["time_to_resolution_mean"] = _weighted(g["time_to_resolution_mean"], w)
        if "messages_per_episode" in have:
            w = g["episodes_started"] if "episodes_started" in have else None
            row["messages_per_episode"] = _weighted(g["messages_per_episode"], w)
        if vcols:
            row["violations"] = int(g[vcols].sum().sum())
        rows.append(row)
    return _frame(rows, cols, missing)


def violation_metrics(runs: pd.DataFrame, by: Sequence[str] | str | None = None) -> pd.DataFrame:
    """Invariant violations per property and group (long format).

    Returns
    -------
    DataFrame: by..., property, runs, runs_violating, fraction (runs_violating / runs),
    violations (total count). Empty with ``attrs["missing"] = ["violations_*"]`` if the
    dataset has no ``violations_<property>`` column.
    """
    cols = _check_by(runs, by)
    vcols = sorted(c for c in runs.columns if c.startswith("violations_"))
    if not vcols:
        return _frame([], [*cols, "property", "runs", "runs_violating", "fraction"],
                      ["violations_*"])  # fmt: skip
    rows = []
    for key, g in _groups(_usable(runs), cols):
        for c in vcols:
            v = g[c].fillna(0).to_numpy(float)
            hit = int(np.sum(v > 0))
            rows.append({**key, "property": c.removeprefix("violations_"), "runs": len(g),
                         "runs_violating": hit, "fraction": hit / len(g) if len(g) else math.nan,
                         "violations": int(v.sum())})  # fmt: skip
    return _frame(rows, cols)


def network_metrics(
    runs: pd.DataFrame,
    by: Sequence[str] | str | None = None,
    *,
    messages: pd.DataFrame | None = None,
    by_kind: bool = False,
) -> pd.DataFrame:
    """Messages by fate per group (long format).

    Uses the `messages` table when given and non-empty (``by_kind`` then also splits by
    message kind: Request, Response, ...), else the ``messages_<fate>`` counters of
    `runs`.

    Returns
    -------
    DataFrame: by..., [kind], fate, messages, fraction (of all records of the group).
    """
    cols = _check_by(runs, by)
    usable = _usable(runs)
    if messages is not None and len(messages):
        keys = [*cols, "kind"] if by_kind else cols
        m = messages[["run_id", "kind", "fate"]].merge(usable[["run_id", *cols]], on="run_id")
        rows = []
        for key, g in _groups(m, keys):
            total = len(g)
            counts = g["fate"].astype(str).value_counts()
            for fate in [*FATES, *sorted(set(counts.index) - set(FATES))]:
                n = int(counts.get(fate, 0))
                rows.append({**key, "fate": fate, "messages": n,
                             "fraction": n / total if total else math.nan})  # fmt: skip
        return _frame(rows, keys)
    other = {"messages_sent", "messages_per_episode"}
    fates = [*FATES, *sorted(c.removeprefix("messages_") for c in runs.columns
                             if c.startswith("messages_") and c not in other
                             and c.removeprefix("messages_") not in FATES)]  # fmt: skip
    missing = [f"messages_{f}" for f in FATES if f"messages_{f}" not in runs.columns]
    rows = []
    for key, g in _groups(usable, cols):
        present = {f: int(g[f"messages_{f}"].sum()) for f in fates if f"messages_{f}" in g}
        total = sum(present.values())
        for fate, n in present.items():
            rows.append({**key, "fate": fate, "messages": n,
                         "fraction": n / total if total else math.nan})  # fmt: skip
    return _frame(rows, cols, missing)
