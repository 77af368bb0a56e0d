"""The plain-Python sensing path equals the validated public functions it replaces."""

from __future__ import annotations

import numpy as np
import pytest

from desim.density import GaussianMixture, Uniform
from desim.engine import build_world
from desim.geometry import voronoi_cell
from desim.planning import ArrayPlanner, FloatPlanner
from desim.region import separate_coincident
from desim.rng import run_seed_sequence
from desim.sensing import SmallSensing
from scenarios import load

RECT = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 1.0], [0.0, 1.0]])
PENTAGON = np.array([[0.0, 0.0], [1.0, 0.0], [1.3, 0.6], [0.5, 1.1], [-0.2, 0.6]])


def _reference(P: np.ndarray, i: int, region: np.ndarray, known: np.ndarray, density) -> tuple:
    cell = voronoi_cell(P, i, region, np.flatnonzero(known))
    if len(cell) < 3:
        return tuple(P[i])
    mass, first, _ = density.moments(cell)
    return tuple(np.asarray(first) / mass) if mass > 0 else tuple(P[i])


def _inside(rng: np.random.Generator, region: np.ndarray, n: int) -> np.ndarray:
    # Convex combinations of the vertices: inside any convex region.
    w = rng.dirichlet(np.ones(len(region)), size=n)
    return w @ region


@pytest.mark.parametrize("region", [RECT, PENTAGON], ids=["rect", "pentagon"])
@pytest.mark.parametrize(
    "density",
    [
        Uniform(),
        GaussianMixture(
            weights=[1.0], means=[[0.5, 0.5]], covariances=[[[0.09, 0.02], [0.02, 0.05]]]
        ),
    ],
    ids=["uniform", "gaussian"],
)
def test_centroid_equals_voronoi_cell_and_moments(region, density) -> None:
    rng = np.random.default_rng(7)
    s = SmallSensing(region, density, 0.02, np.zeros((0, 2)), np.zeros(0), 0.15)
    for trial in range(200):
        n = int(rng.integers(1, 13))
        P = _inside(rng, region, n)
        known = rng.random(n) < 0.7
        i = int(rng.integers(n))
        known[i] = True
        got = s.centroid(P.tolist(), i, known.tolist())
        want = _reference(P, i, region, known, density)
        assert np.allclose(got, want, rtol=0, atol=1e-12), (trial, got, want)


def test_unknown_peers_do_not_shape_the_cell() -> None:
    s = SmallSensing(RECT, Uniform(), 0.02, np.zeros((0, 2)), np.zeros(0), 0.15)
    P = [[0.5, 0.5], [1.0, 0.5]]
    assert s.centroid(P, 0, [True, False]) == pytest.approx((1.5, 0.5))
    assert s.centroid(P, 0, [True, True]) == pytest.approx((0.375, 0.5))


def test_a_known_peer_on_the_same_point_shares_the_cell() -> None:
    # Split as desim.region.separate_coincident splits it: the later vehicle is moved a
    # hair towards the centre of Q (+x here), so the cell is cut at x = 0.5.
    s = SmallSensing(RECT, Uniform(), 0.02, np.zeros((0, 2)), np.zeros(0), 0.15)
    P = [[0.5, 0.5], [0.5, 0.5]]
    assert s.centroid(P, 1, [True, True]) == pytest.approx((1.75, 0.5))
    assert s.centroid(P, 0, [True, True]) == pytest.approx((0.25, 0.5))
    moved = separate_coincident(np.array(P), RECT)
    for i in (0, 1):  # the same cells as the checked geometry on the separated points
        mass, first, _ = Uniform().moments(voronoi_cell(moved, i, RECT))
        assert s.centroid(P, i, [True, True]) == pytest.approx(np.asarray(first) / mass)
    # An unknown peer on the same point is simply not there.
    assert s.centroid([[0.5, 0.5], [0.5, 0.5]], 1, [False, True]) == pytest.approx((1.5, 0.5))


def test_obstacles_are_known_peers_then_static_discs() -> None:
    s = SmallSensing(RECT, Uniform(), 0.02, np.array([[2.0, 0.5]]), np.array([0.12]), 0.15)
    cs, rs, tuples = s.obstacles([[0.1, 0.1], [0.2, 0.2], [0.3, 0.3]], 1, [True, True, False])
    assert cs == [(0.1, 0.1), (2.0, 0.5)]
    assert rs == [0.04, 0.12]
    assert tuples[0] == (0.1, 0.1, 0.04, pytest.approx((0.04 + 0.15) ** 2))
    assert tuples[1][3] == pytest.approx((0.12 + 0.15) ** 2)


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("fig5-corridor", ["sensing.noise_sigma=0.002", "timing.duration=8"]),
        ("paper-fig1", ["timing.duration=8"]),
        # noise that clamps measurements onto one vertex: coincident known generators
        ("paper-fig1", ["timing.duration=20", "sensing.noise_sigma=0.5", "help=false"]),
        ("random", ["fleet.count=6", "timing.duration=8", "sensing.noise_sigma=0.001",
                    "obstacles=[{center=[0.5, 0.5], radius=0.08}]"]),
    ],
)  # fmt: skip
def test_small_fleet_path_matches_the_array_path_in_a_run(name, overrides) -> None:
    """Same run with the fast path and with the general one: same goals, same plans."""
    sc = load(name, overrides)
    fast = build_world(sc, run_seed_sequence(11), help_enabled=False)
    slow = build_world(sc, run_seed_sequence(11), help_enabled=False)
    assert isinstance(fast.planner, FloatPlanner)
    slow.use_planner(ArrayPlanner(slow))
    for t in np.arange(0.5, sc.timing.duration, 0.5):
        fast.env.run(until=t)
        slow.env.run(until=t)
        # Rounding differs (sums in another order); the trajectories must not.
        assert np.allclose(fast.pos, slow.pos, rtol=0, atol=1e-9), t
        assert np.allclose(fast.goal, slow.goal, rtol=0, atol=1e-9), t
        assert np.allclose(fast.path_length, slow.path_length, rtol=0, atol=1e-9), t
