"""Tests of analysis.roc: the offline replay equals the online detectors, the scores
follow the engine's outcome definitions, and the built-in ROC sweep's smallest subset
runs end to end."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from analysis.load import load as load_dataset
from analysis.roc import _vehicles, configs, plot_roc, replay, roc_table, run_scores
from desim import simulate
from desim.detector import DetectorConfig
from desim.selfmotion import make_detector
from scenarios import load
from scenarios.cli import main

BLIND_SPOT = [
    "help=false",
    "fleet.positions=[[0.1, 0.1], [0.15, 0.9], [0.25, 0.9]]",
    "density.kind='uniform'",
    "faults=[{vehicle = 0, kind = 'navigation', start = 0.0, end = 10.0}]",
    "timing.duration=16.0",
    "sensing.noise_sigma=0.001",
]


@pytest.fixture(scope="module")
def blind_spot():
    return simulate(load("paper-fig5", BLIND_SPOT), baseline=False)


@pytest.mark.parametrize("kind", ["sign", "motion"])
@pytest.mark.parametrize(("window", "deadband"), [(5, 0.0), (20, 0.002), (40, 0.004)])
def test_replay_equals_the_online_detector(blind_spot, kind, window, deadband) -> None:
    cfg = DetectorConfig(period=0.2, window=window, deadband=deadband, kind=kind)
    for _, a in _vehicles(blind_spot.detector):
        det = make_detector(cfg)
        online = [
            det.update(t, d, (x, y), (cx, cy)).faulty
            for t, d, x, y, cx, cy in zip(
                a["t"], a["distance"], a["x"], a["y"], a["cmd_x"], a["cmd_y"], strict=True
            )
        ]
        np.testing.assert_array_equal(replay(a, cfg), online)


def test_replayed_scores_match_the_engines_outcomes(blind_spot) -> None:
    """Replaying the run's own detector gives the `runs` row's misses and false alarms;
    the sign test's miss is the blind spot, the motion test's detection is not."""
    cfg = load("paper-fig5", BLIND_SPOT).detector
    s = run_scores(blind_spot.events, blind_spot.detector, cfg, 16.0)
    assert s["missed"] == blind_spot.run["missed_detections"] == 1
    assert s["missed_goal_approached"] == 1
    assert s["false_alarms"] == blind_spot.run["false_alarms"] == 0
    m = run_scores(
        blind_spot.events, blind_spot.detector, cfg.model_copy(update={"kind": "motion"}), 16.0
    )
    assert m["missed"] == 0 and m["detected"] == 1
    assert m["latency_sum"] == pytest.approx(4.0)
    assert m["vehicle_hours"] == pytest.approx(3 * 16 / 3600)


def test_configs_cover_both_kinds_and_the_grid() -> None:
    cf = configs(DetectorConfig(period=0.2), {"window": (10, 20), "deadband": (0.0,)})
    assert [(c.kind, c.window) for c in cf] == [
        ("sign", 10), ("sign", 20), ("motion", 10), ("motion", 20),
    ]  # fmt: skip
    assert all(c.period == 0.2 for c in cf)


def test_the_roc_sweeps_smallest_subset_runs(tmp_path: Path) -> None:
    out = tmp_path / "roc"
    assert main(["sweep", "roc", "--out", str(out), "--limit", "2", "--workers", "0",
                 "--no-progress"]) == 0  # fmt: skip
    ds = load_dataset(out)
    assert len(ds.runs) >= 2 and {"x", "cmd_x", "stalled"} <= set(ds.detector.columns)
    grid = {"window": (10,), "deadband": (0.0,), "threshold": (0.05,)}
    tab = roc_table(ds.runs, ds.events, ds.detector, configs(DetectorConfig(period=0.2), grid))
    assert sorted(tab["kind"]) == ["motion", "sign"]
    assert (tab["blocks"] >= 0).all() and not tab["false_alarms_per_vehicle_hour"].isna().any()
    tab["latency_mean"] = tab["latency_mean"].fillna(1.0)
    png = plot_roc(tab, tmp_path / "roc.png")
    assert png.stat().st_size > 1000 and not math.isnan(float(tab["blocks"].sum()))
