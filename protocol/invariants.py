"""The run-time monitor of the help protocol, for any driver (seed Section IV).

A :class:`Monitor` is fed what every step of every vehicle reports: the time, the vehicle,
the event it was given, the transitions, the actions and the machine state after the
step; and, by the network, every message put in flight or dropped before delivery.  It
checks the properties of :mod:`protocol.properties` that need no global knowledge
(``MONITORED``) with the same functions the exhaustive checker uses, on the fleet's
machine states and the messages in flight, and records a frozen :class:`Violation`
when one breaks.  A state property (two vehicles heading for one point, an orphan ...)
is reported once when it starts to hold for a given set of vehicles and episode, not
at every step while it lasts; ``liveness`` (a stay in a waiting state longer than its
timeout plus ``margin``) is the one property that needs the clock.

It also counts coverage: ``DeclinePending`` entries, each ``timeout:<name>`` fired,
late Accepts, duplicate deliveries, messages of closed episodes, stale timers.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

from protocol.config import ProtocolConfig
from protocol.fsm import HELPER, REQUESTER, VARIANTS, Variant
from protocol.machine import MachineState, Transition, initial_state
from protocol.messages import (
    Accept,
    Action,
    CancelTimer,
    Event,
    Message,
    Offer,
    Received,
    Request,
    Response,
    Send,
    StartTimer,
    TimerFired,
)
from protocol.properties import (
    MONITORED,
    Finding,
    Heading,
    heading,
    orphan_candidates,
    orphan_findings,
    pair_findings,
    step_findings,
    timer_findings,
)

__all__ = ["MONITORED", "Monitor", "Violation"]


@dataclass(frozen=True, slots=True)
class Violation:
    """One broken property: when, which, who, in which episode, and why."""

    t: float
    property: str
    vehicle: int
    episode: int | None
    detail: str


@dataclass
class _Book:
    """What the monitor counts of one vehicle (coverage and liveness; mutable, private)."""

    state: str
    timers: dict[str, int]
    since: float = 0.0  # start of the current stay in a waiting state
    late: bool = False  # liveness already reported for this stay
    episode: int | None = None  # episode of the last transition (for liveness details)
    open_episode: int | None = None  # the requester's episode, from its Requests
    delays: dict[str, float] | None = None  # delay of the last start of each timer
    offer: tuple[int, int] | None = None  # (helper, episode) of the outstanding Offer
    serving: tuple[int, int] | None = None  # (requester, episode) being served


class Monitor:
    """Checks the protocol's properties on a stream of steps.

    Parameters
    ----------
    config
        The protocol configuration the vehicles run (variant, timeouts).
    margin
        Slack (seconds) added to each timeout before a stay counts as too long.
    variant
        Overrides the variant of ``config`` (a planted-bug table).

    The driver calls :meth:`observe` after every step, and :meth:`in_flight` /
    :meth:`gone` as the network puts a copy of a message in flight or loses one it
    had put in flight (a delivery is seen as the ``Received`` event of a step).
    """

    def __init__(
        self, config: ProtocolConfig, *, margin: float = 0.5, variant: Variant | None = None
    ) -> None:
        if not isinstance(config, ProtocolConfig):
            raise ValueError(f"config must be a ProtocolConfig, got {config!r}")
        if not margin >= 0.0:
            raise ValueError(f"margin must be >= 0, got {margin!r}")
        self.config, self.margin = config, float(margin)
        self.var = variant if variant is not None else VARIANTS[config.variant]
        self._states: dict[int, MachineState] = {}
        self._heads: dict[int, Heading] = {}
        self._flying: Counter[tuple[int, Message]] = Counter()
        self._holding: set[tuple[str, tuple[object, ...]]] = set()  # state findings now holding
        self._timer_holding: dict[int, tuple[object, ...]] = {}
        self._books: dict[int, _Book] = {}
        self._violations: list[Violation] = []
        self._counters: Counter[str] = Counter()
        self._sent: Counter[object] = Counter()
        self._delivered: Counter[tuple[int, object]] = Counter()
        self._served_max: dict[tuple[int, int], int] = {}  # (helper, requester) -> episode
        self._new: list[Violation] = []

    @property
    def violations(self) -> tuple[Violation, ...]:
        return tuple(self._violations)

    @property
    def counters(self) -> Mapping[str, int]:
        return MappingProxyType(dict(sorted(self._counters.items())))

    def _book(self, vehicle: int) -> _Book:
        b = self._books.get(vehicle)
        if b is None:
            b = self._books[vehicle] = _Book(self.var.initial, {})
        return b

    def _state(self, vehicle: int) -> MachineState:
        s = self._states.get(vehicle)
        if s is None:
            s = self._states[vehicle] = initial_state(vehicle, self.config)
        return s

    def _flag(self, t: float, f: Finding) -> None:
        v = Violation(float(t), f.property, f.vehicle, f.episode, f.detail)
        self._violations.append(v)
        self._counters[f"violation:{f.property}"] += 1
        self._new.append(v)

    # ---- the network

    def in_flight(self, dst: int, message: Message) -> None:
        """A copy of ``message`` to ``dst`` is on its way (one call per copy)."""
        self._flying[(dst, message)] += 1

    def gone(self, t: float, dst: int, message: Message) -> tuple[Violation, ...]:
        """A copy put in flight will never be handled (its receiver died, say)."""
        self._new = []
        self._take(dst, message)
        self._check_fleet(t)
        return tuple(self._new)

    def _take(self, dst: int, message: Message) -> None:
        key = (dst, message)
        if self._flying[key] > 1:
            self._flying[key] -= 1
        else:
            self._flying.pop(key, None)

    # ---- steps

    def observe(
        self,
        t: float,
        vehicle: int,
        event: Event,
        transitions: Iterable[Transition],
        actions: Iterable[Action],
        state: MachineState,
    ) -> tuple[Violation, ...]:
        """Record one step of ``vehicle`` at time ``t``; return the violations it caused.

        Parameters
        ----------
        t
            Simulation time of the step (non-decreasing across calls).
        vehicle
            The vehicle whose machine stepped.
        event
            The event given to :func:`protocol.machine.step` (a ``Received`` is a delivery).
        transitions, actions, state
            What the step returned: transitions, actions and the new machine state.
        """
        if not isinstance(state, MachineState) or state.vehicle != vehicle:
            raise ValueError(f"state must be vehicle {vehicle}'s MachineState, got {state!r}")
        self._new = []
        transitions, actions = tuple(transitions), tuple(actions)
        before = self._state(vehicle)
        if isinstance(event, Received):
            self._take(vehicle, event.message)
        for f in step_findings(self.var, vehicle, before, event, actions, transitions):
            self._flag(t, f)
        self._states[vehicle] = state
        h = heading(state)
        if h is None:
            self._heads.pop(vehicle, None)
        else:
            self._heads[vehicle] = h
        self._count(t, vehicle, event, transitions, actions)
        for f in timer_findings(self.var, {vehicle: state}):
            if self._timer_holding.get(vehicle) != f.key:
                self._flag(t, f)
            self._timer_holding[vehicle] = f.key
            break
        else:
            self._timer_holding.pop(vehicle, None)
        self._check_fleet(t)
        self._check_liveness(t)
        return tuple(self._new)

    def finish(self, t: float) -> tuple[Violation, ...]:
        """End of run at time ``t``: report stays in waiting states that never ended."""
        self._new = []
        self._check_fleet(t)
        self._check_liveness(t)
        return tuple(self._new)

    def _check_fleet(self, t: float) -> None:
        """The state properties among vehicles holding waypoints (protocol.properties)."""
        heads = sorted(self._heads.items())
        found = pair_findings(heads)
        cands = orphan_candidates(self._states, heads)
        if cands:
            found += orphan_findings(self.var, self.config, self._states, cands, self._flying)
        now = {(f.property, f.key) for f in found}
        for f in found:
            if (f.property, f.key) not in self._holding:
                self._flag(t, f)
        self._holding = now

    # ---- coverage counters and liveness

    def _closed(self, vehicle: int, b: _Book, m: Message) -> bool:
        episode = m.episode
        if self.var.roles.get(b.state) == REQUESTER:
            return not isinstance(m, Request) and episode != b.open_episode
        seen = self._served_max.get((vehicle, m.src), -1)
        if isinstance(m, Request):
            return episode <= seen
        return episode <= seen and b.serving != (m.src, episode)

    def _count(
        self,
        t: float,
        vehicle: int,
        event: Event,
        transitions: Sequence[Transition],
        actions: Sequence[Action],
    ) -> None:
        b = self._book(vehicle)
        before = b.state
        if isinstance(event, TimerFired):
            if b.timers.get(event.name) == event.token:
                del b.timers[event.name]
                self._counters[f"timeout:{event.name}"] += 1
            else:
                self._counters["stale_timer"] += 1
        elif isinstance(event, Received):
            m = event.message
            self._delivered[(vehicle, m)] += 1
            if self._delivered[(vehicle, m)] > self._sent[m]:
                self._counters["duplicates"] += 1
            if isinstance(m, Accept) and b.offer != (m.src, m.episode):
                self._counters["late_accept"] += 1
            if self._closed(vehicle, b, m):
                self._counters["closed_episode_messages"] += 1
        for tr in transitions:
            if tr.to_state == "DeclinePending":
                self._counters["DeclinePending"] += 1
            self._counters["transitions"] += 1
        if transitions:
            b.state = transitions[-1].to_state
            b.episode = transitions[-1].episode
            if b.state == "AcceptingRequests":
                b.serving = None
        restarted = set()
        for a in actions:
            if isinstance(a, StartTimer):
                b.timers[a.name] = a.token
                if b.delays is None:
                    b.delays = {}
                b.delays[a.name] = a.delay
                restarted.add(a.name)
            elif isinstance(a, CancelTimer):
                b.timers.pop(a.name, None)
            elif isinstance(a, Send):
                self._on_send(vehicle, b, a.message)
        role = self.var.roles.get(b.state)
        if role == HELPER or b.state == "Waiting":
            b.open_episode = b.offer = None
        if role == REQUESTER:
            b.serving = None
        timer = self.var.waiting.get(b.state)
        if b.state != before or (timer is not None and timer in restarted):
            b.since, b.late = float(t), False

    def _on_send(self, vehicle: int, b: _Book, m: Message) -> None:
        self._sent[m] += 1
        self._counters["messages_sent"] += 1
        if isinstance(m, Request):
            b.open_episode = m.episode
        elif isinstance(m, Offer):
            b.offer = (m.dst, m.episode)
        elif isinstance(m, Response):
            b.serving = (m.dst, m.episode)
            key = (vehicle, m.dst)
            self._served_max[key] = max(self._served_max.get(key, -1), m.episode)

    def _check_liveness(self, t: float) -> None:
        for v, b in self._books.items():
            timer = self.var.waiting.get(b.state)
            if timer is None or b.late:
                continue
            # the delay the timer was last started with (adaptive timeouts vary it)
            delay = (b.delays or {}).get(timer, self.config.timer_delay(timer))
            limit = delay + self.margin
            if t - b.since > limit:
                b.late = True
                detail = f"in {b.state} for {t - b.since:.3g} s > {limit:.3g} s"
                self._flag(t, Finding("liveness", (v, b.since), v, b.episode, detail))
