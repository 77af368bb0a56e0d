"""The figures of the HTML report (:mod:`analysis.report`), as embedded ``<img>`` elements.

Metrics against each swept parameter (one row of panels per parameter, one column per
metric, 95% intervals as error bars), their histograms over runs when nothing varies,
and message records by fate. Each figure is a PNG written without a timestamp and
embedded as a base64 ``data:`` URI, so the report references nothing outside itself and
the same dataset gives the same bytes; a function with nothing to draw returns "".
"""

from __future__ import annotations

import base64
import io

import matplotlib

matplotlib.use("Agg")  # files only: no display on CI machines
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from analysis import metrics as M
from analysis.report_html import is_percent

__all__ = [
    "COST_PANELS",
    "DETECTION_PANELS",
    "PROTOCOL_PANELS",
    "Panel",
    "against_params",
    "fates_figure",
    "histograms",
    "is_numeric",
]

#: (column, low, high, axis label) of one plotted metric.
Panel = tuple[str, str | None, str | None, str]

DETECTION_PANELS: list[Panel] = [
    ("detected_fraction", "detected_fraction_lo", "detected_fraction_hi",
     "faults detected (%)"),
    ("latency_median", "latency_median_lo", "latency_median_hi", "median detection latency (s)"),
    ("latency_p90", "latency_p90_lo", "latency_p90_hi", "90th pct detection latency (s)"),
    ("false_alarm_rate", "false_alarm_rate_lo", "false_alarm_rate_hi",
     "false alarms per vehicle-hour"),
]  # fmt: skip
COST_PANELS: list[Panel] = [
    ("cost_vs_no_help_mean", "cost_vs_no_help_lo", "cost_vs_no_help_hi",
     "mean final cost vs no help (%)"),
    ("regret_mean", "regret_lo", "regret_hi", "mean regret vs best configuration (%)"),
    ("regret_max", None, None, "max regret (%)"),
]  # fmt: skip
PROTOCOL_PANELS: list[Panel] = [
    ("success_rate", None, None, "episode success rate (%)"),
    ("episodes_per_run", None, None, "help episodes per run"),
    ("time_to_resolution_mean", None, None, "time to resolution (s)"),
    ("messages_per_episode", None, None, "messages per episode"),
]


def is_numeric(runs: pd.DataFrame, p: str) -> bool:
    """Whether parameter ``p`` has numbers (not booleans): a numeric axis, else categories."""
    col = runs[p]
    return pd.api.types.is_numeric_dtype(col) and not pd.api.types.is_bool_dtype(col)


def _png(fig: plt.Figure) -> str:
    """The ``<img>`` element of ``fig`` (closed), a PNG without a timestamp."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, metadata={"Software": None})
    plt.close(fig)
    data = base64.b64encode(buf.getvalue()).decode("ascii")
    return f'<img alt="figure" src="data:image/png;base64,{data}">'


def against_params(
    tables: dict[str, pd.DataFrame], specs: list[Panel], runs: pd.DataFrame, title: str
) -> str:
    """One row of panels per swept parameter, one column per metric (other parameters
    pooled); error bars are 95% intervals, "n/a" marks a value with no data."""
    specs = [s for s in specs if any(s[0] in t for t in tables.values())]
    if not specs or not tables:
        return ""
    params = list(tables)
    fig, axes = plt.subplots(
        len(params), len(specs), figsize=(3.7 * len(specs), 3.0 * len(params)),
        squeeze=False, constrained_layout=True,
    )  # fmt: skip
    for r, p in enumerate(params):
        t = tables[p]
        numeric = is_numeric(runs, p)
        x = t[p].to_numpy(float) if numeric else np.arange(len(t), dtype=float)
        for c, spec in enumerate(specs):
            _panel(axes[r][c], t, p, x, numeric, spec)
    fig.suptitle(title)
    return _png(fig)


def _panel(
    ax: plt.Axes, t: pd.DataFrame, p: str, x: np.ndarray, numeric: bool, spec: Panel
) -> None:
    """One metric of table ``t`` against parameter ``p`` at positions ``x``."""
    col, lo, hi, label = spec
    if col not in t:
        ax.set_axis_off()
        return
    scale = 100.0 if is_percent(col) else 1.0
    y = t[col].to_numpy(float) * scale
    if lo and lo in t and hi in t:
        err = np.vstack([y - t[lo].to_numpy(float) * scale,
                         t[hi].to_numpy(float) * scale - y])  # fmt: skip
        ax.errorbar(x, y, yerr=np.nan_to_num(np.abs(err)), fmt="o-", capsize=3,
                    label="estimate, 95% interval")  # fmt: skip
        ax.legend(fontsize=7)
    else:
        ax.plot(x, y, "o-")
    for xv in x[~np.isfinite(y)]:
        ax.annotate("n/a", (xv, 0), xycoords=("data", "axes fraction"),
                    xytext=(0, 4), textcoords="offset points", ha="center",
                    fontsize=8, color="tab:red")  # fmt: skip
    if numeric:
        ax.set_xticks(x)
        ax.tick_params(axis="x", labelsize=7)
        span = float(np.ptp(x)) if len(x) else 0.0
        pad = 0.08 * span if span > 0 else 0.5  # the same x range in every panel
        ax.set_xlim(float(np.min(x)) - pad, float(np.max(x)) + pad)
    else:
        ax.set_xticks(x, [str(v)[:14] for v in t[p]], rotation=30, fontsize=7)
        ax.set_xlim(-0.5, len(x) - 0.5)
    ylo, yhi = ax.get_ylim()
    ax.set_ylim(min(ylo, 0.0), max(yhi, 0.0))  # zero in view: no exaggerated slopes
    ax.set_xlabel(p)
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)


def histograms(series: list[tuple[np.ndarray, str]], title: str) -> str:
    """One histogram over runs per (values, axis label), non-finite values left out."""
    series = [(v[np.isfinite(v)], lab) for v, lab in series]
    series = [(v, lab) for v, lab in series if len(v)]
    if not series:
        return ""
    fig, axes = plt.subplots(1, len(series), figsize=(4.5 * len(series), 3.2), squeeze=False,
                             constrained_layout=True)  # fmt: skip
    for ax, (v, lab) in zip(axes[0], series, strict=True):
        ax.hist(v, bins=min(30, max(5, len(v))), color="tab:blue", alpha=0.8)
        ax.set_xlabel(lab)
        ax.set_ylabel("runs")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    return _png(fig)


def fates_figure(runs: pd.DataFrame, params: list[str]) -> str:
    """Message records stacked by fate against the first parameter (none: "")."""
    if not params:
        return ""
    p = params[0]
    t = M.network_metrics(runs, [p])
    if not len(t) or t["messages"].sum() == 0:
        return ""
    wide = t.pivot_table(index=p, columns="fate", values="messages", aggfunc="sum").fillna(0)
    wide = wide.loc[:, wide.sum(axis=0) > 0]
    fig, ax = plt.subplots(figsize=(6.5, 3.4), constrained_layout=True)
    bottom = np.zeros(len(wide))
    for fate in wide.columns:
        ax.bar([str(v) for v in wide.index], wide[fate], bottom=bottom, label=fate)
        bottom += wide[fate].to_numpy()
    ax.set_xlabel(p)
    ax.set_ylabel("message records")
    ax.legend(fontsize=7)
    ax.set_title("messages by fate")
    return _png(fig)
