"""The help protocol's safety properties, defined once for every checker (seed Section IV).

Two drivers check the same properties: the run-time :class:`protocol.invariants.Monitor`
(fed by the simulator, one step at a time) and the exhaustive
:func:`protocol.checker.explore` (every interleaving).  Both evaluate the functions of
this module on the data they hold, so a ``violations_<name>`` column of a sweep's
``runs`` table and a checker counterexample of the same name mean the same thing.

A property is of one of four kinds:

``state``
    holds of a fleet configuration: every vehicle's :class:`~protocol.machine.MachineState`
    and the messages in flight (``(destination, message)`` pairs not yet handled);
``step``
    holds of one machine's step: the state before, the event, the actions and the
    transitions it returned;
``timed``
    needs the clock (the monitor only: the checker makes no timing assumption);
``terminal``
    needs to know that nothing can happen any more (the checker only).

The definitions (also in ``docs/protocol.md``, section "Properties"):

``double_assignment``
    two vehicles head for the p* of one (requester, episode) at the same time;
``double_assignment_across_episodes``
    two vehicles head for the same point for one requester but different episodes;
``double_point``
    two vehicles hold waypoints to the same point for different requesters;
``orphan``
    a vehicle heads for a waypoint of (requester r, episode e), r does not count that
    vehicle as assigned for e (:func:`assigned`), and no message of e in flight between
    the two would change its receiver's machine (:func:`acts`: nothing on its way can
    change that);
``timer_not_armed``
    a machine in a waiting state without that state's timer armed;
``one_open_episode``
    a requester broadcasts a Request of a new episode while one of its own is open;
``accept_without_offer``
    an Accept sent in a step other than the delivery of an Offer to that helper, from
    that requester, for that episode;
``closed_episode_effect`` (variants that use episodes)
    a message of an episode its receiver has closed causes a transition;
``unhandled_event`` (checker)
    a step raised :class:`~protocol.machine.ProtocolError` (a table hole; in a simulation
    the run ends with status ``error``);
``liveness`` (monitor)
    a vehicle stayed in a waiting state longer than its timeout plus a margin;
``deadlock`` (checker)
    nothing can happen (no message in flight, no timer armed) but a machine waits.

One concept: the registry and the functions it names are kept together so the monitor
and the checker cannot evaluate different definitions.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

from protocol.config import ProtocolConfig
from protocol.fsm import REQUESTER, Variant
from protocol.machine import MachineState, ProtocolError, Transition, step
from protocol.messages import (
    Accept,
    Action,
    Event,
    Message,
    Offer,
    Received,
    Request,
    Response,
    Send,
    episode_label,
)

__all__ = [
    "CHECKED",
    "MONITORED",
    "PROPERTIES",
    "Finding",
    "Heading",
    "Property",
    "acts",
    "assigned",
    "closed_for",
    "heading",
    "orphan_candidates",
    "orphan_findings",
    "pair_findings",
    "state_findings",
    "step_findings",
    "timer_findings",
]

MOVING = "MovingToWaypoint"


@dataclass(frozen=True, slots=True)
class Property:
    """One property: its name, kind, one-line definition and who checks it."""

    name: str
    kind: str  # "state" | "step" | "timed" | "terminal"
    summary: str
    monitor: bool = True
    checker: bool = True
    episodes_only: bool = False  # only for variants whose guards read episode ids

    def applies(self, variant: Variant) -> bool:
        """Whether ``variant`` is held to this property."""
        return variant.uses_episodes or not self.episodes_only


_ALL = (
    Property(
        "double_assignment",
        "state",
        "two vehicles head for the p* of one (requester, episode) at the same time",
    ),
    Property(
        "double_assignment_across_episodes",
        "state",
        "two vehicles head for the same point for one requester but different episodes",
    ),
    Property(
        "double_point",
        "state",
        "two vehicles hold waypoints to the same point for different requesters",
    ),
    Property(
        "orphan",
        "state",
        "a vehicle heads for a waypoint of (r, e), r does not count it as assigned for e, "
        "and no message of e in flight between the two would change its receiver",
    ),
    Property("timer_not_armed", "state", "a machine in a waiting state without its timer"),
    Property(
        "one_open_episode",
        "step",
        "a requester broadcasts a Request of a new episode while one of its own is open",
    ),
    Property(
        "accept_without_offer",
        "step",
        "an Accept sent other than on the delivery of an Offer to that helper, from that "
        "requester, for that episode",
    ),
    Property(
        "closed_episode_effect",
        "step",
        "a message of an episode its receiver has closed causes a transition",
        episodes_only=True,
    ),
    Property(
        "unhandled_event",
        "step",
        "a step raised ProtocolError (a table hole; in a simulation the run errors)",
        monitor=False,
    ),
    Property(
        "liveness",
        "timed",
        "a vehicle stayed in a waiting state longer than its timeout plus a margin",
        checker=False,
    ),
    Property(
        "deadlock",
        "terminal",
        "nothing can happen (no message in flight, no timer armed) but a machine waits",
        monitor=False,
    ),
)

#: Every property by name, in the order reports list them.
PROPERTIES: Mapping[str, Property] = MappingProxyType({p.name: p for p in _ALL})
#: What the run-time monitor checks (the ``violations_<name>`` columns of ``runs``).
MONITORED: tuple[str, ...] = tuple(p.name for p in _ALL if p.monitor)
#: What the exhaustive checker checks.
CHECKED: tuple[str, ...] = tuple(p.name for p in _ALL if p.checker)


@dataclass(frozen=True, slots=True)
class Finding:
    """A property broken by a configuration or a step.

    ``key`` identifies the situation (which vehicles, which episode): a monitor reports
    a state property once per key while it holds, not once per step.
    """

    property: str
    key: tuple[object, ...]
    vehicle: int
    episode: int | None
    detail: str


#: What a vehicle in ``MovingToWaypoint`` heads for: (requester, episode, point).
Heading = tuple[int, int, tuple[float, float]]


def heading(s: MachineState) -> Heading | None:
    """``(requester, episode, p*)`` of a machine holding a waypoint, else ``None``.

    A driver sets the waypoint on entering ``MovingToWaypoint`` and clears it on leaving
    (the tables' ``set_waypoint`` / ``clear_waypoint`` effects), so the machine state
    tells whether the vehicle holds one.
    """
    if s.role_state != MOVING or s.peer is None or s.episode is None or s.p_star is None:
        return None  # (a machine in MovingToWaypoint always has all three)
    return (s.peer, s.episode, s.p_star)


def assigned(s: MachineState) -> tuple[int, int] | None:
    """The ``(helper, episode)`` a vehicle counts as heading for its own point, if any.

    Only variants that remember whom they confirmed fill ``served``; a ``paper``
    requester keeps no such record, so a ``paper`` helper is an orphan as soon as its
    Accept has arrived.
    """
    return s.served


States = Sequence[MachineState] | Mapping[int, MachineState]


def _items(states: States) -> Iterable[tuple[int, MachineState]]:
    return states.items() if isinstance(states, Mapping) else enumerate(states)


def _get(states: States, v: int | None) -> MachineState | None:
    if v is None:
        return None
    if isinstance(states, Mapping):
        return states.get(v)
    return states[v] if 0 <= v < len(states) else None


def timer_findings(variant: Variant, states: States) -> list[Finding]:
    """``timer_not_armed`` for every machine of ``states`` (by vehicle id)."""
    out = []
    for v, s in _items(states):
        timer = variant.waiting.get(s.role_state)
        if timer is not None and timer not in dict(s.timers):
            out.append(
                Finding(
                    "timer_not_armed",
                    (v, s.role_state),
                    v,
                    s.episode,
                    f"vehicle {v} in {s.role_state} without a {timer} timer",
                )
            )
    return out


def pair_findings(heads: Iterable[tuple[int, Heading]]) -> list[Finding]:
    """The double-assignment properties among vehicles holding waypoints.

    ``heads`` lists ``(vehicle, heading)`` of every vehicle holding one.
    """
    heads = sorted(heads)
    out = []
    for a in range(len(heads)):
        va, (ra, ea, xa) = heads[a]
        for b in range(a + 1, len(heads)):
            vb, (rb, eb, xb) = heads[b]
            if (ra, ea) == (rb, eb):
                name, detail = (
                    "double_assignment",
                    f"vehicles {va} and {vb} head for {episode_label(ea)}",
                )
            elif xa != xb:
                continue
            elif ra == rb:
                name = "double_assignment_across_episodes"
                la, lb = episode_label(ea), episode_label(eb)
                detail = f"vehicles {va} ({la}) and {vb} ({lb}) head for {xa} of {ra}"
            else:
                name = "double_point"
                detail = f"vehicles {va} (for {ra}) and {vb} (for {rb}) head for {xa}"
            out.append(Finding(name, (va, vb, ea, eb), vb, eb, detail))
    return out


def orphan_candidates(
    states: States, heads: Iterable[tuple[int, Heading]]
) -> list[tuple[int, int, int]]:
    """``(helper, requester, episode)`` holding a waypoint its requester does not count."""
    out = []
    for h, (r, e, _) in heads:
        s = _get(states, r)
        if s is None or assigned(s) != (h, e):
            out.append((h, r, e))
    return out


def acts(variant: Variant, config: ProtocolConfig, s: MachineState, m: Message) -> bool:
    """Whether delivering ``m`` would change receiver ``s``'s machine, under some cost.

    The ``orphan`` property's "nothing in flight can change that": a message its receiver
    ignores (or only answers) changes nothing.  A Response is tried with a cost on
    either side of its ``J_ji``, so both outcomes of eq. (5) are covered.
    """
    if isinstance(m, Response):
        costs: tuple[float | None, ...] = (m.j_ji - 1.0, m.j_ji + 1.0)
    elif isinstance(m, Request):
        costs = (1.0,)
    else:
        costs = (None,)
    for cost in costs:
        try:
            s2 = step(s, Received(m, cost), config, variant)[0]
        except ProtocolError:
            return True  # a table hole: the checker reports it as such
        if s2 != s:
            return True
    return False


def orphan_findings(
    variant: Variant,
    config: ProtocolConfig,
    states: States,
    candidates: Iterable[tuple[int, int, int]],
    in_flight: Iterable[tuple[int, Message]],
) -> list[Finding]:
    """``orphan`` for the candidates with no message of their episode in flight between
    the two that its receiver would act on (:func:`acts`)."""
    candidates = list(candidates)
    if not candidates:
        return []
    links: dict[tuple[int, int, int], list[tuple[int, Message]]] = {}
    for d, m in in_flight:
        links.setdefault((m.episode, min(m.src, d), max(m.src, d)), []).append((d, m))
    out = []
    for h, r, e in candidates:
        pending = links.get((e, min(h, r), max(h, r)), ())
        receivers = ((_get(states, d), m) for d, m in pending)
        if not any(acts(variant, config, s, m) for s, m in receivers if s is not None):
            out.append(
                Finding("orphan", (h, r, e), h, e,
                        f"vehicle {h} heads for {episode_label(e)}, {r} does not count it")
            )  # fmt: skip
    return out


def state_findings(
    variant: Variant,
    config: ProtocolConfig,
    states: States,
    in_flight: Iterable[tuple[int, Message]] = (),
) -> list[Finding]:
    """Every state property broken by a fleet configuration (see module docstring).

    Parameters
    ----------
    variant, config
        The protocol variant the machines run and their configuration.
    states
        Machine state of each vehicle: a sequence indexed by vehicle id, or a mapping.
    in_flight
        ``(destination, message)`` of every message sent and not yet handled.
    """
    heads = [(v, h) for v, s in _items(states) if (h := heading(s)) is not None]
    out = timer_findings(variant, states) + pair_findings(heads)
    return out + orphan_findings(variant, config, states, orphan_candidates(states, heads),
                                 in_flight)  # fmt: skip


def closed_for(variant: Variant, s: MachineState, m: Message) -> bool:
    """Whether receiver ``s`` has closed the episode of ``m``, by its own knowledge.

    A requester has closed every episode but its open one; a helper every episode up to
    the highest it noted from that requester (``last_episodes``), except the one it
    serves.
    """
    if variant.roles.get(s.role_state) == REQUESTER:
        return not isinstance(m, Request) and m.episode != s.episode
    seen = dict(s.last_episodes).get(m.src, -1)
    if isinstance(m, Request):
        return m.episode <= seen
    return m.episode <= seen and not (m.src == s.peer and m.episode == s.episode)


def step_findings(
    variant: Variant,
    vehicle: int,
    before: MachineState,
    event: Event,
    actions: Iterable[Action],
    transitions: Sequence[Transition],
) -> list[Finding]:
    """Every step property broken by one step of ``vehicle`` (see module docstring)."""
    out = []
    is_open = variant.roles.get(before.role_state) == REQUESTER and before.episode is not None
    got = event.message if isinstance(event, Received) else None
    for a in actions:
        if not isinstance(a, Send):
            continue
        m = a.message
        if isinstance(m, Request):
            if is_open and m.episode != before.episode:
                out.append(
                    Finding(
                        "one_open_episode",
                        (vehicle, m.episode),
                        vehicle,
                        m.episode,
                        f"Request of {episode_label(m.episode)} while "
                        f"{episode_label(before.episode)} is open",
                    )
                )
        elif isinstance(m, Accept) and not (
            isinstance(got, Offer) and (got.src, got.dst, got.episode) == (m.dst, m.src, m.episode)
        ):
            out.append(
                Finding(
                    "accept_without_offer",
                    (vehicle, m.dst, m.episode),
                    vehicle,
                    m.episode,
                    f"Accept to {m.dst} of {episode_label(m.episode)} not in answer to its Offer",
                )
            )
    if (
        got is not None
        and transitions
        and variant.uses_episodes
        and closed_for(variant, before, got)
    ):
        out.append(
            Finding(
                "closed_episode_effect",
                (vehicle, got.episode),
                vehicle,
                got.episode,
                f"{type(got).__name__} from {got.src} of closed {episode_label(got.episode)} "
                f"changed {before.role_state}",
            )
        )
    return out
