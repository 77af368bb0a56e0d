"""The report's headline answers (docs/report.md): does help pay, how well are faults
detected, which properties were violated and how to reproduce each.

Every answer is one highlighted sentence, a table and the definition of each number,
taken from where the number is computed: cost change against the same seed without help
(eq. 2, ``final / no_help - 1``); detected, missed and false alarm as
:mod:`desim.outcomes` defines them (an injected navigation or stuck fault is a blockage;
it is *detected* if the vehicle's ``fault_detected`` event falls while it lasts or within
one detector window after, or the vehicle was already declared faulty; *missed* if it was
not, lasted longer than one window and the vehicle was still away from its goal one
window in; every other undetected blockage is *not judged*: too short, too late in the
run, or a vehicle that sat at its goal); violations from the invariant monitor
(docs/protocol.md).
"""

from __future__ import annotations

import html
import shlex

import numpy as np
import pandas as pd

from analysis import metrics as M
from analysis.intervals import bootstrap_ci
from analysis.report_html import answer, metric_text, note, raw_table, table

__all__ = ["DETECTION_DEFINITION", "detection_answer", "help_answer", "violations_answer"]

VARIANT = "protocol.variant"
_IDS_SHOWN = 12

DETECTION_DEFINITION = (
    "An injected navigation or stuck fault is a blockage. Detected: the vehicle's "
    "fault_detected event came while the blockage lasted or within one detector window "
    "((N + 1) periods) after it, or the vehicle had already been declared faulty; the "
    "latency is the time from injection to that event (0 if already declared). Missed: "
    "not detected, the blockage lasted longer than one window, and one window after it "
    "began the vehicle was still farther than the detector's threshold from its goal. "
    "Not judged: every other undetected blockage (shorter than a window, starting less "
    "than a window before the end, or a vehicle already at its goal, which the sign "
    "test rightly leaves alone). So injected = detected + missed + not judged. A false "
    "alarm is a fault_detected event with no blockage of that vehicle in the window "
    "before it (a planner trap, flagged stalled, counts as a blockage)."
)
COST_DEFINITION = (
    "Cost change = final coverage cost J (eq. 2) / J of the same seed run without help "
    "(the no-help baseline) − 1: below 0, help lowered the cost. A run is improved "
    "(worsened) if its change is below (above) 0 by more than 1e-9. Episodes succeed when "
    "a helper heads for the requested point."
)


def _cmd(*words: object) -> str:
    return html.escape(shlex.join(str(w) for w in words))


def _runs(n: int) -> str:
    return f"{n} run" if n == 1 else f"{n} runs"


def _pct(x: float) -> str:
    return "–" if not np.isfinite(x) else f"{100 * x:+.1f} %"


def help_answer(runs: pd.DataFrame, per: pd.DataFrame) -> list[str]:
    """Does help pay, by protocol variant: the answer, a table, the definitions."""
    parts = ["<h3>Does help pay?</h3>"]
    if not np.isfinite(per["cost_change"].to_numpy(float)).any():
        parts.append(
            answer(
                "This dataset has no no-help baseline (set <code>baseline = "
                "true</code> in the sweep spec): help's effect is not measured."
            )
        )
        return parts  # fmt: skip
    variant = runs.loc[per.index, VARIANT].astype(str) if VARIANT in runs else None
    keys = sorted(variant.unique()) if variant is not None else ["all runs"]
    rows, sentences = [], []
    for k in keys:
        p = per if variant is None else per[variant == k]
        c = p["cost_change"].to_numpy(float)
        fin = c[np.isfinite(c)]
        est = metric_text(pd.Series(_mean_row(fin)), "cost_vs_no_help_mean")
        ep, ok = float(p["episodes"].sum()), float(p["succeeded"].sum())
        rows.append({
            "variant": k, "runs": len(p), "with baseline": len(fin),
            "median cost change (%)": 100 * float(np.median(fin)) if len(fin) else np.nan,
            "mean cost change [95%]": est or "–",
            "improved (%)": 100 * float(np.mean(fin < -1e-9)) if len(fin) else np.nan,
            "worsened (%)": 100 * float(np.mean(fin > 1e-9)) if len(fin) else np.nan,
            "help episodes": int(ep) if np.isfinite(ep) else 0,
            "episodes succeeded (%)": 100 * ok / ep if ep > 0 else np.nan,
            "runs violating (%)": 100 * float(np.nanmean(p["violating"]))
            if p["violating"].notna().any() else np.nan,
        })  # fmt: skip
        if len(fin):
            better, worse = int(np.sum(fin < -1e-9)), int(np.sum(fin > 1e-9))
            sentences.append(
                f"<b>{html.escape(k)}</b>: help lowered the final cost in {better} of "
                f"{len(fin)} runs and raised it in {worse} (median {_pct(np.median(fin))})"
            )
    parts.append(answer("; ".join(sentences) + "."))
    parts.append(table(pd.DataFrame(rows)))
    parts.append(note(COST_DEFINITION))
    return parts


def _mean_row(x: np.ndarray) -> dict[str, float]:
    """cost_vs_no_help_mean with its bootstrap interval (none for fewer than 2 runs)."""
    rng = np.random.default_rng(0)
    est, lo, hi = bootstrap_ci(x, lambda a: a.mean(axis=1), rng, n_resamples=1000)
    return {"cost_vs_no_help_mean": est, "cost_vs_no_help_lo": lo, "cost_vs_no_help_hi": hi}


def detection_answer(det_all: pd.DataFrame, per: pd.DataFrame) -> list[str]:
    """Detection latency, misses and false alarms over all runs, reconciled."""
    parts = ["<h3>Are faults detected, how fast, and at what false-alarm cost?</h3>"]
    row = det_all.iloc[0] if len(det_all) else pd.Series(dtype=float)
    inj = int(np.nansum(per["faults"])) if per["faults"].notna().any() else 0
    if not inj and not np.nansum(per["false_alarms"]):
        parts.append(answer("No fault was injected and no false alarm raised."))
        return parts
    det = int(np.nansum(per["detected"]))
    missed = int(np.nansum(per["missed"]))
    unjudged = inj - det - missed
    lat = metric_text(row, "latency_median", "s") or "–"
    fa = int(np.nansum(per["false_alarms"]))
    rate = metric_text(row, "false_alarm_rate", "per vehicle-hour") or "–"
    share = f" ({100 * det / inj:.1f} %)" if inj else ""
    parts.append(answer(
        f"Of {inj} injected blockages, <b>{det} were detected</b>{share}, median latency "
        f"{html.escape(lat)}; <b>{missed} missed</b>; {unjudged} not judged (see below). "
        f"<b>{fa} false alarms</b> ({html.escape(rate)})."
    ))  # fmt: skip
    rows = [
        ("blockages injected", str(inj)),
        ("detected", f"{det}" + share),
        ("missed", str(missed)),
        ("not judged (short, late, or at the goal)", str(unjudged)),
        ("median detection latency [95%]", lat),
        ("90th percentile latency [95%]", metric_text(row, "latency_p90", "s") or "–"),
        ("false alarms", str(fa)),
        ("false alarm rate [95%]", rate),
    ]
    parts.append(raw_table(["figure", "value"], [[html.escape(a), html.escape(b)]
                                                 for a, b in rows]))  # fmt: skip
    parts.append(note(DETECTION_DEFINITION))
    return parts


def violations_answer(runs: pd.DataFrame, per: pd.DataFrame, root: str) -> list[str]:
    """Violations by property: runs, counts, run ids and how to replay and shrink each."""
    parts = ["<h3>Which properties were violated, and where?</h3>"]
    vio = M.violation_metrics(runs)
    if vio.attrs["missing"]:
        parts.append(note("this dataset has no violations_<property> columns"))
        return parts
    hit = vio[vio["runs_violating"] > 0].sort_values("runs_violating", ascending=False)
    n = len(per)
    if not len(hit):
        parts.append(answer(f"No property was violated in any of the {n} runs."))
        return parts
    bad = int(np.nansum(per["violating"]))
    names = ", ".join(f"{html.escape(str(r.property))} ({_runs(int(r.runs_violating))})"
                      for r in hit.itertuples())  # fmt: skip
    parts.append(answer(f"<b>{bad} of {n} runs violate a property</b>: {names}."))
    rows = []
    ok = runs.loc[per.index]
    for r in hit.itertuples():
        col = f"violations_{r.property}"
        ids = ok.loc[ok[col].fillna(0) > 0, "run_id"].astype(int).tolist()
        shown = ", ".join(map(str, ids[:_IDS_SHOWN])) + (" …" if len(ids) > _IDS_SHOWN else "")
        first = ids[0]
        rows.append([
            f"<code>{html.escape(str(r.property))}</code>", str(int(r.runs_violating)),
            str(int(r.violations)), shown,
            f"<code>{_cmd('desim', 'replay', root, first)}</code><br>"
            f"<code>{_cmd('desim', 'shrink', root, first, '--property', r.property)}</code>",
        ])  # fmt: skip
    parts.append(raw_table(["property", "runs", "violations", "run ids",
                            "replay / shrink the first"], rows))  # fmt: skip
    parts.append(note(
        "A violation is a step of the invariant monitor that broke a property of "
        "docs/protocol.md; runs counts runs with at least one. desim replay re-runs a run "
        "and checks its event digest; desim shrink searches a smaller scenario that still "
        "violates the property and writes it as a regression test."
    ))  # fmt: skip
    return parts
