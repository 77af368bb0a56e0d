"""Configuration of the help protocol machine (seed Section IV and VI.A.2)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["ProtocolConfig"]


class ProtocolConfig(BaseModel):
    """Which protocol variant a vehicle runs and how long each wait lasts (seconds).

    Parameters
    ----------
    variant
        ``"paper"``: the seed's Figure 2 as written (no episode ids in decisions).
        ``"hardened"``: episode ids, Confirm before moving, releases of late peers.
    response_timeout
        Requester ``WaitingResponse``: collect Responses this long, then offer.
    reply_timeout
        Requester ``WaitingReply``: wait this long for Accept/Decline of one Offer.
    offer_timeout
        Helper ``WaitingOffer``: wait this long for an Offer after responding.
    confirm_timeout
        Helper ``WaitingConfirm`` (``hardened`` only): wait this long for Confirm.
        It spans two legs (Accept out, Confirm back), like ``reply_timeout`` spans
        Offer and Accept; below the round-trip latency the hardened variant
        rarely helps (it never double-assigns).
    waypoint_timeout
        Helper ``MovingToWaypoint``: the seed's fixed waiting period (10 s, VI.A.2).
    exit_on_waypoint
        Leave ``MovingToWaypoint`` on ``WaypointReached`` (the seed's proposed fix).
    rerequest_delay
        Requester back in ``Waiting`` while still faulty re-broadcasts after this.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    variant: Literal["paper", "hardened"] = "paper"
    response_timeout: float = Field(1.0, gt=0.0, allow_inf_nan=False)
    reply_timeout: float = Field(1.0, gt=0.0, allow_inf_nan=False)
    offer_timeout: float = Field(2.0, gt=0.0, allow_inf_nan=False)
    confirm_timeout: float = Field(2.0, gt=0.0, allow_inf_nan=False)
    waypoint_timeout: float = Field(10.0, gt=0.0, allow_inf_nan=False)
    exit_on_waypoint: bool = False
    rerequest_delay: float = Field(2.0, gt=0.0, allow_inf_nan=False)

    def timer_delay(self, name: str) -> float:
        """Delay of timer ``name`` (``response``, ``reply``, ``offer`` ... ``rerequest``)."""
        delays = {
            "response": self.response_timeout,
            "reply": self.reply_timeout,
            "offer": self.offer_timeout,
            "confirm": self.confirm_timeout,
            "waypoint": self.waypoint_timeout,
            "rerequest": self.rerequest_delay,
        }
        try:
            return delays[name]
        except KeyError:
            raise ValueError(f"timer name must be one of {sorted(delays)}, got {name!r}") from None
