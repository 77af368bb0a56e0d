"""Round-trip estimates for the adaptive timeouts of ``ProtocolConfig.adaptive`` (RFC 6298).

The seed adds its waiting periods "to avoid deadlocks should a message be lost" and sets
them by hand (Section IV; VI.A.2 notes the choice depends on the vehicles).  A timeout
shorter than the round trip makes the ``hardened`` and ``robust`` variants give up on
helpers that would have come; a much longer one only slows a failed episode down.  So
the driver measures, per peer, the time from a message to its answer (a Request to each
Response, an Offer to its Accept or Decline, an Accept to its Confirm) and keeps TCP's
smoothed estimate: ``SRTT``, ``RTTVAR`` with gains 1/8 and 1/4, and a timeout of
``SRTT + 4 RTTVAR`` bounded to ``[rto_min, rto_max]``.  Samples of a message that was sent
more than once are not taken (Karn's rule: the answer may be to either copy).

Pure: no clock, no SimPy; the driver passes the times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["RttEstimator"]

ALPHA = 1 / 8
BETA = 1 / 4
K = 4


@dataclass
class _Est:
    srtt: float
    rttvar: float

    def add(self, sample: float) -> None:
        self.rttvar = (1 - BETA) * self.rttvar + BETA * abs(self.srtt - sample)
        self.srtt = (1 - ALPHA) * self.srtt + ALPHA * sample

    def rto(self) -> float:
        return self.srtt + K * self.rttvar


class RttEstimator:
    """Per-peer and fleet-wide round-trip estimates of one vehicle.

    Parameters
    ----------
    rto_min, rto_max
        Bounds of every timeout returned (seconds), ``0 < rto_min <= rto_max``.
    """

    def __init__(self, rto_min: float, rto_max: float) -> None:
        if not (0 < rto_min <= rto_max and math.isfinite(rto_max)):
            raise ValueError(
                f"need 0 < rto_min <= rto_max < inf, got rto_min={rto_min!r}, rto_max={rto_max!r}"
            )
        self.rto_min, self.rto_max = float(rto_min), float(rto_max)
        self._peers: dict[int, _Est] = {}
        self._all: _Est | None = None
        self.samples = 0

    def add(self, peer: int, rtt: float) -> None:
        """One round-trip sample (seconds) to ``peer``."""
        if not (math.isfinite(rtt) and rtt >= 0):
            raise ValueError(f"rtt must be a finite time >= 0, got {rtt!r}")
        self.samples += 1
        for key in (peer, None):
            est = self._peers.get(key) if key is not None else self._all
            if est is None:
                est = _Est(rtt, rtt / 2)  # RFC 6298, 2.2: the first measurement
                if key is None:
                    self._all = est
                else:
                    self._peers[key] = est
            else:
                est.add(rtt)

    def rto(self, peer: int | None, default: float) -> float:
        """Timeout for an answer from ``peer`` (``None``: from anyone), bounded.

        Without a sample of that peer the fleet-wide estimate is used; without any
        sample, ``default`` (the configured fixed timeout), unbounded.
        """
        est = self._peers.get(peer) if peer is not None else None
        if est is None:
            est = self._all
        if est is None:
            return default
        return min(self.rto_max, max(self.rto_min, est.rto()))
