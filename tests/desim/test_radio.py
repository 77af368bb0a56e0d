"""The radio driver: the point a failed vehicle asks for, round-trip timeouts, the monitor's
view of the messages in flight."""

from __future__ import annotations

import numpy as np
import pytest

import scenarios
from desim import simulate
from desim.engine import build_world
from desim.rng import run_seed_sequence

SLOW = 'network.latency={kind = "constant_jitter", base = 0.8, jitter = 0.05}'


@pytest.mark.parametrize(("variant", "asks_for"), [("paper", "waypoint"),
                                                   ("hardened", "waypoint"),
                                                   ("robust", "goal")])  # fmt: skip
def test_a_failed_helper_asks_for_what_its_variant_names(variant, asks_for):
    sc = scenarios.load("fig5-corridor", [f"protocol.variant={variant}"])
    world = build_world(sc, run_seed_sequence(1))
    world.goal[1] = (0.25, 0.5)
    assert world.drivers[1].fault_event().p_star == (0.25, 0.5)  # no waypoint: its goal
    world.set_waypoint(1, (1.5, 0.5))  # heading for vehicle 0's point
    want = (1.5, 0.5) if asks_for == "waypoint" else (0.25, 0.5)
    assert world.drivers[1].fault_event().p_star == want


def test_round_trip_timeouts_let_robust_help_over_a_slow_link():
    """0.8 s each way: a fixed 1 s response timeout hears no Response in time."""

    def run(adaptive: str):
        sc = scenarios.load("fig5-corridor", ["protocol.variant=robust", SLOW,
                                              f"protocol.adaptive_timeouts={adaptive}",
                                              "timing.duration=40"])  # fmt: skip
        return simulate(sc, seed=1).run

    fixed, adaptive = run("false"), run("true")
    assert fixed["episodes_started"] > 0 and fixed["episodes_succeeded"] == 0
    assert adaptive["episodes_succeeded"] >= 1
    assert adaptive["final_cost"] < 0.9 * adaptive["no_help_final_cost"]
    assert adaptive["violations_liveness"] == 0  # the monitor knows the delays used


def test_the_adapted_timeouts_follow_the_measured_round_trip():
    sc = scenarios.load("fig5-corridor", ["protocol.variant=robust", SLOW, "timing.duration=12"])
    world = build_world(sc, run_seed_sequence(1))
    world.env.run(until=12)
    rtt = world.drivers[0].rtt
    assert rtt.samples >= 2
    rto = rtt.rto(None, 1.0)
    # about 1.6 s of round trip, smoothed: SRTT + 4 RTTVAR stays between 1.6 and 5 s
    assert 1.6 < rto < 5.0


def test_a_helper_waits_for_the_offer_as_long_as_the_request_says():
    """The Request names its collection window; the helper's offer timer covers it plus
    a round trip, so a slow requester's Offer is not declined on arrival."""
    sc = scenarios.load("fig5-corridor", ["protocol.variant=robust", SLOW, "timing.duration=12"])
    world = build_world(sc, run_seed_sequence(1))
    sent, armed = [], []
    for d in world.drivers:
        carry = d.carry_out

        def spy(action, d=d, carry=carry):
            if type(action).__name__ == "Send" and type(action.message).__name__ == "Request":
                sent.append((world.env.now, action.message.window))
            if type(action).__name__ == "StartTimer" and action.name == "offer":
                armed.append((d.i, world.env.now, action.delay, d._windows.get(d.state.peer)))
            carry(action)

        d.carry_out = spy
    world.env.run(until=12)
    assert len(sent) >= 2 and all(w is not None and w > 0 for _, w in sent)
    assert sent[-1][1] > 1.0  # the window grew with the measured round trip (0.8 s a leg)
    assert armed and all(delay > window for _, _, delay, window in armed)
    assert all(window in {w for _, w in sent} for *_, window in armed)


def test_the_monitor_sees_every_copy_in_flight_and_its_end():
    sc = scenarios.load("fig5-corridor", ["protocol.variant=robust", "network.duplication=0.3",
                                          "timing.duration=20"])  # fmt: skip
    world = build_world(sc, run_seed_sequence(3))
    world.env.run(until=20)
    flying = sum(world.monitor._flying.values())
    records = world.channel.records()
    in_flight = sum(r["fate"] == "in_flight" for r in records if r["kind"] != "Beacon")
    # copies still on their way plus those delivered to an inbox not yet read
    assert flying >= in_flight
    assert flying <= in_flight + sum(len(q.items) for q in world.channel.inboxes)
    assert np.isfinite(world.tessellation().total_cost)


def test_the_cost_terms_take_coincident_known_positions() -> None:
    # eq. (5) from a vehicle's measured positions, two of which coincide (vehicles that
    # never heard each other met): the pair shares its cell instead of raising.
    from desim.radio import ProtocolDriver

    sc = scenarios.load("paper-fig5", ["timing.duration=1"])
    world = build_world(sc, run_seed_sequence(0))
    P = np.array(world.pos, dtype=float)
    P[2] = P[1]  # vehicles 1 and 2 measured on one point
    everyone = np.ones(len(P), dtype=bool)
    world.measure = lambda i: (P, everyone)  # type: ignore[method-assign]
    p_star = np.array([0.5, 0.5])
    line1 = ProtocolDriver(world, 0, enabled=True).requester_term(1, p_star)
    line2 = ProtocolDriver(world, 1, enabled=True).helper_term(0, p_star)
    assert np.isfinite(line1) and np.isfinite(line2)
    apart = P.copy()
    apart[2] += [1e-7, 0.0]  # a hair apart: the same terms, to within about that hair
    world.measure = lambda i: (apart, everyone)  # type: ignore[method-assign]
    assert ProtocolDriver(world, 0, enabled=True).requester_term(1, p_star) == pytest.approx(
        line1, abs=1e-5
    )
