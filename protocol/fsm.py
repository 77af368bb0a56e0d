"""The help protocol (seed Section IV, Figure 2) as transition tables: pure data.

A vehicle runs ONE machine with two roles.  A healthy vehicle is a *helper*
(Figure 2(b), captioned "agent helping j"); when it detects its own failure it
switches to the *requester* role (Figure 2(a), "the agent being helped").

A table maps ``(state, event kind) -> rows``.  Rows are tried in order; the first
whose guards all hold is taken.  A row names its guards and effects (implemented
in :mod:`protocol.machine`) and a target, which is a state name, ``IGNORE`` (the
event is deliberately dropped: nothing changes) or ``STAY`` (effects run, e.g. a
release Decline is sent, but the state name does not change and no transition
is recorded).  Transient states (``Sending*``, ``Accepting*``, ``EarlyReject``,
``RejectingOffer``, ``DeclinePending``) have a single event kind, ``auto``, and
are passed through within one step.  A ``(state, kind)`` pair with no entry is
an error (:class:`protocol.machine.ProtocolError`); the tests check that every
stable state lists every message and environment event explicitly.

Event kinds: the message class names, ``FaultDetected``, ``RecoveryDetected``,
``WaypointReached``, ``timeout:<timer>`` and ``auto``.

Two variants live side by side:

- ``PAPER``: the seed as written (docs/reading.md 3.4).  It never looks at episode ids or at
  who sent an Accept/Decline/Offer, moves on after a reply timeout, and heads for
  p* as soon as it sends Accept: a late Accept therefore can put two vehicles on
  one point.  That is a finding, not something to fix here.
- ``HARDENED``: episode ids in every guard, duplicates dropped, late or stale
  peers released with a Decline, and a helper heads for p* only after the
  requester's ``Confirm``, which is sent at most once per episode.
- ``ROBUST``: ``HARDENED`` for many concurrent requesters.  A requester counts its
  confirmed helper as assigned until that helper *releases* it (a ``Decline`` sent
  whenever it stops heading for p*, for whatever reason); meanwhile it opens no new
  episode, and it re-sends its ``Confirm`` on the ``poll`` timer.  A vehicle that
  recovers while held tells its helper with a ``Decline``, on which a confirmed helper
  stops; a helper answers a ``Confirm`` of an episode it no longer serves with a
  release.  A request names the
  requester's own centroid, never a waypoint (:func:`protocol.machine.fault_point`).

One file on purpose (as h11's ``_state.py``): the three variants' tables are data side
by side, so a row of ``paper`` can be compared with the same row of ``hardened`` and
``robust`` without leaving the page; the diagram and ``docs/protocol.md`` are drawn from
it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

__all__ = [
    "AUTO",
    "HARDENED",
    "HELPER",
    "IGNORE",
    "PAPER",
    "REQUESTER",
    "ROBUST",
    "STAY",
    "VARIANTS",
    "Row",
    "Table",
    "Variant",
]

IGNORE = "IGNORE"
STAY = "STAY"
AUTO = "auto"
REQUESTER = "requester"
HELPER = "helper"


@dataclass(frozen=True, slots=True)
class Row:
    """One table row: if all ``guards`` hold, run ``effects`` and go to ``target``."""

    target: str
    effects: tuple[str, ...] = ()
    guards: tuple[str, ...] = ()
    why: str = ""


Table = Mapping[tuple[str, str], tuple[Row, ...]]


def go(target: str, *effects: str, when: tuple[str, ...] = (), why: str = "") -> Row:
    return Row(target, effects, when, why)


def ignore(why: str, when: tuple[str, ...] = ()) -> Row:
    return Row(IGNORE, (), when, why)


def stay(*effects: str, when: tuple[str, ...] = (), why: str = "") -> Row:
    return Row(STAY, effects, when, why)


@dataclass(frozen=True)
class Variant:
    """A named protocol variant: its table and which timer guards each waiting state.

    Attributes
    ----------
    name
        ``"paper"``, ``"hardened"`` or ``"robust"`` (or a test's name for a planted-bug table).
    table
        ``(state, event kind) -> rows``.
    roles
        ``state -> "requester" | "helper"``.
    transient
        States passed through within one step (only an ``auto`` row).
    waiting
        ``waiting state -> timer name`` that must be armed while in it.
    initial
        State of a healthy vehicle.
    kinds
        Message and environment event kinds every stable state must list.
    uses_episodes
        Whether the guards may read episode ids (``hardened``); monitors check
        "a message of a closed episode changes nothing" only then.
    point_rule
        Which point a failed vehicle asks for: ``"target"`` (what it was heading for,
        a waypoint included) or ``"goal"`` (the centroid of its own cell, the seed's
        p*); see :func:`protocol.machine.fault_point`.
    """

    name: str
    table: Table
    roles: Mapping[str, str]
    transient: frozenset[str]
    waiting: Mapping[str, str]
    initial: str = "AcceptingRequests"
    kinds: tuple[str, ...] = field(default=())
    uses_episodes: bool = False
    point_rule: str = "target"

    def with_table(self, table: Table, name: str | None = None) -> Variant:
        """The same variant with another table (tests plant bugs this way)."""
        return Variant(
            name or f"{self.name}*",
            MappingProxyType(dict(table)),
            self.roles,
            self.transient,
            self.waiting,
            self.initial,
            self.kinds,
            self.uses_episodes,
            self.point_rule,
        )


_ENV = ("FaultDetected", "RecoveryDetected", "WaypointReached")
_MSGS = ("Request", "Response", "Offer", "Accept", "Decline")

# Requester j (Figure 2(a)) and helper i (Figure 2(b)) states.
_REQUESTER = (
    "Waiting",
    "SendingRequest",
    "WaitingResponse",
    "AcceptingResponse",
    "EarlyReject",
    "SendingOffer",
    "WaitingReply",
    "DeclinePending",
)
_HELPER = (
    "AcceptingRequests",
    "SendingResponse",
    "WaitingOffer",
    "AcceptingOffer",
    "RejectingOffer",
    "MovingToWaypoint",
)
_TRANSIENT = frozenset(
    {
        "SendingRequest",
        "AcceptingResponse",
        "EarlyReject",
        "SendingOffer",
        "DeclinePending",
        "SendingResponse",
        "AcceptingOffer",
        "RejectingOffer",
    }
)
_WAITING = {
    "WaitingResponse": "response",
    "WaitingReply": "reply",
    "WaitingOffer": "offer",
    "MovingToWaypoint": "waypoint",
}

# Shared sequences of effects.
_BECOME_REQUESTER = ("forget_peer", "become_faulty", "store_p_star")
_TO_HELPER = ("close_episode", "become_healthy")

# --------------------------------------------------------------------------- paper

_PAPER: dict[tuple[str, str], tuple[Row, ...]] = {
    # ---- helper i, Figure 2(b)
    ("AcceptingRequests", "Request"): (go("SendingResponse", "serve_request"),),
    ("SendingResponse", AUTO): (go("WaitingOffer", "send_response", "arm_offer"),),
    ("AcceptingRequests", "Response"): (ignore("not requesting"),),
    ("AcceptingRequests", "Offer"): (ignore("late Offer after the offer timeout"),),
    ("AcceptingRequests", "Accept"): (ignore("not requesting"),),
    ("AcceptingRequests", "Decline"): (ignore("late Decline"),),
    ("AcceptingRequests", "FaultDetected"): (
        go("SendingRequest", *_BECOME_REQUESTER, why="switch from Fig. 2(b) to 2(a)"),
    ),
    ("AcceptingRequests", "RecoveryDetected"): (ignore("already healthy"),),
    ("AcceptingRequests", "WaypointReached"): (ignore("no waypoint any more"),),
    ("WaitingOffer", "Offer"): (
        go("AcceptingOffer", "cancel_offer", when=("offer_better",), why="J_ij < J_ji"),
        go("RejectingOffer", "cancel_offer", why="J_ij >= J_ji"),
    ),
    ("AcceptingOffer", AUTO): (
        go("MovingToWaypoint", "send_accept", "set_waypoint", "arm_waypoint"),
    ),
    ("RejectingOffer", AUTO): (go("AcceptingRequests", "decline_sender", "forget_peer"),),
    ("WaitingOffer", "Decline"): (go("AcceptingRequests", "cancel_offer", "forget_peer"),),
    ("WaitingOffer", "timeout:offer"): (go("AcceptingRequests", "forget_peer"),),
    ("WaitingOffer", "Request"): (ignore("busy: the seed has no edge"),),
    ("WaitingOffer", "Response"): (ignore("not requesting"),),
    ("WaitingOffer", "Accept"): (ignore("not requesting"),),
    ("WaitingOffer", "FaultDetected"): (
        go("SendingRequest", "cancel_offer", *_BECOME_REQUESTER, why="fault while helping"),
    ),
    ("WaitingOffer", "RecoveryDetected"): (ignore("already healthy"),),
    ("WaitingOffer", "WaypointReached"): (ignore("no waypoint"),),
    ("MovingToWaypoint", "timeout:waypoint"): (
        go("AcceptingRequests", "clear_waypoint", "forget_peer"),
    ),
    ("MovingToWaypoint", "WaypointReached"): (
        go(
            "AcceptingRequests",
            "cancel_waypoint",
            "clear_waypoint",
            "forget_peer",
            when=("exit_on_waypoint",),
            why="seed VI.A.2 proposal",
        ),
        ignore("fixed waiting period (seed VI.A.2)"),
    ),
    ("MovingToWaypoint", "Request"): (ignore("heading to p*: ignore requests"),),
    ("MovingToWaypoint", "Offer"): (ignore("heading to p*"),),
    ("MovingToWaypoint", "Decline"): (ignore("heading to p*"),),
    ("MovingToWaypoint", "Response"): (ignore("not requesting"),),
    ("MovingToWaypoint", "Accept"): (ignore("not requesting"),),
    ("MovingToWaypoint", "FaultDetected"): (
        go(
            "SendingRequest",
            "cancel_waypoint",
            "clear_waypoint",
            *_BECOME_REQUESTER,
            why="fault while helping",
        ),
    ),
    ("MovingToWaypoint", "RecoveryDetected"): (ignore("already healthy"),),
    # ---- requester j, Figure 2(a)
    ("Waiting", "FaultDetected"): (
        go("SendingRequest", "cancel_rerequest", "store_p_star", why="fresh p*"),
    ),
    ("Waiting", "timeout:rerequest"): (go("SendingRequest", why="still faulty: re-request"),),
    ("SendingRequest", AUTO): (
        go("WaitingResponse", "open_episode", "broadcast_request", "arm_response"),
    ),
    ("Waiting", "RecoveryDetected"): (go("AcceptingRequests", "cancel_rerequest", *_TO_HELPER),),
    ("Waiting", "Request"): (ignore("a failed vehicle does not help"),),
    ("Waiting", "Response"): (ignore("late Response"),),
    ("Waiting", "Offer"): (ignore("a failed vehicle does not help"),),
    ("Waiting", "Accept"): (ignore("late Accept: Accept is only handled in WaitingReply"),),
    ("Waiting", "Decline"): (ignore("late Decline"),),
    ("Waiting", "WaypointReached"): (ignore("no waypoint"),),
    ("WaitingResponse", "Response"): (
        go("AcceptingResponse", when=("cost_better",), why="J_ij < J_ji"),
        go("EarlyReject", why="J_ij >= J_ji"),
    ),
    ("AcceptingResponse", AUTO): (go("WaitingResponse", "add_candidate"),),
    ("EarlyReject", AUTO): (go("WaitingResponse", "note_responder", "decline_sender"),),
    ("WaitingResponse", "timeout:response"): (
        go("SendingOffer", when=("has_candidates",)),
        go("Waiting", "close_episode", "arm_rerequest", why="no candidate"),
    ),
    ("SendingOffer", AUTO): (go("WaitingReply", "offer_best", "arm_reply"),),
    ("WaitingResponse", "Request"): (ignore("a failed vehicle does not help"),),
    ("WaitingResponse", "Offer"): (ignore("a failed vehicle does not help"),),
    ("WaitingResponse", "Accept"): (ignore("no offer out: Accept only handled in WaitingReply"),),
    ("WaitingResponse", "Decline"): (ignore("the seed has no edge"),),
    ("WaitingResponse", "FaultDetected"): (stay("store_p_star", why="fresh p* for next time"),),
    ("WaitingResponse", "RecoveryDetected"): (
        go("AcceptingRequests", "cancel_response", *_TO_HELPER, why="recovered mid-episode"),
    ),
    ("WaitingResponse", "WaypointReached"): (ignore("no waypoint"),),
    ("WaitingReply", "Accept"): (go("DeclinePending", "cancel_reply", why="any Accept(i, j)"),),
    ("DeclinePending", AUTO): (
        go("Waiting", "decline_candidates", "close_episode", "arm_rerequest"),
    ),
    ("WaitingReply", "Decline"): (
        go("SendingOffer", "cancel_reply", when=("has_candidates",), why="any Decline(i, j)"),
        go("Waiting", "cancel_reply", "close_episode", "arm_rerequest", why="none left"),
    ),
    ("WaitingReply", "timeout:reply"): (
        go("SendingOffer", when=("has_candidates",), why="offer the next candidate"),
        go("Waiting", "close_episode", "arm_rerequest", why="no more pending offers"),
    ),
    ("WaitingReply", "Response"): (ignore("the seed has no edge"),),
    ("WaitingReply", "Request"): (ignore("a failed vehicle does not help"),),
    ("WaitingReply", "Offer"): (ignore("a failed vehicle does not help"),),
    ("WaitingReply", "FaultDetected"): (stay("store_p_star", why="fresh p* for next time"),),
    ("WaitingReply", "RecoveryDetected"): (
        go("AcceptingRequests", "cancel_reply", *_TO_HELPER, why="recovered mid-episode"),
    ),
    ("WaitingReply", "WaypointReached"): (ignore("no waypoint"),),
}

# --------------------------------------------------------------------------- hardened

_RELEASE = stay("decline_sender", why="stale or unsolicited: release the sender")
_H_WAITING = {**_WAITING, "WaitingConfirm": "confirm"}

_HARDENED: dict[tuple[str, str], tuple[Row, ...]] = {
    **_PAPER,
    # ---- helper: episodes, releases, and Confirm before moving
    ("AcceptingRequests", "Request"): (
        go("SendingResponse", "note_episode", "serve_request", when=("fresh_request",)),
        ignore("duplicate or stale episode"),
    ),
    ("AcceptingRequests", "Response"): (_RELEASE,),
    ("AcceptingRequests", "Offer"): (_RELEASE,),
    ("AcceptingRequests", "Accept"): (_RELEASE,),
    ("AcceptingRequests", "Confirm"): (ignore("withdrawn already on the confirm timeout"),),
    ("WaitingOffer", "Offer"): (
        go("AcceptingOffer", "cancel_offer", when=("serving_sender", "offer_better")),
        go("RejectingOffer", "cancel_offer", when=("serving_sender",)),
        _RELEASE,
    ),
    ("AcceptingOffer", AUTO): (go("WaitingConfirm", "send_accept", "arm_confirm"),),
    ("WaitingOffer", "Decline"): (
        go("AcceptingRequests", "cancel_offer", "forget_peer", when=("serving_sender",)),
        ignore("not from the requester served, or another episode"),
    ),
    ("WaitingOffer", "Request"): (
        go(
            "SendingResponse",
            "cancel_offer",
            "note_episode",
            "serve_request",
            when=("newer_from_peer",),
            why="requester re-requested",
        ),
        ignore("busy"),
    ),
    ("WaitingOffer", "Response"): (_RELEASE,),
    ("WaitingOffer", "Accept"): (_RELEASE,),
    ("WaitingOffer", "Confirm"): (ignore("nothing accepted"),),
    ("WaitingOffer", "FaultDetected"): (
        go("SendingRequest", "cancel_offer", "withdraw", *_BECOME_REQUESTER),
    ),
    ("WaitingConfirm", "Confirm"): (
        go(
            "MovingToWaypoint",
            "cancel_confirm",
            "set_waypoint",
            "arm_waypoint",
            when=("serving_sender",),
        ),
        ignore("another requester or episode"),
    ),
    ("WaitingConfirm", "Decline"): (
        go("AcceptingRequests", "cancel_confirm", "forget_peer", when=("serving_sender",)),
        ignore("another requester or episode"),
    ),
    ("WaitingConfirm", "timeout:confirm"): (
        go("AcceptingRequests", "withdraw", "forget_peer", why="tell j: not coming"),
    ),
    ("WaitingConfirm", "Offer"): (ignore("duplicate", when=("serving_sender",)), _RELEASE),
    ("WaitingConfirm", "Request"): (
        go(
            "SendingResponse",
            "cancel_confirm",
            "note_episode",
            "serve_request",
            when=("newer_from_peer",),
            why="requester re-requested",
        ),
        ignore("busy"),
    ),
    ("WaitingConfirm", "Response"): (_RELEASE,),
    ("WaitingConfirm", "Accept"): (_RELEASE,),
    ("WaitingConfirm", "FaultDetected"): (
        go("SendingRequest", "cancel_confirm", "withdraw", *_BECOME_REQUESTER),
    ),
    ("WaitingConfirm", "RecoveryDetected"): (ignore("already healthy"),),
    ("WaitingConfirm", "WaypointReached"): (ignore("no waypoint"),),
    ("MovingToWaypoint", "Offer"): (ignore("duplicate", when=("serving_sender",)), _RELEASE),
    ("MovingToWaypoint", "Confirm"): (ignore("duplicate or stale"),),
    ("MovingToWaypoint", "Decline"): (ignore("nothing releases a confirmed helper"),),
    ("MovingToWaypoint", "Response"): (_RELEASE,),
    ("MovingToWaypoint", "Accept"): (_RELEASE,),
    ("MovingToWaypoint", "FaultDetected"): (
        go(
            "SendingRequest",
            "cancel_waypoint",
            "clear_waypoint",
            "withdraw",
            *_BECOME_REQUESTER,
            why="fault while helping: tell j",
        ),
    ),
    # ---- requester: episodes, releases, Confirm exactly once
    ("Waiting", "FaultDetected"): (
        go("SendingRequest", "cancel_rerequest", "clear_served", "store_p_star", why="fresh p*"),
    ),
    ("Waiting", "RecoveryDetected"): (
        go("AcceptingRequests", "cancel_rerequest", "clear_served", *_TO_HELPER),
    ),
    ("Waiting", "Response"): (_RELEASE,),
    ("Waiting", "Offer"): (_RELEASE,),
    ("Waiting", "Accept"): (
        ignore("duplicate Accept of the confirmed helper", when=("from_served",)),
        _RELEASE,
    ),
    ("Waiting", "Decline"): (
        stay("clear_served", "arm_rerequest", when=("from_served",), why="helper withdrew"),
        ignore("late Decline"),
    ),
    ("Waiting", "Confirm"): (ignore("withdrawn already"),),
    ("WaitingResponse", "Response"): (
        ignore("duplicate", when=("current", "known_responder")),
        go("AcceptingResponse", when=("current", "cost_better"), why="J_ij < J_ji"),
        go("EarlyReject", when=("current",), why="J_ij >= J_ji"),
        _RELEASE,
    ),
    ("WaitingResponse", "timeout:response"): (
        go("SendingOffer", when=("has_candidates",)),
        go("Waiting", "close_episode", "arm_rerequest", why="no candidate"),
    ),
    ("WaitingResponse", "Offer"): (_RELEASE,),
    ("WaitingResponse", "Accept"): (_RELEASE,),
    ("WaitingResponse", "Decline"): (
        stay("remove_candidate", when=("current", "pending_candidate"), why="withdrew"),
        ignore("late Decline"),
    ),
    ("WaitingResponse", "Confirm"): (ignore("withdrawn already"),),
    ("WaitingResponse", "RecoveryDetected"): (
        go("AcceptingRequests", "cancel_response", "decline_candidates", *_TO_HELPER),
    ),
    ("WaitingReply", "Accept"): (
        go("DeclinePending", "cancel_reply", when=("current", "from_offered")),
        _RELEASE,
    ),
    ("DeclinePending", AUTO): (
        go(
            "Waiting",
            "confirm_sender",
            "mark_served",
            "decline_candidates",
            "close_episode",
            why="served: no re-request for this p*",
        ),
    ),
    ("WaitingReply", "Decline"): (
        go(
            "SendingOffer",
            "cancel_reply",
            when=("current", "from_offered", "has_candidates"),
        ),
        go(
            "Waiting",
            "cancel_reply",
            "close_episode",
            "arm_rerequest",
            when=("current", "from_offered"),
        ),
        stay("remove_candidate", when=("current", "pending_candidate"), why="withdrew"),
        ignore("late Decline"),
    ),
    ("WaitingReply", "timeout:reply"): (
        go("SendingOffer", "revoke_offer", when=("has_candidates",)),
        go("Waiting", "revoke_offer", "close_episode", "arm_rerequest"),
    ),
    ("WaitingReply", "Response"): (
        ignore("duplicate", when=("current", "known_responder")),
        _RELEASE,
    ),
    ("WaitingReply", "Offer"): (_RELEASE,),
    ("WaitingReply", "Confirm"): (ignore("withdrawn already"),),
    ("WaitingReply", "RecoveryDetected"): (
        go(
            "AcceptingRequests",
            "cancel_reply",
            "revoke_offer",
            "decline_candidates",
            *_TO_HELPER,
        ),
    ),
}


# --------------------------------------------------------------------------- robust

# A vehicle still held by its confirmed helper (``served``) learns of the release here,
# whatever its role; a requester's Confirm of an episode this vehicle no longer serves
# (the held vehicle's poll) is answered with a release, so a lost release is asked for
# again, not waited for forever.
_RELEASED = stay("clear_served", "cancel_poll", when=("from_served",), why="our helper released us")
_POLL = (stay("poll_served", "arm_poll", when=("has_served",), why="re-send to our helper"),)
_ANSWER_CONFIRM = stay("decline_sender", why="not serving that episode: release")
_HOLD = ("has_served",)


def _held_fault(*stop: str) -> Row:
    """A held vehicle that fails again: no new episode until its old helper releases it."""
    return go(
        "Waiting",
        *stop,
        *_BECOME_REQUESTER,
        when=_HOLD,
        why="still held by our helper: no new episode yet",
    )


_ROBUST: dict[tuple[str, str], tuple[Row, ...]] = {
    **_HARDENED,
    # ---- helper: release the requester whenever it stops heading for p*
    ("AcceptingRequests", "Confirm"): (_ANSWER_CONFIRM,),
    ("AcceptingRequests", "Decline"): (_RELEASED, ignore("late Decline")),
    ("AcceptingRequests", "FaultDetected"): (
        _held_fault(),
        *_HARDENED[("AcceptingRequests", "FaultDetected")],
    ),
    ("AcceptingRequests", "timeout:poll"): _POLL,
    ("WaitingOffer", "Confirm"): (_ANSWER_CONFIRM,),
    ("WaitingOffer", "Decline"): (
        _RELEASED,
        *_HARDENED[("WaitingOffer", "Decline")][:1],
        ignore("not from the requester served, or another episode"),
    ),
    ("WaitingOffer", "FaultDetected"): (
        _held_fault("cancel_offer", "withdraw"),
        *_HARDENED[("WaitingOffer", "FaultDetected")],
    ),
    ("WaitingOffer", "timeout:poll"): _POLL,
    ("WaitingConfirm", "Confirm"): (*_HARDENED[("WaitingConfirm", "Confirm")][:1], _ANSWER_CONFIRM),
    ("WaitingConfirm", "Decline"): (
        _RELEASED,
        go(
            "AcceptingRequests",
            "cancel_confirm",
            "withdraw",
            "forget_peer",
            when=("serving_sender",),
            why="revoked or cancelled: confirm the release",
        ),
        ignore("another requester or episode"),
    ),
    ("WaitingConfirm", "FaultDetected"): (
        _held_fault("cancel_confirm", "withdraw"),
        *_HARDENED[("WaitingConfirm", "FaultDetected")],
    ),
    ("WaitingConfirm", "timeout:poll"): _POLL,
    ("MovingToWaypoint", "timeout:waypoint"): (
        go("AcceptingRequests", "clear_waypoint", "withdraw", "forget_peer", why="done: release"),
    ),
    ("MovingToWaypoint", "WaypointReached"): (
        go(
            "AcceptingRequests",
            "cancel_waypoint",
            "clear_waypoint",
            "withdraw",
            "forget_peer",
            when=("exit_on_waypoint",),
            why="seed VI.A.2 proposal; release",
        ),
        ignore("fixed waiting period (seed VI.A.2)"),
    ),
    # A robust requester never cancels a confirmed helper (it lets it come even when it
    # recovers), so a Decline here is a release of our own hold or a stale message.
    ("MovingToWaypoint", "Decline"): (_RELEASED, ignore("another requester or episode")),
    ("MovingToWaypoint", "Confirm"): (
        ignore("a poll: still on the way", when=("serving_sender",)),
        _ANSWER_CONFIRM,
    ),
    ("MovingToWaypoint", "FaultDetected"): (
        _held_fault("cancel_waypoint", "clear_waypoint", "withdraw"),
        *_HARDENED[("MovingToWaypoint", "FaultDetected")],
    ),
    ("MovingToWaypoint", "timeout:poll"): _POLL,
    # ---- requester: held by its helper until released
    ("DeclinePending", AUTO): (
        go(
            "Waiting",
            "confirm_sender",
            "mark_served",
            "decline_candidates",
            "close_episode",
            "arm_poll",
            why="served: held until the helper releases us",
        ),
    ),
    ("Waiting", "FaultDetected"): (
        stay("store_p_star", when=_HOLD, why="still held: no new episode yet"),
        go("SendingRequest", "cancel_rerequest", "store_p_star", why="fresh p*"),
    ),
    ("Waiting", "RecoveryDetected"): (
        go(
            "AcceptingRequests",
            "cancel_rerequest",
            "close_episode",
            "become_healthy",
            "arm_poll",
            when=_HOLD,
            why="let our helper come (the recovery may be false); held until it releases us",
        ),
        go("AcceptingRequests", "cancel_rerequest", *_TO_HELPER),
    ),
    ("Waiting", "Decline"): (
        stay(
            "clear_served",
            "cancel_poll",
            "arm_rerequest",
            when=("from_served",),
            why="our helper released us",
        ),
        ignore("late Decline"),
    ),
    ("Waiting", "Confirm"): (_ANSWER_CONFIRM,),
    ("Waiting", "timeout:poll"): _POLL,
    ("WaitingResponse", "Confirm"): (_ANSWER_CONFIRM,),
    ("WaitingReply", "Confirm"): (_ANSWER_CONFIRM,),
}


def _variant(
    name: str,
    table: dict[tuple[str, str], tuple[Row, ...]],
    extra_helper: tuple[str, ...],
    waiting: dict[str, str],
    kinds: tuple[str, ...],
    uses_episodes: bool,
    point_rule: str = "target",
) -> Variant:
    roles = {s: REQUESTER for s in _REQUESTER} | {s: HELPER for s in _HELPER + extra_helper}
    return Variant(
        name,
        MappingProxyType(table),
        MappingProxyType(roles),
        _TRANSIENT,
        MappingProxyType(waiting),
        "AcceptingRequests",
        kinds,
        uses_episodes,
        point_rule,
    )


PAPER = _variant("paper", _PAPER, (), _WAITING, _ENV + _MSGS, False)
HARDENED = _variant(
    "hardened", _HARDENED, ("WaitingConfirm",), _H_WAITING, (*_ENV, *_MSGS, "Confirm"), True
)
ROBUST = _variant(
    "robust",
    _ROBUST,
    ("WaitingConfirm",),
    _H_WAITING,
    (*_ENV, *_MSGS, "Confirm"),
    True,
    point_rule="goal",
)
VARIANTS: Mapping[str, Variant] = MappingProxyType(
    {"paper": PAPER, "hardened": HARDENED, "robust": ROBUST}
)
