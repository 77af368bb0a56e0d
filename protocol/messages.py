"""Messages, driver events and machine actions of the help protocol (seed Section IV).

Everything here is an immutable value object (frozen, slotted dataclass), so a
machine state that holds messages stays hashable and the exhaustive checker can
store it.  Nothing here knows about SimPy or geometry: cost figures arrive inside
events (``Received.cost``) and decisions leave as actions (``Send``,
``SetWaypoint`` ...), which the driver carries out.

Messages (seed Section IV, bullet list; ``episode`` added by us):

- ``Request(j, p*)``        broadcast by the failed vehicle j.
- ``Response(i, j, J_ji)``  helper i answers with line 2 of eq. (5).
- ``Offer(j, i, J_ij)``     j offers p* to i with line 1 of eq. (5).
- ``Accept(i, j)``          i accepts j's offer.
- ``Decline(x, y)``         x declines y's Offer or Response (or releases y).
- ``Confirm(j, i)``         ``hardened`` and ``robust``: j confirms i's Accept; i heads for p*
                            only after this (not in the seed).

``episode`` is chosen by the requester (``vehicle * EPISODE_STRIDE + counter``,
unique across the fleet).  The ``paper`` variant only carries it for monitoring;
``hardened`` uses it in its guards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "EPISODE_STRIDE",
    "Accept",
    "Action",
    "CancelTimer",
    "ClearWaypoint",
    "Confirm",
    "Decline",
    "Event",
    "FaultDetected",
    "Message",
    "Note",
    "Offer",
    "Received",
    "RecoveryDetected",
    "Request",
    "Response",
    "Send",
    "SetWaypoint",
    "StartTimer",
    "TimerFired",
    "WaypointReached",
    "episode_label",
    "event_kind",
]

#: Episode ids are ``requester * EPISODE_STRIDE + counter``: unique per fleet, and
#: ordered per requester (``hardened`` relies on the order to spot stale messages).
EPISODE_STRIDE = 1_000_000


def episode_label(episode: int | None) -> str:
    """``e<requester>.<counter>``: an episode id as traces and details print it."""
    if episode is None:
        return "e-"
    owner, count = divmod(episode, EPISODE_STRIDE)
    return f"e{owner}.{count}"


def _check_vehicle(name: str, value: object) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise ValueError(f"{name} must be a vehicle id (int >= 0), got {value!r}")


def _check_episode(value: object) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise ValueError(f"episode must be an int >= 0, got {value!r}")


def _check_cost(name: str, value: object) -> None:
    if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite float, got {value!r}")


def _check_point(name: str, value: object) -> None:
    ok = (
        isinstance(value, tuple)
        and len(value) == 2
        and all(isinstance(c, int | float) and math.isfinite(c) for c in value)
    )
    if not ok:
        raise ValueError(f"{name} must be a tuple (x, y) of two finite floats, got {value!r}")


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True, slots=True)
class Request:
    """``Request(j, p*)``: j cannot reach ``p_star`` (the centroid of V_j(P, J)); broadcast.

    ``window`` (seconds, or ``None``) is how long j collects Responses.  The machines
    never read it: with adaptive timeouts the driver fills it in, so that a helper waits
    for the Offer as long as the requester actually collects, plus the Offer's way back
    (docs/protocol.md, "Timeouts").  The checker lets timers fire at any time, so the
    field does not change what it explores.
    """

    src: int
    p_star: tuple[float, float]
    episode: int
    window: float | None = None

    def __post_init__(self) -> None:
        _check_vehicle("Request.src", self.src)
        _check_point("Request.p_star", self.p_star)
        _check_episode(self.episode)
        if self.window is not None and not (
            isinstance(self.window, int | float) and math.isfinite(self.window) and self.window > 0
        ):
            raise ValueError(f"Request.window must be None or a time > 0, got {self.window!r}")


@dataclass(frozen=True, slots=True)
class Response:
    """``Response(i, j, J_ji(p*))``: helper ``src`` answers requester ``dst`` (eq. 5, line 2)."""

    src: int
    dst: int
    j_ji: float
    episode: int

    def __post_init__(self) -> None:
        _check_vehicle("Response.src", self.src)
        _check_vehicle("Response.dst", self.dst)
        _check_cost("Response.j_ji", self.j_ji)
        _check_episode(self.episode)


@dataclass(frozen=True, slots=True)
class Offer:
    """``Offer(j, i, J_ij(p*))``: requester ``src`` offers p* to ``dst`` (eq. 5, line 1)."""

    src: int
    dst: int
    j_ij: float
    episode: int

    def __post_init__(self) -> None:
        _check_vehicle("Offer.src", self.src)
        _check_vehicle("Offer.dst", self.dst)
        _check_cost("Offer.j_ij", self.j_ij)
        _check_episode(self.episode)


@dataclass(frozen=True, slots=True)
class Accept:
    """``Accept(i, j)``: helper ``src`` accepts requester ``dst``'s offer."""

    src: int
    dst: int
    episode: int

    def __post_init__(self) -> None:
        _check_vehicle("Accept.src", self.src)
        _check_vehicle("Accept.dst", self.dst)
        _check_episode(self.episode)


@dataclass(frozen=True, slots=True)
class Decline:
    """``Decline(x, y)``: ``src`` declines ``dst``'s Offer/Response, or releases ``dst``."""

    src: int
    dst: int
    episode: int

    def __post_init__(self) -> None:
        _check_vehicle("Decline.src", self.src)
        _check_vehicle("Decline.dst", self.dst)
        _check_episode(self.episode)


@dataclass(frozen=True, slots=True)
class Confirm:
    """``Confirm(j, i)`` (``hardened``, ``robust``): requester ``src`` confirms ``dst``'s Accept.

    Not in the seed.  A ``hardened`` helper heads for p* only after it, so a lost or
    late Accept can never leave two vehicles heading for one point.
    """

    src: int
    dst: int
    episode: int

    def __post_init__(self) -> None:
        _check_vehicle("Confirm.src", self.src)
        _check_vehicle("Confirm.dst", self.dst)
        _check_episode(self.episode)


Message = Request | Response | Offer | Accept | Decline | Confirm
MESSAGE_TYPES = (Request, Response, Offer, Accept, Decline, Confirm)

# --------------------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class FaultDetected:
    """The sign test (Section V) declared this vehicle faulty; ``p_star`` is its goal."""

    p_star: tuple[float, float]

    def __post_init__(self) -> None:
        _check_point("FaultDetected.p_star", self.p_star)


@dataclass(frozen=True, slots=True)
class RecoveryDetected:
    """The sign test no longer declares this vehicle faulty."""


@dataclass(frozen=True, slots=True)
class WaypointReached:
    """The vehicle is near the waypoint of its last ``SetWaypoint`` (seed VI.A.2 proposal)."""


@dataclass(frozen=True, slots=True)
class Received:
    """A message was delivered to this vehicle.

    ``cost`` is the eq. (5) term the driver computed locally on delivery: for a
    ``Request`` the helper's line 2 ``J_ji(p*)``; for a ``Response`` the requester's
    line 1 ``J_ij(p*)``; for an ``Offer`` optionally a refreshed ``J_ji(p*)`` (the
    helper may have moved since it responded; ``None`` = use the value it sent).
    """

    message: Message
    cost: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.message, MESSAGE_TYPES):
            raise ValueError(f"Received.message must be a protocol message, got {self.message!r}")
        if self.cost is not None:
            _check_cost("Received.cost", self.cost)


@dataclass(frozen=True, slots=True)
class TimerFired:
    """Timer ``name`` armed by ``StartTimer(name, delay, token)`` expired."""

    name: str
    token: int


Event = FaultDetected | RecoveryDetected | WaypointReached | Received | TimerFired
EVENT_TYPES = (FaultDetected, RecoveryDetected, WaypointReached, Received, TimerFired)


def event_kind(event: Event) -> str:
    """The table key of ``event``: message class name, event class name or ``timeout:<name>``."""
    if isinstance(event, Received):
        return type(event.message).__name__
    if isinstance(event, TimerFired):
        return f"timeout:{event.name}"
    return type(event).__name__


# --------------------------------------------------------------------------- actions


@dataclass(frozen=True, slots=True)
class Send:
    """Send ``message`` (to ``message.dst``; a ``Request`` is a broadcast)."""

    message: Message


@dataclass(frozen=True, slots=True)
class StartTimer:
    """Arm timer ``name`` to fire ``TimerFired(name, token)`` after ``delay`` seconds."""

    name: str
    delay: float
    token: int


@dataclass(frozen=True, slots=True)
class CancelTimer:
    """Disarm timer ``name``; a fire that still arrives is ignored by its stale token."""

    name: str


@dataclass(frozen=True, slots=True)
class SetWaypoint:
    """Head for ``point`` (p* of ``requester``'s ``episode``) instead of the own centroid."""

    point: tuple[float, float]
    episode: int
    requester: int


@dataclass(frozen=True, slots=True)
class ClearWaypoint:
    """Stop heading for the waypoint; resume coverage control (move to own centroid)."""


@dataclass(frozen=True, slots=True)
class Note:
    """A remark for monitors and logs (e.g. why a message was ignored); no effect."""

    text: str


Action = Send | StartTimer | CancelTimer | SetWaypoint | ClearWaypoint | Note
