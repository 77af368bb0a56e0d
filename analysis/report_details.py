"""The report's detail sections (docs/report.md 4), after the headline answers and the
factors' effects: detection (seed Section V), coverage cost against the no-help baseline
and the best reachable configuration (eq. 2), help protocol (Section IV), messages by
fate, violations per property, each by the most influential factor
(:mod:`analysis.report_factors`); then the worst runs and every errored or violating run
with its replay command.
"""

from __future__ import annotations

import html
import shlex
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from analysis import metrics as M
from analysis import report_factors as F
from analysis.report_figures import fates_figure, histograms
from analysis.report_html import figure, note, raw_table, table

if TYPE_CHECKING:
    from analysis.report import _Inputs

__all__ = [
    "GROUP",
    "cost_section",
    "detection_section",
    "network_section",
    "protocol_section",
    "violations_section",
    "worst_section",
]

_WORST = 10
GROUP = "group"  # the column holding a factor's group label in the detail tables


def _replay(root: str, run_id: int) -> str:
    """The shell command replaying one run (plain text: callers escape it)."""
    return f"desim replay {shlex.quote(root)} {int(run_id)}"


def _worst(per_run: pd.DataFrame, col: str, root: str, extra: list[str]) -> str:
    """The ``_WORST`` runs of highest ``col``, with their replay commands."""
    if col not in per_run or not per_run[col].notna().any():
        return note(f"no {col} figures")
    top = per_run.dropna(subset=[col]).sort_values(col, ascending=False).head(_WORST).copy()
    top["replay"] = [_replay(root, r) for r in top["run_id"]]
    cols = ["run_id", "seed", col, *[c for c in extra if c in top and c != col], "replay"]
    return table(top[cols])


def _by(d: _Inputs) -> str:
    return f" by {html.escape(d.groups[0].factor)}" if d.groups else ""


def detection_section(d: _Inputs, det_all: pd.DataFrame) -> list[str]:
    """Sign-test detection by the most influential factor, or as a histogram."""
    parts = [f"<h2>Fault detection (sign test, seed Section V){_by(d)}</h2>"]
    det = M.detection_metrics(d.g_runs, d.key, rng=d.rng) if d.key else det_all
    parts.append(table(_named(d, det)))
    parts.append(
        note(
            "detected_fraction: detected / injected blockages; never_detected = "
            "missed + not judged (see At a glance for the definitions)."
        )
    )
    if det.attrs.get("missing"):
        parts.append(note(f"columns missing: {', '.join(det.attrs['missing'])}"))
    if not d.groups and "detection_latencies" in d.runs:
        lat = M.flatten_latencies(d.ok_runs["detection_latencies"])
        parts.append(
            figure(
                histograms([(lat, "detection latency (s)")], "detection latency"),
                "Latency of every detected blockage, injection to detection.",
            )
        )
    return parts


def _named(d: _Inputs, frame: pd.DataFrame) -> pd.DataFrame:
    """A detail table with its group column named after the factor."""
    if not d.groups or GROUP not in frame:
        return frame
    return frame.rename(columns={GROUP: d.groups[0].factor})


def cost_section(d: _Inputs, cost_all: pd.DataFrame, best_starts: int) -> list[str]:
    """Final cost against the no-help baseline and the best configuration (eq. 2)."""
    parts = [f"<h2>Coverage cost (eq. 2){_by(d)}</h2>"]
    parts.append(note(
        "cost vs no help = final / no_help_final_cost − 1 (same seed, protocol off; < 0: the "
        "protocol helped). Regret = final / best − 1, best = lowest cost found centrally "
        f"(multi-start constrained Lloyd, {best_starts} random starts + the run's final "
        "positions) with the failed vehicles fixed at their final positions."
    ))  # fmt: skip
    if d.regret_note:
        parts.append(note(d.regret_note))
    best = d.best
    cost = M.cost_metrics(d.g_runs, d.key, best=best, rng=d.rng) if d.key else cost_all
    parts.append(table(_named(d, cost)))
    if best is not None and best["note"].notna().any():
        bad = best[best["note"].notna()]
        parts.append(note(f"no best configuration for {len(bad)} runs: {bad['note'].iloc[0]}"))
    if not d.groups:
        hs = [(d.per_run[c].to_numpy(float) * 100, lab) for c, lab in
              (("cost_vs_no_help", "final cost vs no help (%)"),
               ("regret", "regret vs best configuration (%)")) if c in d.per_run]  # fmt: skip
        parts.append(
            figure(
                histograms(hs, "cost over runs"),
                "Each run once: its final cost "
                "against the same seed without help, and against the best.",
            )
        )
    return parts


def protocol_section(d: _Inputs) -> list[str]:
    """Help-episode outcomes by the most influential factor (seed Section IV)."""
    parts = [f"<h2>Help protocol (seed Section IV){_by(d)}</h2>"]
    proto = M.protocol_metrics(d.g_runs, d.key)
    if len(proto.attrs["missing"]) == len(M.PROTOCOL_COLUMNS):
        parts.append(note("this dataset has no protocol columns (episodes_*, ...): skipped"))
        return parts
    if proto.attrs["missing"]:
        parts.append(note(f"columns missing: {', '.join(proto.attrs['missing'])}"))
    parts.append(table(_named(d, proto)))
    return parts


def network_section(d: _Inputs) -> list[str]:
    """Message records by fate, by the most influential factor."""
    parts = [f"<h2>Network: messages by fate{_by(d)}</h2>"]
    net = M.network_metrics(d.g_runs, d.key)
    if not len(net) or net["messages"].sum() == 0:
        parts.append(note("no messages were sent in these runs"))
        return parts
    wide = (
        net.pivot_table(index=d.key, columns="fate", values="messages", aggfunc="sum")
        if d.key
        else net.set_index("fate")[["messages"]].T.rename(index={"messages": "all runs"})
    )
    wide = wide.loc[:, wide.sum(axis=0) > 0].fillna(0)  # fates that never happened: none
    if d.groups and d.groups[0].numeric:
        order = d.groups[0].labels
        wide = wide.reindex([lab for lab in order if lab in wide.index])
    factor = d.groups[0].factor if d.groups else "dataset"
    shown = wide.copy()
    shown.insert(0, "records", shown.sum(axis=1))
    shown.columns.name = None
    parts.append(table(_named(d, shown.reset_index(drop=not d.key))))
    parts.append(figure(fates_figure(wide, factor), (
        "Share of message records by fate: delivered, dropped by loss, partition or range, "
        "undeliverable (no route), duplicated (an extra copy, itself a record)."
    )))  # fmt: skip
    return parts


def violations_section(d: _Inputs) -> list[str]:
    """Violations per safety property and group, and the runs with status violation."""
    parts = [f"<h2>Violations per property{_by(d)}</h2>"]
    vio = M.violation_metrics(d.g_runs, d.key)
    if vio.attrs["missing"]:
        parts.append(note("this dataset has no violations_<property> columns: skipped"))
    else:
        vio = vio[vio.groupby("property")["violations"].transform("sum") > 0]
        parts.append(table(_named(d, vio)) if len(vio) else note("no property was violated"))
    bad_status = int((d.status == "violation").sum())
    parts.append(f"<p>runs with status <code>violation</code>: {bad_status}</p>")
    return parts


def worst_section(d: _Inputs) -> list[str]:
    """The runs of highest regret and cost vs no help, then errors, with replay commands."""
    root = str(d.root)
    extra = ["final_cost", "no_help_final_cost", "best_cost", "regret", "cost_vs_no_help",
             "status", "violated"]  # fmt: skip
    parts = [
        "<h2>Worst runs</h2>",
        "<h3>Highest regret</h3>" + _worst(d.per_run, "regret", root, extra),
        "<h3>Highest cost vs no help</h3>" + _worst(d.per_run, "cost_vs_no_help", root, extra),
        "<h3>Errors and violations</h3>",
    ]
    errs = d.runs[d.status.isin(["error", "violation"])]
    if not len(errs):
        return [*parts, note("none")]
    names = F.violated_properties(errs)
    rows = []
    for r, violated in zip(errs.head(50).itertuples(), names.head(50), strict=True):
        err = getattr(r, "error", None)
        err = "" if err is None or (isinstance(err, float) and np.isnan(err)) else str(err)
        rows.append(
            [
                str(int(r.run_id)),
                html.escape(str(r.status)),
                html.escape(violated),
                html.escape(err[:300]),
                f"<code>{html.escape(_replay(root, r.run_id))}</code>",
            ]
        )
    parts.append(raw_table(["run_id", "status", "violated", "error", "replay"], rows))
    if len(errs) > 50:
        parts.append(note(f"{len(errs) - 50} more runs not shown"))
    return parts
