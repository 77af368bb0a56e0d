"""Tests of desim.selfmotion: the motion test, alone and in the engine, against the sign
test on the seed's blind spot (a stopped vehicle whose goal comes to it)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from pydantic import ValidationError

from desim import simulate
from desim.detector import DetectorConfig, SignTestDetector
from desim.selfmotion import MotionTestDetector, commanded_displacement, is_short, make_detector
from scenarios import load

CFG = DetectorConfig(window=10, period=0.2, threshold=0.05, kind="motion")


def drive(det, positions, commands, distance=1.0):
    return [
        det.update(0.2 * j, distance, tuple(p), tuple(c))
        for j, (p, c) in enumerate(zip(positions, commands, strict=True))
    ]


def test_commanded_displacement_walks_the_plan() -> None:
    pts = np.array([[0.0, 0.0], [0.01, 0.0], [0.01, 0.05]])
    assert commanded_displacement(pts, 0.02) == pytest.approx((0.01, 0.01))
    assert commanded_displacement(pts, 1.0) == pytest.approx((0.01, 0.05))  # plan shorter
    assert commanded_displacement(pts[:1], 0.02) == (0.0, 0.0)
    # A two-point plan within the rest distance is "at the goal": no command.
    assert commanded_displacement(np.array([[0, 0], [5e-4, 0]]), 0.02, rest=1e-3) == (0, 0)
    with pytest.raises(ValueError, match="points"):
        commanded_displacement(np.zeros((3, 3)), 0.02)
    with pytest.raises(ValueError, match="reach"):
        commanded_displacement(pts, -1.0)


def test_short_means_less_than_half_the_command_along_it() -> None:
    assert is_short(0.0, 0.0, 0.02, 0.0, 0.0)
    assert is_short(0.009, 0.05, 0.02, 0.0, 0.0)  # sideways motion is no progress
    assert not is_short(0.011, 0.0, 0.02, 0.0, 0.0)
    assert not is_short(0.0, 0.0, 0.002, 0.0, 0.003)  # a command inside the dead-band


def test_stopped_vehicle_is_detected_and_moving_one_is_not() -> None:
    n = 25
    cmd = [(0.02, 0.0)] * n
    stopped = drive(MotionTestDetector(CFG), [(0.5, 0.5)] * n, cmd)
    first = next(s for s in stopped if s.changed == "fault_detected")
    assert first.t == pytest.approx(0.2 * CFG.window)  # as soon as the window is full
    moving = drive(MotionTestDetector(CFG), [(0.02 * j, 0.5) for j in range(n)], cmd)
    assert not any(s.faulty for s in moving)
    # At the goal (inside the threshold) even a stopped vehicle raises no alarm.
    at_goal = drive(MotionTestDetector(CFG), [(0.5, 0.5)] * n, cmd, distance=0.01)
    assert not any(s.faulty for s in at_goal)


def test_noise_does_not_hide_a_stopped_vehicle() -> None:
    """σ = 0.002 (√2 σ per achieved displacement) against a 0.02 command: a stopped
    vehicle is short at every pair, a moving one at none, with no dead-band needed."""
    rng = np.random.default_rng(3)
    n = 200
    noise = rng.normal(0.0, 0.002, size=(n, 2))
    cmd = [(0.02, 0.0)] * n
    stopped = drive(MotionTestDetector(CFG), noise + 0.5, cmd)
    assert sum(s.faulty for s in stopped) >= n - CFG.window - 2
    track = np.stack([0.02 * np.arange(n), np.zeros(n)], axis=1) + noise
    assert not any(s.faulty for s in drive(MotionTestDetector(CFG), track, cmd))


def test_recovery_after_the_vehicle_moves_again() -> None:
    pos = [(0.5, 0.5)] * 15 + [(0.5 + 0.02 * j, 0.5) for j in range(1, 16)]
    out = drive(MotionTestDetector(CFG), pos, [(0.02, 0.0)] * 30)
    kinds = [s.changed for s in out if s.changed]
    assert kinds == ["fault_detected", "recovery_detected"]


def test_kind_selects_the_detector_and_defaults_to_the_seed() -> None:
    assert DetectorConfig().kind == "sign"
    assert isinstance(make_detector(DetectorConfig()), SignTestDetector)
    assert isinstance(make_detector(CFG), MotionTestDetector)
    with pytest.raises(ValidationError, match="kind"):
        DetectorConfig(kind="odometry")
    with pytest.raises(ValueError, match="config"):
        MotionTestDetector({"kind": "motion"})  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("position", "command", "match"),
    [((math.nan, 0.0), (0.0, 0.0), "position"), ((0.0, 0.0), (math.inf, 0.0), "command")],
)
def test_bad_inputs_are_refused(position, command, match) -> None:
    with pytest.raises(ValueError, match=match):
        MotionTestDetector(CFG).update(0.0, 1.0, position, command)


#: A stopped vehicle in a corner whose goal comes to it: the two others start in the
#: upper-left corner and spread, shrinking its cell towards it (uniform density).
BLIND_SPOT = [
    "help=false",
    "fleet.positions=[[0.1, 0.1], [0.15, 0.9], [0.25, 0.9]]",
    "density.kind='uniform'",
    "faults=[{vehicle = 0, kind = 'navigation', start = 0.0, end = 10.0}]",
    "timing.duration=16.0",
]


def test_goal_approaching_a_stopped_vehicle_fools_the_sign_test_not_the_motion_test() -> None:
    sign = simulate(load("paper-fig5", [*BLIND_SPOT, "detector.kind='sign'"]), baseline=False)
    d = sign.detector[sign.detector["vehicle"] == 0]["distance"].to_numpy()
    assert d[0] - d[40] > 0.15  # the goal came 0.17 closer while the vehicle stood still
    assert sign.run["missed_detections"] == 1
    assert math.isnan(sign.run["detection_latencies"][0])
    motion = simulate(load("paper-fig5", [*BLIND_SPOT, "detector.kind='motion'"]), baseline=False)
    assert motion.run["missed_detections"] == 0
    assert motion.run["detection_latencies"][0] == pytest.approx(4.0)  # window full
    assert motion.run["false_alarms"] == 0
    ev = motion.events
    rec = ev[ev["kind"] == "recovery_detected"]["t"].to_numpy()
    assert len(rec) == 1 and 10.0 < rec[0] < 12.0  # after the fault ends
    # Healthy vehicles at their goals: no alarm, and their last windows show no shortfall.
    det = motion.detector
    tail = det[(det["t"] > 15.0) & (det["vehicle"] > 0)]
    assert not tail["faulty"].any() and (tail["k"] == 10 * 2).all()


def test_sign_runs_are_unchanged_by_the_new_inputs() -> None:
    """The default kind keeps the seed's decisions: the recorded k are the sign test's,
    recomputed here from the recorded distances alone."""
    res = simulate(load("paper-fig5", [*BLIND_SPOT]), baseline=False)
    det = res.detector[res.detector["vehicle"] == 0]
    again = SignTestDetector(load("paper-fig5").detector)
    ks = [again.update(t, x).k for t, x in zip(det["t"], det["distance"], strict=True)]
    assert [None if pd.isna(k) else int(k) for k in det["k"]] == ks
    assert ks[-1] is not None


@pytest.mark.parametrize("noise", [0.0, 0.002])
def test_a_unicycle_is_judged_like_the_seeds_figure_4(noise: float) -> None:
    """paper-fig4 (a wheeled robot, two navigation faults): the motion test detects both
    within the same latency as the sign test and raises no alarm while the robot turns
    and tracks its path (measured: 3.0 s noise-free, 3.4 and 3.0 s at σ = 0.002)."""
    sets = ["detector.kind='motion'", f"sensing.noise_sigma={noise}"]
    run = simulate(load("paper-fig4", sets), baseline=False).run
    assert all(0 < x <= 3.5 for x in run["detection_latencies"]), run["detection_latencies"]
    assert run["false_alarms"] == 0 and run["missed_detections"] == 0
