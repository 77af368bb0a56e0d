"""The channel's configuration (desim.network): validation, fate names, vehicle ids."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from desim.network import (
    FATES,
    FINAL_FATES,
    GilbertElliott,
    LatencyConfig,
    LinkOverride,
    NetworkConfig,
    Partition,
    RadioOutage,
    max_vehicle,
)

# -- configuration -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "build",
    [
        lambda: NetworkConfig(loss=1.0),
        lambda: NetworkConfig(loss=-0.1),
        lambda: NetworkConfig(duplication=1.0),
        lambda: NetworkConfig(range=0.0),
        lambda: NetworkConfig(bogus=1),
        lambda: NetworkConfig(loss=float("nan")),
        lambda: LatencyConfig(kind="constant_jitter", base=0.001, jitter=0.002),
        lambda: LatencyConfig(kind="exponential", mean=0.0),
        lambda: LatencyConfig(kind="gamma"),
        lambda: Partition(start=2.0, end=1.0, groups=[[0]]),
        lambda: Partition(start=0.0, end=1.0, groups=[[0, 1], [1, 2]]),
        lambda: Partition(start=0.0, end=1.0, groups=[]),
        lambda: RadioOutage(vehicle=0, start=1.0, end=1.0),
        lambda: GilbertElliott(p_good_to_bad=0.1, p_bad_to_good=0.0),
        lambda: NetworkConfig(links=[LinkOverride(src=0, dst=1, latency=LatencyConfig())] * 2),
    ],
)
def test_bad_config_is_rejected(build):
    with pytest.raises(ValidationError):
        build()


def test_config_is_frozen():
    cfg = NetworkConfig()
    with pytest.raises(ValidationError):
        cfg.loss = 0.5  # type: ignore[misc]


def test_final_fates_are_the_fates_but_in_flight_sorted():
    assert set(FINAL_FATES) == set(FATES) - {"in_flight"}
    assert list(FINAL_FATES) == sorted(FINAL_FATES)


def test_max_vehicle_sees_links_partitions_and_outages():
    assert max_vehicle(NetworkConfig()) == -1
    lat = LatencyConfig()
    assert max_vehicle(NetworkConfig(links=[LinkOverride(src=2, dst=5, latency=lat)])) == 5
    part = Partition(start=0.0, end=1.0, groups=[[0, 7], [1]])
    assert max_vehicle(NetworkConfig(partitions=[part])) == 7
    out = RadioOutage(vehicle=9, start=0.0, end=1.0)
    assert max_vehicle(NetworkConfig(outages=[out], partitions=[part])) == 9
