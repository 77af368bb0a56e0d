"""analysis.intervals: the bootstrap is seeded and covers, exact intervals' closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analysis.intervals import binomial_ci, bootstrap_ci, poisson_ci


def test_bootstrap_is_seeded_and_covers_the_truth() -> None:
    x = np.random.default_rng(7).standard_normal(400)
    med = lambda a: np.median(a, axis=1)  # noqa: E731
    r1 = bootstrap_ci(x, med, np.random.default_rng(3), n_resamples=500)
    r2 = bootstrap_ci(x, med, np.random.default_rng(3), n_resamples=500)
    assert r1 == r2
    est, lo, hi = r1
    assert lo < est < hi
    assert 0.1 < hi - lo < 0.45  # asymptotically 2 * 1.96 * 1.2533 / sqrt(400) = 0.25
    # Coverage of the true median 0 over 200 independent samples of 60: nominal 95%.
    gen = np.random.default_rng(11)
    hits = 0
    for _ in range(200):
        _, lo, hi = bootstrap_ci(gen.standard_normal(60), med, gen, n_resamples=300)
        hits += lo <= 0.0 <= hi
    assert 0.88 <= hits / 200 <= 0.995
    assert bootstrap_ci(np.array([]), med, np.random.default_rng(0))[0] != 0.0  # NaN
    with pytest.raises(ValueError, match="rng"):
        bootstrap_ci(x, med, 3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="confidence"):
        bootstrap_ci(x, med, np.random.default_rng(0), confidence=1.5)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0, 100, allow_nan=False), min_size=1, max_size=30), st.integers(0, 9))
def test_bootstrap_interval_brackets_a_quantile(values: list[float], seed: int) -> None:
    est, lo, hi = bootstrap_ci(
        np.array(values), lambda a: np.quantile(a, 0.9, axis=1), np.random.default_rng(seed),
        n_resamples=200,
    )  # fmt: skip
    assert min(values) <= lo <= hi <= max(values)
    assert est == pytest.approx(np.quantile(values, 0.9))


def test_exact_intervals_closed_forms_and_empty_cases() -> None:
    """Garwood: 0 events over exposure 2 give [0, -ln(0.025) / 2]; Clopper-Pearson: k = n
    = 3 gives [0.025 ** (1 / 3), 1] and k = 0 gives [0, 1 - 0.025 ** (1 / 3)]."""
    lo, hi = poisson_ci(0, 2.0, 0.95)
    assert lo == 0.0 and hi == pytest.approx(-math.log(0.025) / 2.0, rel=1e-9)
    lo, hi = poisson_ci(5, 1.0, 0.95)
    assert 0.0 < lo < 5.0 < hi
    assert all(math.isnan(v) for v in poisson_ci(3, 0.0, 0.95))
    lo, hi = binomial_ci(3, 3, 0.95)
    assert hi == 1.0 and lo == pytest.approx(0.025 ** (1 / 3), rel=1e-9)
    lo, hi = binomial_ci(0, 3, 0.95)
    assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / 3), rel=1e-9)
    assert all(math.isnan(v) for v in binomial_ci(0, 0, 0.95))


def test_order_statistic_quantile_interval_covers_and_is_narrow() -> None:
    from analysis.intervals import quantile_ci

    rng = np.random.default_rng(0)
    hits = 0
    for _ in range(200):
        x = rng.normal(size=2000)
        est, lo, hi = quantile_ci(x, 0.5, 0.95)
        assert lo <= est <= hi and hi - lo < 0.2
        hits += lo <= 0.0 <= hi
    assert 180 <= hits <= 200  # about 95% coverage
    assert quantile_ci(np.array([3.0]), 0.5, 0.95) == (3.0, 3.0, 3.0)
    assert all(np.isnan(quantile_ci(np.zeros(0), 0.5, 0.95)))
