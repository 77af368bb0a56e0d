"""analysis.optimum: known optima, centroidal fixed points, obstacles, acceleration."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analysis.optimum import best_configuration, lloyd
from desim.density import GaussianMixture
from desim.geometry import coverage_cost, tessellate

NONE = np.zeros((0, 2))


@pytest.mark.parametrize(
    ("n", "expected"),
    [
        (1, 1 / 6),  # the square about its centre: (1/12)(1 + 1)
        (2, 5 / 48),  # two 1 x 1/2 halves: 2 * (1/12)(1 + 1/4)(1/2)
        (4, 1 / 24),  # four 1/2 x 1/2 quadrants: 4 * (1/12)(1/4 + 1/4)(1/4)
    ],
)
def test_unit_square_known_optima(n: int, expected: float) -> None:
    best = best_configuration(NONE, n, rng=np.random.default_rng(0), starts=6)
    assert best.cost == pytest.approx(expected, rel=1e-9)
    assert best.converged
    assert best.positions.shape == (n, 2)
    assert coverage_cost(best.positions) == pytest.approx(best.cost, rel=1e-12)


def test_optimum_is_centroidal_and_keeps_fixed_vehicles() -> None:
    fixed = np.array([[0.5, 0.4], [0.1, 0.9]])
    best = best_configuration(fixed, 3, rng=np.random.default_rng(2), starts=4, tol=1e-10)
    assert np.array_equal(best.positions[:2], fixed)
    tess = tessellate(best.positions)
    assert np.allclose(tess.centroid[2:], best.positions[2:], atol=1e-7)  # Section II.C
    assert not np.allclose(tess.centroid[:2], fixed, atol=1e-3)  # the fixed ones are not
    assert best.cost == pytest.approx(tess.total_cost)
    assert best.cost == pytest.approx(float(np.min(best.start_costs)))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31), st.integers(0, 2), st.integers(1, 5))
def test_lloyd_never_worse_than_its_start(seed: int, m: int, f: int) -> None:
    rng = np.random.default_rng(seed)
    P = rng.random((m + f, 2))
    free = np.r_[np.zeros(m, bool), np.ones(f, bool)]
    for memory in (0, 5):
        Q, J, _, _ = lloyd(P, free, memory=memory, max_iter=60)
        assert J <= coverage_cost(P) + 1e-15
        assert J == pytest.approx(coverage_cost(Q), rel=1e-12)
        assert np.array_equal(Q[:m], P[:m])


def test_acceleration_reaches_the_same_optimum_faster() -> None:
    P0 = np.random.default_rng(5).random((9, 2))
    free = np.ones(9, bool)
    _, J_plain, n_plain, ok_plain = lloyd(P0, free, memory=0, max_iter=5000)
    _, J_fast, n_fast, ok_fast = lloyd(P0, free, memory=5, max_iter=5000)
    assert ok_plain and ok_fast
    assert J_fast == pytest.approx(J_plain, rel=1e-7)
    assert n_fast * 5 < n_plain  # measured: ~40 vs ~1900 tessellations


def test_gaussian_density_by_symmetry() -> None:
    dens = GaussianMixture.isotropic([[0.5, 0.5]], [0.15])
    best = best_configuration(NONE, 1, density=dens, rng=np.random.default_rng(0), starts=3)
    assert np.allclose(best.positions[0], [0.5, 0.5], atol=1e-6)


def test_obstacles_are_respected() -> None:
    centres, radii = np.array([[0.25, 0.25], [0.75, 0.75]]), np.array([0.12, 0.12])
    best = best_configuration(
        NONE, 4, rng=np.random.default_rng(1), starts=4, obstacles=(centres, radii)
    )
    d = np.linalg.norm(best.positions[:, None] - centres[None], axis=2)
    assert np.all(d >= radii - 1e-9)
    assert best.cost > 1 / 24  # two quadrant centroids are inside the discs


def test_bad_arguments() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="rng"):
        best_configuration(NONE, 2, rng=0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="n_free"):
        best_configuration(NONE, -1, rng=rng)
    with pytest.raises(ValueError, match="init"):
        best_configuration(NONE, 2, rng=rng, init=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="no vehicle"):
        best_configuration(NONE, 0, rng=rng)
