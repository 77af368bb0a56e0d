"""Self-monitoring in the engine (seed Section V, VI.A.1): detection latency,
no alarm at the goal, path length vs Euclidean distance, noise vs dead-band, and the
`runs` figures agreeing with the events."""

from __future__ import annotations

import math

import numpy as np
import pytest

from desim import simulate
from scenarios import load


def _detections(res):
    ev = res.events
    return ev[ev["kind"] == "fault_detected"]["t"].to_numpy()


def test_noise_free_fault_detected_within_window_and_not_at_goal() -> None:
    sc = load("paper-fig4")
    res = simulate(sc, baseline=False)
    N, period = sc.detector.window, sc.detector.period
    lat = res.run["detection_latencies"]
    assert len(lat) == len(sc.faults) == 2
    for x in lat:
        assert 0 < x <= (N + 1) * period, lat  # within N sampling periods plus one
    # Seed VI.A.1: near the end the vehicle stops at its goal: p drops, no alarm.
    det = res.detector
    tail = det[det["t"] > 32]
    assert (tail["p_value"] < sc.detector.alpha).all()  # the test sees it stopped ...
    assert not tail["faulty"].any()  # ... but the distance threshold says: at the goal
    assert res.run["false_alarms"] == 0
    # Recovery is declared after each fault ends.
    rec = res.events[res.events["kind"] == "recovery_detected"]["t"].to_numpy()
    assert len(rec) == 2 and rec[0] > sc.faults[0].end and rec[1] > sc.faults[1].end


DETOUR = [
    "fleet.positions=[[0.26, 0.49]]",
    "fleet.model='single_integrator'",
    "fleet.max_speed=0.05",
    "faults=[]",
    "density.kind='gaussian_mixture'",
    "density.weights=[1.0]",
    "density.means=[[0.88, 0.5]]",
    "density.covariances=[[[0.004, 0], [0, 0.004]]]",
    "obstacles=[{center=[0.5, 0.5], radius=0.2}]",
    "timing.duration=20",
    "detector.window=10",
]


def test_path_length_distance_raises_no_alarm_going_around_an_obstacle() -> None:
    """A healthy vehicle behind a large disc: its Euclidean distance to the goal grows
    for about 2.4 s while it goes around; the flow length S_i keeps shrinking."""
    path = simulate(load("paper-fig4", [*DETOUR, "detector.distance='path'"]), baseline=False)
    eucl = simulate(load("paper-fig4", [*DETOUR, "detector.distance='euclidean'"]), baseline=False)
    d = path.detector["distance"].to_numpy()
    assert np.all(np.diff(d) < 0)  # S_i decreases at every sample
    assert len(_detections(path)) == 0
    e = eucl.detector["distance"].to_numpy()
    assert (np.diff(e[:15]) > 0).sum() >= 10  # the Euclidean distance grows first
    # Why the seed uses the path: the Euclidean variant declares a healthy vehicle failed.
    assert len(_detections(eucl)) >= 1
    assert eucl.run["false_alarms"] >= 1


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_noise_hides_a_stopped_vehicle_and_a_deadband_restores_detection(seed: int) -> None:
    """σ = 0.003 position noise, paper-fig4 (the vehicle closes 0.006 per period).

    What happens (measured): with δ = 0 neither fault is ever detected: noisy samples of
    a stopped vehicle decrease about half the time, so k stays near N/2 (and successive
    differences of i.i.d. noise are negatively correlated, making low k even rarer).
    A dead-band δ = 2σ = 0.006 restores detection, with latencies of 1.4-3.4 s over
    seeds 1-3 (noise-free: 3.0 s); δ = 3σ exceeds the per-period progress of the
    healthy vehicle and makes the moving vehicle look stopped (false alarms).
    """
    noisy = simulate(load("paper-fig4", ["sensing.noise_sigma=0.003"]), seed=seed, baseline=False)
    assert all(math.isnan(x) for x in noisy.run["detection_latencies"])
    assert noisy.run["missed_detections"] == 2
    band = simulate(
        load("paper-fig4", ["sensing.noise_sigma=0.003", "detector.deadband=0.006"]),
        seed=seed,
        baseline=False,
    )
    lat = band.run["detection_latencies"]
    assert all(0 < x < 4.0 for x in lat), lat
    assert band.run["missed_detections"] == 0
    wide = simulate(
        load("paper-fig4", ["sensing.noise_sigma=0.003", "detector.deadband=0.009"]),
        seed=seed,
        baseline=False,
    )
    first = _detections(wide)
    assert len(first) and first[0] < load("paper-fig4").faults[0].start + 1.5


def test_runs_figures_agree_with_events() -> None:
    sc = load("paper-fig4", ["sensing.noise_sigma=0.003", "detector.deadband=0.006"])
    res = simulate(sc, seed=2, baseline=False)
    ev = res.events
    inj = ev[ev["kind"] == "fault_injected"]["t"].to_numpy()
    det = ev[ev["kind"] == "fault_detected"]["t"].to_numpy()
    expected = [float(det[det >= t].min() - t) for t in inj]
    assert res.run["detection_latencies"] == pytest.approx(expected)
    assert res.run["detections"] == len(det)
    assert res.run["faults_injected"] == len(inj)
