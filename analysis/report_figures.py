"""The figures of the HTML report (:mod:`analysis.report`), as embedded ``<img>`` elements.

* :func:`factor_figure`: the report's outcomes against one factor's groups
  (:func:`analysis.report_factors.factor_groups`): categories as separate points, never
  joined by a line; a grid's values and a drawn factor's bins (each of at least
  ``MIN_BIN`` runs, labelled by its edges) as a trend; 95% intervals as error bars and
  the run count of every group under the axis.
* :func:`interaction_figure`: one outcome against one factor, a line (or, for
  categories, a dodged set of points) per group of a second factor.
* :func:`histograms` over runs when nothing varies, :func:`fates_figure` for messages.

Legends sit outside the axes, so they never cover data. Each figure is a PNG written
without a timestamp and embedded as a base64 ``data:`` URI, so the report references
nothing outside itself and the same dataset gives the same bytes; a function with
nothing to draw returns "".
"""

from __future__ import annotations

import base64
import io

import matplotlib

matplotlib.use("Agg")  # files only: no display on CI machines
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.ticker import MaxNLocator

from analysis.report_factors import OUTCOMES, Groups, group_outcomes

__all__ = ["factor_figure", "fates_figure", "histograms", "interaction_figure", "runs_scatter"]

_WIDTH = 12.5  # inches at 90 dpi: 1,125 px, inside the page's 1,200 px body


def _png(fig: plt.Figure) -> str:
    """The ``<img>`` element of ``fig`` (closed), a PNG without a timestamp."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, metadata={"Software": None})
    plt.close(fig)
    data = base64.b64encode(buf.getvalue()).decode("ascii")
    return f'<img alt="figure" src="data:image/png;base64,{data}">'


def _set_x(ax: plt.Axes, g: Groups, n: np.ndarray | None = None, label: bool = True) -> None:
    """Tick labels: categories and bin edges as text (a bin's two edges on two lines, so
    that neighbours never overlap), with each group's run count."""
    ticks = np.arange(len(g.labels), dtype=float) if g.kind != "grid" else g.x
    labels = [lab.replace("–", "–\n") for lab in g.labels]
    if n is not None:
        labels = [f"{lab}\nn={int(k)}" for lab, k in zip(labels, n, strict=True)]
    ax.set_xticks(ticks, labels, fontsize=6.5)
    if g.kind != "grid":
        ax.set_xlim(-0.5, len(labels) - 0.5)
    if label:
        ax.set_xlabel(g.factor + (" (bins of runs)" if g.kind == "binned" else ""), fontsize=8)


def _positions(g: Groups) -> np.ndarray:
    return g.x if g.kind == "grid" else np.arange(len(g.labels), dtype=float)


def _draw(ax: plt.Axes, x: np.ndarray, t: pd.DataFrame, key: str, joined: bool, **kw) -> None:
    scale = 100.0 if key != "false_alarm_rate" else 1.0
    y = t[key].to_numpy(float) * scale
    if f"{key}_lo" in t:
        lo = t[f"{key}_lo"].to_numpy(float) * scale
        hi = t[f"{key}_hi"].to_numpy(float) * scale
        err = np.nan_to_num(np.abs(np.vstack([y - lo, hi - y])))
    else:
        err = None
    ax.errorbar(x, y, yerr=err, fmt="o-" if joined else "o", capsize=3, **kw)


def factor_figure(per: pd.DataFrame, g: Groups, title: str) -> str:
    """Every outcome with data against the groups of one factor (module docstring)."""
    t = group_outcomes(per, g.codes, len(g.labels))
    keys = [(k, lab) for k, lab, _ in OUTCOMES if k in t and t[k].notna().any()]
    if not keys:
        return ""
    cols = min(3, len(keys))
    rows = -(-len(keys) // cols)
    # Fixed margins, not constrained layout: that costs more than drawing (cProfile of a
    # 10,000-run report), and the panels' labels are of known size.
    fig, axes = plt.subplots(rows, cols, figsize=(_WIDTH, 3.1 * rows), squeeze=False)
    fig.subplots_adjust(left=0.05, right=0.99, top=1 - 0.75 / (3.1 * rows),
                        bottom=0.55 / (3.1 * rows), hspace=0.55, wspace=0.18)  # fmt: skip
    x = _positions(g)
    for ax, (key, label) in zip(axes.ravel(), keys, strict=False):
        _draw(ax, x, t, key, joined=g.numeric, color="tab:blue")
        _set_x(ax, g, t["n"].to_numpy(), label=False)
        ax.set_title(label, fontsize=9)
        ax.margins(y=0.15)  # points at the top stay inside the frame
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(keys) :]:
        ax.set_axis_off()
    kind = {"binned": "bins of runs, edges under each point", "grid": "grid values",
            "categorical": "categories"}[g.kind]  # fmt: skip
    fig.suptitle(f"{title} ({kind})")
    return _png(fig)


def interaction_figure(
    per: pd.DataFrame, x_groups: Groups, line_groups: Groups, key: str, label: str, title: str
) -> str:
    """``key`` against ``x_groups``, one series per group of ``line_groups`` (dodged
    sideways so their error bars do not overlap), legend beside the axes."""
    fig, ax = plt.subplots(figsize=(9.5, 4.2), constrained_layout=True)
    x = _positions(x_groups)
    span = float(np.ptp(x)) if len(x) > 1 else 1.0
    k = len(line_groups.labels)
    drawn = False
    for i, name in enumerate(line_groups.labels):
        mask = line_groups.codes == i
        t = group_outcomes(per[mask], x_groups.codes[mask], len(x_groups.labels))
        if not t[key].notna().any():
            continue
        # within a slot: a fraction of the grid's span, or of one category's width
        width = 0.05 * span if x_groups.kind == "grid" else 0.5
        dodge = (i - (k - 1) / 2) * width / max(k - 1, 1)
        _draw(
            ax, x + dodge, t, key, joined=x_groups.numeric, label=f"{line_groups.factor} = {name}"
        )
        drawn = True
    if not drawn:
        plt.close(fig)
        return ""
    _set_x(ax, x_groups)
    if key == "cost_change":
        ax.axhline(0.0, color="0.3", lw=0.8, ls=":")
    ax.set_ylabel(label)
    ax.margins(y=0.15)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    ax.set_title(title, fontsize=10)
    return _png(fig)


def runs_scatter(
    runs: pd.DataFrame, per: pd.DataFrame, factors: list[str], key: str, label: str
) -> str:
    """One dot per run: ``key`` (a per-run outcome of ``per``) against each factor."""
    y = per[key].to_numpy(float) * (100.0 if key in ("cost_change", "violating") else 1.0)
    if not np.isfinite(y).any() or not factors:
        return ""
    cols = min(3, len(factors))
    rows = -(-len(factors) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(_WIDTH, 2.9 * rows), squeeze=False)
    fig.subplots_adjust(left=0.06, right=0.99, top=1 - 0.35 / (2.9 * rows),
                        bottom=0.5 / (2.9 * rows), hspace=0.6, wspace=0.22)  # fmt: skip
    for ax, f in zip(axes.ravel(), factors, strict=False):
        ax.plot(runs[f].to_numpy(float), y, "o", ms=4, alpha=0.7, color="tab:blue")
        ax.set_xlabel(f, fontsize=8)
        ax.set_ylabel(label, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.xaxis.set_major_locator(MaxNLocator(5))  # drawn values: long tick labels
        ax.margins(y=0.15)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(factors) :]:
        ax.set_axis_off()
    return _png(fig)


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


def fates_figure(wide: pd.DataFrame, factor: str) -> str:
    """Message records by fate (columns of ``wide``), as a share of each group's records
    (rows, labelled by the index), horizontal bars so that long labels stay readable."""
    if not len(wide) or wide.to_numpy(float).sum() == 0:
        return ""
    share = wide.div(wide.sum(axis=1).replace(0, np.nan), axis=0).fillna(0.0) * 100.0
    fig, ax = plt.subplots(figsize=(9.5, 0.5 * len(share) + 1.6), constrained_layout=True)
    left = np.zeros(len(share))
    names = [str(i) for i in share.index]
    for fate in share.columns:
        ax.barh(names, share[fate], left=left, label=str(fate))
        left += share[fate].to_numpy()
    ax.set_xlim(0, 100)
    ax.set_xlabel("share of message records (%)")
    ax.set_ylabel(factor)
    ax.invert_yaxis()
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    ax.set_title(f"messages by fate, by {factor}", fontsize=10)
    return _png(fig)
