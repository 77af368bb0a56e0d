"""One self-contained HTML report of a dataset (``desim report DIR``).

Sections: summary, detection (seed Section V), cost against the no-help baseline and the
best reachable configuration (eq. 2, :mod:`analysis.optimum`), help protocol (Section
IV), network, violations per property, worst runs with their replay commands, errors.
Metrics are plotted against every swept parameter (:func:`analysis.load.param_columns`);
when nothing varies, their distributions over runs are shown instead. Figures
(:mod:`analysis.report_figures`) are PNGs embedded as base64 ``data:`` URIs and the CSS
is inline (:mod:`analysis.report_html`), so the file references nothing outside itself
and can be mailed or archived as is. Nothing in it depends on the clock.
"""

from __future__ import annotations

import html
import json
import shlex
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from analysis import metrics as M
from analysis.best_costs import dataset_best_costs
from analysis.load import Dataset, load, param_columns
from analysis.report_figures import (
    COST_PANELS,
    DETECTION_PANELS,
    PROTOCOL_PANELS,
    against_params,
    fates_figure,
    histograms,
    is_numeric,
)
from analysis.report_html import document, metric_text, note, table

__all__ = ["write_report"]

_MAX_PLOTTED_PARAMS = 6
_MAX_LEVELS = 12  # a numeric parameter with more distinct values is binned
_BINS = 5
_WORST = 10


def _plottable(runs: pd.DataFrame, params: list[str]) -> list[str]:
    """Swept parameters worth an axis: numeric ones, or with few distinct values."""
    out = [p for p in params if is_numeric(runs, p) or runs[p].astype(str).nunique() <= 24]
    return out[:_MAX_PLOTTED_PARAMS]


def _binned(runs: pd.DataFrame, params: list[str]) -> tuple[pd.DataFrame, list[str]]:
    """A copy of ``runs`` where each numeric parameter with many values (a random factor:
    one value per run; more than ``_MAX_LEVELS`` or than half the runs) is replaced by the
    median of its quantile bin, so that groups hold several runs; and their names."""
    out, names = runs, []
    for p in params:
        levels = runs[p].nunique()
        if not is_numeric(runs, p) or levels <= max(_BINS, min(_MAX_LEVELS, len(runs) // 2)):
            continue
        if out is runs:
            out = runs.copy()
        bins = pd.qcut(runs[p], _BINS, duplicates="drop")
        out[p] = runs[p].groupby(bins, observed=True).transform("median")
        names.append(p)
    return out, names


def _key_figures(det: pd.DataFrame, cost: pd.DataFrame, proto: pd.DataFrame) -> str:
    """Key figures over all usable runs, with 95% intervals in brackets."""
    spec = [
        (det, "runs", "runs analysed", ""),
        (det, "faults", "faults injected", ""),
        (det, "detected_fraction", "faults detected", ""),
        (det, "latency_median", "median detection latency", "s"),
        (det, "latency_p90", "90th percentile detection latency", "s"),
        (det, "missed_detections", "missed detections", ""),
        (det, "false_alarm_rate", "false alarms", "per vehicle-hour"),
        (cost, "final_cost_mean", "mean final cost J", ""),
        (cost, "cost_vs_no_help_mean", "mean final cost vs no help", ""),
        (cost, "improved_fraction", "runs improved by the protocol", ""),
        (cost, "regret_mean", "mean regret vs best configuration", ""),
        (cost, "regret_max", "max regret", ""),
        (proto, "episodes_started", "help episodes", ""),
        (proto, "success_rate", "episode success rate", ""),
        (proto, "time_to_resolution_mean", "mean time to resolution", "s"),
        (proto, "violations", "invariant violations", ""),
    ]
    rows = []
    for frame, col, label, unit in spec:
        if len(frame):
            text = metric_text(frame.iloc[0], col, unit)
            if text is not None:
                rows.append({"figure": label, "value [95% interval]": text})
    return table(pd.DataFrame(rows))


def _per_param(fn, runs: pd.DataFrame, params: list[str], **kw) -> dict[str, pd.DataFrame]:
    """The metric table ``fn`` by each parameter alone (the others pooled)."""
    return {p: fn(runs, [p], **kw) for p in params}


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


def _sweep_info(root: Path) -> str:
    """The sweep's name, seed and code version from ``sweep.json`` ("" without one)."""
    path = root / "sweep.json"
    if not path.is_file():
        return ""
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError):
        return note("sweep.json is unreadable")
    keep = {k: info[k] for k in ("name", "root_seed", "seed", "code_version", "version", "runs")
            if k in info}  # fmt: skip
    if not keep:
        return ""
    return "<p>" + ", ".join(f"{html.escape(k)}: <code>{html.escape(str(v))}</code>"
                             for k, v in keep.items()) + "</p>"  # fmt: skip


@dataclass(frozen=True, eq=False)
class _Inputs:
    """What the sections read: the runs, their grouping for figures, the regret baseline.

    ``g_runs`` is ``runs`` with the ``binned`` parameters replaced by their bin medians;
    ``plotted`` are the parameters given an axis; ``best`` is None without regret; ``rng``
    is the one bootstrap source, drawn from by the sections in report order.
    """

    root: Path
    runs: pd.DataFrame
    status: pd.Series
    ok_runs: pd.DataFrame
    params: list[str]
    plotted: list[str]
    g_runs: pd.DataFrame
    binned: list[str]
    best: pd.DataFrame | None
    per_run: pd.DataFrame
    rng: np.random.Generator


def _read_inputs(dataset_dir: str | Path, seed: int, best_starts: int, regret: bool) -> _Inputs:
    """Load the dataset and compute what every section shares (raises if it has no run)."""
    root = Path(dataset_dir)
    ds: Dataset = load(root)
    runs = ds.runs
    if not len(runs):
        raise ValueError(f"dataset_dir {str(dataset_dir)!r} has no finished run")
    rng = np.random.default_rng(seed)
    params = param_columns(runs)
    plotted = _plottable(runs, params)
    g_runs, binned = _binned(runs, plotted)
    status = runs["status"].astype(str) if "status" in runs else pd.Series(["ok"] * len(runs))
    ok_runs = runs[status != "error"]
    best = None
    if regret and len(ok_runs):
        best = dataset_best_costs(ds, seed=seed, starts=best_starts)
    per_run = M.run_costs(runs, best, plotted)
    for c in ("detection_latency_mean", "false_alarms", "status", "event_digest"):
        if c in runs:
            per_run = per_run.merge(runs[["run_id", c]], on="run_id", how="left")
    return _Inputs(
        root=root, runs=runs, status=status, ok_runs=ok_runs, params=params,
        plotted=plotted, g_runs=g_runs, binned=binned, best=best, per_run=per_run, rng=rng,
    )  # fmt: skip


def write_report(
    dataset_dir: str | Path,
    out_html: str | Path,
    *,
    seed: int = 0,
    best_starts: int = 8,
    regret: bool = True,
) -> Path:
    """Write the HTML report of the dataset at ``dataset_dir`` to ``out_html``.

    Parameters
    ----------
    dataset_dir : a directory written by ``desim run`` or ``desim sweep`` (may still be
        being written: only complete runs are read).
    out_html : the file to write (parent directories are created).
    seed : seeds the bootstrap intervals and the best-configuration random starts.
    best_starts : random starts of the best-configuration solver per distinct problem.
    regret : compute the best configuration (the costliest part; off: no regret).

    Returns
    -------
    The path written.
    """
    d = _read_inputs(dataset_dir, seed, best_starts, regret)
    out = Path(out_html)
    # The bootstrap draws from d.rng in this order: all runs first, then section by section.
    det_all = M.detection_metrics(d.runs, rng=d.rng)
    cost_all = M.cost_metrics(d.runs, best=d.best, rng=d.rng)
    parts = [
        f"<h1>desim report: {html.escape(str(d.root))}</h1>",
        _sweep_info(d.root),
        *_summary_section(d, det_all, cost_all),
        *_detection_section(d, det_all),
        *_cost_section(d, cost_all, best_starts),
        *_protocol_section(d),
        *_network_section(d),
        *_violations_section(d),
        *_worst_section(d),
    ]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(document(d.root, parts), encoding="utf-8")
    return out


def _summary_section(d: _Inputs, det_all: pd.DataFrame, cost_all: pd.DataFrame) -> list[str]:
    """Run counts, the swept parameters' values and the key figures over all runs."""
    runs = d.runs
    counts = d.status.value_counts().to_dict()
    parts = [
        "<h2>Summary</h2>",
        f"<p>{len(runs)} runs ({', '.join(f'{k}: {v}' for k, v in sorted(counts.items()))}); "
        f"scenarios: {html.escape(', '.join(sorted(runs['scenario'].astype(str).unique())))}"
        f"; total wall time {float(runs.get('wall_s', pd.Series([0.0])).sum()):.1f} s.</p>",
    ]
    if d.params:
        parts.append(_swept_values(runs, d.params))
    else:
        parts.append(note("no parameter varies across runs: distributions over runs shown"))
    if d.binned:
        parts.append(note(
            f"continuous parameters grouped into {_BINS} quantile bins, each labelled by its "
            f"median value: {', '.join(d.binned)}"
        ))  # fmt: skip
    parts.append(_key_figures(det_all, cost_all, M.protocol_metrics(runs)))
    return parts


def _swept_values(runs: pd.DataFrame, params: list[str]) -> str:
    """Each swept parameter with its first eight values, sorted."""
    vals = {
        p: [f"{v:.4g}" for v in sorted(runs[p].dropna().unique())]
        if is_numeric(runs, p)
        else sorted({str(v) for v in runs[p].tolist()})
        for p in params
    }
    return "<p>Swept parameters: " + "; ".join(
        f"<code>{html.escape(p)}</code> = {html.escape(', '.join(v[:8]))}"
        + (" …" if len(v) > 8 else "") for p, v in vals.items()) + "</p>"  # fmt: skip


def _detection_section(d: _Inputs, det_all: pd.DataFrame) -> list[str]:
    """Sign-test detection per group, against each swept parameter or as a histogram."""
    parts = ["<h2>Fault detection (sign test, seed Section V)</h2>"]
    det = M.detection_metrics(d.g_runs, d.plotted, rng=d.rng) if d.plotted else det_all
    parts.append(table(det))
    if det.attrs.get("missing"):
        parts.append(note(f"columns missing: {', '.join(det.attrs['missing'])}"))
    if d.plotted:
        tabs = _per_param(M.detection_metrics, d.g_runs, d.plotted, rng=d.rng)
        parts.append(
            against_params(tabs, DETECTION_PANELS, d.g_runs, "detection vs swept parameters")
        )
    elif "detection_latencies" in d.runs:
        lat = M.flatten_latencies(d.ok_runs["detection_latencies"])
        parts.append(histograms([(lat, "detection latency (s)")], "detection latency"))
    return parts


def _cost_section(d: _Inputs, cost_all: pd.DataFrame, best_starts: int) -> list[str]:
    """Final cost against the no-help baseline and the best configuration (eq. 2)."""
    parts = ["<h2>Coverage cost (eq. 2)</h2>"]
    parts.append(note(
        "cost vs no help = final / no_help_final_cost − 1 (same seed, protocol off; < 0: the "
        "protocol helped). Regret = final / best − 1, best = lowest cost found centrally "
        f"(multi-start constrained Lloyd, {best_starts} random starts + the run's final "
        "positions) with the failed vehicles fixed at their final positions."
    ))  # fmt: skip
    best = d.best
    cost = M.cost_metrics(d.g_runs, d.plotted, best=best, rng=d.rng) if d.plotted else cost_all
    parts.append(table(cost))
    if best is not None and best["note"].notna().any():
        bad = best[best["note"].notna()]
        parts.append(note(f"no best configuration for {len(bad)} runs: {bad['note'].iloc[0]}"))
    if d.plotted:
        tabs = _per_param(M.cost_metrics, d.g_runs, d.plotted, best=best, rng=d.rng)
        parts.append(against_params(tabs, COST_PANELS, d.g_runs, "cost vs swept parameters"))
    else:
        hs = [(d.per_run[c].to_numpy(float) * 100, lab) for c, lab in
              (("cost_vs_no_help", "final cost vs no help (%)"),
               ("regret", "regret vs best configuration (%)")) if c in d.per_run]  # fmt: skip
        parts.append(histograms(hs, "cost over runs"))
    return parts


def _protocol_section(d: _Inputs) -> list[str]:
    """Help-episode outcomes per group (seed Section IV), skipped without the counters."""
    parts = ["<h2>Help protocol (seed Section IV)</h2>"]
    proto = M.protocol_metrics(d.g_runs, d.plotted)
    if len(proto.attrs["missing"]) == len(M.PROTOCOL_COLUMNS):
        parts.append(note("this dataset has no protocol columns (episodes_*, ...): skipped"))
        return parts
    if proto.attrs["missing"]:
        parts.append(note(f"columns missing: {', '.join(proto.attrs['missing'])}"))
    parts.append(table(proto))
    if d.plotted:
        tabs = _per_param(M.protocol_metrics, d.g_runs, d.plotted)
        parts.append(
            against_params(tabs, PROTOCOL_PANELS, d.g_runs, "protocol vs swept parameters")
        )
    return parts


def _network_section(d: _Inputs) -> list[str]:
    """Message records by fate, by the first plotted parameter."""
    parts = ["<h2>Network: messages by fate</h2>"]
    keys = d.plotted[:1]
    net = M.network_metrics(d.g_runs, keys)
    if not len(net) or net["messages"].sum() == 0:
        parts.append(note("no messages were sent in these runs"))
        return parts
    wide = (
        net.pivot_table(index=keys or None, columns="fate", values="messages", aggfunc="sum")
        if keys
        else net.set_index("fate")[["messages"]].T
    )
    wide = wide.loc[:, wide.sum(axis=0) > 0]  # fates that never happened: no column
    wide.insert(0, "records", wide.sum(axis=1))
    wide.columns.name = None
    parts.append(note("message records by fate (a duplicate copy is its own record)"))
    parts.append(table(wide.reset_index(drop=not keys)))
    parts.append(fates_figure(d.g_runs, d.plotted))
    return parts


def _violations_section(d: _Inputs) -> list[str]:
    """Violations per safety property and group, and the runs with status violation."""
    parts = ["<h2>Violations per property</h2>"]
    vio = M.violation_metrics(d.g_runs, d.plotted[:1])
    if vio.attrs["missing"]:
        parts.append(note("this dataset has no violations_<property> columns: skipped"))
    else:
        parts.append(table(vio))
    bad_status = int((d.status == "violation").sum())
    parts.append(f"<p>runs with status <code>violation</code>: {bad_status}</p>")
    return parts


def _worst_section(d: _Inputs) -> list[str]:
    """The runs of highest regret and cost vs no help, then errors, with replay commands."""
    root = str(d.root)
    extra = ["final_cost", "no_help_final_cost", "best_cost", "regret", "cost_vs_no_help",
             "status", *d.plotted]  # fmt: skip
    parts = [
        "<h2>Worst runs</h2>",
        "<h3>Highest regret</h3>" + _worst(d.per_run, "regret", root, extra),
        "<h3>Highest cost vs no help</h3>" + _worst(d.per_run, "cost_vs_no_help", root, extra),
        "<h3>Errors and violations</h3>",
    ]
    errs = d.runs[d.status.isin(["error", "violation"])]
    if not len(errs):
        return [*parts, note("none")]
    rows = "".join(
        f"<tr><td>{int(r.run_id)}</td><td>{html.escape(str(r.status))}</td>"
        f"<td>{html.escape(str(getattr(r, 'error', '') or ''))[:300]}</td>"
        f"<td><code>{html.escape(_replay(root, r.run_id))}</code></td></tr>"
        for r in errs.head(50).itertuples()
    )
    errors = ("<table><tr><th>run_id</th><th>status</th><th>error</th><th>replay</th>"
              f"</tr>{rows}</table>")  # fmt: skip
    return [*parts, errors]
