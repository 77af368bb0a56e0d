"""Detector ROC: both self-monitoring tests replayed over one sweep's runs (docs/reading.md 3.5).

In a run without help a detection changes nothing (no listener acts on it), so one run
serves every detector: its detector table records both tests' inputs at every sample
(distance, measured position, commanded displacement, trap flag).  :func:`replay`
re-decides a vehicle's samples with any :class:`desim.detector.DetectorConfig`
(vectorised, and equal to the online detectors, which tests/analysis/test_roc.py
checks), and :func:`roc_table` scores each configuration with the engine's own outcome
definitions (:func:`desim.outcomes.blockages`), adding

* false alarms per vehicle-hour of run;
* missed blockages by cause: ``goal_approached`` (the distance to goal fell over the
  window after the fault began by more than 10 % and 0.005: the others moved the goal
  towards the stopped vehicle) or ``other`` (the distance stayed flat or grew, and the
  test still did not fire: noise against the dead-band, a window not yet full);
* false recoveries: a recovery declared while the vehicle was still blocked, and of
  those the ones declared farther from the goal than the threshold (``_far``: the test
  itself changed its mind, rather than the goal coming within the threshold).

The sweep is ``scenarios/builtin/sweeps/roc.toml``; :func:`plot_roc` draws the figure.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from desim.detector import DetectorConfig, lower_tail_table
from desim.outcomes import blockages

__all__ = ["GRID", "configs", "plot_roc", "replay", "roc_table", "run_scores"]

#: The grid of each test swept by default: window N, dead-band δ, distance threshold.
GRID = {
    "window": (10, 20, 40),
    "deadband": (0.0, 0.001, 0.002, 0.004, 0.008),
    "threshold": (0.01, 0.03, 0.05),
}
_INPUTS = ["run_id", "vehicle", "t", "distance", "x", "y", "cmd_x", "cmd_y", "stalled"]


def configs(base: DetectorConfig, grid: dict[str, Sequence] | None = None) -> list[DetectorConfig]:
    """Every (kind, window, dead-band, threshold) of ``grid`` on top of ``base``."""
    g = GRID if grid is None else grid
    keys = list(g)
    return [
        base.model_copy(update={"kind": kind, **dict(zip(keys, values, strict=True))})
        for kind in ("sign", "motion")
        for values in itertools.product(*(g[k] for k in keys))
    ]


def _pair_ok(a: dict[str, np.ndarray], cfg: DetectorConfig) -> np.ndarray:
    """Per sample j >= 1, whether pair (j-1, j) counts for the vehicle (k's summand)."""
    if cfg.kind == "sign":
        d = a["distance"]
        return d[1:] < d[:-1] - cfg.deadband
    cx, cy = a["cmd_x"][:-1], a["cmd_y"][:-1]
    ax, ay = np.diff(a["x"]), np.diff(a["y"])
    c = np.hypot(cx, cy)
    with np.errstate(invalid="ignore", divide="ignore"):
        along = (ax * cx + ay * cy) / c
    short = (c > cfg.deadband) & (along < 0.5 * c)
    return ~short


def replay(a: dict[str, np.ndarray], cfg: DetectorConfig) -> np.ndarray:
    """Decisions (faulty per sample) of one vehicle's samples, in time order, no resets.

    ``a`` maps the detector-table columns (``distance``, ``x``, ``y``, ``cmd_x``,
    ``cmd_y``) to equal-length arrays.  Equal to feeding the samples one by one to
    :func:`desim.selfmotion.make_detector` ``(cfg)``.
    """
    n = len(a["distance"])
    faulty = np.zeros(n, dtype=bool)
    N = cfg.window
    if n <= N:
        return faulty
    ok = _pair_ok(a, cfg).astype(np.int64)
    csum = np.concatenate([[0], np.cumsum(ok)])  # csum[j] = pairs 1..j
    j = np.arange(N, n)
    k = csum[j] - csum[j - N]
    table = np.asarray(lower_tail_table(N))  # the online detectors' table
    faulty[N:] = (table[k] < cfg.alpha) & (a["distance"][N:] > cfg.threshold)
    return faulty


def _fault_events(events: pd.DataFrame) -> pd.DataFrame:
    keep = events["kind"].isin(["fault_injected", "fault_cleared"])
    return events.loc[keep, ["kind", "t", "vehicle", "detail"]]


def _vehicles(detector: pd.DataFrame) -> list[tuple[int, dict[str, np.ndarray]]]:
    """A run's detector samples as per-vehicle arrays in time order."""
    out = []
    for v, g in detector.sort_values(["vehicle", "t"]).groupby("vehicle", sort=True):
        a = {c: g[c].to_numpy(dtype=float) for c in ("t", "distance", "x", "y", "cmd_x", "cmd_y")}
        a["stalled"] = g["stalled"].to_numpy(dtype=bool)
        out.append((int(v), a))
    return out


def run_scores(
    events: pd.DataFrame,
    detector: pd.DataFrame | list[tuple[int, dict[str, np.ndarray]]],
    cfg: DetectorConfig,
    duration: float,
) -> dict[str, float]:
    """One run scored for one detector (module docstring): sums, not rates.

    ``detector`` is the run's detector table, or its :func:`_vehicles` arrays.
    """
    window = (cfg.window + 1) * cfg.period
    vehicles = _vehicles(detector) if isinstance(detector, pd.DataFrame) else detector
    rows = []
    faulty = []
    far = set()  # (t, vehicle) of recoveries declared farther than the threshold
    for v, a in vehicles:
        f = replay(a, cfg)
        faulty.append(f)
        for i in np.flatnonzero(f != np.concatenate([[False], f[:-1]])):
            kind = "fault_detected" if f[i] else "recovery_detected"
            rows.append((kind, float(a["t"][i]), v, f"stalled={bool(a['stalled'][i])}"))
            if not f[i] and a["distance"][i] > cfg.threshold:
                far.add((float(a["t"][i]), v))
    det_events = pd.DataFrame(rows, columns=["kind", "t", "vehicle", "detail"])
    ev = pd.concat([_fault_events(events), det_events], ignore_index=True)
    ev = ev.sort_values("t", kind="stable")
    det = pd.DataFrame({
        "vehicle": np.concatenate([np.full(len(a["t"]), v) for v, a in vehicles]),
        "t": np.concatenate([a["t"] for _, a in vehicles]),
        "faulty": np.concatenate(faulty),
        "distance": np.concatenate([a["distance"] for _, a in vehicles]),
    })  # fmt: skip
    blocks, dets = blockages(ev, window, duration, det, cfg.threshold)
    out = {k: 0.0 for k in ("blocks", "judged", "detected", "latency_sum", "missed",
                            "false_alarms", "missed_goal_approached", "missed_other",
                            "false_recoveries", "false_recoveries_far")}  # fmt: skip
    for b in blocks:
        out["blocks"] += 1
        lat = b.latency
        if not math.isnan(lat):
            out["detected"] += 1
            out["judged"] += 1
            out["latency_sum"] += lat
        if b.missed:
            out["missed"] += 1
            out["judged"] += 1
            cause = _cause(det, b.vehicle, b.start, window)
            out["missed_" + cause] += 1
    for t, v, detail in dets:
        real = any(b.vehicle == v and b.start <= t <= b.end + window for b in blocks)
        if not (real or "stalled=True" in str(detail)):
            out["false_alarms"] += 1
    for kind, t, v, _ in rows:
        if kind == "recovery_detected" and any(
            b.vehicle == v and b.start <= t < b.end for b in blocks
        ):
            out["false_recoveries"] += 1
            out["false_recoveries_far"] += (t, v) in far
    out["vehicle_hours"] = len(vehicles) * duration / 3600.0
    return out


def _cause(det: pd.DataFrame | None, vehicle: int, start: float, window: float) -> str:
    """``goal_approached`` if the distance fell by > 10 % and > 0.005 over the window."""
    if det is None:
        return "other"
    d = det[det["vehicle"] == vehicle]
    before = d[d["t"] >= start]["distance"]
    after = d[d["t"] >= start + window]["distance"]
    if not len(before) or not len(after):
        return "other"
    d0, d1 = float(before.iloc[0]), float(after.iloc[0])
    return "goal_approached" if d0 - d1 > max(0.1 * d0, 0.005) else "other"


def roc_table(
    runs: pd.DataFrame,
    events: pd.DataFrame,
    detector: pd.DataFrame,
    cfgs: Iterable[DetectorConfig],
    by: str = "sensing.noise_sigma",
) -> pd.DataFrame:
    """One row per (``by`` level, detector): latency, false alarms per vehicle-hour,
    missed fraction and causes, false recoveries, over the same runs."""
    cfgs = list(cfgs)
    ev_by = dict(tuple(events.groupby("run_id")))
    det_by = dict(tuple(detector[_INPUTS].groupby("run_id")))
    acc: dict[tuple, dict[str, float]] = {}
    for r in runs[["run_id", by, "timing.duration"]].to_dict("records"):
        rid = int(r["run_id"])
        if rid not in det_by:
            continue
        level, duration = float(r[by]), float(r["timing.duration"])
        ev = ev_by.get(rid, events.iloc[0:0])
        vehicles = _vehicles(det_by[rid])
        for cfg in cfgs:
            s = run_scores(ev, vehicles, cfg, duration)
            key = (level, cfg.kind, cfg.window, cfg.deadband, cfg.threshold)
            tot = acc.setdefault(key, dict.fromkeys(s, 0.0))
            for name, x in s.items():
                tot[name] += x
    rows = []
    for (level, kind, window, deadband, threshold), t in sorted(acc.items()):
        rows.append({
            by: level, "kind": kind, "window": window, "deadband": deadband,
            "threshold": threshold, "blocks": int(t["blocks"]),
            "latency_mean": t["latency_sum"] / t["detected"] if t["detected"] else math.nan,
            "false_alarms_per_vehicle_hour": t["false_alarms"] / t["vehicle_hours"],
            "judged": int(t["judged"]),
            # Of the blockages that mattered: detected, or missed far from the goal.
            "missed_fraction": t["missed"] / t["judged"] if t["judged"] else math.nan,
            "missed": int(t["missed"]),
            "missed_goal_approached": int(t["missed_goal_approached"]),
            "missed_other": int(t["missed_other"]),
            "false_recoveries": int(t["false_recoveries"]),
            "false_recoveries_far": int(t["false_recoveries_far"]),
            "false_alarms": int(t["false_alarms"]),
        })  # fmt: skip
    return pd.DataFrame(rows)


def plot_roc(table: pd.DataFrame, path: Path, by: str = "sensing.noise_sigma") -> Path:
    """Latency against false alarms per vehicle-hour (top), missed fraction (bottom),
    one column per ``by`` level, one colour per detector, one point per configuration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = sorted(table[by].unique())
    fig, axes = plt.subplots(2, len(levels), figsize=(3.6 * len(levels), 6.4), squeeze=False)
    colours = {"sign": "tab:red", "motion": "tab:blue"}
    for c, level in enumerate(levels):
        sub = table[table[by] == level]
        for kind, g in sub.groupby("kind"):
            x = g["false_alarms_per_vehicle_hour"]
            kw = {"color": colours[str(kind)], "alpha": 0.6, "s": 14}
            axes[0, c].scatter(x, g["latency_mean"], label=str(kind), **kw)
            axes[1, c].scatter(x, g["missed_fraction"], **kw)
        for r in (0, 1):
            axes[r, c].set_xscale("symlog", linthresh=1.0)  # linear below 1: 0 shows
            axes[r, c].grid(alpha=0.3)
        axes[0, c].set_title(f"σ = {level:g}")
        axes[1, c].set_xlabel("false alarms per vehicle-hour")
    axes[0, 0].set_ylabel("mean detection latency, s")
    axes[1, 0].set_ylabel("missed fraction of blockages")
    # One legend for the figure, beside the title: off every panel's data.
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, title="detector", loc="upper right", ncols=2, frameon=False)
    fig.suptitle("Self-monitoring ROC over window, dead-band and threshold (same runs)", x=0.4)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
