"""The run-time Monitor: each property on hand-made steps, then on timed random runs."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from protocol.config import ProtocolConfig
from protocol.invariants import MONITORED, Monitor
from protocol.machine import Transition
from protocol.messages import (
    Accept,
    Decline,
    FaultDetected,
    Offer,
    Received,
    Request,
    Response,
    Send,
    SetWaypoint,
    StartTimer,
    TimerFired,
)

from .timed_driver import simulate

P = (0.5, 0.5)
FAULT = FaultDetected(P)


def tr(role, a, b, trigger, episode):
    return Transition(role, a, b, trigger, episode)


def open_episode(mon: Monitor, t: float, episode: int) -> None:
    mon.observe(
        t,
        0,
        FAULT,
        [tr("helper", "AcceptingRequests", "SendingRequest", "FaultDetected", None),
         tr("requester", "SendingRequest", "WaitingResponse", "auto", episode)],
        [Send(Request(0, P, episode)), StartTimer("response", 1.0, episode)],
    )  # fmt: skip


def props(mon: Monitor) -> list[str]:
    return [v.property for v in mon.violations]


def test_second_request_while_an_episode_is_open():
    mon = Monitor(ProtocolConfig())
    open_episode(mon, 0.0, 1)
    assert mon.violations == ()
    bad = mon.observe(0.2, 0, FAULT, [], [Send(Request(0, P, 2))])
    assert [v.property for v in bad] == ["one_open_episode"]
    assert bad[0].episode == 2 and bad[0].t == 0.2


def test_accept_needs_an_offer_to_that_helper_for_that_episode():
    mon = Monitor(ProtocolConfig())
    mon.observe(0.0, 0, FAULT, [], [Send(Offer(0, 1, 0.5, 7))])
    assert mon.observe(0.1, 1, FAULT, [], [Send(Accept(1, 0, 7))]) == ()
    assert props(mon) == []
    mon.observe(0.2, 2, FAULT, [], [Send(Accept(2, 0, 7))])  # offer went to 1
    mon.observe(0.3, 1, FAULT, [], [Send(Accept(1, 0, 8))])  # other episode
    assert props(mon) == ["accept_without_offer", "accept_without_offer"]


def test_two_vehicles_heading_for_one_point():
    mon = Monitor(ProtocolConfig())
    mon.observe(0.0, 1, FAULT, [], [SetWaypoint(P, 1, 0)])
    mon.observe(0.1, 2, FAULT, [], [SetWaypoint(P, 1, 0)])
    mon.observe(0.2, 3, FAULT, [], [SetWaypoint(P, 2, 0)])
    assert props(mon) == [
        "double_assignment",
        "double_assignment_across_episodes",
        "double_assignment_across_episodes",
    ]


def test_waiting_state_without_its_timer():
    mon = Monitor(ProtocolConfig())
    into_wo = [tr("helper", "AcceptingRequests", "SendingResponse", "Request", 1),
               tr("helper", "SendingResponse", "WaitingOffer", "auto", 1)]  # fmt: skip
    ev = Received(Request(0, P, 1), 1.0)
    assert mon.observe(0.0, 1, ev, into_wo, [StartTimer("offer", 2.0, 1)]) == ()
    assert [v.property for v in mon.observe(0.0, 2, ev, into_wo, [])] == ["timer_not_armed"]


def test_closed_episode_message_must_not_change_a_hardened_machine():
    cfg = ProtocolConfig(variant="hardened")
    mon = Monitor(cfg)
    open_episode(mon, 0.0, 1)
    mon.observe(1.0, 0, TimerFired("response", 1),
                [tr("requester", "WaitingResponse", "Waiting", "timeout:response", 1)],
                [StartTimer("rerequest", 2.0, 2)])  # fmt: skip
    late = Received(Response(1, 0, 1.0, 1), 0.5)
    assert mon.observe(1.5, 0, late, [], [Send(Decline(0, 1, 1))]) == ()
    bad = mon.observe(1.6, 0, late, [tr("requester", "Waiting", "Waiting", "Response", 1)], [])
    assert [v.property for v in bad] == ["closed_episode_effect"]
    assert mon.counters["closed_episode_messages"] == 2
    # paper has no episodes: the same step is only counted
    paper = Monitor(ProtocolConfig())
    open_episode(paper, 0.0, 1)
    paper.observe(1.0, 0, TimerFired("response", 1),
                  [tr("requester", "WaitingResponse", "Waiting", "timeout:response", 1)],
                  [StartTimer("rerequest", 2.0, 2)])  # fmt: skip
    paper.observe(1.6, 0, late, [tr("requester", "Waiting", "Waiting", "Response", 1)], [])
    assert props(paper) == [] and paper.counters["closed_episode_messages"] == 1


def test_liveness_stay_longer_than_timeout_plus_margin():
    mon = Monitor(ProtocolConfig(offer_timeout=2.0), margin=0.5)
    into_wo = [tr("helper", "AcceptingRequests", "SendingResponse", "Request", 1),
               tr("helper", "SendingResponse", "WaitingOffer", "auto", 1)]  # fmt: skip
    mon.observe(0.0, 1, Received(Request(0, P, 1), 1.0), into_wo, [StartTimer("offer", 2.0, 1)])
    assert mon.finish(2.4) == ()
    late = mon.finish(2.6)
    assert [(v.property, v.vehicle) for v in late] == [("liveness", 1)]
    assert mon.finish(9.0) == ()  # reported once per stay


def test_bad_arguments():
    with pytest.raises(ValueError, match="config"):
        Monitor({"variant": "paper"})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="margin"):
        Monitor(ProtocolConfig(), margin=-1.0)
    assert len(MONITORED) == 7


# ---------------------------------------------------------------- timed random runs

STRESS = dict(loss=0.2, dup=0.15, latency=(0.05, 1.6), horizon=30.0)


def _runs(variant: str, seeds: range, **kw):
    cfg = ProtocolConfig(variant=variant, exit_on_waypoint=kw.pop("exit", False))
    return [simulate(cfg, np.random.default_rng(s), **(STRESS | kw))[0] for s in seeds]


def test_hardened_runs_violate_nothing_and_cover_the_odd_cases():
    monitors = _runs("hardened", range(40)) + _runs("hardened", range(40, 50), recover_at=3.0)
    monitors += _runs("hardened", range(50, 60), exit=True, helpers=3)
    assert [v for m in monitors for v in m.violations] == []
    total = sum((Counter(m.counters) for m in monitors), Counter())
    for key in ("DeclinePending", "timeout:reply", "timeout:offer", "timeout:confirm",
                "timeout:waypoint", "timeout:rerequest", "late_accept", "duplicates",
                "closed_episode_messages"):  # fmt: skip
        assert total[key] > 0, key


def test_paper_runs_show_double_assignment():
    monitors = _runs("paper", range(40))
    found = Counter(v.property for m in monitors for v in m.violations)
    assert found["double_assignment"] > 0
    assert set(found) <= {"double_assignment", "double_assignment_across_episodes"}


def test_same_seed_same_run():
    cfg = ProtocolConfig(variant="paper")
    a = simulate(cfg, np.random.default_rng(5), **STRESS)
    b = simulate(cfg, np.random.default_rng(5), **STRESS)
    assert a[1] == b[1] and a[0].violations == b[0].violations
    c = simulate(cfg, np.random.default_rng(6), **STRESS)
    assert c[1] != a[1]
