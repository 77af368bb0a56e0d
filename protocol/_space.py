"""Local half of the exhaustive checker: interned machine states, memoized steps, dead messages.

The global explorer (:mod:`protocol.checker`) works on small ints.  This module
owns the objects behind them:

- local machine states (canonical up to timer-token renumbering),
- in-flight items ``(dst, message)`` and the driver events that deliver them,
- a memo of :func:`protocol.machine.step` per ``(local state, event)``: the step
  is pure, so every global state that contains the same machine reuses it,
- *dead* items: an item whose delivery is a no-op (same state, nothing sent) in
  the receiver's current local state AND in every local state the receiver can
  still reach, under any event of a finite universe that contains every event
  the model can produce.  Delivering, losing or duplicating a dead item changes
  nothing, so the explorer drops it at once; this is sound for every property it
  checks and it collapses the states that differ only in stale messages.
"""

from __future__ import annotations

from protocol.config import ProtocolConfig
from protocol.fsm import REQUESTER, Variant
from protocol.machine import MachineState, ProtocolError, step
from protocol.messages import (
    EPISODE_STRIDE,
    Accept,
    Confirm,
    Decline,
    Event,
    FaultDetected,
    Message,
    Offer,
    Received,
    RecoveryDetected,
    Request,
    Response,
    Send,
    TimerFired,
    WaypointReached,
)

__all__ = ["J_DRIFT", "J_IJ", "J_JI", "LocalSpace", "point_of"]

J_JI = 1.0  # every helper's line 2 of eq. (5) ...
J_IJ = {1: 0.5, 2: 1.5}  # ... and the requester's line 1 when i's move is better / worse
J_DRIFT = 0.25  # a refreshed J_ji below the offered J_ij = 0.5: the helper rejects


def point_of(vehicle: int) -> tuple[float, float]:
    """The p* vehicle ``vehicle`` asks for when it fails (values never matter)."""
    return (0.5, 0.5) if vehicle == 0 else (round(0.1 * vehicle, 6), 0.9)


def canonical(s: MachineState) -> MachineState:
    """Renumber timer tokens 1..k: token values only matter for equality (bisimilar)."""
    toks = sorted(t for _, t in s.timers)
    if s.timer_seq == len(toks) and toks == list(range(1, len(toks) + 1)):
        return s
    rank = {t: r + 1 for r, t in enumerate(toks)}
    fields = {n: getattr(s, n) for n in MachineState.__slots__}
    fields.update(timers=tuple((n, rank[t]) for n, t in s.timers), timer_seq=len(toks))
    return MachineState(**fields)


class LocalSpace:
    """Interning and memoized steps for the machines of one exploration."""

    NOOP_FLAG = "unhandled_event"

    def __init__(
        self,
        variant: Variant,
        config: ProtocolConfig,
        vehicles: int,
        requesters: tuple[int, ...],
        max_episodes: int,
        drift: bool,
    ) -> None:
        self.var, self.cfg, self.n = variant, config, vehicles
        self.max_episodes, self.drift = max_episodes, drift
        self.states: list[MachineState] = []
        self._sid: dict[MachineState, int] = {}
        # per local state: waiting without its timer armed, heading (peer, episode, p*),
        # timer events [(name, eid)], open requester episode
        self.unarmed: list[bool] = []
        self.heading: list[tuple | None] = []
        self.timers: list[tuple[tuple[str, int], ...]] = []
        self.items: list[tuple[int, Message]] = []
        self._iid: dict[tuple[int, Message], int] = {}
        self.deliveries: list[tuple[tuple[int, int], ...]] = []  # per item: (outcome, eid)
        self.outside: list[bool] = []
        self.item_dst: list[int] = []
        self.events: list[Event] = []
        self._eid: dict[Event, int] = {}
        self.memo: dict[tuple[int, int], tuple[int, tuple[int, ...], tuple[str, ...]]] = {}
        self.transitions: dict[tuple[int, int], tuple[tuple[str, str, str], ...]] = {}
        self._succ: dict[int, frozenset[int]] = {}
        self.dead_memo: dict[tuple[int, int], bool] = {}
        self._universe = self._build_universe(requesters)
        self.fault_eid = [self.eid(FaultDetected(point_of(v))) for v in range(vehicles)]
        self.recover_eid = self.eid(RecoveryDetected())
        self.reached_eid = self.eid(WaypointReached())

    def budget(self, vehicle: int) -> int:
        """Episodes ``vehicle`` may open: the requester ``max_episodes``, a failed helper one."""
        return self.max_episodes if vehicle == 0 else 1

    # ---- interning

    def eid(self, event: Event) -> int:
        k = self._eid.get(event)
        if k is None:
            k = self._eid[event] = len(self.events)
            self.events.append(event)
        return k

    def sid(self, s: MachineState) -> int:
        s = canonical(s)
        k = self._sid.get(s)
        if k is None:
            k = self._sid[s] = len(self.states)
            self.states.append(s)
            timer = self.var.waiting.get(s.role_state)
            self.unarmed.append(timer is not None and timer not in dict(s.timers))
            moving = s.role_state == "MovingToWaypoint"
            self.heading.append((s.peer, s.episode, s.p_star) if moving else None)
            self.timers.append(
                tuple(
                    (name, self.eid(TimerFired(name, tok)))
                    for name, tok in s.timers
                    if name != "rerequest" or s.episode_counter < self.budget(s.vehicle)
                )
            )
        return k

    def iid(self, dst: int, m: Message) -> int:
        key = (dst, m)
        k = self._iid.get(key)
        if k is None:
            k = self._iid[key] = len(self.items)
            self.items.append(key)
            self.item_dst.append(dst)
            self.deliveries.append(self._delivery_events(m))
            # only messages of the model's universe may enter the global network:
            # the dead-item closure ranges over that universe
            self.outside.append(key not in self._universe_set)
        return k

    def _delivery_events(self, m: Message) -> tuple[tuple[int, int], ...]:
        if isinstance(m, Request):
            return ((0, self.eid(Received(m, J_JI))),)
        if isinstance(m, Response):
            return tuple((o, self.eid(Received(m, c))) for o, c in J_IJ.items())
        if isinstance(m, Offer) and self.drift:
            return ((0, self.eid(Received(m))), (3, self.eid(Received(m, J_DRIFT))))
        return ((0, self.eid(Received(m))),)

    def _build_universe(self, requesters: tuple[int, ...]) -> dict[int, tuple[int, ...]]:
        """Every delivery event any vehicle can get, per receiver (a superset)."""
        vs = range(self.n)
        eps = [r * EPISODE_STRIDE + c for r in requesters for c in range(1, self.budget(r) + 1)]
        self._universe_set: set[tuple[int, Message]] = set()
        for r in requesters:
            for c in range(1, self.budget(r) + 1):
                for d in vs:
                    if d != r:
                        req = Request(r, point_of(r), r * EPISODE_STRIDE + c)
                        self._universe_set.add((d, req))
        for s in vs:
            for d in vs:
                if s == d:
                    continue
                for e in eps:
                    self._universe_set.add((d, Response(s, d, J_JI, e)))
                    for j in J_IJ.values():
                        self._universe_set.add((d, Offer(s, d, j, e)))
                    for cls in (Accept, Decline, Confirm):
                        self._universe_set.add((d, cls(s, d, e)))
        per: dict[int, list[int]] = {d: [] for d in vs}
        for d, m in sorted(self._universe_set, key=repr):
            per[d].extend(eid for _, eid in self._delivery_events(m))
        return {d: tuple(e) for d, e in per.items()}

    # ---- steps

    def run(self, k: int, e: int) -> tuple[int, tuple[int, ...], tuple[str, ...]]:
        """Memoized step of local state ``k`` on event ``e``: (state, sent items, flags)."""
        key = (k, e)
        hit = self.memo.get(key)
        if hit is not None:
            return hit
        s, event = self.states[k], self.events[e]
        try:
            s2, actions, transitions = step(s, event, self.cfg, self.var)
        except ProtocolError:
            out = (k, (), (self.NOOP_FLAG,))
            self.memo[key] = out
            return out
        sends: list[int] = []
        flags: list[str] = []
        is_open = self.var.roles.get(s.role_state) == REQUESTER and s.role_state != "Waiting"
        for a in actions:
            if not isinstance(a, Send):
                continue
            m = a.message
            if isinstance(m, Request):
                sends += [self.iid(v, m) for v in range(self.n) if v != m.src]
                if is_open:
                    flags.append("two_open_episodes")
                continue
            sends.append(self.iid(m.dst, m))
            if isinstance(m, Accept):
                got = event.message if isinstance(event, Received) else None
                if not (
                    isinstance(got, Offer)
                    and (got.src, got.dst, got.episode) == (m.dst, m.src, m.episode)
                ):
                    flags.append("accept_without_offer")
        if (
            self.var.uses_episodes
            and transitions
            and isinstance(event, Received)
            and self._closed_for(s, event.message)
        ):
            flags.append("closed_episode_effect")
        out = (self.sid(s2), tuple(sends), tuple(flags))
        self.memo[key] = out
        self.transitions[key] = tuple((t.from_state, t.to_state, t.trigger) for t in transitions)
        return out

    def _closed_for(self, s: MachineState, m: Message) -> bool:
        """Whether receiver ``s`` has closed the episode of ``m``, by its own knowledge."""
        if self.var.roles.get(s.role_state) == REQUESTER:
            return not isinstance(m, Request) and m.episode != s.episode
        seen = dict(s.last_episodes).get(m.src, -1)
        if isinstance(m, Request):
            return m.episode <= seen
        return m.episode <= seen and not (m.src == s.peer and m.episode == s.episode)

    def local_events(self, k: int) -> list[int]:
        """Every event local state ``k`` may see: its universe, timers and environment."""
        s = self.states[k]
        evs = list(self._universe[s.vehicle])
        evs += [e for _, e in self.timers[k]]
        if not s.faulty and s.episode_counter == 0:
            evs.append(self.fault_eid[s.vehicle])
        if s.faulty:
            evs.append(self.recover_eid)
        if s.role_state == "MovingToWaypoint":
            evs.append(self.reached_eid)
        return evs

    def successors(self, k: int) -> frozenset[int]:
        """Local states reachable from ``k`` in one step (any event)."""
        out = self._succ.get(k)
        if out is None:
            out = self._succ[k] = frozenset(self.run(k, e)[0] for e in self.local_events(k))
        return out

    def dead(self, k: int, item: int) -> bool:
        """Whether ``item`` is a no-op for receiver state ``k`` and all its futures."""
        key = (k, item)
        hit = self.dead_memo.get(key)
        if hit is not None:
            return hit
        # iterative closure: dead iff a no-op in every reachable local state
        branches = self.deliveries[item]
        seen = {k}
        todo = [k]
        result = True
        while todo and result:
            c = todo.pop()
            known = self.dead_memo.get((c, item))
            if known is False:
                result = False
                break
            if known is True:
                continue
            for _, e in branches:
                if self.run(c, e) != (c, (), ()):
                    result = False
                    break
            if result:
                for c2 in self.successors(c):
                    if c2 not in seen:
                        seen.add(c2)
                        todo.append(c2)
        if result:
            for c in seen:
                self.dead_memo[(c, item)] = True
        self.dead_memo[key] = result
        return result
