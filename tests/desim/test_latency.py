"""desim.latency: each delay law's transform, its moments, and the non-negativity rule."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from desim.latency import LatencyConfig, latency_sampler, sample_latency


@pytest.mark.parametrize(
    ("cfg", "lo", "hi", "mean"),
    [
        (LatencyConfig(kind="constant_jitter", base=0.1, jitter=0.02), 0.08, 0.12, 0.1),
        (LatencyConfig(kind="uniform", base=0.05, jitter=1.0), 0.05, 1.05, 0.55),
        (LatencyConfig(kind="exponential", base=0.005, mean=0.2), 0.005, np.inf, 0.205),
    ],
)
def test_each_law_has_its_support_and_mean(cfg, lo, hi, mean):
    x = sample_latency(cfg, np.random.default_rng(1), 200_000)
    assert x.min() >= lo and x.max() <= hi
    assert abs(x.mean() - mean) < 0.01 * max(mean, 0.1)


def test_the_lognormal_mean_parameter_is_the_median_above_the_shift():
    cfg = LatencyConfig(kind="lognormal", base=0.01, mean=0.2, sigma=1.0)
    x = sample_latency(cfg, np.random.default_rng(2), 200_000)
    assert x.min() > 0.01 and abs(np.median(x) - 0.21) < 0.005


def test_the_scalar_sampler_is_the_transform_the_batch_uses():
    for cfg in (LatencyConfig(), LatencyConfig(kind="exponential", mean=0.3),
                LatencyConfig(kind="lognormal", mean=0.2, sigma=0.7)):  # fmt: skip
        f = latency_sampler(cfg)
        assert f(0.0, 0.0) >= 0 and f(0.999999, 3.0) >= f(0.0, -3.0)
    f = latency_sampler(LatencyConfig(kind="constant_jitter", base=0.1, jitter=0.02))
    assert f(0.0, 0.0) == pytest.approx(0.08) and f(0.5, 0.0) == pytest.approx(0.1)


def test_a_jitter_wider_than_the_base_is_refused_naming_both():
    with pytest.raises(ValidationError, match=r"jitter <= base.*jitter=0\.2 > base=0\.1"):
        LatencyConfig(kind="constant_jitter", base=0.1, jitter=0.2)
    with pytest.raises(ValidationError):
        LatencyConfig(kind="exponential", mean=0.0)
    with pytest.raises(ValidationError):
        LatencyConfig(kind="uniform", base=float("inf"))
