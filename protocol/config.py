"""Configuration of the help protocol machine (seed Section IV and VI.A.2)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, model_validator

__all__ = ["ProtocolConfig"]


class ProtocolConfig(BaseModel):
    """Which protocol variant a vehicle runs and how long each wait lasts (seconds).

    Parameters
    ----------
    variant
        ``"paper"``: the seed's Figure 2 as written (no episode ids in decisions).
        ``"hardened"``: episode ids, Confirm before moving, releases of late peers.
        ``"robust"``: ``hardened`` plus a helper held until it releases its requester,
        requests that name the requester's own centroid, and round-trip timeouts
        (``docs/protocol.md``, "The robust variant").
    response_timeout
        Requester ``WaitingResponse``: collect Responses this long, then offer.
    reply_timeout
        Requester ``WaitingReply``: wait this long for Accept/Decline of one Offer.
    offer_timeout
        Helper ``WaitingOffer``: wait this long for an Offer after responding.
    confirm_timeout
        Helper ``WaitingConfirm`` (``hardened``, ``robust``): wait this long for Confirm.
        It spans two legs (Accept out, Confirm back), like ``reply_timeout`` spans
        Offer and Accept; below the round-trip latency the hardened variant
        rarely helps (it never double-assigns).
    waypoint_timeout
        Helper ``MovingToWaypoint``: the seed's fixed waiting period (10 s, VI.A.2).
    exit_on_waypoint
        Leave ``MovingToWaypoint`` on ``WaypointReached`` (the seed's proposed fix).
    rerequest_delay
        Requester back in ``Waiting`` while still faulty re-broadcasts after this.
    poll_interval
        ``robust``: a vehicle whose helper has not yet released it re-sends its Confirm
        this often (the helper answers with a release once it no longer heads there).
    adaptive_timeouts
        Set the response, reply, offer and confirm timers from the measured round trip
        to each peer (SRTT + 4 RTTVAR, :mod:`protocol.rtt`), the fixed values above being
        the initial guesses.  ``None``: on for ``robust``, off for the others.
    rto_min, rto_max
        Bounds of an adaptive timeout (seconds).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    variant: Literal["paper", "hardened", "robust"] = "paper"
    response_timeout: float = Field(1.0, gt=0.0, allow_inf_nan=False, strict=True)
    reply_timeout: float = Field(1.0, gt=0.0, allow_inf_nan=False, strict=True)
    offer_timeout: float = Field(2.0, gt=0.0, allow_inf_nan=False, strict=True)
    confirm_timeout: float = Field(2.0, gt=0.0, allow_inf_nan=False, strict=True)
    waypoint_timeout: float = Field(10.0, gt=0.0, allow_inf_nan=False, strict=True)
    exit_on_waypoint: StrictBool = False
    rerequest_delay: float = Field(2.0, gt=0.0, allow_inf_nan=False, strict=True)
    poll_interval: float = Field(2.0, gt=0.0, allow_inf_nan=False, strict=True)
    adaptive_timeouts: StrictBool | None = None
    rto_min: float = Field(0.05, gt=0.0, allow_inf_nan=False, strict=True)
    rto_max: float = Field(10.0, gt=0.0, allow_inf_nan=False, strict=True)

    @model_validator(mode="after")
    def _bounds(self) -> ProtocolConfig:
        if self.rto_max < self.rto_min:
            raise ValueError(f"rto_max={self.rto_max} must be >= rto_min={self.rto_min}")
        return self

    @property
    def adaptive(self) -> bool:
        """Whether the round-trip timeouts are on (``adaptive_timeouts``, variant default)."""
        if self.adaptive_timeouts is None:
            return self.variant == "robust"
        return self.adaptive_timeouts

    def timer_delay(self, name: str) -> float:
        """Delay of timer ``name`` (``response``, ``reply``, ``offer`` ... ``rerequest``)."""
        delays = {
            "response": self.response_timeout,
            "reply": self.reply_timeout,
            "offer": self.offer_timeout,
            "confirm": self.confirm_timeout,
            "waypoint": self.waypoint_timeout,
            "rerequest": self.rerequest_delay,
            "poll": self.poll_interval,
        }
        try:
            return delays[name]
        except KeyError:
            raise ValueError(f"timer name must be one of {sorted(delays)}, got {name!r}") from None
