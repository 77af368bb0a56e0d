"""Run-time invariants of the help protocol, for any driver (seed Section IV).

A :class:`Monitor` is fed what every step of every vehicle reports: the time,
the vehicle, the event it was given, the transitions and the actions.  It keeps
its own book (which timers are armed, who heads where, which Offers were sent,
which episodes each vehicle has closed) and records a frozen
:class:`Violation` whenever a property breaks:

``one_open_episode``
    a requester broadcasts a Request while another episode of it is open;
``accept_without_offer``
    an Accept not preceded by an Offer to that helper for that episode;
``double_assignment``
    two vehicles head for the p* of one episode at the same time;
``double_assignment_across_episodes``
    two vehicles head for the same point for different episodes;
``timer_not_armed``
    a vehicle in a waiting state without that state's timer armed;
``closed_episode_effect`` (variants that use episodes)
    a message of an episode its receiver has closed caused a transition;
``liveness``
    a vehicle stayed in a waiting state longer than its timeout plus ``margin``.

It also counts coverage: ``DeclinePending`` entries, each ``timeout:<name>``
fired, late Accepts, duplicate deliveries, closed-episode messages.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

from protocol.config import ProtocolConfig
from protocol.fsm import HELPER, REQUESTER, VARIANTS, Variant
from protocol.machine import Transition
from protocol.messages import (
    Accept,
    Action,
    CancelTimer,
    ClearWaypoint,
    Event,
    Offer,
    Received,
    Request,
    Response,
    Send,
    SetWaypoint,
    StartTimer,
    TimerFired,
)

__all__ = ["MONITORED", "Monitor", "Violation"]

MONITORED = (
    "one_open_episode",
    "accept_without_offer",
    "double_assignment",
    "double_assignment_across_episodes",
    "timer_not_armed",
    "closed_episode_effect",
    "liveness",
)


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
    """What the monitor knows of one vehicle (mutable, private)."""

    state: str
    timers: dict[str, int]
    since: float = 0.0  # start of the current stay in a waiting state
    late: bool = False  # liveness already reported for this stay
    open_episode: int | None = None
    offer: tuple[int, int] | None = None  # (helper, episode) of the outstanding Offer
    serving: tuple[int, int] | None = None  # (requester, episode) being served
    heading: tuple[int, tuple[float, float]] | None = None  # (episode, point)


class Monitor:
    """Checks the protocol invariants on a stream of steps.

    Parameters
    ----------
    config
        The protocol configuration the vehicles run (variant, timeouts).
    margin
        Slack (seconds) added to each timeout before a stay counts as too long.
    variant
        Overrides the variant of ``config`` (a planted-bug table).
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
        self._books: dict[int, _Book] = {}
        self._violations: list[Violation] = []
        self._counters: Counter[str] = Counter()
        self._offers: set[tuple[int, int, int]] = set()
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

    def _flag(self, t: float, prop: str, vehicle: int, episode: int | None, detail: str) -> None:
        v = Violation(float(t), prop, vehicle, episode, detail)
        self._violations.append(v)
        self._counters[f"violation:{prop}"] += 1
        self._new.append(v)

    def observe(
        self,
        t: float,
        vehicle: int,
        event: Event,
        transitions: Iterable[Transition],
        actions: Iterable[Action],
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
        transitions, actions
            What the step returned.
        """
        self._new = []
        transitions, actions = tuple(transitions), tuple(actions)
        b = self._book(vehicle)
        before = b.state
        self._on_event(t, vehicle, b, event, bool(transitions))
        for tr in transitions:
            if tr.to_state == "DeclinePending":
                self._counters["DeclinePending"] += 1
            self._counters["transitions"] += 1
        if transitions:
            b.state = transitions[-1].to_state
            if self.var.roles.get(b.state) == HELPER and b.state == "AcceptingRequests":
                b.serving = None
            if before == "MovingToWaypoint" and b.state != "MovingToWaypoint":
                b.heading = None
        restarted = set()
        for a in actions:
            self._on_action(t, vehicle, b, a, restarted)
        role = self.var.roles.get(b.state)
        if role == HELPER or b.state == "Waiting":
            b.open_episode = b.offer = None
        if role == REQUESTER:
            b.serving = None
        timer = self.var.waiting.get(b.state)
        if b.state != before or (timer is not None and timer in restarted):
            b.since, b.late = float(t), False
        if timer is not None and timer not in b.timers:
            ep = transitions[-1].episode if transitions else None
            self._flag(t, "timer_not_armed", vehicle, ep, f"in {b.state} without a {timer} timer")
        self._check_liveness(t)
        return tuple(self._new)

    def finish(self, t: float) -> tuple[Violation, ...]:
        """End of run at time ``t``: report stays in waiting states that never ended."""
        self._new = []
        self._check_liveness(t)
        return tuple(self._new)

    # ---- internals

    def _closed(self, vehicle: int, b: _Book, m: object) -> bool:
        episode = getattr(m, "episode", None)
        if self.var.roles.get(b.state) == REQUESTER:
            return not isinstance(m, Request) and episode != b.open_episode
        seen = self._served_max.get((vehicle, m.src), -1)  # type: ignore[attr-defined]
        if isinstance(m, Request):
            return episode <= seen
        return episode <= seen and b.serving != (m.src, episode)  # type: ignore[attr-defined]

    def _on_event(self, t: float, vehicle: int, b: _Book, event: Event, changed: bool) -> None:
        if isinstance(event, TimerFired):
            if b.timers.get(event.name) == event.token:
                del b.timers[event.name]
                self._counters[f"timeout:{event.name}"] += 1
            else:
                self._counters["stale_timer"] += 1
            return
        if not isinstance(event, Received):
            return
        m = event.message
        self._delivered[(vehicle, m)] += 1
        if self._delivered[(vehicle, m)] > self._sent[m]:
            self._counters["duplicates"] += 1
        if isinstance(m, Accept) and b.offer != (m.src, m.episode):
            self._counters["late_accept"] += 1
        if self._closed(vehicle, b, m):
            self._counters["closed_episode_messages"] += 1
            if self.var.uses_episodes and changed:
                detail = f"{type(m).__name__} from {m.src} changed {b.state}"
                self._flag(t, "closed_episode_effect", vehicle, m.episode, detail)

    def _on_action(self, t: float, vehicle: int, b: _Book, a: Action, restarted: set) -> None:
        if isinstance(a, StartTimer):
            b.timers[a.name] = a.token
            restarted.add(a.name)
        elif isinstance(a, CancelTimer):
            b.timers.pop(a.name, None)
        elif isinstance(a, SetWaypoint):
            for u, other in self._books.items():
                if u == vehicle or other.heading is None:
                    continue
                if other.heading[0] == a.episode:
                    detail = f"vehicles {u} and {vehicle} head for episode {a.episode}"
                    self._flag(t, "double_assignment", vehicle, a.episode, detail)
                elif other.heading[1] == a.point:
                    detail = f"vehicle {u} (episode {other.heading[0]}) also heads for {a.point}"
                    self._flag(t, "double_assignment_across_episodes", vehicle, a.episode, detail)
            b.heading = (a.episode, a.point)
        elif isinstance(a, ClearWaypoint):
            b.heading = None
        elif isinstance(a, Send):
            self._on_send(t, vehicle, b, a.message)

    def _on_send(self, t: float, vehicle: int, b: _Book, m: object) -> None:
        self._sent[m] += 1
        self._counters["messages_sent"] += 1
        if isinstance(m, Request):
            if b.open_episode is not None and b.open_episode != m.episode:
                detail = f"Request of episode {m.episode} while {b.open_episode} is open"
                self._flag(t, "one_open_episode", vehicle, m.episode, detail)
            b.open_episode = m.episode
        elif isinstance(m, Offer):
            self._offers.add((m.src, m.dst, m.episode))
            b.offer = (m.dst, m.episode)
        elif isinstance(m, Response):
            b.serving = (m.dst, m.episode)
            key = (vehicle, m.dst)
            self._served_max[key] = max(self._served_max.get(key, -1), m.episode)
        elif isinstance(m, Accept) and (m.dst, m.src, m.episode) not in self._offers:
            detail = f"Accept to {m.dst} without an Offer of episode {m.episode}"
            self._flag(t, "accept_without_offer", vehicle, m.episode, detail)

    def _check_liveness(self, t: float) -> None:
        for v, b in self._books.items():
            timer = self.var.waiting.get(b.state)
            if timer is None or b.late:
                continue
            limit = self.config.timer_delay(timer) + self.margin
            if t - b.since > limit:
                b.late = True
                detail = f"in {b.state} for {t - b.since:.3g} s > {limit:.3g} s"
                self._flag(t, "liveness", v, b.open_episode, detail)
