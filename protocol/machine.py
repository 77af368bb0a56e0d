"""The pure step function that runs the tables of :mod:`protocol.fsm` (seed Section IV).

``step(state, event, config) -> (state, actions, transitions)`` is the only way a
machine changes.  The SimPy agent and the exhaustive checker both call it: one
protocol, two drivers.  It looks up ``(state, event kind)`` in the variant's
table, takes the first row whose guards hold, runs the row's effects (which emit
actions), and follows ``auto`` rows through transient states, reporting every
``(from, to, trigger)`` it passed.

Guards and effects are small named functions below; the tables only name them.
The ``paper`` guards never read an episode id: the seed has none.

One file on purpose: the step and every guard and effect the tables of
:mod:`protocol.fsm` name, so each name in a table cell finds its function here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

from protocol.config import ProtocolConfig
from protocol.fsm import AUTO, IGNORE, STAY, VARIANTS, Row, Variant
from protocol.messages import (
    EPISODE_STRIDE,
    EVENT_TYPES,
    Accept,
    Action,
    CancelTimer,
    ClearWaypoint,
    Confirm,
    Decline,
    Event,
    FaultDetected,
    Message,
    Note,
    Offer,
    Received,
    Request,
    Response,
    Send,
    SetWaypoint,
    StartTimer,
    TimerFired,
    event_kind,
)

__all__ = [
    "EFFECTS",
    "GUARDS",
    "MachineState",
    "ProtocolError",
    "Transition",
    "fault_point",
    "initial_state",
    "step",
]

TIMERS = ("response", "reply", "offer", "confirm", "waypoint", "rerequest", "poll")


class ProtocolError(Exception):
    """No table row handles ``event`` in ``state`` for ``role`` (a table or driver bug)."""

    def __init__(self, variant: str, role: str, state: str, event: str, detail: str = "") -> None:
        self.variant, self.role, self.state, self.event = variant, role, state, event
        more = f" ({detail})" if detail else ""
        super().__init__(
            f"{variant}: no transition for role={role}, state={state}, event={event}{more}"
        )


@dataclass(frozen=True, slots=True)
class MachineState:
    """Immutable, hashable state of one vehicle's protocol machine.

    Attributes
    ----------
    vehicle
        Id of the vehicle running the machine.
    role_state
        Current FSM state name (the role follows from it).
    faulty
        Whether the vehicle believes itself failed (Section V).
    episode
        Requester: its open episode; helper: the episode it serves; else ``None``.
    episode_counter
        Episodes opened so far by this vehicle (ids are ``vehicle * 10**6 + counter``).
    p_star
        Requester: its own unreachable goal; helper: the p* it serves.
    peer
        Helper: the requester it serves.
    j_ji
        Helper: line 2 of eq. (5) it sent in its Response.
    candidates
        Requester: ``(i, J_ji, J_ij)`` not yet offered, best (largest ``J_ji - J_ij``) first.
    responders
        Requester: every helper that responded in this episode.
    offered_to
        Requester: the helper holding the outstanding Offer.
    served
        ``hardened`` requester: ``(helper, episode)`` it confirmed; ``robust`` keeps it,
        in either role, until that helper releases it.
    last_episodes
        ``hardened`` helper: ``(requester, highest episode served)`` pairs.
    timers
        ``(name, token)`` of armed timers, sorted by name.
    timer_seq
        Last token handed out.
    polls
        ``robust``: Confirms re-sent to the ``served`` helper since it was confirmed
        (the exhaustive checker bounds them; a simulation does not).
    """

    vehicle: int
    role_state: str
    faulty: bool = False
    episode: int | None = None
    episode_counter: int = 0
    p_star: tuple[float, float] | None = None
    peer: int | None = None
    j_ji: float | None = None
    candidates: tuple[tuple[int, float, float], ...] = ()
    responders: tuple[int, ...] = ()
    offered_to: int | None = None
    served: tuple[int, int] | None = None
    last_episodes: tuple[tuple[int, int], ...] = ()
    timers: tuple[tuple[str, int], ...] = ()
    timer_seq: int = 0
    polls: int = 0

    @property
    def pending(self) -> tuple[int, ...]:
        """Requester: candidates still waiting for an Offer (ids, best first)."""
        return tuple(c[0] for c in self.candidates)


@dataclass(frozen=True, slots=True)
class Transition:
    """One state change a step passed through (the driver records all of them).

    ``role`` is the role of ``from_state`` (a fault switches helper -> requester);
    ``trigger`` is the event kind, or ``auto`` when leaving a transient state;
    ``episode`` the episode in play (the requester's own, or the one served).
    """

    role: str
    from_state: str
    to_state: str
    trigger: str
    episode: int | None


def initial_state(vehicle: int, config: ProtocolConfig) -> MachineState:
    """A healthy vehicle, in the helper's ``AcceptingRequests`` (Figure 2(b))."""
    if not isinstance(vehicle, int) or isinstance(vehicle, bool) or vehicle < 0:
        raise ValueError(f"vehicle must be an int >= 0, got {vehicle!r}")
    if not isinstance(config, ProtocolConfig):
        raise ValueError(f"config must be a ProtocolConfig, got {config!r}")
    return MachineState(vehicle, VARIANTS[config.variant].initial)


def fault_point(
    variant: Variant, goal: tuple[float, float], waypoint: tuple[float, float] | None
) -> tuple[float, float]:
    """The p* a vehicle names when it detects its own failure (``FaultDetected.p_star``).

    The seed names the centroid of the requester's own cell (Section IV, ``Request``).
    ``paper`` and ``hardened`` name what the vehicle was heading for, its waypoint if it
    was helping (``point_rule = "target"``): a helper that fails on its way then asks
    for the point of the vehicle it was helping.  ``robust`` names its own centroid
    (``point_rule = "goal"``).  The simulator's driver and the exhaustive checker both
    call this function.
    """
    if variant.point_rule == "goal" or waypoint is None:
        return goal
    return waypoint


class _Draft:
    """Mutable copy of a MachineState that effects edit; frozen again at the end."""

    __slots__ = (*MachineState.__slots__, "actions", "event", "config", "timer_dict")
    # the fields of MachineState, editable (declared for the type checker)
    vehicle: int
    role_state: str
    faulty: bool
    episode: int | None
    episode_counter: int
    p_star: tuple[float, float] | None
    peer: int | None
    j_ji: float | None
    candidates: tuple[tuple[int, float, float], ...]
    responders: tuple[int, ...]
    offered_to: int | None
    served: tuple[int, int] | None
    last_episodes: tuple[tuple[int, int], ...]
    timers: tuple[tuple[str, int], ...]
    timer_seq: int
    polls: int

    def __init__(self, s: MachineState, event: Event, config: ProtocolConfig) -> None:
        for name in MachineState.__slots__:
            setattr(self, name, getattr(s, name))
        self.timer_dict = dict(s.timers)
        self.actions: list[Action] = []
        self.event = event
        self.config = config

    def freeze(self) -> MachineState:
        self.timers = tuple(sorted(self.timer_dict.items()))
        return MachineState(*(getattr(self, n) for n in MachineState.__slots__))

    @property
    def msg(self) -> Message:  # the message of a Received event
        return cast(Received, self.event).message

    # The table decides which message an effect sees (its key names the kind): these
    # give that message its type.
    @property
    def request(self) -> Request:
        return cast(Request, self.msg)

    @property
    def response(self) -> Response:
        return cast(Response, self.msg)

    @property
    def offer(self) -> Offer:
        return cast(Offer, self.msg)

    @property
    def cost(self) -> float | None:
        return cast(Received, self.event).cost

    def send(self, message: Message) -> None:
        self.actions.append(Send(message))


def _set_fields(d: _Draft) -> tuple[int, int, float, tuple[float, float]]:
    """(peer, episode, j_ji, p_star) of a helper serving a request: set by serve_request."""
    if d.peer is None or d.episode is None or d.j_ji is None or d.p_star is None:
        raise ValueError(f"vehicle {d.vehicle} in {d.role_state}: no request being served")
    return d.peer, d.episode, d.j_ji, d.p_star


def _own_episode(d: _Draft) -> int:
    """The episode in play (the requester's own, or the one a helper serves)."""
    if d.episode is None:
        raise ValueError(f"vehicle {d.vehicle} in {d.role_state}: no episode in play")
    return d.episode


def _own_point(d: _Draft) -> tuple[float, float]:
    if d.p_star is None:
        raise ValueError(f"vehicle {d.vehicle} in {d.role_state}: no p* to ask for")
    return d.p_star


def _need_cost(d: _Draft, what: str) -> float:
    cost = d.cost
    if cost is None:
        raise ValueError(
            f"Received.cost is None, but the {type(d.msg).__name__} from {d.msg.src} "
            f"needs {what} (eq. 5)"
        )
    return cost


# --------------------------------------------------------------------------- guards


def _offer_better(d: _Draft) -> bool:
    j_ji = d.cost if d.cost is not None else d.j_ji
    if j_ji is None:
        raise ValueError(f"vehicle {d.vehicle} got an Offer but knows no J_ji (eq. 5)")
    return d.offer.j_ij < j_ji


def _fresh_request(d: _Draft) -> bool:
    return d.msg.episode > dict(d.last_episodes).get(d.msg.src, -1)


GUARDS: dict[str, Callable[[_Draft], bool]] = {
    # eq. (5): j's line 1 (computed on delivery) below i's line 2 (in the Response)
    "cost_better": lambda d: _need_cost(d, "the requester's J_ij") < d.response.j_ji,
    "offer_better": _offer_better,
    "has_candidates": lambda d: bool(d.candidates),
    "exit_on_waypoint": lambda d: d.config.exit_on_waypoint,
    # hardened only: these read episode ids or senders
    "current": lambda d: d.episode is not None and d.msg.episode == d.episode,
    "known_responder": lambda d: d.msg.src in d.responders,
    "from_offered": lambda d: d.msg.src == d.offered_to,
    "pending_candidate": lambda d: any(c[0] == d.msg.src for c in d.candidates),
    "serving_sender": lambda d: d.msg.src == d.peer and d.msg.episode == d.episode,
    "from_served": lambda d: d.served == (d.msg.src, d.msg.episode),
    "fresh_request": _fresh_request,
    # robust only
    "has_served": lambda d: d.served is not None,
    "newer_from_peer": lambda d: (
        d.msg.src == d.peer and d.episode is not None and d.msg.episode > d.episode
    ),
}

# --------------------------------------------------------------------------- effects


def _store_p_star(d: _Draft) -> None:
    d.p_star = cast(FaultDetected, d.event).p_star


def _open_episode(d: _Draft) -> None:
    d.episode_counter += 1
    d.episode = d.vehicle * EPISODE_STRIDE + d.episode_counter
    d.candidates, d.responders, d.offered_to = (), (), None


def _close_episode(d: _Draft) -> None:
    d.episode, d.candidates, d.responders, d.offered_to = None, (), (), None


def _broadcast_request(d: _Draft) -> None:
    d.send(Request(d.vehicle, _own_point(d), _own_episode(d)))


def _note_responder(d: _Draft) -> None:
    if d.msg.src not in d.responders:
        d.responders = tuple(sorted((*d.responders, d.msg.src)))


def _add_candidate(d: _Draft) -> None:
    src = d.msg.src
    # one entry per helper: a duplicate Response refreshes it (both variants)
    rest = [c for c in d.candidates if c[0] != src]
    rest.append((src, d.response.j_ji, _need_cost(d, "the requester's J_ij")))
    # best = largest decrease of eq. (5); ties in arrival order (a stable sort).  Not by
    # id: exact ties are rare in a simulation, but the exhaustive checker's costs tie
    # all the time, and a rule that prefers an id breaks the symmetry it relies on
    # between interchangeable helpers.
    d.candidates = tuple(sorted(rest, key=lambda c: c[2] - c[1]))
    _note_responder(d)


def _offer_best(d: _Draft) -> None:
    (i, _j_ji, j_ij), *rest = d.candidates
    d.candidates = tuple(rest)
    d.offered_to = i
    d.send(Offer(d.vehicle, i, j_ij, _own_episode(d)))


def _decline_candidates(d: _Draft) -> None:
    for i, _, _ in d.candidates:
        d.send(Decline(d.vehicle, i, _own_episode(d)))
    d.candidates = ()


def _revoke_offer(d: _Draft) -> None:
    if d.offered_to is not None:
        d.send(Decline(d.vehicle, d.offered_to, _own_episode(d)))
        d.offered_to = None


def _remove_candidate(d: _Draft) -> None:
    d.candidates = tuple(c for c in d.candidates if c[0] != d.msg.src)


def _mark_served(d: _Draft) -> None:
    d.served, d.polls = (d.msg.src, _own_episode(d)), 0


def _poll_served(d: _Draft) -> None:
    """Re-send the Confirm to the served helper (a poll: it answers with a release if done)."""
    if d.served is not None:
        helper, episode = d.served
        d.send(Confirm(d.vehicle, helper, episode))
        d.polls += 1


def _send_response(d: _Draft) -> None:
    peer, episode, j_ji, _ = _set_fields(d)
    d.send(Response(d.vehicle, peer, j_ji, episode))


def _set_waypoint(d: _Draft) -> None:
    peer, episode, _, p_star = _set_fields(d)
    d.actions.append(SetWaypoint(p_star, episode, peer))


def _serve_request(d: _Draft) -> None:
    d.peer, d.p_star, d.episode = d.msg.src, d.request.p_star, d.msg.episode
    d.j_ji = _need_cost(d, "the helper's J_ji")


def _note_episode(d: _Draft) -> None:
    seen = dict(d.last_episodes)
    seen[d.msg.src] = max(seen.get(d.msg.src, -1), d.msg.episode)
    d.last_episodes = tuple(sorted(seen.items()))


def _withdraw(d: _Draft) -> None:
    if d.peer is not None:
        d.send(Decline(d.vehicle, d.peer, _own_episode(d)))


def _forget_peer(d: _Draft) -> None:
    d.peer, d.j_ji, d.episode, d.p_star = None, None, None, None


def _become_healthy(d: _Draft) -> None:
    d.faulty, d.p_star = False, None


def _set(**values: object) -> Callable[[_Draft], None]:
    def effect(d: _Draft) -> None:
        for k, v in values.items():
            setattr(d, k, v)

    return effect


def _arm(name: str) -> Callable[[_Draft], None]:
    def effect(d: _Draft) -> None:
        d.timer_seq += 1
        d.timer_dict[name] = d.timer_seq
        d.actions.append(StartTimer(name, d.config.timer_delay(name), d.timer_seq))

    return effect


def _cancel(name: str) -> Callable[[_Draft], None]:
    def effect(d: _Draft) -> None:
        if d.timer_dict.pop(name, None) is not None:
            d.actions.append(CancelTimer(name))

    return effect


EFFECTS: dict[str, Callable[[_Draft], None]] = {
    "store_p_star": _store_p_star,
    "become_faulty": _set(faulty=True),
    "become_healthy": _become_healthy,
    "open_episode": _open_episode,
    "close_episode": _close_episode,
    "broadcast_request": _broadcast_request,
    "add_candidate": _add_candidate,
    "note_responder": _note_responder,
    "decline_sender": lambda d: d.send(Decline(d.vehicle, d.msg.src, d.msg.episode)),
    "offer_best": _offer_best,
    "decline_candidates": _decline_candidates,
    "revoke_offer": _revoke_offer,
    "remove_candidate": _remove_candidate,
    "confirm_sender": lambda d: d.send(Confirm(d.vehicle, d.msg.src, _own_episode(d))),
    "mark_served": _mark_served,
    "clear_served": _set(served=None, polls=0),
    "poll_served": _poll_served,
    "serve_request": _serve_request,
    "note_episode": _note_episode,
    "send_response": lambda d: _send_response(d),
    "send_accept": lambda d: d.send(Accept(d.vehicle, d.msg.src, d.msg.episode)),
    "set_waypoint": lambda d: _set_waypoint(d),
    "clear_waypoint": lambda d: d.actions.append(ClearWaypoint()),
    "withdraw": _withdraw,
    "forget_peer": _forget_peer,
    **{f"arm_{n}": _arm(n) for n in TIMERS},
    **{f"cancel_{n}": _cancel(n) for n in TIMERS},
}

# --------------------------------------------------------------------------- step


def _validate(state: MachineState, event: object, config: object) -> None:
    if not isinstance(state, MachineState):
        raise ValueError(f"state must be a MachineState, got {state!r}")
    if not isinstance(config, ProtocolConfig):
        raise ValueError(f"config must be a ProtocolConfig, got {config!r}")
    if not isinstance(event, EVENT_TYPES):
        raise ValueError(f"event must be one of {[t.__name__ for t in EVENT_TYPES]}, got {event!r}")
    if isinstance(event, Received):
        m = event.message
        if isinstance(m, Request):
            if m.src == state.vehicle:
                raise ValueError(f"vehicle {state.vehicle} received its own Request {m!r}")
        elif m.dst != state.vehicle:
            raise ValueError(f"message dst={m.dst} delivered to vehicle {state.vehicle}: {m!r}")


def _choose(variant: Variant, rows: tuple[Row, ...], d: _Draft, role: str, kind: str) -> Row:
    for row in rows:
        if all(GUARDS[g](d) for g in row.guards):
            return row
    raise ProtocolError(variant.name, role, d.role_state, kind, "no row's guard holds")


def step(
    state: MachineState,
    event: Event,
    config: ProtocolConfig,
    variant: Variant | None = None,
) -> tuple[MachineState, tuple[Action, ...], tuple[Transition, ...]]:
    """Feed one event to one machine (seed Section IV, Figure 2).

    Parameters
    ----------
    state
        The machine's current state.
    event
        ``FaultDetected``, ``RecoveryDetected``, ``WaypointReached``,
        ``Received(message, cost)`` or ``TimerFired(name, token)``.
    config
        Protocol configuration; ``config.variant`` picks the table.
    variant
        Overrides the table (tests plant bugs this way); default from ``config``.

    Returns
    -------
    (state, actions, transitions)
        The new state, the actions for the driver (in order) and every
        transition passed, transient states included.

    Raises
    ------
    ProtocolError
        No row handles the event in this state (names role, state and event).
    ValueError
        Malformed input (wrong types, a message for another vehicle, a missing cost).
    """
    _validate(state, event, config)
    var = variant if variant is not None else VARIANTS[config.variant]
    kind = event_kind(event)
    current = state.role_state
    role = var.roles.get(current, "?")
    if isinstance(event, TimerFired) and (event.name, event.token) not in state.timers:
        # cancelled or re-armed since: a stale fire is dropped
        return state, (Note(f"stale timer {event.name}#{event.token} in {current}"),), ()
    rows = var.table.get((current, kind))
    if rows is None:
        raise ProtocolError(var.name, role, current, kind)
    d = _Draft(state, event, config)
    if isinstance(event, TimerFired):
        del d.timer_dict[event.name]  # the fire consumes the timer
    row = _choose(var, rows, d, role, kind)
    if row.target == IGNORE:
        return state, (Note(f"ignored {kind} in {current}: {row.why}"),), ()
    transitions: list[Transition] = []
    trigger = kind
    for _ in range(len(var.transient) + 2):
        before = d.episode
        for name in row.effects:
            EFFECTS[name](d)
        if row.target == STAY:
            break
        episode = d.episode if d.episode is not None else before
        transitions.append(Transition(role, current, row.target, trigger, episode))
        current = d.role_state = row.target
        role = var.roles.get(current, "?")
        if current not in var.transient:
            break
        trigger = AUTO
        auto = var.table.get((current, AUTO))
        if auto is None:
            raise ProtocolError(var.name, role, current, AUTO)
        row = _choose(var, auto, d, role, AUTO)
    else:
        raise ProtocolError(var.name, role, current, AUTO, "transient states form a cycle")
    return d.freeze(), tuple(d.actions), tuple(transitions)
