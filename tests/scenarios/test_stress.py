"""The stress sweep: hardened never double-assigns for one requester; paper's flaws are found.

Runs the built-in ``stress-small`` sweep (500 randomized runs: 3-8 vehicles, 15 s, both
variants, timeouts, latency, faults, loss, bursts, duplication, partitions, outages drawn
per run) once per session with 2 workers, and reads it with
:func:`analysis.metrics.violation_metrics`.
"""

from __future__ import annotations

import pandas as pd
import pytest

from analysis.metrics import violation_metrics
from protocol.invariants import MONITORED
from scenarios.runner import run_sweep
from scenarios.sweep import load_spec

SAFETY = tuple(p for p in MONITORED if p != "liveness")


@pytest.fixture(scope="module")
def stress(tmp_path_factory):
    out = tmp_path_factory.mktemp("stress") / "ds"
    report = run_sweep("stress-small", out, workers=2, progress=False)
    runs = pd.read_parquet(out / "runs")
    return report, runs


def _by_variant(runs: pd.DataFrame) -> pd.DataFrame:
    return violation_metrics(runs, by=["protocol.variant"]).set_index(
        ["protocol.variant", "property"]
    )


def test_the_sweep_is_large_and_covers_both_variants(stress):
    report, runs = stress
    assert report.planned == report.complete == len(runs) >= 500
    counts = runs["protocol.variant"].value_counts()
    assert counts["paper"] >= 200 and counts["hardened"] >= 200
    assert runs["n_vehicles"].min() == 3 and runs["n_vehicles"].max() == 8
    # Not vacuous: both variants reach the Offer/Accept paths in many runs.
    usable = runs[runs["status"] != "error"]
    for variant in ("paper", "hardened"):
        g = usable[usable["protocol.variant"] == variant]
        assert (g["helpers_elected"] > 0).sum() >= 10, variant
        assert (g["reached_timeout_reply"] + g["reached_timeout_offer"] > 0).sum() >= 20


def test_hardened_loses_track_of_helpers_but_never_double_assigns_one_requester(stress):
    # one requester in most runs: hardened's flaws need two (double_point, the fleet-stress
    # sweep) or a requester that recovers or fails again with a helper on its way: orphan
    _, runs = stress
    v = _by_variant(runs)
    for prop in (*SAFETY, "liveness"):
        if prop != "orphan":
            assert v.loc[("hardened", prop), "violations"] == 0, prop
    assert v.loc[("hardened", "orphan"), "violations"] > 0


def test_paper_violations_are_found(stress):
    # Finding: the seed's protocol double-assigns (a late Accept, a re-request after a
    # success); the exhaustive checker predicts exactly these two properties.
    _, runs = stress
    v = _by_variant(runs)
    found = {p for p in MONITORED if v.loc[("paper", p), "violations"] > 0}
    assert {"double_assignment_across_episodes", "orphan"} <= found
    assert found <= {"double_assignment", "double_assignment_across_episodes", "double_point",
                     "orphan"}  # fmt: skip
    assert (runs.loc[runs["protocol.variant"] == "paper", "status"] == "violation").sum() >= 3


def test_no_run_errors(stress):
    # Was an engine bug found by this sweep: eq. (5) raised when a vehicle already sat at
    # p* (a re-request naming a point a helper holds); now an exact, never-accepted move.
    _, runs = stress
    assert (runs["status"] == "error").sum() == 0


def test_stress_spec_draws_fleets_of_3_to_20_and_both_variants():
    spec, _ = load_spec("stress")
    sizes = set()
    for fleet in spec.factors["fleet"].values:
        sizes.add(fleet.get("count") or len(fleet["positions"]))
    assert sizes == set(range(3, 21))
    assert set(spec.factors["protocol.variant"].values) == {"paper", "hardened"}
    assert spec.swarm is not None and spec.swarm.keep_base_faults
    assert {"faults", "loss", "duplication", "partition", "outage"} <= set(spec.swarm.features)
    assert spec.replications >= 2000
