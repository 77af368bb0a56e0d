"""Round-trip estimates (RFC 6298) for the adaptive timeouts."""

from __future__ import annotations

import math

import pytest

from protocol.config import ProtocolConfig
from protocol.rtt import RttEstimator


def test_first_sample_then_smoothing_as_rfc_6298():
    est = RttEstimator(0.01, 10.0)
    assert est.rto(3, default=1.5) == 1.5  # nothing measured: the configured value
    est.add(3, 0.2)
    # first: SRTT = R, RTTVAR = R / 2, RTO = SRTT + 4 RTTVAR
    assert est.rto(3, 1.5) == pytest.approx(0.2 + 4 * 0.1)
    est.add(3, 0.4)
    rttvar = 0.75 * 0.1 + 0.25 * abs(0.2 - 0.4)
    srtt = 0.875 * 0.2 + 0.125 * 0.4
    assert est.rto(3, 1.5) == pytest.approx(srtt + 4 * rttvar)


def test_unknown_peer_uses_the_fleet_estimate_and_bounds_apply():
    est = RttEstimator(0.5, 0.9)
    est.add(1, 0.01)
    assert est.rto(1, 9.0) == 0.5  # bounded below
    assert est.rto(7, 9.0) == 0.5  # no sample of 7: the fleet's estimate
    assert est.rto(None, 9.0) == 0.5
    for _ in range(5):
        est.add(2, 5.0)
    assert est.rto(2, 0.1) == 0.9  # bounded above
    assert est.samples == 6


def test_bad_input():
    with pytest.raises(ValueError, match="rto_min"):
        RttEstimator(0.0, 1.0)
    with pytest.raises(ValueError, match="rto_min"):
        RttEstimator(2.0, 1.0)
    est = RttEstimator(0.1, 1.0)
    with pytest.raises(ValueError, match="rtt must be a finite time"):
        est.add(1, math.nan)
    with pytest.raises(ValueError, match="rtt must be a finite time"):
        est.add(1, -0.1)
    with pytest.raises(ValueError, match="rto_max"):
        ProtocolConfig(rto_min=2.0, rto_max=1.0)


def test_adaptive_is_the_robust_default_only():
    assert ProtocolConfig(variant="robust").adaptive
    assert not ProtocolConfig(variant="hardened").adaptive
    assert ProtocolConfig(variant="hardened", adaptive_timeouts=True).adaptive
    assert not ProtocolConfig(variant="robust", adaptive_timeouts=False).adaptive
