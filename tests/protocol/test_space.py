"""protocol._space: the exhaustive checker's local half (docs/architecture.md section 5).

A LocalSpace interns machine states (canonical up to timer tokens), events and in-flight
items, memoizes protocol.machine.step, decides which items are dead (a no-op for the
receiver now and in every local future) and renames vehicles for the symmetry reduction.
Each is held to what it stands for: the direct step, the definition of a dead item, and
the equivariance of the step under a permutation of interchangeable helpers.
"""

from __future__ import annotations

from dataclasses import replace

import pytest

from protocol._space import J_JI, POINTS, LocalSpace, Model, canonical, point_of
from protocol.config import ProtocolConfig
from protocol.fsm import VARIANTS
from protocol.machine import MachineState, ProtocolError, initial_state, step
from protocol.messages import (
    EPISODE_STRIDE,
    Decline,
    Received,
    Request,
    Send,
    TimerFired,
)
from protocol.properties import step_findings

SWAP = (0, 2, 1)  # one requester, helpers 1 and 2 interchanged


def _closed(variant: str, **model: object) -> tuple[LocalSpace, list[int]]:
    """A LocalSpace with every local state reachable from the initial ones interned."""
    cfg = ProtocolConfig(variant=variant)
    sp = LocalSpace(VARIANTS[variant], cfg, Model(**model))  # type: ignore[arg-type]
    todo = [sp.sid(initial_state(v, cfg)) for v in range(sp.n)]
    seen = set(todo)
    while todo:
        for k2 in sp.successors(todo.pop()):
            if k2 not in seen:
                seen.add(k2)
                todo.append(k2)
    return sp, sorted(seen)


def _items_for(sp: LocalSpace, k: int) -> list[int]:
    return [it for it in range(len(sp.items)) if sp.item_dst[it] == sp.states[k].vehicle]


# ---------------------------------------------------------------------- the model


def test_every_vehicle_has_its_own_point():
    pts = [point_of(v) for v in range(12)]
    assert len(set(pts)) == 12 and point_of(0) == (0.5, 0.5)
    shared = Model(requesters=2, helpers=1, points="shared")
    assert shared.own_point(1) == shared.own_point(0) == point_of(0)
    assert shared.own_point(2) == point_of(2)
    assert Model(requesters=2, points="distinct").own_point(1) == point_of(1)
    assert set(POINTS) == {"distinct", "shared", "driver"}


def test_budgets_per_requester_and_for_helpers():
    m = Model(requesters=2, helpers=3, faults=(1, 2), recoveries=(0, 1), helper_faults=1,
              episodes=(1, 3))  # fmt: skip
    assert m.n == 5
    assert [m.budgets(v) for v in range(5)] == [
        (1, 0, 1), (2, 1, 3), (1, 0, 3), (1, 0, 3), (1, 0, 3)]  # fmt: skip
    # a helper may open as many episodes as the most of any requester
    assert all(m.may_fail(v) for v in range(5))
    quiet = Model(requesters=1, helpers=2)
    assert [quiet.may_fail(v) for v in range(3)] == [True, False, False]


# -------------------------------------------------------------------- interning


def test_canonical_renumbers_timer_tokens_keeping_their_order():
    s = MachineState(1, "WaitingOffer", timers=(("offer", 7), ("reply", 3)), timer_seq=9)
    c = canonical(s)
    assert c.timers == (("offer", 2), ("reply", 1)) and c.timer_seq == 2
    assert replace(c, timers=s.timers, timer_seq=s.timer_seq) == s  # nothing else changed
    assert canonical(c) is c  # already canonical: itself
    other = replace(s, timers=(("offer", 40), ("reply", 12)), timer_seq=41)
    assert canonical(other) == c  # the same up to token values: one state


def test_states_events_and_items_are_interned_once():
    cfg = ProtocolConfig(variant="robust")
    sp = LocalSpace(VARIANTS["robust"], cfg, Model(polls=1))
    s = MachineState(1, "WaitingOffer", timers=(("offer", 5),), timer_seq=5)
    k = sp.sid(s)
    assert sp.sid(replace(s, timers=(("offer", 1),), timer_seq=1)) == k
    assert sp.states[k] == canonical(s)
    # the model bounds polls, so only "budget spent" is kept: 5 polls are stored as 1
    kp = sp.sid(replace(s, polls=5))
    assert sp.states[kp].polls == 1 and sp.sid(replace(s, polls=1)) == kp
    e = sp.eid(TimerFired("offer", 1))
    assert sp.eid(TimerFired("offer", 1)) == e and sp.events[e] == TimerFired("offer", 1)
    req = Request(0, point_of(0), 1)
    it = sp.iid(2, req)
    assert sp.iid(2, req) == it and sp.items[it] == (2, req) and sp.item_dst[it] == 2


def test_an_item_outside_the_universe_is_refused():
    sp = LocalSpace(VARIANTS["paper"], ProtocolConfig(), Model())
    # helper 1 cannot fail in the default model, so it never requests help
    with pytest.raises(RuntimeError, match="outside the checker's universe"):
        sp.iid(0, Request(1, point_of(1), 1 * EPISODE_STRIDE + 1))
    # nor does the requester open more episodes than its budget (2)
    with pytest.raises(RuntimeError, match="outside the checker's universe"):
        sp.iid(1, Request(0, point_of(0), 3))


# ------------------------------------------------------------------------- steps


@pytest.mark.parametrize("variant", ["paper", "hardened", "robust"])
def test_memoized_steps_are_the_machine_step(variant):
    """run(k, e) is step() on the interned state: the same successor, one item per
    receiver of each Send (a Request goes to every other vehicle), the step's findings."""
    sp, ks = _closed(variant, episodes=1)
    checked = 0
    for k in ks:
        s = sp.states[k]
        for e in sp.local_events(k):
            got = sp.run(k, e)
            assert sp.run(k, e) is got  # memoized
            try:
                s2, actions, trans = step(s, sp.events[e], sp.cfg, sp.var)
            except ProtocolError:
                assert got == (k, (), (LocalSpace.NOOP_FLAG,))
                continue
            assert got[0] == sp.sid(s2)
            want = []
            for a in actions:
                if isinstance(a, Send):
                    m = a.message
                    dsts = [v for v in range(sp.n) if v != m.src] if isinstance(m, Request) \
                        else [m.dst]  # fmt: skip
                    want += [(d, m) for d in dsts]
            assert [sp.items[i] for i in got[1]] == want
            found = step_findings(sp.var, s.vehicle, s, sp.events[e], actions, trans)
            assert got[2] == tuple(f.property for f in found)
            checked += 1
    assert checked > 100


def test_an_event_the_table_has_no_row_for_is_a_flagged_no_op():
    table = dict(VARIANTS["paper"].table)
    del table[("WaitingOffer", "Decline")]
    cfg = ProtocolConfig()
    sp = LocalSpace(VARIANTS["paper"].with_table(table), cfg, Model())
    k0 = sp.sid(initial_state(1, cfg))
    k1, sent, _ = sp.run(k0, sp.eid(Received(Request(0, point_of(0), 1), J_JI)))
    assert sp.states[k1].role_state == "WaitingOffer" and len(sent) == 1  # the Response
    e = sp.eid(Received(Decline(0, 1, 1)))
    assert sp.run(k1, e) == (k1, (), ("unhandled_event",))


def test_local_events_are_the_ones_the_vehicle_can_see():
    """Deliveries addressed to it (or Requests of others), its own armed timers, and its
    own fault, recovery and waypoint events only where the model allows them."""
    sp, ks = _closed("robust", episodes=1, recoveries=1)
    fault_seen = recover_seen = False
    for k in ks:
        s = sp.states[k]
        for e in sp.local_events(k):
            ev = sp.events[e]
            if isinstance(ev, Received):
                m = ev.message
                assert (m.src != s.vehicle) if isinstance(m, Request) else (m.dst == s.vehicle)
            elif isinstance(ev, TimerFired):
                assert (ev.name, ev.token) in s.timers
            elif e == sp.recover_eid:
                assert s.faulty and sp.model.may_fail(s.vehicle)
                recover_seen = True
            elif e == sp.reached_eid:
                assert s.role_state == "MovingToWaypoint"
            else:  # the fault detection
                assert e == sp.fault[k] and not s.faulty and sp.model.may_fail(s.vehicle)
                fault_seen = True
    assert fault_seen and recover_seen


# -------------------------------------------------------------------- dead items


@pytest.mark.parametrize("variant", ["paper", "hardened", "robust"])
def test_dead_items_are_exactly_the_fixed_point_of_their_definition(variant):
    """dead(k, item) iff delivering it in k changes nothing (same state, nothing sent, no
    finding) under every outcome, and it is dead in every successor of k."""
    sp, ks = _closed(variant)
    dead = alive = 0
    for k in ks:
        for it in _items_for(sp, k):
            noop = all(sp.run(k, e) == (k, (), ()) for _, e in sp.deliveries[it])
            later = all(sp.dead(k2, it) for k2 in sp.successors(k))
            assert sp.dead(k, it) == (noop and later), (k, sp.items[it])
            dead += sp.dead(k, it)
            alive += not sp.dead(k, it)
    assert dead and alive  # both kinds occur


# ---------------------------------------------------------------------- renaming


@pytest.mark.parametrize("variant", ["paper", "hardened", "robust"])
def test_stepping_commutes_with_swapping_the_helpers(variant):
    """Helpers 1 and 2 have equal budgets: renaming a state and the event delivered to it
    gives the renamed successor and the renamed messages (what symmetry reduction needs)."""
    sp, ks = _closed(variant, episodes=1)
    for k in ks:
        rk = sp.rename_state(SWAP, k)
        assert sp.rename_state(SWAP, rk) == k  # an involution
        assert sp.states[rk].vehicle == SWAP[sp.states[k].vehicle]
        cases = [(e, e) for _, e in sp.timers[k]]
        for it in _items_for(sp, k):
            rit = sp.rename_item(SWAP, it)
            assert sp.rename_item(SWAP, rit) == it
            assert sp.item_dst[rit] == SWAP[sp.item_dst[it]]
            mine, theirs = dict(sp.deliveries[it]), dict(sp.deliveries[rit])
            assert mine.keys() == theirs.keys()  # the same outcomes
            cases += [(mine[o], theirs[o]) for o in mine]
        for e, re in cases:
            k2, sent, flags = sp.run(k, e)
            rk2, rsent, rflags = sp.run(rk, re)
            assert sp.rename_state(SWAP, k2) == rk2
            assert sorted(sp.rename_item(SWAP, i) for i in sent) == sorted(rsent)
            assert flags == rflags
