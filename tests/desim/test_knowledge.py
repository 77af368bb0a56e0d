"""desim.knowledge: what each vehicle knows of the others (oracle, beacons, noise)."""

from __future__ import annotations

import numpy as np

import scenarios
from desim.knowledge import Knowledge
from desim.rng import Streams
from desim.world import _halfplanes

POS = np.array([[0.2, 0.2], [0.8, 0.3], [0.5, 0.9]])


def _knowledge(*sets: str) -> Knowledge:
    sc = scenarios.load("paper-fig1", list(sets))
    normals, offsets = _halfplanes(sc.region.array())
    return Knowledge(sc, Streams(np.random.SeedSequence(1)), POS.copy(), normals, offsets)


def test_the_oracle_knows_every_live_vehicle_exactly():
    k = _knowledge()
    alive = np.array([True, False, True])
    P, known = k.measure(0, POS, alive, 0.0)
    assert np.array_equal(P, POS) and known.tolist() == [True, False, True]
    P, known = k.measure(1, POS, alive, 0.0)
    assert known.tolist() == [True, True, True]  # a vehicle always knows itself
    lists, known_l, truth = k.measure_lists(0, POS, alive, 0.0)
    assert lists == POS.tolist() and known_l == [True, False, True] and truth


def test_noise_comes_from_the_vehicles_own_stream_and_stays_in_the_region():
    k1, k2 = _knowledge("sensing.noise_sigma=0.5"), _knowledge("sensing.noise_sigma=0.5")
    alive = np.ones(3, bool)
    P1, _ = k1.measure(0, POS, alive, 0.0)
    P2, _ = k2.measure(0, POS, alive, 0.0)
    assert np.array_equal(P1, P2) and not np.array_equal(P1, POS)
    assert np.all((P1 >= -1e-12) & (P1 <= 1 + 1e-12))  # clamped into the unit square
    lists, _, truth = _knowledge("sensing.noise_sigma=0.5").measure_lists(0, POS, alive, 0.0)
    assert np.allclose(lists, P1) and not truth  # the list path draws the same numbers


def test_beacons_are_known_until_they_time_out():
    k = _knowledge("sensing.knowledge=beacons", "sensing.beacon_timeout=1.0")
    alive = np.ones(3, bool)
    _, known = k.measure(0, POS, alive, 0.0)
    assert known.tolist() == [True, False, False]  # nothing heard yet
    k.hear(0, 2, 0.4, 0.8, now=0.5)
    P, known = k.measure(0, POS, alive, 1.2)
    assert known.tolist() == [True, False, True] and P[2].tolist() == [0.4, 0.8]
    _, known = k.measure(0, POS, alive, 1.6)
    assert known.tolist() == [True, False, False]  # heard 1.1 s ago: timed out


def test_the_compiled_measurement_equals_the_list_one_bit_for_bit():
    """measure_small (compiled noise and clamping passes) against measure_lists, with
    noise large enough to clamp most measurements, in the square and in a triangle
    (acute corners: the exact nearest-point fallback)."""
    alive = np.array([True, True, False])
    tri = "region.vertices=[[0.0, 0.1], [1.0, 0.1], [0.5, 0.5]]"
    for sets in (["sensing.noise_sigma=0.5"], ["sensing.noise_sigma=0.9", tri]):
        a, b = _knowledge(*sets), _knowledge(*sets)
        for t in range(200):
            i = t % 3
            lists, known_l, truth_l = a.measure_lists(i, POS, alive, 0.0)
            P, known, truth = b.measure_small(i, POS, alive, 0.0)
            assert P.tolist() == lists and known.tolist() == known_l and truth == truth_l
    exact = _knowledge()
    P, known, truth = exact.measure_small(2, POS, alive, 0.0)
    assert P is POS and known.tolist() == [True, True, True] and truth
