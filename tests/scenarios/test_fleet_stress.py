"""Many failures at once: the first 200 runs of the built-in ``fleet-stress`` sweep.

The same runs (run ids, seeds, drawn faults) as the first chunks of the 10,000-run
sweep the README reports: 10-40 vehicles, 10-30 % of them failing, faults that flap,
helpers that fail on their way, loss, bursts, duplication, partitions.  ``robust`` must
show no violation of any monitored property and no run error; ``paper`` on the first of
the same runs shows that the regime does break an unsafe protocol (the test is not
vacuous).
"""

from __future__ import annotations

import json

import pandas as pd
import pytest

from protocol.properties import MONITORED
from scenarios.runner import run_sweep

SUBSET = 200


def _sweep(out, variant: str, limit: int) -> pd.DataFrame:
    report = run_sweep("fleet-stress", out, workers=2, limit=limit, progress=False,
                       overrides=[f"protocol.variant={variant}"])  # fmt: skip
    assert report.complete >= limit
    return pd.read_parquet(out / "runs")


@pytest.fixture(scope="module")
def robust(tmp_path_factory):
    return _sweep(tmp_path_factory.mktemp("fleet") / "robust", "robust", SUBSET)


def test_the_subset_is_a_fleet_under_many_concurrent_failures(robust):
    runs = robust
    assert len(runs) >= SUBSET
    assert (runs["protocol.variant"] == "robust").all()
    assert runs["n_vehicles"].min() >= 10 and runs["n_vehicles"].max() >= 30
    assert (runs["faults_injected"] >= 3).mean() > 0.5  # several vehicles fail per run
    # flapping (a vehicle failing twice or more) and helpers failing on the way
    faults = runs["faults"].map(json.loads)  # stored as JSON text
    flapping = faults.map(lambda fs: len({f["vehicle"] for f in fs}) < len(fs))
    helping = faults.map(lambda fs: any(f.get("trigger") == "waypoint" for f in fs))
    assert flapping.mean() > 0.2 and helping.mean() > 0.2
    assert (runs["episodes_started"] >= 2).mean() > 0.5
    # the protocol is exercised, not idle: tens of elections, many of them concurrent
    assert runs["helpers_elected"].sum() > 30


def test_robust_has_no_violation_and_no_error_at_fleet_scale(robust):
    runs = robust
    assert (runs["status"] != "error").all(), runs.loc[runs["status"] == "error", "error"]
    for prop in MONITORED:
        col = f"violations_{prop}"
        assert col in runs, col
        bad = runs.loc[runs[col] > 0, "run_id"].tolist()
        assert bad == [], f"robust violates {prop} in runs {bad[:10]}"


def test_paper_breaks_in_the_same_regime(tmp_path):
    runs = _sweep(tmp_path / "paper", "paper", 50)
    hits = {p: int((runs[f"violations_{p}"] > 0).sum()) for p in ("orphan", "double_point")}
    assert hits["orphan"] > 10, hits
