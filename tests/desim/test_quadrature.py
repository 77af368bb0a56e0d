"""The triangle rule behind the callable densities' cell moments (desim.quadrature;
docs/reading.md 3.1).  The Gaussian edge quadrature is tested in test_kernels.py."""

from __future__ import annotations

import numpy as np
import pytest

from desim import quadrature as Q

SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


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
