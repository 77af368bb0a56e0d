"""Tests of desim.detector: the sign test and the per-vehicle detector (seed Section V)."""

from __future__ import annotations

import itertools
import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import betainc
from scipy.stats import binom

from desim.detector import (
    MAX_WINDOW,
    DetectorConfig,
    DetectorSample,
    SignTestDetector,
    count_decreases,
    sign_test_pvalue,
)


def exact_cdf(k: int, n: int) -> float:
    """Pr(K <= k), K ~ B(n, 1/2), by exact rational arithmetic (an independent oracle)."""
    return float(Fraction(sum(math.comb(n, i) for i in range(k + 1)), 2**n))


def first_k_with_p_at_least(alpha: float, n: int) -> int:
    return next(k for k in range(n + 1) if exact_cdf(k, n) >= alpha)


def feed(det: SignTestDetector, distances, period: float = 0.5) -> list[DetectorSample]:
    return [det.update(i * period, float(x)) for i, x in enumerate(distances)]


# ------------------------------------------------------------------ sign test


@pytest.mark.parametrize("n", [1, 2, 5, 10, 20, 37])
def test_pvalue_is_the_lower_binomial_tail(n):
    ks = np.arange(n + 1)
    p = sign_test_pvalue(ks, n)
    assert p.shape == (n + 1,)
    np.testing.assert_allclose(p, binom.cdf(ks, n, 0.5), rtol=1e-12)
    np.testing.assert_allclose(p, [exact_cdf(int(k), n) for k in ks], rtol=1e-12)
    np.testing.assert_allclose(p[:-1], betainc(n - ks[:-1], ks[:-1] + 1, 0.5), rtol=1e-12)
    assert p[-1] == 1.0
    assert sign_test_pvalue(0, n) == pytest.approx(2.0**-n, rel=1e-12)
    assert isinstance(sign_test_pvalue(int(n // 2), n), float)


def test_pvalue_is_low_for_few_decreases_the_seeds_printed_complement_is_not():
    # A stopped vehicle gives k = 0: our p is tiny; the seed's printed Pr(K > k) is ~1.
    assert sign_test_pvalue(0, 20) < 1e-5
    assert 1.0 - sign_test_pvalue(0, 20) > 0.99


@pytest.mark.parametrize(("k", "n"), [(-1, 5), (6, 5), (1.5, 5), (0, 0), (0, 2.0), (0, True)])
def test_pvalue_rejects_bad_arguments(k, n):
    with pytest.raises(ValueError, match=r"^(k|n) must"):
        sign_test_pvalue(k, n)


def test_count_decreases_with_and_without_deadband():
    d = [5.0, 4.0, 4.0, 3.95, 4.2, 3.0, 2.9]
    assert count_decreases(d) == 4  # 5>4, 4>3.95, 4.2>3.0, 3.0>2.9
    assert count_decreases(d, 0.08) == 3  # only drops of more than 0.08 (not 4 -> 3.95)
    assert count_decreases(d, 1.5) == 0
    assert count_decreases([1.0, 1.0, 1.0]) == 0  # ties are not decreases


@settings(max_examples=100, deadline=None)
@given(
    d=st.lists(st.floats(0, 10, allow_nan=False), min_size=2, max_size=30),
    delta=st.floats(0, 2, allow_nan=False),
)
def test_count_decreases_matches_a_loop(d, delta):
    expected = sum(1 for a, b in itertools.pairwise(d) if b < a - delta)
    assert count_decreases(d, delta) == expected


def test_count_decreases_rejects_bad_input():
    with pytest.raises(ValueError, match="d must"):
        count_decreases([1.0])
    with pytest.raises(ValueError, match="d must"):
        count_decreases([1.0, np.nan])
    with pytest.raises(ValueError, match="deadband"):
        count_decreases([1.0, 2.0], -0.1)


# ------------------------------------------------------------------ detector


def test_config_validation():
    for bad, field in (({"window": 0}, "window"), ({"alpha": 1.0}, "alpha"),
                       ({"alpha": 0.0}, "alpha"), ({"deadband": -1}, "deadband"),
                       ({"period": 0}, "period")):  # fmt: skip
        with pytest.raises(ValueError, match=field):
            DetectorConfig(**bad)
    with pytest.raises(ValueError, match="extra"):
        DetectorConfig(windw=3)
    with pytest.raises(ValueError, match="distance"):
        DetectorConfig(distance="manhattan")


def test_decreasing_distance_is_never_faulty():
    det = SignTestDetector(DetectorConfig())
    samples = feed(det, np.linspace(3.0, 0.5, 60))
    assert not any(s.faulty for s in samples)
    assert all(s.changed is None for s in samples)
    assert samples[-1].k == 20 and samples[-1].p_value == 1.0


def test_constant_distance_far_from_goal_is_faulty_exactly_when_the_window_fills():
    cfg = DetectorConfig()
    det = SignTestDetector(cfg)
    samples = feed(det, [2.0] * 40, cfg.period)
    n = cfg.window
    assert all(s.k is None and s.p_value is None and not s.faulty for s in samples[:n])
    first = samples[n]  # the (N + 1)-th sample, N sampling periods after the first
    assert first.t == pytest.approx(n * cfg.period)
    assert first.faulty and first.changed == "fault_detected"
    assert first.k == 0 and first.p_value == pytest.approx(2.0**-n)
    assert all(s.faulty and s.changed is None for s in samples[n + 1 :])
    assert det.faulty


def test_constant_distance_below_threshold_is_not_faulty():
    cfg = DetectorConfig(threshold=0.05)
    det = SignTestDetector(cfg)
    samples = feed(det, [0.04] * 40)
    assert samples[-1].p_value < cfg.alpha  # the test does fire ...
    assert not any(s.faulty for s in samples)  # ... but a vehicle at its goal is fine


def test_recovery_is_declared_after_motion_resumes():
    cfg = DetectorConfig()
    det = SignTestDetector(cfg)
    stuck = [2.0] * 30
    moving = list(2.0 - 0.02 * np.arange(1, 31))
    samples = feed(det, stuck + moving)
    changes = [(i, s.changed) for i, s in enumerate(samples) if s.changed]
    # recovery needs k* decreases in the window, k* = smallest k with Pr(K <= k) >= α
    k_star = first_k_with_p_at_least(cfg.alpha, cfg.window)
    assert changes == [(cfg.window, "fault_detected"), (29 + k_star, "recovery_detected")]
    assert not samples[-1].faulty


def test_fault_then_reset_clears_window_and_decision():
    det = SignTestDetector(DetectorConfig(window=5))
    feed(det, [1.0] * 6)
    assert det.faulty
    det.reset()
    assert not det.faulty
    s = det.update(10.0, 1.0)
    assert s.k is None and not s.faulty and s.changed is None


def test_small_window_can_never_declare_a_fault():
    # p >= 2^-N; with N = 4, 2^-4 = 0.0625 > α = 0.05
    det = SignTestDetector(DetectorConfig(window=4))
    assert det.min_p_value == pytest.approx(0.0625)
    assert not any(s.faulty for s in feed(det, [3.0] * 30))
    assert any(s.faulty for s in feed(SignTestDetector(DetectorConfig(window=5)), [3.0] * 30))


@settings(max_examples=60, deadline=None)
@given(
    d=st.lists(st.floats(0, 5, allow_nan=False), min_size=1, max_size=60),
    n=st.integers(1, 8),
    delta=st.sampled_from([0.0, 0.1, 1.0]),
)
def test_incremental_count_matches_count_decreases_on_the_last_window(d, n, delta):
    det = SignTestDetector(DetectorConfig(window=n, deadband=delta))
    for i, s in enumerate(feed(det, d)):
        if i < n:
            assert s.k is None
        else:
            window = d[i - n : i + 1]
            assert s.k == count_decreases(window, delta)
            assert s.p_value == pytest.approx(exact_cdf(s.k, n), rel=1e-12)


def test_update_rejects_bad_samples():
    det = SignTestDetector(DetectorConfig())
    det.update(1.0, 1.0)
    with pytest.raises(ValueError, match="non-decreasing"):
        det.update(0.5, 1.0)
    det.update(1.0, 0.9)  # the same instant again is allowed (non-decreasing)
    for bad in (float("nan"), -1.0, float("inf")):
        with pytest.raises(ValueError, match=f"distance must be finite and >= 0, got {bad!r}"):
            det.update(2.0, bad)
    for bad in (float("nan"), float("inf"), float("-inf")):
        with pytest.raises(ValueError, match=f"t must be finite, got {bad!r}"):
            SignTestDetector(DetectorConfig()).update(bad, 1.0)
    with pytest.raises(ValueError, match="config"):
        SignTestDetector({"window": 3})


# ------------------------------------------------------------------ measurement noise


def _eulerian_lower_tail(n_samples: int, k: int) -> float:
    """Pr(#descents <= k) for n i.i.d. continuous samples (Eulerian numbers A(n, j)/n!)."""
    row = [1]
    for m in range(2, n_samples + 1):
        row = [
            (j + 1) * (row[j] if j < len(row) else 0) + (m - j) * (row[j - 1] if j >= 1 else 0)
            for j in range(m)
        ]
    return float(Fraction(sum(row[: k + 1]), math.factorial(n_samples)))


def _window_fault_rate(cfg: DetectorConfig, windows: int, make, rng) -> float:
    """Fraction of independent windows (fresh detector each) that end faulty."""
    hits = 0
    for _ in range(windows):
        det = SignTestDetector(cfg)
        s = feed(det, make(rng, cfg.window + 1))[-1]
        hits += s.faulty
    return hits / windows


def test_noise_on_a_stopped_vehicle_at_zero_deadband_almost_never_fires():
    """A stopped vehicle far from its goal with i.i.d. position noise, δ = 0.

    One might expect detection "at about rate α" per window.  It is far rarer: the
    decrease indicators of consecutive differences of i.i.d. samples are dependent (the
    count is the number of descents of a random permutation, an Eulerian law with
    variance (N + 2)/12 instead of N/4), so k rarely falls to the binomial critical value.
    """
    cfg = DetectorConfig()  # N = 20, α = 0.05, δ = 0
    sigma = 0.01
    rng = np.random.default_rng(2024)
    rate = _window_fault_rate(cfg, 3000, lambda g, m: 1.0 + sigma * g.standard_normal(m), rng)
    k_crit = first_k_with_p_at_least(cfg.alpha, cfg.window) - 1  # largest k with p < α
    binomial_size = exact_cdf(k_crit, cfg.window)  # what the sign test promises: ~0.021
    eulerian = _eulerian_lower_tail(cfg.window + 1, k_crit)  # what really happens: ~2.5e-4
    assert binomial_size == pytest.approx(0.0207, abs=1e-4) and eulerian < 1e-3
    assert rate < 0.004  # ≈ eulerian; a binomial rate of 0.021 would give ~62 of 3000
    assert rate < binomial_size / 4


def test_a_deadband_of_a_few_sigma_detects_the_stopped_vehicle_and_spares_a_moving_one():
    sigma = 0.01
    cfg = DetectorConfig(deadband=3 * sigma)
    rng = np.random.default_rng(7)
    stopped = _window_fault_rate(cfg, 400, lambda g, m: 1.0 + sigma * g.standard_normal(m), rng)
    assert stopped > 0.95
    # a healthy vehicle closing 10 σ per period still counts (almost) every decrease
    moving = _window_fault_rate(
        cfg,
        400,
        lambda g, m: 3.0 - 10 * sigma * np.arange(m) + sigma * g.standard_normal(m),
        rng,
    )
    assert moving == 0.0
    # ... but one closing only 2 σ per period is flagged: δ must stay below the speed
    slow = _window_fault_rate(
        cfg,
        400,
        lambda g, m: 3.0 - 2 * sigma * np.arange(m) + sigma * g.standard_normal(m),
        rng,
    )
    assert slow > 0.5


# ------------------------------------------------------------------ boundaries


def test_defaults_are_the_seeds() -> None:
    # Section V's test with the values DetectorConfig documents as Section VI's: N = 20
    # pairs, α = 0.05, no dead-band, threshold 0.05, a sample every 0.5 s, path length.
    cfg = DetectorConfig()
    assert (cfg.window, cfg.alpha, cfg.deadband, cfg.threshold, cfg.period, cfg.distance) == (
        20,
        0.05,
        0.0,
        0.05,
        0.5,
        "path",
    )


def test_the_largest_window_is_accepted_and_one_more_refused() -> None:
    assert DetectorConfig(window=MAX_WINDOW).window == MAX_WINDOW == 10_000
    with pytest.raises(ValueError, match="window"):
        DetectorConfig(window=MAX_WINDOW + 1)


@pytest.mark.parametrize(
    ("field", "value"),
    [("window", "20"), ("window", 20.0), ("window", True), ("alpha", "0.05"), ("alpha", True),
     ("deadband", "0"), ("deadband", float("inf")), ("deadband", float("nan")),
     ("threshold", "0.05"), ("threshold", float("inf")), ("period", "0.5"),
     ("period", float("inf")), ("period", float("nan"))],
)  # fmt: skip
def test_config_takes_no_coerced_or_infinite_values(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        DetectorConfig(**{field: value})


def test_explicit_in_range_values_are_accepted() -> None:
    cfg = DetectorConfig(window=1, alpha=0.5, deadband=0.01, threshold=0.0, period=0.1)
    assert (cfg.window, cfg.alpha, cfg.deadband, cfg.threshold, cfg.period) == (
        1,
        0.5,
        0.01,
        0.0,
        0.1,
    )
    with pytest.raises(ValueError, match="frozen"):
        cfg.alpha = 0.1  # type: ignore[misc]


def test_samples_are_frozen_and_hold_floats() -> None:
    s = SignTestDetector(DetectorConfig()).update(1, 2)  # ints in, floats out
    assert type(s.t) is float and type(s.distance) is float
    with pytest.raises(AttributeError):
        s.faulty = True  # type: ignore[misc]


def test_p_equal_to_alpha_is_not_a_fault() -> None:
    # N = 5: a window without a single decrease has p = 2^-5; the test is p < α.
    n = 5
    at = SignTestDetector(DetectorConfig(window=n, alpha=2.0**-n, threshold=0.0))
    assert not any(s.faulty for s in feed(at, [1.0] * (n + 3)))
    above = SignTestDetector(DetectorConfig(window=n, alpha=2.0**-n * 1.0001, threshold=0.0))
    assert feed(above, [1.0] * (n + 1))[-1].faulty


def test_a_distance_equal_to_the_threshold_is_not_a_fault() -> None:
    n = 5
    cfg = DetectorConfig(window=n, threshold=0.25)
    assert not any(s.faulty for s in feed(SignTestDetector(cfg), [0.25] * (n + 3)))
    assert feed(SignTestDetector(cfg), [0.2500001] * (n + 1))[-1].faulty
