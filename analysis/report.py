"""One self-contained HTML report of a dataset (``desim report DIR``; docs/report.md).

The headline answers come first (:mod:`analysis.report_headline`: does help pay, by
protocol variant; detection latency, misses and false alarms; violations by property
with the run ids and the replay and shrink commands), then the effect of each factor
(:mod:`analysis.report_factors`: parameters summarized, factors ranked by the variance
of the cost change they explain, each outcome against each factor's groups, and the
interaction of the two most influential), then the detail tables: detection (seed
Section V), cost against the no-help baseline and the best reachable configuration (eq.
2, :mod:`analysis.optimum`, on a sample of runs of a large sweep: it is the costliest
part), help protocol (Section IV), network, worst runs with their replay commands,
errors. Figures (:mod:`analysis.report_figures`) are PNGs embedded as base64 ``data:``
URIs and the CSS is inline (:mod:`analysis.report_html`), so the file references
nothing outside itself and can be mailed or archived as is. Nothing in it depends on
the clock. The detail sections are :mod:`analysis.report_details`.
"""

from __future__ import annotations

import html
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from analysis import metrics as M
from analysis import report_factors as F
from analysis.best_costs import dataset_best_costs
from analysis.load import Dataset, load, param_columns
from analysis.report_details import (
    GROUP,
    cost_section,
    detection_section,
    network_section,
    protocol_section,
    violations_section,
    worst_section,
)
from analysis.report_headline import detection_answer, help_answer, violations_answer
from analysis.report_html import document, note, table

__all__ = ["write_report"]

#: Runs whose best reachable configuration is solved (a uniform sample of larger sweeps).
MAX_REGRET_RUNS = 100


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

    def text(v: object) -> str:  # code_version is a dict: desim 0.1.0, git 19c842e, ...
        if isinstance(v, dict):
            return ", ".join(f"{a} {str(b)[:12]}" for a, b in v.items())
        return str(v)

    return "<p>" + ", ".join(f"{html.escape(k)}: <code>{html.escape(text(v))}</code>"
                             for k, v in keep.items()) + "</p>"  # fmt: skip


@dataclass(frozen=True, eq=False)
class _Inputs:
    """What the sections read: the runs, their per-run outcomes, the factors' groups,
    the regret baseline.

    ``groups`` are the factors with a trend to show (:func:`F.factor_groups`), most
    influential first; ``g_runs`` is ``runs`` with a ``group`` column holding the first
    one's group label (the detail tables' key; all runs one group without factors);
    ``best`` is None without regret; ``rng`` is the one bootstrap source, drawn from by
    the sections in report order.
    """

    root: Path
    runs: pd.DataFrame
    status: pd.Series
    ok_runs: pd.DataFrame
    params: list[str]
    per: pd.DataFrame
    groups: list[F.Groups]
    g_runs: pd.DataFrame
    key: list[str]
    best: pd.DataFrame | None
    regret_note: str
    per_run: pd.DataFrame
    rng: np.random.Generator


def _ranked(runs: pd.DataFrame, per: pd.DataFrame, params: list[str]) -> list[F.Groups]:
    """The factors with groups, most influential first (η² of the cost change, else of
    violating, else of detected faults), ties in column order."""
    ok = runs.loc[per.index]
    groups = [g for g in (F.factor_groups(ok[p]) for p in params) if g is not None]
    for outcome in ("cost_change", "violating", "detected"):
        eta = F.influence(per, groups, outcome)
        if any(np.isfinite(v) for v in eta.values()):
            return sorted(groups, key=lambda g: -np.nan_to_num(eta[g.factor], nan=-1.0))
    return groups


def _regret(ds: Dataset, ok_runs: pd.DataFrame, seed: int, starts: int):
    """The best configurations of at most MAX_REGRET_RUNS runs (a seeded uniform sample of
    a larger sweep) and the note saying so."""
    if len(ok_runs) <= MAX_REGRET_RUNS:
        return dataset_best_costs(ds, seed=seed, starts=starts), ""
    ids = np.sort(np.random.default_rng(seed).choice(
        ok_runs["run_id"].to_numpy(), MAX_REGRET_RUNS, replace=False))  # fmt: skip
    sub = Dataset(ds.path, ds.columns, ds.filters, ds.files)
    sub._cache["runs"] = ok_runs[ok_runs["run_id"].isin(ids)]
    return dataset_best_costs(sub, seed=seed, starts=starts), (
        f"regret is computed on a uniform random sample of {MAX_REGRET_RUNS} of the "
        f"{len(ok_runs)} runs (the best configuration is a multi-start solve per run)"
    )


def _read_inputs(dataset_dir: str | Path, seed: int, best_starts: int, regret: bool, bar):
    """Load the dataset and compute what every section shares (raises if it has no run)."""
    root = Path(dataset_dir)
    ds: Dataset = load(root)
    runs = ds.runs
    if not len(runs):
        raise ValueError(f"dataset_dir {str(dataset_dir)!r} has no finished run")
    bar.update()
    rng = np.random.default_rng(seed)
    params = param_columns(runs)
    status = runs["status"].astype(str) if "status" in runs else pd.Series(["ok"] * len(runs))
    ok_runs = runs[status != "error"]
    per = F.per_run_outcomes(runs)
    groups = _ranked(runs, per, params)
    g_runs = runs.copy()
    key: list[str] = []
    if groups:
        g = groups[0]
        labels = pd.Series([g.labels[c] if c >= 0 else "none" for c in g.codes], index=per.index)
        g_runs[GROUP] = labels.reindex(runs.index).fillna("none").to_numpy()
        if g.kind == "categorical":
            g_runs[GROUP] = g_runs[GROUP].astype(str)
        key = [GROUP]
    best, regret_note = None, ""
    if regret and len(ok_runs):
        best, regret_note = _regret(ds, ok_runs, seed, best_starts)
    bar.update()
    per_run = M.run_costs(runs, best, [p for p in params if p in runs][:6])
    for c in ("detection_latency_mean", "false_alarms", "status"):
        if c in runs and c not in per_run:
            per_run = per_run.merge(runs[["run_id", c]], on="run_id", how="left")
    names = F.violated_properties(runs)
    per_run = per_run.merge(pd.DataFrame({"run_id": runs["run_id"], "violated": names}),
                            on="run_id", how="left")  # fmt: skip
    return _Inputs(
        root=root, runs=runs, status=status, ok_runs=ok_runs, params=params, per=per,
        groups=groups, g_runs=g_runs, key=key, best=best, regret_note=regret_note,
        per_run=per_run, rng=rng,
    )  # fmt: skip


def write_report(
    dataset_dir: str | Path,
    out_html: str | Path,
    *,
    seed: int = 0,
    best_starts: int = 8,
    regret: bool = True,
    progress: bool = False,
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
    progress : a progress bar on stderr, one step per section.

    Returns
    -------
    The path written.
    """
    from tqdm import tqdm

    from analysis.report_effects import effects_section

    with tqdm(total=10, desc="report", unit="step", file=sys.stderr, disable=not progress,
              leave=False) as bar:  # fmt: skip
        d = _read_inputs(dataset_dir, seed, best_starts, regret, bar)
        out = Path(out_html)
        # The bootstrap draws from d.rng in this order: all runs first, then by section.
        det_all = M.detection_metrics(d.runs, rng=d.rng)
        cost_all = M.cost_metrics(d.runs, best=d.best, rng=d.rng)
        parts = [
            f"<h1>desim report: {html.escape(str(d.root))}</h1>",
            _sweep_info(d.root),
            *_summary_section(d),
        ]
        root = str(d.root)
        steps = [
            lambda: [
                "<h2>At a glance</h2>",
                *help_answer(d.runs, d.per),
                *detection_answer(det_all, d.per),
                *violations_answer(d.runs, d.per, root),
            ],
            lambda: effects_section(d.runs, d.per, d.groups, d.params),
            lambda: detection_section(d, det_all),
            lambda: cost_section(d, cost_all, best_starts),
            lambda: protocol_section(d),
            lambda: network_section(d),
            lambda: violations_section(d),
            lambda: worst_section(d),
        ]
        for step in steps:
            parts.extend(step())
            bar.update()
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(document(d.root, parts), encoding="utf-8")
    return out


def _summary_section(d: _Inputs) -> list[str]:
    """Run counts, and the swept parameters summarized (range, distribution, count)."""
    runs = d.runs
    counts = d.status.value_counts().to_dict()
    parts = [
        "<h2>Summary</h2>",
        f"<p>{len(runs)} runs ({', '.join(f'{k}: {v}' for k, v in sorted(counts.items()))}); "
        f"scenarios: {html.escape(', '.join(sorted(runs['scenario'].astype(str).unique())))}"
        f"; total wall time {float(runs.get('wall_s', pd.Series([0.0])).sum()):.1f} s.</p>",
    ]
    if d.params:
        parts.append(table(F.summarize_params(runs, d.params)))
        parts.append(note(
            "Parameters that vary across runs. grid: the values a sweep's factors list; "
            "continuous: drawn per run (range and quartiles); structured: per-run lists "
            "(faults, partitions) as JSON text, not plotted."
        ))  # fmt: skip
    else:
        parts.append(note("no parameter varies across runs: distributions over runs shown"))
    return parts
