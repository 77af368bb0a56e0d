"""The run-time Monitor: each property on real machine steps, then on timed random runs."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from protocol.config import ProtocolConfig
from protocol.fsm import VARIANTS, go
from protocol.invariants import MONITORED, Monitor
from protocol.machine import initial_state, step
from protocol.messages import (
    Accept,
    Confirm,
    Decline,
    FaultDetected,
    Offer,
    Received,
    RecoveryDetected,
    Request,
    Response,
    Send,
    TimerFired,
)

from .timed_driver import simulate

P0, P1 = (0.5, 0.5), (0.1, 0.9)


class Fleet:
    """Machines stepped by hand, every step fed to a Monitor, messages kept in flight."""

    def __init__(self, variant: str, n: int = 3, table=None, **cfg) -> None:
        self.cfg = ProtocolConfig(variant=variant, **cfg)
        self.var = VARIANTS[variant] if table is None else VARIANTS[variant].with_table(table)
        self.m = [initial_state(v, self.cfg) for v in range(n)]
        self.mon = Monitor(self.cfg, variant=self.var)
        self.net: list[tuple[int, object]] = []
        self.t = 0.0
        self.found: list[str] = []

    def feed(self, v: int, event) -> list[str]:
        self.t += 0.1
        self.m[v], actions, transitions = step(self.m[v], event, self.cfg, self.var)
        for a in actions:
            if isinstance(a, Send):
                msg = a.message
                dsts = [d for d in range(len(self.m)) if d != msg.src] if isinstance(
                    msg, Request) else [msg.dst]  # fmt: skip
                for d in dsts:
                    self.net.append((d, msg))
                    self.mon.in_flight(d, msg)
        new = [x.property for x in self.mon.observe(self.t, v, event, transitions, actions,
                                                     self.m[v])]  # fmt: skip
        self.found += new
        return new

    def deliver(self, dst: int, cls, src: int | None = None, cost=None) -> list[str]:
        for k, (d, msg) in enumerate(self.net):
            if d == dst and isinstance(msg, cls) and (src is None or msg.src == src):
                del self.net[k]
                return self.feed(dst, Received(msg, cost))
        raise AssertionError(f"no {cls.__name__} to {dst} in flight: {self.net}")

    def lose(self, dst: int, cls) -> None:
        for k, (d, msg) in enumerate(self.net):
            if d == dst and isinstance(msg, cls):
                del self.net[k]
                self.found += [x.property for x in self.mon.gone(self.t, d, msg)]
                return
        raise AssertionError(f"no {cls.__name__} to {dst} in flight")

    def fire(self, v: int, name: str) -> list[str]:
        return self.feed(v, TimerFired(name, dict(self.m[v].timers)[name]))

    def elect(self, req: int, helper: int, point=P0, others=()) -> None:
        """``req`` fails and elects ``helper`` (the others respond worse)."""
        self.feed(req, FaultDetected(point))
        for h in (helper, *others):
            self.deliver(h, Request, src=req, cost=1.0)
            self.deliver(req, Response, src=h, cost=0.5 if h == helper else 1.5)
        self.fire(req, "response")
        self.deliver(helper, Offer, src=req)
        self.deliver(req, Accept, src=helper)
        if self.cfg.variant != "paper":
            self.deliver(helper, Confirm, src=req)


def test_paper_late_accept_is_a_double_assignment_once():
    f = Fleet("paper")
    f.feed(0, FaultDetected(P0))
    for h in (1, 2):
        f.deliver(h, Request, cost=1.0)
        f.deliver(0, Response, src=h, cost=0.5)
    f.fire(0, "response")
    f.deliver(1, Offer)  # 1 accepts and heads for p*
    f.fire(0, "reply")  # before 1's Accept arrives
    assert f.deliver(2, Offer) == ["double_assignment"]
    # 1's Accept arrives: paper keeps no record of its helper, so 1 is an orphan now, and
    # so is 2, whose Accept (still on its way) the requester will ignore
    assert f.deliver(0, Accept, src=1) == ["orphan", "orphan"]
    assert f.found == ["double_assignment", "orphan", "orphan"]  # once while each lasts
    assert f.fire(1, "waypoint") == [] and f.fire(2, "waypoint") == []


def test_two_requesters_one_point_is_a_double_point():
    """The exhaustive checker's hardened trace (run 341 of corridor-swarm), by hand."""
    f = Fleet("hardened")
    f.elect(0, 1)  # 1 heads for 0's point
    f.feed(1, FaultDetected(P0))  # 1 fails on the way and asks for the point it was sent to
    f.deliver(0, Decline, src=1)  # its withdrawal
    f.deliver(2, Request, src=1, cost=1.0)
    f.deliver(1, Response, src=2, cost=0.5)
    f.fire(0, "rerequest")
    f.fire(1, "response")
    f.deliver(2, Offer, src=1)
    f.deliver(1, Accept, src=2)
    f.deliver(2, Confirm, src=1)  # 2 heads for P0 for 1
    f.feed(1, RecoveryDetected())  # 1 forgets 2: an orphan
    assert f.found == ["orphan"]
    f.deliver(1, Request, src=0, cost=1.0)
    f.deliver(0, Response, src=1, cost=0.5)
    f.fire(0, "response")
    f.deliver(1, Offer, src=0)
    f.deliver(0, Accept, src=1)
    assert f.deliver(1, Confirm, src=0) == ["double_point"]


def test_orphan_waits_for_the_messages_in_flight_between_the_two():
    f = Fleet("robust")
    f.elect(0, 1)
    f.feed(0, RecoveryDetected())  # robust: lets 1 come, still counts it as assigned
    assert f.found == [] and f.m[0].served is not None
    f.fire(1, "waypoint")  # 1 gives up the trip and releases 0
    f.deliver(0, Decline, src=1)
    assert f.found == [] and f.m[0].served is None and f.m[1].role_state == "AcceptingRequests"
    # hardened forgets its helper at once: the orphan shows when nothing is in flight
    g = Fleet("hardened")
    g.elect(0, 1)
    assert g.feed(0, RecoveryDetected()) == ["orphan"]
    # ... and not while a message of the episode between the two is still on its way
    h = Fleet("hardened")
    h.feed(0, FaultDetected(P0))
    h.deliver(1, Request, cost=1.0)
    h.deliver(0, Response, src=1, cost=0.5)
    h.lose(2, Request)
    h.fire(0, "response")
    h.deliver(1, Offer)
    h.deliver(0, Accept)  # the Confirm is in flight
    h.feed(0, RecoveryDetected())
    assert h.found == []
    assert h.deliver(1, Confirm) == ["orphan"]


def test_a_lost_message_can_start_an_orphan():
    f = Fleet("paper")
    f.feed(0, FaultDetected(P0))
    f.deliver(1, Request, cost=1.0)
    f.deliver(0, Response, src=1, cost=0.5)
    f.lose(2, Request)
    f.fire(0, "response")
    f.deliver(1, Offer)  # paper: 1 heads for p* at once; its Accept is in flight
    assert f.found == []
    f.lose(0, Accept)
    assert f.found == ["orphan"]  # paper keeps no record of its helper


def _planted(variant: str, key, *rows):
    table = dict(VARIANTS[variant].table)
    table[key] = rows
    return table


def test_waiting_state_without_its_timer_once_per_stay():
    bug = _planted("paper", ("SendingRequest", "auto"),
                   go("WaitingResponse", "open_episode", "broadcast_request"))  # fmt: skip
    f = Fleet("paper", table=bug)
    assert f.feed(0, FaultDetected(P0)) == ["timer_not_armed"]
    f.deliver(1, Request, cost=1.0)
    assert f.deliver(0, Response, src=1, cost=0.5) == []  # still the same stay


def test_second_request_while_an_episode_is_open():
    bug = _planted("paper", ("WaitingResponse", "FaultDetected"),
                   go("SendingRequest", "store_p_star"))  # fmt: skip
    f = Fleet("paper", table=bug)
    f.feed(0, FaultDetected(P0))
    assert f.feed(0, FaultDetected(P1)) == ["one_open_episode"]
    assert f.mon.violations[-1].episode == 2


def test_accept_needs_the_offer_of_that_requester_and_episode():
    rows = VARIANTS["hardened"].table[("AcceptingRequests", "Request")]
    bug = _planted("hardened", ("AcceptingRequests", "Request"),
                   go("SendingResponse", "note_episode", "serve_request", "send_accept",
                      when=("fresh_request",)), *rows[1:])  # fmt: skip
    f = Fleet("hardened", table=bug)
    f.feed(0, FaultDetected(P0))
    assert f.deliver(1, Request, cost=1.0) == ["accept_without_offer"]


def test_a_closed_episode_message_must_not_move_a_machine():
    bug = _planted("hardened", ("Waiting", "Response"), go("Waiting", why="planted"))
    f = Fleet("hardened", table=bug)
    f.feed(0, FaultDetected(P0))
    f.deliver(1, Request, cost=1.0)
    f.fire(0, "response")  # no candidate: episode closed
    assert f.deliver(0, Response, src=1, cost=0.5) == ["closed_episode_effect"]
    # paper has no episodes: only counted
    p = Fleet("paper", table=_planted("paper", ("Waiting", "Response"), go("Waiting")))
    p.feed(0, FaultDetected(P0))
    p.deliver(1, Request, cost=1.0)
    p.fire(0, "response")
    assert p.deliver(0, Response, src=1, cost=0.5) == []
    assert p.mon.counters["closed_episode_messages"] == 1


def test_liveness_uses_the_delay_the_timer_was_started_with():
    f = Fleet("paper", offer_timeout=2.0, response_timeout=10.0)
    f.mon.margin = 0.5
    f.feed(0, FaultDetected(P0))
    f.deliver(1, Request, cost=1.0)  # 1 in WaitingOffer from t = 0.2
    assert f.mon.finish(2.6) == ()
    late = f.mon.finish(2.8)
    assert [(v.property, v.vehicle) for v in late] == [("liveness", 1)]
    assert f.mon.finish(9.0) == ()  # reported once per stay


def test_bad_arguments():
    with pytest.raises(ValueError, match="config"):
        Monitor({"variant": "paper"})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="margin"):
        Monitor(ProtocolConfig(), margin=-1.0)
    mon = Monitor(ProtocolConfig())
    with pytest.raises(ValueError, match="state must be vehicle 1's"):
        mon.observe(0.0, 1, RecoveryDetected(), (), (), initial_state(2, ProtocolConfig()))
    assert "liveness" in MONITORED and "deadlock" not in MONITORED


# ---------------------------------------------------------------- timed random runs

STRESS = dict(loss=0.2, dup=0.15, latency=(0.05, 1.6), horizon=30.0)


def _runs(variant: str, seeds: range, **kw):
    cfg = ProtocolConfig(variant=variant, exit_on_waypoint=kw.pop("exit", False))
    return [simulate(cfg, np.random.default_rng(s), **(STRESS | kw))[0] for s in seeds]


def test_robust_runs_violate_nothing_and_cover_the_odd_cases():
    monitors = _runs("robust", range(40)) + _runs("robust", range(40, 50), recover_at=3.0)
    monitors += _runs("robust", range(50, 60), exit=True, helpers=3)
    assert [v for m in monitors for v in m.violations] == []
    total = sum((Counter(m.counters) for m in monitors), Counter())
    for key in ("DeclinePending", "timeout:reply", "timeout:offer", "timeout:confirm",
                "timeout:waypoint", "timeout:rerequest", "late_accept", "duplicates",
                "closed_episode_messages"):  # fmt: skip
        assert total[key] > 0, key


def test_hardened_runs_lose_track_of_a_helper_only_on_recovery():
    assert [v for m in _runs("hardened", range(40)) for v in m.violations] == []
    # with latency below the timeouts hardened helps, and a recovery forgets the helper
    runs = _runs("hardened", range(40, 60), recover_at=6.0, latency=(0.05, 0.4))
    found = Counter(v.property for m in runs for v in m.violations)
    assert set(found) == {"orphan"}
    robust = _runs("robust", range(40, 60), recover_at=6.0, latency=(0.05, 0.4))
    assert [v for m in robust for v in m.violations] == []


def test_paper_runs_show_double_assignment():
    monitors = _runs("paper", range(40))
    found = Counter(v.property for m in monitors for v in m.violations)
    assert found["double_assignment"] > 0 and found["orphan"] > 0
    assert set(found) <= {"double_assignment", "double_assignment_across_episodes", "orphan"}


def test_same_seed_same_run():
    cfg = ProtocolConfig(variant="paper")
    a = simulate(cfg, np.random.default_rng(5), **STRESS)
    b = simulate(cfg, np.random.default_rng(5), **STRESS)
    assert a[1] == b[1] and a[0].violations == b[0].violations
    c = simulate(cfg, np.random.default_rng(6), **STRESS)
    assert c[1] != a[1]


# ---------------------------------------------------------------- exact counts


@pytest.mark.parametrize(
    ("variant", "sent", "transitions", "violations"),
    [("paper", 6, 16, {"violation:orphan": 1}), ("hardened", 7, 17, {}), ("robust", 7, 17, {})],
)
def test_an_election_is_counted_exactly(variant, sent, transitions, violations) -> None:
    # Request, two Responses, Offer, Accept, the loser's Decline (and the Confirm of
    # the variants that have one); paper forgets its helper once it accepted (orphan).
    f = Fleet(variant)
    f.elect(0, 1, others=(2,))
    assert dict(f.mon.counters) == {
        "DeclinePending": 1, "messages_sent": sent, "timeout:response": 1,
        "transitions": transitions, **violations,
    }  # fmt: skip
    assert [(d, type(m).__name__) for d, m in f.net] == [(2, "Decline")]


def test_a_duplicate_a_stale_timer_and_a_late_accept_are_counted_once_each() -> None:
    f = Fleet("hardened")
    f.feed(0, FaultDetected(P0))
    f.net.append(next((d, m) for d, m in f.net if d == 1))  # a second copy of the Request
    f.mon.in_flight(1, f.net[-1][1])
    f.deliver(1, Request, cost=1.0)
    assert f.mon.counters.get("duplicates", 0) == 0
    f.deliver(1, Request, cost=1.0)
    assert f.mon.counters.get("duplicates", 0) == 1
    token = dict(f.m[0].timers)["response"]
    f.deliver(0, Response, src=1, cost=0.5)
    f.fire(0, "response")
    assert f.mon.counters.get("timeout:response", 0) == 1
    f.feed(0, TimerFired("response", token))  # fired already: stale now
    assert (
        f.mon.counters.get("stale_timer", 0) == 1 and f.mon.counters.get("timeout:response", 0) == 1
    )
    f.deliver(1, Offer)
    f.deliver(0, Accept)
    assert f.mon.counters.get("late_accept", 0) == 0
    g = Fleet("paper")
    g.feed(0, FaultDetected(P0))
    for h in (1, 2):
        g.deliver(h, Request, cost=1.0)
        g.deliver(0, Response, src=h, cost=0.5)
    g.fire(0, "response")
    g.deliver(1, Offer)
    g.fire(0, "reply")
    g.deliver(2, Offer)
    g.deliver(0, Accept, src=1)  # the Offer it answers was withdrawn: late
    assert g.mon.counters.get("late_accept", 0) == 1
    assert g.mon.counters.get("violation:double_assignment", 0) == 1
    assert g.mon.counters.get("violation:orphan", 0) == 2


def test_messages_of_closed_episodes_are_counted_for_requesters_and_helpers() -> None:
    f = Fleet("hardened")
    f.elect(0, 1, others=(2,))
    assert f.mon.counters.get("closed_episode_messages", 0) == 0
    old_request = Request(0, P0, 1)  # episode 1, long served by 1
    f.feed(1, Received(old_request, 1.0))
    assert f.mon.counters.get("closed_episode_messages", 0) == 1
    g = Fleet("hardened")
    g.feed(0, FaultDetected(P0))
    g.deliver(1, Request, cost=1.0)
    g.fire(0, "response")  # episode 1 closed without a candidate
    g.deliver(0, Response, src=1, cost=0.5)  # its Response comes late: closed
    assert g.mon.counters.get("closed_episode_messages", 0) == 1
    h = Fleet("hardened")
    h.feed(0, FaultDetected(P0))
    h.deliver(1, Request, cost=1.0)
    h.deliver(0, Response, src=1, cost=0.5)  # the open episode's: not closed
    assert h.mon.counters.get("closed_episode_messages", 0) == 0


def test_a_stay_of_exactly_timeout_plus_margin_is_not_late() -> None:
    f = Fleet("paper", offer_timeout=2.0, response_timeout=10.0)
    f.mon.margin = 0.5
    f.feed(0, FaultDetected(P0))
    f.t = 0.4
    f.deliver(1, Request, cost=1.0)  # 1 in WaitingOffer from t = 0.5 exactly
    assert f.mon.finish(3.0) == ()  # 2.5 s = 2.0 + 0.5: not more than allowed
    assert [v.property for v in f.mon.finish(3.0 + 1e-9)] == ["liveness"]
    assert "in WaitingOffer for 2.5 s > 2.5 s" in f.mon.violations[-1].detail


def test_the_margin_defaults_to_half_a_second_and_may_be_zero() -> None:
    assert Monitor(ProtocolConfig()).margin == 0.5
    assert Monitor(ProtocolConfig(), margin=0.0).margin == 0.0


def test_transitions_and_actions_may_be_any_iterables() -> None:
    a, b = Fleet("robust"), Fleet("robust")
    a.elect(0, 1)
    cfg = b.cfg
    for v, event in [(0, FaultDetected(P0))]:
        b.m[v], actions, transitions = step(b.m[v], event, cfg, b.var)
        b.mon.observe(0.1, v, event, iter(transitions), iter(actions), b.m[v])
    assert b.mon.counters.get("transitions", 0) == len(transitions) > 0
    assert b.mon.counters.get("messages_sent", 0) == 1
