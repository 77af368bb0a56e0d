"""The quadrature behind the densities' cell moments (desim.quadrature; docs/reading.md 3.1)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import ndtr
from scipy.stats import norm

from desim import quadrature as Q
from desim.polygon import next_index

SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def test_dphi_equals_the_cdf_difference_and_keeps_the_far_tail():
    rng = np.random.default_rng(0)
    t1 = rng.uniform(-3, 3, 50)
    t2 = t1 + rng.uniform(0, 2, 50)
    assert np.allclose(Q.dphi(t1, t2), ndtr(t2) - ndtr(t1), rtol=1e-12, atol=1e-15)
    # Far right tail: the naive difference is 0.0 (both CDFs round to 1), dphi is not.
    t1, t2 = np.array([9.0, 12.0]), np.array([10.0, 13.0])
    assert np.all(ndtr(t2) - ndtr(t1) == 0.0)
    exact = norm.sf(t1) - norm.sf(t2)
    assert np.allclose(Q.dphi(t1, t2), exact, rtol=1e-12)


@pytest.mark.parametrize("m", [1, 2, 5])
def test_subdivided_rule_is_a_positive_rule_summing_to_one(m):
    nodes, weights = Q.subdivided_rule(m)
    assert np.all(weights > 0) and weights.sum() == pytest.approx(1.0, abs=1e-14)
    assert np.allclose(nodes.sum(axis=1), 1.0) and np.all(nodes >= 0)


@pytest.mark.parametrize(("a", "b"), [(0, 0), (3, 2), (5, 4), (9, 0)])
def test_fan_rule_integrates_polynomials_up_to_degree_nine_exactly(a, b):
    def fn(q: np.ndarray) -> np.ndarray:
        return q[..., 0] ** a * q[..., 1] ** b

    about = np.zeros((1, 2))
    mass, first, _ = Q.fan_quadrature(fn, SQUARE, np.array([0]), about, 1)
    # ∫_[0,1]² x^a y^b = 1 / ((a + 1)(b + 1)); the first moment about 0 raises x's degree.
    assert mass[0] == pytest.approx(1.0 / ((a + 1) * (b + 1)), rel=1e-13)
    if a + b <= 8:
        assert first[0, 0] == pytest.approx(1.0 / ((a + 2) * (b + 1)), rel=1e-13)


def test_whitened_moments_of_a_huge_square_are_those_of_the_standard_normal():
    big = SQUARE * 80.0 - 40.0  # ±40 sigma: the whole mass, mean 0, covariance I
    mass, first, second = Q.whitened_moments(big, np.array([0]), next_index(np.array([0]), 4))
    assert mass[0] == pytest.approx(1.0, rel=1e-12)
    assert np.allclose(first[0], 0.0, atol=1e-12)
    assert np.allclose(second[0], [1.0, 0.0, 1.0], rtol=1e-12, atol=1e-12)  # sxx, sxy, syy


def test_whitened_mass_of_a_half_plane_square_is_the_normal_cdf():
    # [0, 40] x [-40, 40]: half the mass; [1, 40] x [-40, 40]: the tail beyond 1.
    for lo, want in [(0.0, 0.5), (1.0, norm.sf(1.0)), (6.0, norm.sf(6.0))]:
        poly = np.array([[lo, -40.0], [40.0, -40.0], [40.0, 40.0], [lo, 40.0]])
        mass, _, _ = Q.whitened_moments(poly, np.array([0]), next_index(np.array([0]), 4))
        assert mass[0] == pytest.approx(want, rel=1e-11)
