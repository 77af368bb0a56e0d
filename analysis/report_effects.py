"""The report's "Effect of each factor" section (docs/report.md).

Factors are ranked by the share of the variance of the per-run cost change (else of
violating, else of detected faults) their groups explain (η²,
:func:`analysis.report_factors.influence`); each factor's outcomes are drawn against its
groups (:func:`analysis.report_figures.factor_figure`), and the two most influential
factors are crossed (:func:`analysis.report_figures.interaction_figure`) with a table of
every cell's mean, interval and run count.
"""

from __future__ import annotations

import html

import numpy as np
import pandas as pd

from analysis import report_factors as F
from analysis.report_figures import factor_figure, interaction_figure, runs_scatter
from analysis.report_html import figure, note, raw_table, table

__all__ = ["effects_section"]

_MAX_FIGURES = 8

_FACTOR_CAPTION = (
    "Each panel: one outcome per group of runs (n under each label), with its 95% "
    "interval (normal interval of the mean for per-run means; exact binomial for ratios "
    "of counts; exact Poisson for false-alarm rates). Categories are separate points; "
    "grid values and bins of a drawn factor "
    "(each at least {m} runs, labelled by its edges) form a trend. Cost vs no help: final "
    "J / J without help − 1, the mean over runs (below 0: help paid); runs improved: "
    "share of runs whose cost fell; detected and missed: shares of the injected "
    "blockages (as defined under At a glance); runs violating: share of runs with any "
    "property violated; episodes succeeded: share of help episodes in which a helper set "
    "off. The other factors are pooled."
)


def _outcome(per: pd.DataFrame) -> tuple[str, str]:
    """The outcome the ranking and the interaction use, and its label."""
    for key, label in (("cost_change", "final cost vs no help (%)"),
                       ("violating", "runs violating a property (%)"),
                       ("detected", "faults detected per run")):  # fmt: skip
        if np.isfinite(per[key].to_numpy(float)).any():
            return key, label
    return "cost_change", "final cost vs no help (%)"


def _too_few(runs: pd.DataFrame, per: pd.DataFrame, params: list[str]) -> list[str]:
    """Drawn continuous factors with too few runs for two bins of MIN_BIN."""
    ok = runs.loc[per.index]
    return [p for p in params if not F.is_categorical(ok[p])
            and ok[p].nunique() > F.MAX_GRID and F.factor_groups(ok[p]) is None]  # fmt: skip


def _each_run(runs: pd.DataFrame, per: pd.DataFrame, params: list[str]) -> list[str]:
    """The outcome of every run against each drawn factor too small to bin."""
    small = _too_few(runs, per, params)
    if not small:
        return []
    key, label = _outcome(per)
    img = runs_scatter(runs.loc[per.index], per, small[:_MAX_FIGURES], key, label)
    return [
        "<h3>Drawn factors with too few runs to bin</h3>",
        figure(img, (
            f"Each dot is one run: {label} against the factor's drawn value. With fewer than "
            f"{2 * F.MIN_BIN} runs a drawn factor gets no bins (two of {F.MIN_BIN} runs at "
            "least) and no trend: read these as raw data, every other factor varying too."
        )),
    ]  # fmt: skip


def effects_section(
    runs: pd.DataFrame, per: pd.DataFrame, groups: list[F.Groups], params: list[str]
) -> list[str]:
    """Ranking, one figure per factor, the interaction of the top two, and the runs one by
    one against drawn factors too small to bin."""
    parts = ["<h2>Effect of each factor</h2>"]
    scatter = _each_run(runs, per, params)
    if not groups:
        parts.append(note(
            "no factor has groups to compare: nothing varies, or every varying parameter "
            f"is drawn per run with fewer than {2 * F.MIN_BIN} runs (two bins of "
            f"{F.MIN_BIN}) or is structured"
        ))  # fmt: skip
        return [*parts, *scatter]
    rows = []
    etas = {k: F.influence(per, groups, k) for k in ("cost_change", "violating", "detected")}
    for g in groups:
        rows.append({"factor": g.factor, "kind": g.kind, "groups": len(g.labels),
                     **{f"η² {k}": etas[k][g.factor] for k in etas},
                     "η² by chance": (len(g.labels) - 1) / max(1, len(per) - 1)})  # fmt: skip
    ranking = pd.DataFrame(rows).dropna(axis=1, how="all")
    parts.append(table(ranking))
    parts.append(note(
        "η²: the share of the variance over runs of an outcome (cost_change: final cost "
        "vs no help; violating: 1 if the run violated a property; detected: blockages "
        "detected in the run) explained by the factor's groups alone. Factors are listed "
        "from the most influential (on the first outcome with data). η² by chance: what "
        "groups of a factor with no effect explain on average, (groups − 1) / (runs − 1); "
        "a factor near it has no visible effect."
    ))  # fmt: skip
    for g in groups[:_MAX_FIGURES]:
        parts.append(f"<h3>{html.escape(g.factor)}</h3>")
        if g.kind == "binned":
            edges = ", ".join(f"{e:.4g}" for e in (g.edges if g.edges is not None else []))
            parts.append(note(f"bin edges (quantiles of the drawn values): {edges}"))
        img = factor_figure(per, g, f"outcomes by {g.factor}")
        parts.append(figure(img, _FACTOR_CAPTION.format(m=F.MIN_BIN)))
    if len(groups) > _MAX_FIGURES:
        rest = ", ".join(g.factor for g in groups[_MAX_FIGURES:])
        parts.append(note(f"less influential factors not drawn: {rest}"))
    if len(groups) >= 2:
        key, _ = _outcome(per)
        eta = etas["detected" if key == "detected" else key]
        if np.isfinite(eta[groups[0].factor]) or np.isfinite(eta[groups[1].factor]):
            parts.extend(_interaction(runs, per, groups[0], groups[1]))
        else:  # a constant outcome: a crossed figure would draw rounding noise
            parts.append(note(f"{key} does not vary across runs: no interaction to draw"))
    return [*parts, *scatter]


def _regroup(runs: pd.DataFrame, per: pd.DataFrame, g: F.Groups, others: int, most: int):
    """A drawn factor re-binned into at most ``most`` bins, so that a cell of the cross
    with ``others`` groups of the other factor holds about MIN_BIN runs."""
    if g.kind != "binned":
        return g
    bins = min(most, max(2, len(per) // (F.MIN_BIN * others)))
    return F.factor_groups(runs.loc[per.index, g.factor], max_bins=bins) or g


def _interaction(runs: pd.DataFrame, per: pd.DataFrame, a: F.Groups, b: F.Groups) -> list[str]:
    """The outcome against one factor, a series per group of the other, and the cells."""
    # Lines are drawn per category: the categorical (or fewer-level) factor gives them.
    lines, x = (a, b) if (a.kind == "categorical") >= (b.kind == "categorical") else (b, a)
    if lines.kind == x.kind and len(lines.labels) > len(x.labels):
        lines, x = x, lines
    lines = _regroup(runs, per, lines, 2, 3)  # a few lines a reader can tell apart
    x = _regroup(runs, per, x, len(lines.labels), F.MAX_BINS)
    key, label = _outcome(per)
    parts = [f"<h3>Interaction: {html.escape(x.factor)} × {html.escape(lines.factor)}</h3>"]
    metric = key if key != "detected" else "detected_fraction"
    img = interaction_figure(per, x, lines, metric, label,
                             f"{label} by {x.factor} and {lines.factor}")  # fmt: skip
    parts.append(figure(img, (
        f"The two most influential factors crossed: {label} against {x.factor}, one series "
        f"per value of {lines.factor} (shifted sideways to keep the intervals apart); 95% "
        "intervals; the other factors pooled. The table gives every cell with its runs."
    )))  # fmt: skip
    rows = []
    scale = 100.0 if metric != "false_alarm_rate" else 1.0
    for i, name in enumerate(lines.labels):
        mask = lines.codes == i
        t = F.group_outcomes(per[mask], x.codes[mask], len(x.labels))
        cells = []
        for _, r in t.iterrows():
            v, lo, hi = (r.get(metric), r.get(f"{metric}_lo"), r.get(f"{metric}_hi"))
            if not np.isfinite(v):
                cells.append(f"– (n={int(r['n'])})")
                continue
            ci = "" if not np.isfinite(lo) else f" [{lo * scale:.3g}, {hi * scale:.3g}]"
            cells.append(f"{v * scale:.3g}{ci} (n={int(r['n'])})")
        rows.append([html.escape(name), *map(html.escape, cells)])
    header = [f"{lines.factor} \\ {x.factor}", *x.labels]
    parts.append(raw_table(header, rows))
    return parts
