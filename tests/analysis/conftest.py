"""Shared fixtures: a small dataset of real simulated runs (tests may import scenarios)."""

from __future__ import annotations

from pathlib import Path

import pytest

from desim import simulate
from scenarios.dataset import write_shard
from scenarios.loader import load_dict, read_source


def random_scenario(seed: int, noise: float, duration: float = 12.0, count: int = 4):
    """The built-in `random` scenario, shortened, with vehicle 0 stuck from t = 0."""
    data, _ = read_source("random")
    data["seed"] = seed
    data["fleet"]["count"] = count
    data["timing"] = {"duration": duration}
    data["sensing"] = {"noise_sigma": noise}
    data["detector"] = {"period": 0.2, "window": 10}
    data["faults"] = [{"vehicle": 0, "kind": "stuck", "start": 0.0}]
    return load_dict(data)


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory) -> Path:
    """Four runs: two seeds x two noise levels, written shard by shard as a sweep does."""
    out = tmp_path_factory.mktemp("dataset")
    rid = 0
    for noise in (0.0, 0.02):
        for seed in (0, 1):
            result = simulate(random_scenario(seed, noise), run_id=rid)
            write_shard(out, f"run-{rid:06d}", result.shard())
            rid += 1
    return out
