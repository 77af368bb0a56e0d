"""The fixed plan of a sweep (scenarios.plan): determinism, grid order, factor streams,
chunk sizing."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from desim.scenario import Scenario
from scenarios.dataset import encode_table
from scenarios.loader import load
from scenarios.plan import CHUNK_TARGET_S, auto_chunk_size, estimate_run_seconds, make_plan
from scenarios.sweep import LogUniformFactor, SweepError, UniformFactor, load_spec

from .helpers import SPEC, TINY


def test_same_spec_gives_identical_plan_bytes() -> None:
    a, b = make_plan(load_spec(SPEC)[0]), make_plan(load_spec(SPEC)[0])
    assert encode_table(a.frame()) == encode_table(b.frame())
    assert a.digest() == b.digest()
    c = make_plan(load_spec({**SPEC, "seed": 43})[0])
    assert c.digest() != a.digest()
    assert not a.frame()["params"].equals(c.frame()["params"])


def test_grid_times_replications_counts_and_order() -> None:
    spec, _ = load_spec(
        {
            "base": "random",
            "set": TINY,
            "seed": 1,
            "replications": 4,
            "factors": {"network.loss": [0.0, 0.1, 0.2], "fleet.max_speed": [0.05, 0.1]},
        }
    )
    plan = make_plan(spec)
    df = plan.frame()
    assert len(df) == 3 * 2 * 4
    params = [json.loads(p) for p in df["params"]]
    combos = list(itertools.product([0.0, 0.1, 0.2], [0.05, 0.1]))
    for row, p in zip(df.itertuples(), params, strict=True):
        # Grid factors cross in the order written; run_id = point * replications + replicate.
        assert row.run_id == row.point * 4 + row.replicate
        assert (p["network.loss"], p["fleet.max_speed"]) == combos[row.point]
    counts = pd.Series([(p["network.loss"], p["fleet.max_speed"]) for p in params]).value_counts()
    assert set(counts) == {4}
    assert sorted(df["chunk"].unique()) == list(range(plan.n_chunks))
    assert (np.diff(df["chunk"]) >= 0).all()  # contiguous run ids per chunk


def test_random_factors_reproducible_bounded_and_independent() -> None:
    base = {"base": "random", "set": TINY, "seed": 9, "replications": 300}
    f_a = {"dist": "log-uniform", "low": 0.001, "high": 0.1}
    f_b = {"dist": "choice", "values": ["paper", "hardened"], "weights": [3, 1]}
    one = make_plan(load_spec({**base, "factors": {"detector.deadband": f_a}})[0])
    two = make_plan(
        load_spec({**base, "factors": {"detector.deadband": f_a, "protocol.variant": f_b}})[0]
    )
    a1 = np.array([json.loads(r.params)["detector.deadband"] for r in one.runs])
    a2 = np.array([json.loads(r.params)["detector.deadband"] for r in two.runs])
    # Each factor has its own stream: adding a factor does not move another's draws.
    assert np.array_equal(a1, a2)
    assert np.all((a1 >= 0.001) & (a1 < 0.1))
    # Log-uniform: the median is near the geometric mean (0.01), not the midpoint (0.05).
    assert 0.006 < np.median(a1) < 0.016
    variants = pd.Series([json.loads(r.params)["protocol.variant"] for r in two.runs])
    assert set(variants) == {"paper", "hardened"}
    assert 0.65 < (variants == "paper").mean() < 0.85  # weights 3:1
    again = make_plan(load_spec({**base, "factors": {"detector.deadband": f_a}})[0])
    assert [r.params for r in again.runs] == [r.params for r in one.runs]


@settings(max_examples=50, deadline=None)
@given(
    seed=st.integers(0, 2**63),
    low=st.floats(-5, 5, allow_nan=False),
    width=st.floats(1e-3, 5, allow_nan=False),
)
def test_uniform_and_log_uniform_draws_within_bounds(seed: int, low: float, width: float) -> None:
    u = UniformFactor(dist="uniform", low=low, high=low + width)
    g = LogUniformFactor(dist="log-uniform", low=width, high=2 * width + 1)
    for dist in (u, g):
        draws = [dist.draw(np.random.default_rng([seed, k])) for k in range(5)]
        assert all(dist.low <= d <= dist.high for d in draws)
        assert draws == [dist.draw(np.random.default_rng([seed, k])) for k in range(5)]


@pytest.mark.parametrize("planned", [1, 15, 16, 17, 1000, 100_000])
@pytest.mark.parametrize("run_s", [1e-4, 0.5, 3.0, 60.0])
def test_chunks_hold_about_the_target_work_and_are_at_least_sixteen(planned, run_s):
    size = auto_chunk_size(planned, run_s)
    assert 1 <= size <= planned
    # Never more than 1/16 of the runs in one chunk (balance and resume granularity) ...
    assert size <= -(-planned // 16)
    if size < -(-planned // 16):  # ... and below that cap, about CHUNK_TARGET_S of work
        assert size * run_s >= CHUNK_TARGET_S or size == 1
        assert (size - 1) * run_s < CHUNK_TARGET_S


def test_run_cost_estimate_scales_with_fleet_duration_period_and_baseline():
    sc: Scenario = load("random", ["fleet.count=4", "timing.duration=10"])
    one = estimate_run_seconds(sc, baseline=False)
    assert estimate_run_seconds(
        load("random", ["fleet.count=8", "timing.duration=10"]), False
    ) == pytest.approx(2 * one)
    assert estimate_run_seconds(
        load("random", ["fleet.count=4", "timing.duration=20"]), False
    ) == pytest.approx(2 * one)
    assert estimate_run_seconds(sc, baseline=True) == pytest.approx((2 if sc.help else 1) * one)


def test_a_plan_too_large_is_refused_before_any_draw() -> None:
    """make_plan checks the size again (a spec copied without validation, as the runner
    copies one with --set overrides) before resolving the base or drawing a factor."""
    import signal

    spec, _ = load_spec({**SPEC, "replications": 2})
    huge = spec.model_copy(update={"replications": 10_000_000})  # not validated

    def stop(signum: int, frame: object) -> None:
        raise TimeoutError("make_plan started planning 2 x 10^7 runs")

    old = signal.signal(signal.SIGALRM, stop)
    signal.alarm(5)  # before: minutes of planning and gigabytes of memory
    try:
        with pytest.raises(SweepError, match=r"2 grid points x replications=10000000 = "
                                             r"20000000 runs exceed MAX_PLANNED_RUNS"):  # fmt: skip
            make_plan(huge)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
