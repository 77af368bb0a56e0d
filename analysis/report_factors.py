"""Per-run outcomes and the effect of each swept factor, for the HTML report.

The report (:mod:`analysis.report`, docs/report.md) reads a sweep as factors and per-run
outcomes. :func:`per_run_outcomes` gives one row per usable run with the outcomes the
report plots (cost change against the same seed without help, eq. 2; faults detected and
missed and false alarms, seed Section V and :mod:`desim.outcomes`; episodes, Section IV;
violations). :func:`factor_groups` turns a factor into groups a reader can trust:

* a *categorical* factor (text, booleans: ``protocol.variant``) keeps its categories;
* a numeric factor on a *grid* (few distinct values) keeps its values;
* a *drawn* continuous factor (one value a run) is cut into quantile bins of at least
  ``MIN_BIN`` runs each, labelled by their edges, never one-run bins; with fewer than
  two such bins it has no trend to show.

:func:`influence` ranks the factors by the share of the variance of one outcome their
groups explain (η², the between-group sum of squares over the total), which picks the
two factors whose interaction the report draws. :func:`summarize_params` describes every
varying parameter by its range, distribution and count instead of listing its values.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from analysis.intervals import binomial_ci, poisson_ci

__all__ = [
    "MIN_BIN",
    "Groups",
    "factor_groups",
    "group_outcomes",
    "influence",
    "per_run_outcomes",
    "summarize_params",
    "violated_properties",
]

#: Fewest runs in a bin of a drawn continuous factor.
MIN_BIN = 30
#: Most bins of a drawn factor (so that a bin's interval stays narrow on large sweeps).
MAX_BINS = 6
#: A numeric factor with at most this many distinct values is a grid, kept as is.
MAX_GRID = 12


def violated_properties(runs: pd.DataFrame) -> pd.Series:
    """Per run, the properties it violated ("double_point, orphan"; "" for none)."""
    vcols = sorted(c for c in runs.columns if c.startswith("violations_"))
    if not vcols:
        return pd.Series([""] * len(runs), index=runs.index, dtype=object)
    hit = runs[vcols].fillna(0).to_numpy(float) > 0
    names = [c.removeprefix("violations_") for c in vcols]
    return pd.Series(
        [", ".join(n for n, h in zip(names, row, strict=True) if h) for row in hit],
        index=runs.index,
        dtype=object,
    )


def _num(runs: pd.DataFrame, col: str) -> np.ndarray:
    if col not in runs:
        return np.full(len(runs), np.nan)
    return pd.to_numeric(runs[col], errors="coerce").to_numpy(float)


def per_run_outcomes(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per usable (not errored) run: the report's outcomes, in plain floats.

    Columns: run_id, cost_change (final / no-help final - 1), improved, worsened (1/0,
    NaN without baseline), faults, detected (injected faults with a latency), missed
    (:mod:`desim.outcomes`), false_alarms, vehicle_hours, latency_mean (s),
    episodes, succeeded, violating (1/0), violated (names).
    """
    ok = runs[runs["status"].astype(str) != "error"] if "status" in runs else runs
    out = pd.DataFrame({"run_id": ok["run_id"].to_numpy()}, index=ok.index)
    change = _num(ok, "final_cost") / _num(ok, "no_help_final_cost") - 1.0
    out["cost_change"] = change
    # a relative tolerance: the same seed without help reproduces J to ~1e-12
    out["improved"] = np.where(np.isfinite(change), (change < -1e-9).astype(float), np.nan)
    out["worsened"] = np.where(np.isfinite(change), (change > 1e-9).astype(float), np.nan)
    out["faults"] = _num(ok, "faults_injected")
    if "detection_latencies" in ok:
        out["detected"] = [
            float(np.isfinite(np.asarray(v, float)).sum()) if v is not None else 0.0
            for v in ok["detection_latencies"]
        ]
    else:
        out["detected"] = np.nan
    out["missed"] = _num(ok, "missed_detections")
    out["false_alarms"] = _num(ok, "false_alarms")
    out["vehicle_hours"] = _num(ok, "n_vehicles") * _num(ok, "timing.duration") / 3600.0
    out["latency_mean"] = _num(ok, "detection_latency_mean")
    out["episodes"] = _num(ok, "episodes_started")
    out["succeeded"] = _num(ok, "episodes_succeeded")
    names = violated_properties(ok)
    has_v = any(c.startswith("violations_") for c in ok.columns)
    out["violating"] = (names != "").astype(float) if has_v else np.nan
    out["violated"] = names
    return out


def is_categorical(col: pd.Series) -> bool:
    """Text, booleans and mixed columns are categories; numbers are not."""
    return not pd.api.types.is_numeric_dtype(col) or pd.api.types.is_bool_dtype(col)


@dataclass(frozen=True)
class Groups:
    """A factor cut into groups: ``codes`` (per run, -1 = no group), ``labels``, the
    ``kind`` ("categorical", "grid", "binned"), ``x`` positions (values for a grid,
    bin medians for bins, 0..k-1 for categories) and ``edges`` of the bins."""

    factor: str
    kind: str
    codes: np.ndarray
    labels: list[str]
    x: np.ndarray
    edges: np.ndarray | None = None

    @property
    def numeric(self) -> bool:
        return self.kind != "categorical"


def _text(v: object) -> str:
    if isinstance(v, float) and math.isnan(v):
        return "none"
    return str(v) if not isinstance(v, float) else f"{v:.4g}"


def factor_groups(values: pd.Series, max_bins: int = MAX_BINS) -> Groups | None:
    """The groups of one factor (see the module docstring); None if it has no trend to
    show: a drawn factor with fewer than ``2 * MIN_BIN`` runs, or a single group."""
    name = str(values.name)
    if is_categorical(values):
        text = values.map(_text)
        levels = sorted(text.unique().tolist())
        if not 2 <= len(levels) <= MAX_GRID:  # per-run JSON (fault lists): no categories
            return None
        codes = text.map({lv: i for i, lv in enumerate(levels)}).to_numpy(int)
        return Groups(name, "categorical", codes, levels, np.arange(len(levels), dtype=float))
    v = values.to_numpy(float)
    fin = np.isfinite(v)
    distinct = np.unique(v[fin])
    if len(distinct) < 2:
        return None
    if len(distinct) <= MAX_GRID:
        codes = np.where(fin, np.searchsorted(distinct, v), -1)
        return Groups(name, "grid", codes, [f"{d:.4g}" for d in distinct], distinct)
    n_bins = min(max_bins, int(fin.sum()) // MIN_BIN)
    if n_bins < 2:
        return None
    edges = np.unique(np.quantile(v[fin], np.linspace(0, 1, n_bins + 1)))
    codes = np.where(fin, np.clip(np.searchsorted(edges, v, side="right") - 1, 0,
                                  len(edges) - 2), -1)  # fmt: skip
    labels = [f"{a:.2g}–{b:.2g}" for a, b in itertools.pairwise(edges)]
    x = np.array([np.median(v[codes == k]) if (codes == k).any() else np.nan
                  for k in range(len(labels))])  # fmt: skip
    return Groups(name, "binned", codes, labels, x, edges)


def _mean_ci(x: np.ndarray) -> tuple[float, float, float, int]:
    """Mean and its 95% normal interval (none for fewer than two runs)."""
    x = x[np.isfinite(x)]
    if not len(x):
        return math.nan, math.nan, math.nan, 0
    m = float(x.mean())
    if len(x) < 2:
        return m, math.nan, math.nan, 1
    h = 1.96 * float(x.std(ddof=1)) / math.sqrt(len(x))
    return m, m - h, m + h, len(x)


def _ratio_ci(k: float, n: float) -> tuple[float, float, float]:
    if not n > 0 or not np.isfinite(k):
        return math.nan, math.nan, math.nan
    lo, hi = binomial_ci(int(k), int(n), 0.95)
    return k / n, lo, hi


#: (key, label, unit) of the per-group outcomes, in panel order.
OUTCOMES = [
    ("cost_change", "final cost vs no help (%)", "%"),
    ("improved", "runs improved by help (%)", "%"),
    ("detected_fraction", "faults detected (%)", "%"),
    ("missed_fraction", "faults missed (%)", "%"),
    ("false_alarm_rate", "false alarms per vehicle-hour", ""),
    ("violating", "runs violating a property (%)", "%"),
    ("success_rate", "help episodes succeeded (%)", "%"),
]


def group_outcomes(per: pd.DataFrame, codes: np.ndarray, k: int) -> pd.DataFrame:
    """The OUTCOMES of each group 0..k-1 of ``per`` with 95% intervals (``_lo``, ``_hi``)
    and the run count ``n``: means of per-run values, ratios of summed counts."""
    rows = []
    for g in range(k):
        p = per[codes == g]
        row: dict[str, float] = {"n": float(len(p))}
        m, lo, hi, _ = _mean_ci(p["cost_change"].to_numpy(float))
        row |= {"cost_change": m, "cost_change_lo": lo, "cost_change_hi": hi}
        for key in ("improved", "violating"):  # 0/1 per run: an exact binomial interval
            x = p[key].to_numpy(float)
            x = x[np.isfinite(x)]
            m, lo, hi = _ratio_ci(float(x.sum()), float(len(x)))
            row |= {key: m, f"{key}_lo": lo, f"{key}_hi": hi}
        for key, num, den in (("detected_fraction", "detected", "faults"),
                              ("missed_fraction", "missed", "faults"),
                              ("success_rate", "succeeded", "episodes")):  # fmt: skip
            kk, nn = float(p[num].sum(min_count=1)), float(p[den].sum(min_count=1))
            m, lo, hi = _ratio_ci(kk, nn)
            row |= {key: m, f"{key}_lo": lo, f"{key}_hi": hi}
        fa, vh = float(p["false_alarms"].sum(min_count=1)), float(p["vehicle_hours"].sum())
        ok = vh > 0 and np.isfinite(fa)
        lo, hi = poisson_ci(fa, vh, 0.95) if ok else (math.nan, math.nan)
        row |= {"false_alarm_rate": fa / vh if ok else math.nan,
                "false_alarm_rate_lo": lo, "false_alarm_rate_hi": hi}  # fmt: skip
        rows.append(row)
    return pd.DataFrame(rows)


def influence(per: pd.DataFrame, groups: list[Groups], outcome: str) -> dict[str, float]:
    """η² of ``outcome`` by each factor's groups (NaN where the outcome is missing)."""
    out = {}
    for g in groups:
        y = per[outcome].to_numpy(float)
        ok = np.isfinite(y) & (g.codes >= 0)
        if ok.sum() < 3 or np.var(y[ok]) == 0:
            out[g.factor] = math.nan
            continue
        y, c = y[ok], g.codes[ok]
        means = pd.Series(y).groupby(c).transform("mean").to_numpy()
        out[g.factor] = float(np.sum((means - y.mean()) ** 2) / np.sum((y - y.mean()) ** 2))
    return out


def _describe(col: pd.Series) -> tuple[str, str, str]:
    """(kind, range or levels, distribution) of one parameter column."""
    if is_categorical(col):
        text = col.map(lambda v: v if isinstance(v, str) else json.dumps(v, default=str))
        counts = text.value_counts()
        if len(counts) > 6 or counts.index.map(len).max() > 30:
            return "structured (JSON text)", f"{len(counts)} distinct values", "not plotted"
        levels = ", ".join(f"{k} ({v})" for k, v in sorted(counts.items()))
        return "categorical", levels, "runs per level in brackets"
    v = col.to_numpy(float)
    fin = v[np.isfinite(v)]
    distinct = np.unique(fin)
    rng = f"{fin.min():.4g} … {fin.max():.4g}" if len(fin) else "–"
    if len(distinct) <= MAX_GRID:
        return "grid", ", ".join(f"{d:.4g}" for d in distinct), f"{len(distinct)} levels"
    q1, q2, q3 = np.quantile(fin, [0.25, 0.5, 0.75])
    dist = f"drawn; quartiles {q1:.3g}, {q2:.3g}, {q3:.3g}"
    if fin.min() > 0 and fin.max() / fin.min() > 20 and q2 < (fin.min() + fin.max()) / 4:
        dist += " (log-spaced)"
    return "continuous", rng, dist


def summarize_params(runs: pd.DataFrame, params: list[str]) -> pd.DataFrame:
    """One row per varying parameter: kind, values or range, distribution, runs, and
    the distinct-value count (never the raw values)."""
    rows = []
    for p in params:
        kind, values, dist = _describe(runs[p])
        n = int(runs[p].notna().sum())
        distinct = runs[p].map(lambda v: json.dumps(v, default=str)).nunique()
        rows.append({"parameter": p, "kind": kind, "values or range": values,
                     "distribution": dist, "distinct": distinct, "runs": n})  # fmt: skip
    return pd.DataFrame(rows)
