"""One self-contained HTML report of a dataset (``desim report DIR``).

Sections: summary, detection (seed Section V), cost against the no-help baseline and the
best reachable configuration (eq. 2, :mod:`analysis.optimum`), help protocol (Section
IV), network, violations per property, worst runs with their replay commands, errors.
Metrics are plotted against every swept parameter (:func:`analysis.load.param_columns`);
when nothing varies, their distributions over runs are shown instead. Figures are PNGs
embedded as base64 ``data:`` URIs and the CSS is inline, so the file references nothing
outside itself and can be mailed or archived as is. Nothing in it depends on the clock.
"""

from __future__ import annotations

import base64
import html
import io
import json
import shlex
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on CI machines
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from analysis import metrics as M
from analysis.load import Dataset, load, param_columns
from analysis.optimum import dataset_best_costs

__all__ = ["write_report"]

_MAX_PLOTTED_PARAMS = 6
_MAX_LEVELS = 12  # a numeric parameter with more distinct values is binned
_BINS = 5
_WORST = 10
_CSS = """
body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;font-size:.85em;margin:.6em 0}
td,th{border:1px solid #ccc;padding:.25em .5em;text-align:right}
th{background:#f0f0f0}td:first-child,th:first-child{text-align:left}
code{background:#f4f4f4;padding:0 .2em}.note{color:#777;font-style:italic}
img{max-width:100%;display:block;margin:.5em 0}
"""

# (column, low, high, axis label) of the plotted metrics.
_DETECTION = [
    ("detected_fraction", "detected_fraction_lo", "detected_fraction_hi",
     "faults detected (%)"),
    ("latency_median", "latency_median_lo", "latency_median_hi", "median detection latency (s)"),
    ("latency_p90", "latency_p90_lo", "latency_p90_hi", "90th pct detection latency (s)"),
    ("false_alarm_rate", "false_alarm_rate_lo", "false_alarm_rate_hi",
     "false alarms per vehicle-hour"),
]  # fmt: skip
_COST = [
    ("cost_vs_no_help_mean", "cost_vs_no_help_lo", "cost_vs_no_help_hi",
     "mean final cost vs no help (%)"),
    ("regret_mean", "regret_lo", "regret_hi", "mean regret vs best configuration (%)"),
    ("regret_max", None, None, "max regret (%)"),
]  # fmt: skip
_PROTOCOL = [
    ("success_rate", None, None, "episode success rate (%)"),
    ("episodes_per_run", None, None, "help episodes per run"),
    ("time_to_resolution_mean", None, None, "time to resolution (s)"),
    ("messages_per_episode", None, None, "messages per episode"),
]
#: Ratios shown in percent, in tables and figures.
_PERCENT_PREFIXES = ("cost_vs_no_help", "regret", "improved_fraction", "worsened_fraction",
                     "success_rate", "detected_fraction", "fraction")  # fmt: skip


def _is_percent(col: str) -> bool:
    return col.startswith(_PERCENT_PREFIXES)


def _png(fig: plt.Figure) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, metadata={"Software": None})
    plt.close(fig)
    data = base64.b64encode(buf.getvalue()).decode("ascii")
    return f'<img alt="figure" src="data:image/png;base64,{data}">'


def _table(df: pd.DataFrame, max_rows: int = 60) -> str:
    """HTML table; ratio columns are shown in percent and renamed ``name (%)``."""
    if not len(df):
        return '<p class="note">no rows</p>'
    shown = _with_intervals(df.head(max_rows))
    for c in shown.columns:
        if _is_percent(str(c)) and pd.api.types.is_numeric_dtype(shown[c]):
            # 1e-6 % is far below the solvers' tolerance: show it as 0, not as 4e-11
            shown[c] = (shown[c] * 100.0).round(6)
            shown = shown.rename(columns={c: f"{c} (%)"})
    out = shown.to_html(index=False, border=0, na_rep="–", float_format=lambda x: f"{x:.4g}")
    if len(df) > max_rows:
        out += f'<p class="note">{len(df) - max_rows} more rows not shown</p>'
    return out


def _with_intervals(df: pd.DataFrame) -> pd.DataFrame:
    """Merge ``x``, ``x_lo``, ``x_hi`` (or ``x_mean`` with ``x_lo``/``x_hi``) into one text
    column ``x [95%]`` so that tables stay narrow."""
    out = df.copy()
    for c in list(df.columns):
        base = str(c).removesuffix("_mean")
        lo, hi = f"{base}_lo", f"{base}_hi"
        if lo not in df or hi not in df or c in (lo, hi):
            continue
        k = 100.0 if _is_percent(str(c)) else 1.0
        text = [
            "–"
            if pd.isna(v)
            else f"{v * k:.4g}" + ("" if pd.isna(a) else f" [{a * k:.3g}, {b * k:.3g}]")
            for v, a, b in zip(df[c], df[lo], df[hi], strict=True)
        ]
        name = f"{c} (%) [95%]" if k != 1.0 else f"{c} [95%]"
        out[c] = text
        out = out.drop(columns=[lo, hi]).rename(columns={c: name})
    return out


def _note(text: str) -> str:
    return f'<p class="note">{html.escape(text)}</p>'


def _numeric(runs: pd.DataFrame, p: str) -> bool:
    col = runs[p]
    return pd.api.types.is_numeric_dtype(col) and not pd.api.types.is_bool_dtype(col)


def _plottable(runs: pd.DataFrame, params: list[str]) -> list[str]:
    """Swept parameters worth an axis: numeric ones, or with few distinct values."""
    out = [p for p in params if _numeric(runs, p) or runs[p].astype(str).nunique() <= 24]
    return out[:_MAX_PLOTTED_PARAMS]


def _binned(runs: pd.DataFrame, params: list[str]) -> tuple[pd.DataFrame, list[str]]:
    """A copy of ``runs`` where each numeric parameter with many values (a random factor:
    one value per run; more than ``_MAX_LEVELS`` or than half the runs) is replaced by the
    median of its quantile bin, so that groups hold several runs; and their names."""
    out, names = runs, []
    for p in params:
        levels = runs[p].nunique()
        if not _numeric(runs, p) or levels <= max(_BINS, min(_MAX_LEVELS, len(runs) // 2)):
            continue
        if out is runs:
            out = runs.copy()
        bins = pd.qcut(runs[p], _BINS, duplicates="drop")
        out[p] = runs[p].groupby(bins, observed=True).transform("median")
        names.append(p)
    return out, names


def _against_params(
    tables: dict[str, pd.DataFrame], specs: list, runs: pd.DataFrame, title: str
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
        numeric = _numeric(runs, p)
        x = t[p].to_numpy(float) if numeric else np.arange(len(t), dtype=float)
        for c, (col, lo, hi, label) in enumerate(specs):
            ax = axes[r][c]
            if col not in t:
                ax.set_axis_off()
                continue
            scale = 100.0 if _is_percent(col) else 1.0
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
    fig.suptitle(title)
    return _png(fig)


def _histograms(series: list[tuple[np.ndarray, str]], title: str) -> str:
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


def _fmt(row: pd.Series, col: str, unit: str = "") -> str | None:
    """``value [lo, hi] unit`` of one metric, percent for ratios; None if absent."""
    if col not in row or pd.isna(row[col]):
        return None
    k = 100.0 if _is_percent(col) else 1.0
    unit = "%" if _is_percent(col) else unit
    base = col.removesuffix("_mean")
    lo, hi = row.get(f"{base}_lo"), row.get(f"{base}_hi")
    r = 6 if k != 1.0 else 300  # see _table: 1e-6 % is solver noise

    def num(v: float) -> str:
        return f"{round(v * k, r) + 0.0:.4g}"

    text = num(row[col])
    if lo is not None and hi is not None and not (pd.isna(lo) or pd.isna(hi)):
        text += f" [{num(lo)}, {num(hi)}]"
    return f"{text} {unit}".strip()


def _summary(det: pd.DataFrame, cost: pd.DataFrame, proto: pd.DataFrame) -> str:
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
            text = _fmt(frame.iloc[0], col, unit)
            if text is not None:
                rows.append({"figure": label, "value [95% interval]": text})
    return _table(pd.DataFrame(rows))


def _per_param(fn, runs: pd.DataFrame, params: list[str], **kw) -> dict[str, pd.DataFrame]:
    return {p: fn(runs, [p], **kw) for p in params}


def _fates_figure(runs: pd.DataFrame, params: list[str]) -> str:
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


def _replay(root: str, run_id: int) -> str:
    """The shell command replaying one run (plain text: callers escape it)."""
    return f"desim replay {shlex.quote(root)} {int(run_id)}"


def _worst(per_run: pd.DataFrame, col: str, root: str, extra: list[str]) -> str:
    if col not in per_run or not per_run[col].notna().any():
        return _note(f"no {col} figures")
    top = per_run.dropna(subset=[col]).sort_values(col, ascending=False).head(_WORST).copy()
    top["replay"] = [_replay(root, r) for r in top["run_id"]]
    cols = ["run_id", "seed", col, *[c for c in extra if c in top and c != col], "replay"]
    return _table(top[cols])


def _sweep_info(root: Path) -> str:
    path = root / "sweep.json"
    if not path.is_file():
        return ""
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError):
        return _note("sweep.json is unreadable")
    keep = {k: info[k] for k in ("name", "root_seed", "seed", "code_version", "version", "runs")
            if k in info}  # fmt: skip
    if not keep:
        return ""
    return "<p>" + ", ".join(f"{html.escape(k)}: <code>{html.escape(str(v))}</code>"
                             for k, v in keep.items()) + "</p>"  # fmt: skip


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
    root = Path(dataset_dir)
    ds: Dataset = load(root)
    runs = ds.runs
    if not len(runs):
        raise ValueError(f"dataset_dir {str(dataset_dir)!r} has no finished run")
    out = Path(out_html)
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
    parts: list[str] = [f"<h1>desim report: {html.escape(str(root))}</h1>", _sweep_info(root)]

    # --- summary
    parts.append("<h2>Summary</h2>")
    counts = status.value_counts().to_dict()
    parts.append(
        f"<p>{len(runs)} runs ({', '.join(f'{k}: {v}' for k, v in sorted(counts.items()))}); "
        f"scenarios: {html.escape(', '.join(sorted(runs['scenario'].astype(str).unique())))}"
        f"; total wall time {float(runs.get('wall_s', pd.Series([0.0])).sum()):.1f} s.</p>"
    )
    if params:
        vals = {
            p: [f"{v:.4g}" for v in sorted(runs[p].dropna().unique())]
            if _numeric(runs, p)
            else sorted({str(v) for v in runs[p].tolist()})
            for p in params
        }
        parts.append("<p>Swept parameters: " + "; ".join(
            f"<code>{html.escape(p)}</code> = {html.escape(', '.join(v[:8]))}"
            + (" …" if len(v) > 8 else "") for p, v in vals.items()) + "</p>")  # fmt: skip
    else:
        parts.append(_note("no parameter varies across runs: distributions over runs shown"))
    if binned:
        parts.append(_note(
            f"continuous parameters grouped into {_BINS} quantile bins, each labelled by its "
            f"median value: {', '.join(binned)}"
        ))  # fmt: skip
    det_all = M.detection_metrics(runs, rng=rng)
    cost_all = M.cost_metrics(runs, best=best, rng=rng)
    proto_all = M.protocol_metrics(runs)
    parts.append(_summary(det_all, cost_all, proto_all))

    # --- detection
    parts.append("<h2>Fault detection (sign test, seed Section V)</h2>")
    det = M.detection_metrics(g_runs, plotted, rng=rng) if plotted else det_all
    parts.append(_table(det))
    if det.attrs.get("missing"):
        parts.append(_note(f"columns missing: {', '.join(det.attrs['missing'])}"))
    if plotted:
        tabs = _per_param(M.detection_metrics, g_runs, plotted, rng=rng)
        parts.append(_against_params(tabs, _DETECTION, g_runs, "detection vs swept parameters"))
    elif "detection_latencies" in runs:
        lat = M.flatten_latencies(ok_runs["detection_latencies"])
        parts.append(_histograms([(lat, "detection latency (s)")], "detection latency"))

    # --- cost
    parts.append("<h2>Coverage cost (eq. 2)</h2>")
    parts.append(_note(
        "cost vs no help = final / no_help_final_cost − 1 (same seed, protocol off; < 0: the "
        "protocol helped). Regret = final / best − 1, best = lowest cost found centrally "
        f"(multi-start constrained Lloyd, {best_starts} random starts + the run's final "
        "positions) with the failed vehicles fixed at their final positions."
    ))  # fmt: skip
    cost = M.cost_metrics(g_runs, plotted, best=best, rng=rng) if plotted else cost_all
    parts.append(_table(cost))
    if best is not None and best["note"].notna().any():
        bad = best[best["note"].notna()]
        parts.append(_note(f"no best configuration for {len(bad)} runs: {bad['note'].iloc[0]}"))
    if plotted:
        tabs = _per_param(M.cost_metrics, g_runs, plotted, best=best, rng=rng)
        parts.append(_against_params(tabs, _COST, g_runs, "cost vs swept parameters"))
    else:
        hs = [(per_run[c].to_numpy(float) * 100, lab) for c, lab in
              (("cost_vs_no_help", "final cost vs no help (%)"),
               ("regret", "regret vs best configuration (%)")) if c in per_run]  # fmt: skip
        parts.append(_histograms(hs, "cost over runs"))

    # --- protocol
    parts.append("<h2>Help protocol (seed Section IV)</h2>")
    proto = M.protocol_metrics(g_runs, plotted)
    if len(proto.attrs["missing"]) == len(M.PROTOCOL_COLUMNS):
        parts.append(_note("this dataset has no protocol columns (episodes_*, ...): skipped"))
    else:
        if proto.attrs["missing"]:
            parts.append(_note(f"columns missing: {', '.join(proto.attrs['missing'])}"))
        parts.append(_table(proto))
        if plotted:
            tabs = _per_param(M.protocol_metrics, g_runs, plotted)
            parts.append(_against_params(tabs, _PROTOCOL, g_runs, "protocol vs swept parameters"))

    # --- network
    parts.append("<h2>Network: messages by fate</h2>")
    net = M.network_metrics(g_runs, plotted[:1])
    if not len(net) or net["messages"].sum() == 0:
        parts.append(_note("no messages were sent in these runs"))
    else:
        keys = plotted[:1]
        wide = (
            net.pivot_table(index=keys or None, columns="fate", values="messages", aggfunc="sum")
            if keys
            else net.set_index("fate")[["messages"]].T
        )
        wide = wide.loc[:, wide.sum(axis=0) > 0]  # fates that never happened: no column
        wide.insert(0, "records", wide.sum(axis=1))
        wide.columns.name = None
        parts.append(_note("message records by fate (a duplicate copy is its own record)"))
        parts.append(_table(wide.reset_index(drop=not keys)))
        parts.append(_fates_figure(g_runs, plotted))

    # --- violations
    parts.append("<h2>Violations per property</h2>")
    vio = M.violation_metrics(g_runs, plotted[:1])
    if vio.attrs["missing"]:
        parts.append(_note("this dataset has no violations_<property> columns: skipped"))
    else:
        parts.append(_table(vio))
    bad_status = int((status == "violation").sum())
    parts.append(f"<p>runs with status <code>violation</code>: {bad_status}</p>")

    # --- worst runs
    parts.append("<h2>Worst runs</h2>")
    extra = ["final_cost", "no_help_final_cost", "best_cost", "regret", "cost_vs_no_help",
             "status", *plotted]  # fmt: skip
    parts.append("<h3>Highest regret</h3>" + _worst(per_run, "regret", str(root), extra))
    parts.append(
        "<h3>Highest cost vs no help</h3>" + _worst(per_run, "cost_vs_no_help", str(root), extra)
    )
    errs = runs[status.isin(["error", "violation"])]
    parts.append("<h3>Errors and violations</h3>")
    if len(errs):
        rows = "".join(
            f"<tr><td>{int(r.run_id)}</td><td>{html.escape(str(r.status))}</td>"
            f"<td>{html.escape(str(getattr(r, 'error', '') or ''))[:300]}</td>"
            f"<td><code>{html.escape(_replay(str(root), r.run_id))}</code></td></tr>"
            for r in errs.head(50).itertuples()
        )
        parts.append("<table><tr><th>run_id</th><th>status</th><th>error</th><th>replay</th>"
                     f"</tr>{rows}</table>")  # fmt: skip
    else:
        parts.append(_note("none"))

    body = "\n".join(p for p in parts if p)
    text = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>desim report {html.escape(root.name)}</title><style>{_CSS}</style></head>"
        f"<body>\n{body}\n</body></html>\n"
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    return out
