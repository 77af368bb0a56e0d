"""One registry for the monitor and the checker: names, definitions, agreement on traces."""

from __future__ import annotations

import pytest

from protocol._space import J_DRIFT, J_IJ, J_JI, point_of
from protocol.checker import explore
from protocol.config import ProtocolConfig
from protocol.fsm import VARIANTS, go
from protocol.invariants import Monitor
from protocol.machine import MachineState, Transition, fault_point, initial_state, step
from protocol.messages import (
    Accept,
    FaultDetected,
    Offer,
    Received,
    RecoveryDetected,
    Request,
    Response,
    Send,
    TimerFired,
    WaypointReached,
)
from protocol.properties import (
    CHECKED,
    MONITORED,
    PROPERTIES,
    closed_for,
    state_findings,
    step_findings,
)

HARD = VARIANTS["hardened"]
CFG = ProtocolConfig(variant="hardened")
P, Q = (0.5, 0.5), (0.1, 0.9)


def moving(v: int, requester: int, episode: int, point=P) -> MachineState:
    return MachineState(v, "MovingToWaypoint", episode=episode, peer=requester, p_star=point,
                        timers=(("waypoint", 1),), timer_seq=1)  # fmt: skip


def names(found) -> list[str]:
    return sorted(f.property for f in found)


def test_the_registry_names_what_both_check():
    assert set(MONITORED) == {p.name for p in PROPERTIES.values() if p.monitor}
    assert set(CHECKED) == {p.name for p in PROPERTIES.values() if p.checker}
    assert set(MONITORED) - set(CHECKED) == {"liveness"}  # needs the clock
    assert set(CHECKED) - set(MONITORED) == {"deadlock", "unhandled_event"}
    assert "two_open_episodes" not in PROPERTIES  # one property, one name
    for p in PROPERTIES.values():
        assert p.kind in ("state", "step", "timed", "terminal") and p.summary


def test_runs_columns_are_the_monitored_properties():
    import scenarios
    from desim import simulate

    run = simulate(scenarios.load("paper-fig5", ["timing.duration=8"]), seed=1,
                   baseline=False).run  # fmt: skip
    cols = {c.removeprefix("violations_") for c in run if c.startswith("violations_")}
    assert cols == set(MONITORED)


def test_double_assignment_across_episodes_and_double_point_are_one_partition():
    states = [
        initial_state(0, ProtocolConfig()),
        moving(1, 0, 1),
        moving(2, 0, 1),  # same episode as 1
        moving(3, 0, 2),  # same requester and point, another episode
        moving(4, 9, 9_000_001),  # another requester, same point
        moving(5, 9, 9_000_001, Q),  # other point
    ]
    found = state_findings(HARD, CFG, states)
    by = {}
    for f in found:
        by.setdefault(f.property, []).append(f.key[:2])
    assert by["double_assignment"] == [(1, 2), (4, 5)]
    assert by["double_assignment_across_episodes"] == [(1, 3), (2, 3)]
    assert by["double_point"] == [(1, 4), (2, 4), (3, 4)]
    # every vehicle heads for a waypoint its requester (0 idle, 9 unknown) does not count
    assert sum(f.property == "orphan" for f in found) == 5


def test_orphan_needs_an_uncounting_requester_and_nothing_in_flight():
    req = MachineState(0, "Waiting", faulty=True, served=(1, 1))
    assert names(state_findings(HARD, CFG, [req, moving(1, 0, 1)])) == []
    gone = MachineState(0, "AcceptingRequests")
    assert names(state_findings(HARD, CFG, [gone, moving(1, 0, 1)])) == ["orphan"]
    from protocol.messages import Decline

    # only a message its receiver would act on counts as "can change that": a moving
    # helper ignores a Decline from its requester (robust requesters never cancel)
    robust, rcfg = VARIANTS["robust"], ProtocolConfig(variant="robust")
    in_flight = [(1, Decline(0, 1, 1))]
    assert names(state_findings(robust, rcfg, [gone, moving(1, 0, 1)], in_flight)) == ["orphan"]
    assert names(state_findings(HARD, CFG, [gone, moving(1, 0, 1)], in_flight)) == ["orphan"]
    # an Accept that would let the requester count the helper (it offered to it)
    offering = MachineState(0, "WaitingReply", faulty=True, episode=1, offered_to=1,
                            timers=(("reply", 1),), timer_seq=1)  # fmt: skip
    accept = [(0, Accept(1, 0, 1))]
    assert names(state_findings(HARD, CFG, [offering, moving(1, 0, 1)], accept)) == []
    # mappings work as sequences do (the monitor holds a dict)
    assert names(state_findings(HARD, CFG, {0: gone, 1: moving(1, 0, 1)})) == ["orphan"]


def test_timer_not_armed_and_step_properties():
    s = MachineState(1, "WaitingOffer", peer=0, episode=1)
    assert names(state_findings(HARD, CFG, [initial_state(0, ProtocolConfig()), s])) == [
        "timer_not_armed"]  # fmt: skip
    before = MachineState(0, "WaitingResponse", faulty=True, episode=1, episode_counter=1)
    t = (Transition("requester", "WaitingResponse", "WaitingResponse", "x", 2),)
    two = step_findings(HARD, 0, before, FaultDetected(P), [Send(Request(0, P, 2))], t)
    assert names(two) == ["one_open_episode"]
    same = step_findings(HARD, 0, before, FaultDetected(P), [Send(Request(0, P, 1))], t)
    assert same == []  # a retransmission of the open episode is not a new one
    h = MachineState(1, "WaitingOffer", peer=0, episode=1)
    ok = step_findings(HARD, 1, h, Received(Offer(0, 1, 0.5, 1)), [Send(Accept(1, 0, 1))], t)
    bad = step_findings(HARD, 1, h, Received(Offer(0, 1, 0.5, 2)), [Send(Accept(1, 0, 1))], t)
    assert ok == [] and names(bad) == ["accept_without_offer"]


def test_closed_episodes_by_the_receivers_own_knowledge():
    r = MachineState(0, "Waiting", faulty=True)
    assert closed_for(HARD, r, Response(1, 0, 1.0, 1))
    assert not closed_for(HARD, r, Request(1, P, 1_000_001))
    h = MachineState(1, "AcceptingRequests", last_episodes=((0, 2),))
    assert closed_for(HARD, h, Request(0, P, 2)) and not closed_for(HARD, h, Request(0, P, 3))
    serving = MachineState(1, "WaitingOffer", peer=0, episode=2, last_episodes=((0, 2),))
    assert not closed_for(HARD, serving, Offer(0, 1, 0.5, 2))
    t = (Transition("requester", "Waiting", "Waiting", "Response", None),)
    late = step_findings(HARD, 0, r, Received(Response(1, 0, 1.0, 1), 0.5), [], t)
    assert names(late) == ["closed_episode_effect"]
    assert step_findings(VARIANTS["paper"], 0, r, Received(Response(1, 0, 1.0, 1), 0.5), [], t
                         ) == []  # paper has no episodes  # fmt: skip


# ------------------------------------------------ the monitor on the checker's traces


def _on_monitor(variant, cx, model, table=None, config=None):
    """Drive machines and a Monitor along a checker trace; what the monitor flagged."""
    cfg = config or ProtocolConfig(variant=variant)
    var = VARIANTS[variant] if table is None else VARIANTS[variant].with_table(table)
    n = model.get("requesters", 1) + model.get("helpers", 2)
    shared = model.get("points") == "shared"
    m = [initial_state(v, cfg) for v in range(n)]
    mon = Monitor(cfg, variant=var)
    flagged: list[list[str]] = []
    t = 0.0
    steps = (*cx.steps, *(() if cx.flagged is None else (cx.flagged,)))
    for st in steps:
        t += 0.01
        v = st.vehicle
        now: list[str] = []
        if st.what == "lose":
            now += [x.property for x in mon.gone(t, v, st.message)]
            flagged.append(now)
            continue
        if st.what == "dup":
            mon.in_flight(v, st.message)
            flagged.append(now)
            continue
        if st.what == "deliver":
            msg = st.message
            cost = {Request: J_JI, Response: J_IJ.get(st.outcome)}.get(type(msg))
            if isinstance(msg, Offer) and st.outcome == 3:
                cost = J_DRIFT
            event = Received(msg, cost)
        elif st.what == "timer":
            event = TimerFired(st.timer, dict(m[v].timers)[st.timer])
        elif st.what == "fault":
            own = point_of(0) if (shared and v == 1) else point_of(v)
            way = m[v].p_star if m[v].role_state == "MovingToWaypoint" else None
            event = FaultDetected(own if model.get("points") in ("distinct", "shared")
                                  else fault_point(var, own, way))  # fmt: skip
        elif st.what == "recover":
            event = RecoveryDetected()
        else:
            event = WaypointReached()
        m[v], actions, transitions = step(m[v], event, cfg, var)
        for a in actions:
            if isinstance(a, Send):
                msg = a.message
                dsts = [d for d in range(n) if d != msg.src] if isinstance(msg, Request) else [
                    msg.dst]  # fmt: skip
                for d in dsts:
                    mon.in_flight(d, msg)
        now += [x.property for x in mon.observe(t, v, event, transitions, actions, m[v])]
        flagged.append(now)
    return flagged


CASES = [
    ("paper", {}, None),
    ("hardened", {"requesters": 2, "helpers": 1, "recoveries": (0, 1), "max_episodes": (2, 1)},
     None),
    ("robust", {"requesters": 2, "helpers": 2, "points": "shared"}, None),
    ("paper", {"requesters": 2, "helpers": 2}, None),
    ("hardened", {"max_episodes": 1},
     ("AcceptingOffer", "auto", go("MovingToWaypoint", "send_accept", "set_waypoint",
                                   "arm_waypoint"))),
    ("hardened", {"max_episodes": 1},
     ("AcceptingRequests", "Request", go("SendingResponse", "note_episode", "serve_request",
                                         "send_accept", when=("fresh_request",)))),
]  # fmt: skip


@pytest.mark.parametrize(("variant", "model", "planted"), CASES)
def test_the_monitor_flags_every_checker_counterexample_by_the_same_name(variant, model,
                                                                           planted):  # fmt: skip
    table = None
    if planted is not None:
        state, kind, row = planted
        table = dict(VARIANTS[variant].table)
        table[(state, kind)] = (row, *table[(state, kind)][1:])
    report = explore(variant, table=table, **model)
    checked = [cx for cx in report.violations if PROPERTIES[cx.property].monitor]
    assert checked, report.summary()
    for cx in checked:
        flagged = _on_monitor(variant, cx, model, table)
        assert cx.property in flagged[-1], (cx.property, flagged)
        if PROPERTIES[cx.property].kind == "state":
            # the checker's first state is where it starts to hold: not flagged before
            assert all(cx.property not in f for f in flagged[:-1]), (cx.property, flagged)
