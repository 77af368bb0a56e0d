"""Seed Figure 1 computed (analysis.fig1): with the vehicle near (0.5, 0.4) held and a
uniform density, 1(b) is the only attracting constrained centroidal configuration and
no resting configuration keeps the two others low (1(a)); the engine agrees."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.fig1 import fixed_points, lloyd, spectral_radius, total_cost
from desim import simulate
from scenarios import load

HELD = [0.5, 0.4]
FIG1B = np.array([0.215, 0.7137, 0.785, 0.7137])


@pytest.fixture(scope="module")
def points():
    return fixed_points(HELD, m=2, starts=60, seed=0)


def test_1b_is_the_only_attracting_fixed_point(points) -> None:
    radii = [spectral_radius(x, HELD) for x in points]
    stable = [x for x, r in zip(points, radii, strict=True) if r < 1]
    assert len(stable) == 1
    np.testing.assert_allclose(stable[0], FIG1B, atol=2e-4)
    assert min(radii) == pytest.approx(0.741, abs=0.005)
    assert total_cost(stable[0], HELD) == pytest.approx(0.0795, abs=1e-4)
    # Every other fixed point is a saddle (|λ| > 1) on the vertical line x = 0.5.
    for x, r in zip(points, radii, strict=True):
        if r >= 1:
            assert r > 1.1 and np.allclose(x[[0, 2]], 0.5, atol=1e-6)
            assert total_cost(x, HELD) > total_cost(stable[0], HELD)


def test_no_resting_configuration_keeps_both_others_low(points) -> None:
    """1(a): both healthy vehicles below the held one.  No fixed point has that."""
    for x in points:
        assert not (x[1] < 0.4 and x[3] < 0.4), x


def test_descent_from_the_seeds_start_leaves_1a_and_the_engine_ends_at_1b() -> None:
    x = lloyd([0.2, 0.2, 0.8, 0.2], HELD, steps=1)
    assert x[1] > 0.27 and x[3] > 0.27  # the first step already goes up
    np.testing.assert_allclose(lloyd([0.2, 0.2, 0.8, 0.2], HELD, steps=100), FIG1B, atol=2e-4)
    res = simulate(load("paper-fig1", ["timing.duration=40.0"]), baseline=False)
    ts = res.timeseries
    last = ts[ts["t"] == ts["t"].max()].sort_values("vehicle")
    np.testing.assert_allclose(last[["x", "y"]].to_numpy()[1:].ravel(), FIG1B, atol=3e-3)
