"""Local half of the exhaustive checker: interned machine states, memoized steps, dead messages.

The global explorer (:mod:`protocol.checker`) works on small ints.  This module owns the
objects behind them:

- local machine states (canonical up to timer-token renumbering),
- in-flight items ``(dst, message)`` and the driver events that deliver them,
- a memo of :func:`protocol.machine.step` per ``(local state, event)``, with the step
  properties of :mod:`protocol.properties` it breaks: the step is pure, so every global
  state that contains the same machine reuses it,
- *dead* items: an item whose delivery is a no-op (same state, nothing sent) in the
  receiver's current local state AND in every local state the receiver can still reach,
  under any event of a finite universe that contains every event the model can produce.
  Delivering, losing or duplicating a dead item changes nothing, so the explorer drops it
  at once; this is sound for every property it checks (a state property that holds with
  the item in flight also holds once the item has been delivered, which changes
  nothing) and it collapses the states that differ only in stale messages,
- renamings of vehicle ids (states, items), for the symmetry reduction.

One concept (the checker's local half); its interning, memoised steps, dead-message
rules and renamings share one state store.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from protocol.config import ProtocolConfig
from protocol.fsm import Variant
from protocol.machine import MachineState, ProtocolError, fault_point, step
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
from protocol.properties import Heading, heading, step_findings

__all__ = ["J_DRIFT", "J_IJ", "J_JI", "POINTS", "LocalSpace", "Model", "point_of"]

J_JI = 1.0  # every helper's line 2 of eq. (5) ...
J_IJ = {1: 0.5, 2: 1.5}  # ... and the requester's line 1 when i's move is better / worse
J_DRIFT = 0.25  # a refreshed J_ji below the offered J_ij = 0.5: the helper rejects
#: Which point each request names: each vehicle its own, requesters 0 and 1 one point,
#: or what the simulator's driver passes (:func:`protocol.machine.fault_point`).
POINTS = ("distinct", "shared", "driver")


def point_of(vehicle: int) -> tuple[float, float]:
    """The centroid vehicle ``vehicle`` asks for in the model (values never matter)."""
    return (0.5, 0.5) if vehicle == 0 else (round(0.1 * vehicle, 6), 0.9)


@dataclass(frozen=True)
class Model:
    """What the checker explores: who may fail, recover, and which point each request names.

    Vehicles ``0 .. requesters-1`` are requesters (each may detect ``faults`` failures and
    ``recoveries`` recoveries; a tuple gives each requester its own budget),
    ``requesters .. requesters+helpers-1`` helpers (with their own ``helper_faults`` /
    ``helper_recoveries``); every vehicle may open ``episodes`` (per requester if a tuple;
    a helper the largest)
    episodes and re-send ``polls`` messages to a helper it is held by.
    """

    requesters: int = 1
    helpers: int = 2
    faults: int | tuple[int, ...] = 1
    recoveries: int | tuple[int, ...] = 0
    helper_faults: int = 0
    helper_recoveries: int = 0
    episodes: int | tuple[int, ...] = 2
    polls: int = 1
    points: str = "driver"
    drift: bool = True
    fleet_episodes: int | None = None  # episodes all vehicles together may open

    @property
    def n(self) -> int:
        return self.requesters + self.helpers

    def _of(self, budget: int | tuple[int, ...], v: int, helper: int) -> int:
        if v >= self.requesters:
            return helper
        return budget[v] if isinstance(budget, tuple) else budget

    def fault_budget(self, v: int) -> int:
        return self._of(self.faults, v, self.helper_faults)

    def recovery_budget(self, v: int) -> int:
        return self._of(self.recoveries, v, self.helper_recoveries)

    def episode_budget(self, v: int) -> int:
        most = max(self.episodes) if isinstance(self.episodes, tuple) else self.episodes
        return self._of(self.episodes, v, most)

    def budgets(self, v: int) -> tuple[int, int, int]:
        """(faults, recoveries, episodes) of vehicle ``v``: equal budgets, interchangeable."""
        return self.fault_budget(v), self.recovery_budget(v), self.episode_budget(v)

    def may_fail(self, v: int) -> bool:
        return self.fault_budget(v) > 0

    def own_point(self, v: int) -> tuple[float, float]:
        """The point vehicle ``v``'s own centroid stands for."""
        if self.points == "shared" and v == 1:
            return point_of(0)
        return point_of(v)


def canonical(s: MachineState) -> MachineState:
    """Renumber timer tokens 1..k: token values only matter for equality (bisimilar)."""
    toks = sorted(t for _, t in s.timers)
    if s.timer_seq == len(toks) and toks == list(range(1, len(toks) + 1)):
        return s
    rank = {t: r + 1 for r, t in enumerate(toks)}
    return replace(s, timers=tuple((n, rank[t]) for n, t in s.timers), timer_seq=len(toks))


class LocalSpace:
    """Interning and memoized steps for the machines of one exploration."""

    NOOP_FLAG = "unhandled_event"

    def __init__(self, variant: Variant, config: ProtocolConfig, model: Model) -> None:
        self.var, self.cfg, self.model, self.n = variant, config, model, model.n
        self.states: list[MachineState] = []
        self._sid: dict[MachineState, int] = {}
        # per local state: timer events [(name, eid)] the model lets fire, the fault
        # event it would detect, its heading (or None), whether it is faulty
        self.timers: list[tuple[tuple[str, int], ...]] = []
        self.fault: list[int] = []
        self.heading: list[Heading | None] = []
        self.faulty: list[bool] = []
        self.items: list[tuple[int, Message]] = []
        self._iid: dict[tuple[int, Message], int] = {}
        self.deliveries: list[tuple[tuple[int, int], ...]] = []  # per item: (outcome, eid)
        self.item_dst: list[int] = []
        self.events: list[Event] = []
        self._eid: dict[Event, int] = {}
        self.memo: dict[tuple[int, int], tuple[int, tuple[int, ...], tuple[str, ...]]] = {}
        self.transitions: dict[tuple[int, int], tuple[tuple[str, str, str], ...]] = {}
        self._succ: dict[int, frozenset[int]] = {}
        self.dead_memo: dict[tuple[int, int], bool] = {}
        self._fault_ok: dict[int, bool] = {}
        self._universe_set: set[tuple[int, Message]] = set()
        self._universe = self._build_universe()
        self.recover_eid = self.eid(RecoveryDetected())
        self.reached_eid = self.eid(WaypointReached())
        self._ren_state: dict[tuple[int, ...], list[int]] = {}  # perm -> [renamed id or -1]
        self._ren_item: dict[tuple[int, ...], list[int]] = {}

    # ---- interning

    def eid(self, event: Event) -> int:
        k = self._eid.get(event)
        if k is None:
            k = self._eid[event] = len(self.events)
            self.events.append(event)
        return k

    def sid(self, s: MachineState) -> int:
        s = canonical(s)
        if s.polls > self.model.polls:
            # only "budget spent" matters to the model (it disables the poll timer), and
            # the machine's behaviour does not read the count: saturate it
            s = replace(s, polls=self.model.polls)
        k = self._sid.get(s)
        if k is None:
            k = self._sid[s] = len(self.states)
            self.states.append(s)
            h = heading(s)
            self.heading.append(h)
            self.faulty.append(s.faulty)
            budget = self.model.episode_budget(s.vehicle)
            self.timers.append(
                tuple(
                    (name, self.eid(TimerFired(name, tok)))
                    for name, tok in s.timers
                    if (name != "rerequest" or s.episode_counter < budget)
                    and (name != "poll" or s.polls < self.model.polls)
                )
            )
            self.fault.append(self.eid(FaultDetected(self._fault_point(s, h))))
        return k

    def _fault_point(self, s: MachineState, h: Heading | None) -> tuple[float, float]:
        own = self.model.own_point(s.vehicle)
        if self.model.points != "driver":
            return own
        return fault_point(self.var, own, None if h is None else h[2])

    def iid(self, dst: int, m: Message) -> int:
        key = (dst, m)
        k = self._iid.get(key)
        if k is None:
            if key not in self._universe_set:
                # the dead-item closure ranges over the universe: nothing may leave it
                raise RuntimeError(f"{key} lies outside the checker's universe")
            k = self._iid[key] = len(self.items)
            self.items.append(key)
            self.item_dst.append(dst)
            self.deliveries.append(self._delivery_events(m))
        return k

    def _delivery_events(self, m: Message) -> tuple[tuple[int, int], ...]:
        if isinstance(m, Request):
            return ((0, self.eid(Received(m, J_JI))),)
        if isinstance(m, Response):
            return tuple((o, self.eid(Received(m, c))) for o, c in J_IJ.items())
        if isinstance(m, Offer) and self.model.drift:
            return ((0, self.eid(Received(m))), (3, self.eid(Received(m, J_DRIFT))))
        return ((0, self.eid(Received(m))),)

    def _build_universe(self) -> dict[int, tuple[int, ...]]:
        """Every delivery event any vehicle can get, per receiver (a superset)."""
        model = self.model
        vs = range(self.n)
        askers = [v for v in vs if model.may_fail(v)]
        eps = [
            r * EPISODE_STRIDE + c for r in askers for c in range(1, model.episode_budget(r) + 1)
        ]
        points = {point_of(v) for v in vs}
        for r in askers:
            for c in range(1, model.episode_budget(r) + 1):
                for p in points:
                    for d in vs:
                        if d != r:
                            self._universe_set.add((d, Request(r, p, r * EPISODE_STRIDE + c)))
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
            noop: tuple[int, tuple[int, ...], tuple[str, ...]] = (k, (), (self.NOOP_FLAG,))
            self.memo[key] = noop
            return noop
        sends: list[int] = []
        for a in actions:
            if isinstance(a, Send):
                m = a.message
                if isinstance(m, Request):
                    sends += [self.iid(v, m) for v in range(self.n) if v != m.src]
                else:
                    sends.append(self.iid(m.dst, m))
        found = step_findings(self.var, s.vehicle, s, event, actions, transitions)
        out: tuple[int, tuple[int, ...], tuple[str, ...]] = (
            self.sid(s2),
            tuple(sends),
            tuple(f.property for f in found),
        )
        self.memo[key] = out
        self.transitions[key] = tuple((t.from_state, t.to_state, t.trigger) for t in transitions)
        return out

    def fault_ok(self, k: int) -> bool:
        """Whether the model lets local state ``k`` detect its failure now: within the
        episode budget, or when the detection opens no episode (a held ``robust``
        vehicle waits for its helper's release instead)."""
        s = self.states[k]
        if s.episode_counter < self.model.episode_budget(s.vehicle):
            return True
        ok = self._fault_ok.get(k)
        if ok is None:
            # a probe: the step's messages would lie outside the universe, intern nothing
            try:
                s2 = step(s, self.events[self.fault[k]], self.cfg, self.var)[0]
                ok = s2.episode_counter == s.episode_counter
            except ProtocolError:
                ok = True  # reported as unhandled_event when taken
            self._fault_ok[k] = ok
        return ok

    def local_events(self, k: int) -> list[int]:
        """Every event local state ``k`` may see: its universe, timers and environment."""
        s = self.states[k]
        evs = list(self._universe[s.vehicle])
        evs += [e for _, e in self.timers[k]]
        if self.model.may_fail(s.vehicle):
            if s.faulty:
                evs.append(self.recover_eid)
            elif self.fault_ok(k):
                evs.append(self.fault[k])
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

    # ---- renaming (symmetry)

    def state_table(self, perm: tuple[int, ...]) -> list[int]:
        """Renamed ids of the local states under ``perm`` (-1: not computed yet)."""
        table = self._ren_state.get(perm)
        if table is None:
            table = self._ren_state[perm] = []
        return table

    def rename_state(self, perm: tuple[int, ...], k: int) -> int:
        """Local state ``k`` with every vehicle id ``v`` replaced by ``perm[v]``."""
        table = self.state_table(perm)
        if k >= len(table):
            table.extend([-1] * (k + 1 - len(table)))
        out = table[k]
        if out < 0:
            out = self.sid(_rename_state(self.states[k], perm, self.model))
            table = self._ren_state[perm]
            if k >= len(table):
                table.extend([-1] * (k + 1 - len(table)))
            table[k] = out
        return out

    def rename_item(self, perm: tuple[int, ...], it: int) -> int:
        """In-flight item ``it`` with every vehicle id ``v`` replaced by ``perm[v]``."""
        table = self._ren_item.get(perm)
        if table is None:
            table = self._ren_item[perm] = []
        if it >= len(table):
            table.extend([-1] * (it + 1 - len(table)))
        out = table[it]
        if out < 0:
            dst, m = self.items[it]
            out = self.iid(perm[dst], _rename_message(m, perm, self.model))
            table = self._ren_item[perm]
            if it >= len(table):
                table.extend([-1] * (it + 1 - len(table)))
            table[it] = out
        return out


def _ren_ep(e: int, perm: tuple[int, ...]) -> int:
    owner, count = divmod(e, EPISODE_STRIDE)
    return perm[owner] * EPISODE_STRIDE + count


def _ren_point(
    p: tuple[float, float] | None, perm: tuple[int, ...], model: Model
) -> tuple[float, float] | None:
    if p is None:
        return None
    for v in range(model.n):
        if point_of(v) == p:
            # the shared point stands for the pair {0, 1}, which a symmetry maps onto itself
            return p if (model.points == "shared" and v == 0) else point_of(perm[v])
    raise ValueError(f"point {p} is not a point of the model")


def _rename_message(m: Message, perm: tuple[int, ...], model: Model) -> Message:
    if isinstance(m, Request):
        point = _ren_point(m.p_star, perm, model)
        assert point is not None  # a Request always names a point
        return Request(perm[m.src], point, _ren_ep(m.episode, perm))
    return replace(m, src=perm[m.src], dst=perm[m.dst], episode=_ren_ep(m.episode, perm))


def _rename_state(s: MachineState, perm: tuple[int, ...], model: Model) -> MachineState:
    def v(x: int | None) -> int | None:
        return None if x is None else perm[x]

    return replace(
        s,
        vehicle=perm[s.vehicle],
        episode=None if s.episode is None else _ren_ep(s.episode, perm),
        p_star=_ren_point(s.p_star, perm, model),
        peer=v(s.peer),
        # candidates keep their order: it is the order the Offers go out in
        candidates=tuple((perm[i], a, b) for i, a, b in s.candidates),
        responders=tuple(sorted(perm[i] for i in s.responders)),
        offered_to=v(s.offered_to),
        served=None if s.served is None else (perm[s.served[0]], _ren_ep(s.served[1], perm)),
        last_episodes=tuple(sorted((perm[r], _ren_ep(e, perm)) for r, e in s.last_episodes)),
    )
