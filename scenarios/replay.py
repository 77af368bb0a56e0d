"""Replay one stored run and prove it reproduces (docs/reading.md 4).

``replay(DIR, RUN_ID)`` rebuilds the run's scenario from the dataset alone (a sweep's
``sweep.json`` base scenario plus the run's ``plan.parquet`` parameters, or a ``desim run``
directory's ``scenario.json``), re-simulates it with the same seed sequence
(``SeedSequence(root, spawn_key=(run_id,))`` for a sweep), and compares

1. the replayed event lines with the stored `events` rows of that run (canonical text of
   :func:`desim.recording.event_lines`), reporting the first differing line, and
2. the replayed event digest with the stored ``runs.event_digest``.

Both must agree: a tampered event is caught by (1) even though the stored digest still
matches the re-run, and a tampered digest (or differing final positions) by (2).  A run
stored with status ``error`` reproduces if the replay raises the same exception text.
"""

from __future__ import annotations

import json
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from desim.dataset import MANIFEST_DIR, DatasetError, verify
from desim.engine import RunResult, simulate
from desim.recording import event_lines
from desim.rng import run_seed_sequence
from desim.scenario import Scenario
from desim.tables import EVENT_COLUMNS
from scenarios.loader import ScenarioError, load_dict
from scenarios.sweep import build_scenario

__all__ = ["ReplayError", "ReplayReport", "load_run", "replay"]


class ReplayError(ScenarioError):
    """Bad replay input (no dataset, unknown or not yet completed run): one line, exit 2."""


@dataclass(frozen=True)
class StoredRun:
    """What a dataset holds about one run, and how to re-run it."""

    scenario: Scenario
    run_id: int
    seed_sequence: np.random.SeedSequence
    seed: int
    baseline: bool
    shard: str
    row: dict[str, Any]
    events: pd.DataFrame | None


@dataclass(frozen=True)
class ReplayReport:
    """Outcome of a replay; ``ok`` iff events and digest both reproduced."""

    run_id: int
    ok: bool
    stored_digest: str | None
    replayed_digest: str | None
    n_events: int
    divergence: str | None  # what differed first (multi-line: stored vs replayed)
    result: RunResult | None
    error: str | None = None  # the recorded exception the replay raised again

    def summary(self) -> str:
        if self.ok and self.error is not None:
            return f"run {self.run_id}: reproduced the recorded error: {self.error}"
        if self.ok:
            return (
                f"run {self.run_id}: reproduced: {self.n_events} events, "
                f"digest {self.replayed_digest}"
            )
        return f"run {self.run_id}: DIVERGED: {self.divergence}"


def _read_run_shard(path: Path, run_id: int) -> pd.DataFrame | None:
    if not path.is_file():
        return None
    df = pq.read_table(path, filters=[("run_id", "=", run_id)]).to_pandas()
    return df


def load_run(directory: str | Path, run_id: int) -> StoredRun:
    """The stored run ``run_id`` of a sweep or ``desim run`` directory (ReplayError if none)."""
    d = Path(directory)
    if isinstance(run_id, bool) or not isinstance(run_id, int) or run_id < 0:
        raise ReplayError(f"RUN_ID must be a non-negative integer, got {run_id!r}")
    if not d.is_dir():
        raise ReplayError(f"{str(d)!r}: not a dataset (no such directory)")
    found = verify(d)  # a foreign format or a missing plan: DatasetError, one line
    if (d / "sweep.json").is_file():
        meta = json.loads((d / "sweep.json").read_text())
        plan = pq.read_table(d / "plan.parquet").to_pandas()
        row = plan[plan["run_id"] == run_id]
        if not len(row):
            raise ReplayError(f"{d}: run_id={run_id} not in the plan (0..{len(plan) - 1})")
        chunk = int(row["chunk"].iloc[0])
        root = int(meta["root_seed"])
        scenario = build_scenario(meta["base_scenario"], str(row["params"].iloc[0]), str(d))
        seq = run_seed_sequence(root, run_id)
        shard, seed, baseline = f"chunk-{chunk:06d}", root, bool(meta["spec"]["baseline"])
    elif (d / "scenario.json").is_file():
        if run_id != 0:
            raise ReplayError(f"{d}: a desim run directory holds run_id=0 only, got {run_id}")
        scenario = load_dict(json.loads((d / "scenario.json").read_text()), str(d))
        seq, shard = run_seed_sequence(scenario.seed), "run-000000"
        seed, baseline = scenario.seed, False  # the digest does not depend on the baseline
    else:
        raise ReplayError(f"{str(d)!r}: no sweep.json or scenario.json: not a dataset")
    if shard in found.bad:
        raise DatasetError(found.bad[shard])
    if shard not in found.manifests:
        raise ReplayError(f"{d}: run_id={run_id} has not run yet (no {MANIFEST_DIR}/{shard}.json)")
    runs = _read_run_shard(d / "runs" / f"{shard}.parquet", run_id)
    if runs is None or not len(runs):
        raise ReplayError(f"{d}: run_id={run_id} has not run yet (no runs/{shard}.parquet)")
    events = _read_run_shard(d / "events" / f"{shard}.parquet", run_id)
    if events is not None:
        # Parquet round trips nullable ints as floats; the canonical lines need the
        # recorder's dtypes back.
        events = events.sort_values("seq").reset_index(drop=True).astype(EVENT_COLUMNS)
    return StoredRun(scenario, run_id, seq, seed, baseline, shard, runs.iloc[0].to_dict(), events)


def _first_line_difference(stored: list[str], new: list[str]) -> str | None:
    for k, (a, b) in enumerate(zip(stored, new, strict=False)):
        if a != b:
            return f"first differing event #{k}:\n  stored:   {a}\n  replayed: {b}"
    if len(stored) != len(new):
        k = min(len(stored), len(new))
        longer, which = (stored, "stored") if len(stored) > k else (new, "replayed")
        return f"event #{k} exists only in the {which} run ({len(stored)} stored, {len(new)} replayed):\n  {which}: {longer[k]}"  # noqa: E501
    return None


#: Outcome columns compared on replay besides the events: the numbers a paper reports
#: (a worker running other code can reproduce the events yet compute other costs).
_OUTCOMES = ("initial_cost", "final_cost", "no_help_final_cost", "n_events", "status")


def _outcome_difference(stored: dict[str, Any], new: dict[str, Any], baseline: bool) -> str | None:
    for key in _OUTCOMES:
        if key == "no_help_final_cost" and not baseline:
            continue  # not recomputed without the baseline run
        a, b = stored.get(key), new.get(key)
        if a is None or b is None:
            continue
        same = (pd.isna(a) and pd.isna(b)) if isinstance(a, float) and pd.isna(a) else a == b
        if not same:
            return f"events agree but {key} differs: stored {a!r}, replayed {b!r}"
    return None


def replay(directory: str | Path, run_id: int, *, plot: bool = False) -> ReplayReport:
    """Re-run one stored run and compare events and digest (see module docstring).

    With ``plot``, also draws the replayed run to ``DIR/replay-run-<id>.png``
    (:func:`analysis.plots.plot_run`).
    """
    stored = load_run(directory, run_id)
    status = str(stored.row.get("status"))
    stored_digest = stored.row.get("event_digest")
    stored_digest = None if pd.isna(stored_digest) else str(stored_digest)
    try:
        result = simulate(
            stored.scenario,
            stored.seed,
            run_id=run_id,
            seed_sequence=stored.seed_sequence,
            baseline=stored.baseline,
        )
    except Exception as exc:
        text = f"{type(exc).__name__}: {exc}"
        if status == "error" and text == stored.row.get("error"):
            return ReplayReport(run_id, True, None, None, 0, None, None, error=text)
        tb = traceback.format_exc().rstrip().splitlines()[-1]
        return ReplayReport(run_id, False, stored_digest, None, 0, f"the replay raised {tb}", None)
    new_digest = str(result.run["event_digest"])
    lines = event_lines(result.events)
    divergence = None
    if status == "error":
        divergence = f"stored as error ({stored.row.get('error')}) but the replay ran to the end"
    elif stored.events is not None:
        divergence = _first_line_difference(event_lines(stored.events), lines)
    if divergence is None and stored_digest != new_digest:
        divergence = (
            f"all {len(lines)} events agree but the digest differs "
            f"(final positions or the stored digest):\n  stored:   {stored_digest}\n"
            f"  replayed: {new_digest}"
        )
    if divergence is None and status != "error":
        divergence = _outcome_difference(stored.row, result.run, stored.baseline)
    if plot:
        from analysis.plots import plot_run

        sweep = Path(directory) / "sweep.json"
        what = (f"sweep {json.loads(sweep.read_text()).get('name')}" if sweep.is_file()
                else f"scenario {stored.scenario.name}")  # fmt: skip
        plot_run(stored.scenario, result.tables(), Path(directory) / f"replay-run-{run_id}.png",
                 title=f"{what}, run {run_id} (replayed, seed {stored.seed})")  # fmt: skip
    return ReplayReport(
        run_id, divergence is None, stored_digest, new_digest, len(lines), divergence, result
    )
