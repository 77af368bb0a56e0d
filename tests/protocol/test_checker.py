"""The exhaustive checker: state counts, findings on paper, none on hardened, planted bugs."""

from __future__ import annotations

import pytest

from protocol.checker import PROPERTIES, explore
from protocol.config import ProtocolConfig
from protocol.fsm import VARIANTS, go

from .naive_bfs import naive_explore

# Measured with the default options (2 helpers, 2 episodes, drift, pruning of dead
# messages).  A change of the tables or of the model changes these: look at why.
MEASURED = {
    ("paper", False, False): (26_997, 149_991),
    ("paper", True, False): (37_258, 300_874),
    ("hardened", False, False): (6_659, 42_628),
    ("hardened", True, False): (22_132, 189_721),
}


@pytest.mark.parametrize(("variant", "loss", "dup"), list(MEASURED))
def test_state_space_size_is_the_measured_one(variant, loss, dup):
    report = explore(variant, loss=loss, duplication=dup)
    assert not report.truncated
    assert (report.states, report.transitions) == MEASURED[(variant, loss, dup)]


@pytest.mark.slow
def test_hardened_is_safe_and_deadlock_free_with_loss_and_duplication():
    report = explore("hardened", loss=True, duplication=True)
    assert (report.states, report.transitions) == (179_907, 1_913_045)
    assert not report.truncated
    assert report.violations == () and dict(report.counts) == {}
    assert report.exit_code == 0 and report.ok


@pytest.mark.parametrize(
    "options",
    [
        {"recovery": True, "loss": True},
        {"helper_faults": True, "max_episodes": 1},
        {"helpers": 3, "max_episodes": 1, "loss": True},
        {"max_episodes": 1, "loss": True, "duplication": True},
        {"config": ProtocolConfig(variant="hardened", exit_on_waypoint=True), "loss": True},
    ],
)
def test_hardened_is_safe_under_recovery_helper_faults_and_more_helpers(options):
    report = explore("hardened", **options)
    assert not report.truncated
    assert report.violations == (), report.summary()


def test_paper_lets_a_late_accept_put_two_vehicles_on_one_point():
    """Finding: the seed's protocol, read literally, double-assigns p* (DESIGN 3.4)."""
    report = explore("paper")
    assert report.exit_code == 1
    assert set(report.counts) == {"double_assignment", "double_assignment_across_episodes"}
    (same, across) = report.violations
    assert same.property == "double_assignment"
    # shortest: both respond, offer to 1, reply timeout, offer to 2, both accept
    assert same.trace == (
        "FaultDetected at 0",
        "deliver Request(0, e1) to 1",
        "deliver Request(0, e1) to 2",
        "deliver Response(1->0, e1) to 0 [i's move better]",
        "deliver Response(2->0, e1) to 0 [i's move better]",
        "timeout:response at 0",
        "deliver Offer(0->1, e1) to 1",
        "timeout:reply at 0",
        "deliver Offer(0->2, e1) to 2",
    )
    assert "v1 MovingToWaypoint e1" in same.state[1]
    assert "v2 MovingToWaypoint e1" in same.state[2]
    # across episodes: the re-request after a success sends a second vehicle to p*
    assert across.property == "double_assignment_across_episodes"
    assert "timeout:rerequest at 0" in across.trace
    printed = report.summary()
    assert "double_assignment: vehicles 1 and 2 head for e1  (9 steps)" in printed


def test_paper_and_hardened_take_every_modelled_transition():
    """Coverage: the model exercises every table edge except a driver-fed p* refresh."""
    for name in ("paper", "hardened"):
        covered: set = set()
        for opts in (
            {"recovery": True, "config": ProtocolConfig(variant=name, exit_on_waypoint=True)},
            {"helper_faults": True, "max_episodes": 1},
        ):
            covered |= explore(name, **opts).covered
        edges = {
            (s, r.target, k)
            for (s, k), rows in VARIANTS[name].table.items()
            for r in rows
            if r.target in VARIANTS[name].roles
        }
        assert edges - covered == {("Waiting", "SendingRequest", "FaultDetected")}


def _planted(variant: str, key: tuple[str, str], *rows):
    table = dict(VARIANTS[variant].table)
    table[key] = rows
    return table


def test_planted_missing_timer_gives_a_deadlock_with_a_shortest_trace():
    bug = _planted("paper", ("SendingRequest", "auto"),
                   go("WaitingResponse", "open_episode", "broadcast_request"))  # fmt: skip
    report = explore("paper", table=bug)
    assert report.exit_code == 1
    assert report.counts["deadlock"] >= 1 and report.counts["timer_not_armed"] >= 1
    (dead,) = report.deadlocks
    # fault, two Requests, two Responses, two offer timeouts: nothing left to happen
    assert len(dead.trace) == 7 and dead.trace[0] == "FaultDetected at 0"
    assert dead.state[0].startswith("v0 WaitingResponse") and "timers" not in dead.state[0]
    assert dead.state[-1] == "in flight: []"
    # the networkx graph gives a shortest path of the same length
    with_graph = explore("paper", table=bug, graph=True)
    assert [len(v.trace) for v in with_graph.violations] == [len(v.trace) for v in
                                                             report.violations]  # fmt: skip
    assert with_graph.graph.number_of_nodes() == report.states


def test_planted_move_before_confirm_breaks_hardened():
    moving = go("MovingToWaypoint", "send_accept", "set_waypoint", "arm_waypoint")
    bug = _planted("hardened", ("AcceptingOffer", "auto"), moving)
    report = explore("hardened", table=bug)
    assert "double_assignment" in report.counts
    assert len(report.violations[0].trace) == 9


def test_planted_accept_without_offer_is_flagged_on_the_step():
    rows = VARIANTS["hardened"].table[("AcceptingRequests", "Request")]
    bug = _planted(
        "hardened",
        ("AcceptingRequests", "Request"),
        go("SendingResponse", "note_episode", "serve_request", "send_accept",
           when=("fresh_request",)),
        *rows[1:],
    )  # fmt: skip
    report = explore("hardened", table=bug, max_episodes=1)
    v = next(v for v in report.violations if v.property == "accept_without_offer")
    assert v.trace == (
        "FaultDetected at 0",
        "deliver Request(0, e1) to 1   <-- accept_without_offer",
    )


def test_unhandled_event_is_reported_not_raised():
    table = dict(VARIANTS["paper"].table)
    del table[("WaitingOffer", "Decline")]
    report = explore("paper", table=table, max_episodes=1)
    assert "unhandled_event" in report.counts


@pytest.mark.parametrize(
    ("variant", "options"),
    [
        ("paper", {"loss": True, "max_episodes": 1}),
        ("hardened", {"loss": True, "max_episodes": 1}),
        ("hardened", {"duplication": True, "max_episodes": 1}),
        ("paper", {"helpers": 1, "duplication": True, "loss": True}),
        ("hardened", {"helpers": 1, "duplication": True, "recovery": True}),
    ],
)
def test_pruning_dead_messages_is_sound(variant, options):
    pruned = explore(variant, **options)
    raw = explore(variant, prune=False, **options)
    assert raw.states >= pruned.states
    assert set(raw.counts) == set(pruned.counts)
    assert raw.covered == pruned.covered


def test_graph_mode_reports_acyclic_space():
    report = explore("hardened", graph=True, max_episodes=1, loss=True)
    assert report.acyclic is True
    assert report.graph.number_of_nodes() == report.states


def test_truncation_and_bad_arguments():
    report = explore("paper", max_states=100)
    assert report.truncated and report.states == 100 and not report.ok
    with pytest.raises(ValueError, match="variant"):
        explore("seed")
    with pytest.raises(ValueError, match="helpers"):
        explore("paper", helpers=0)
    with pytest.raises(ValueError, match=r"config\.variant"):
        explore("paper", config=ProtocolConfig(variant="hardened"))
    assert "deadlock" in PROPERTIES


@pytest.mark.parametrize(
    ("variant", "options"),
    [
        ("paper", {"max_episodes": 1, "loss": True}),
        ("hardened", {"max_episodes": 1, "loss": True}),
        ("paper", {"helpers": 1, "loss": True, "duplication": True, "max_episodes": 1}),
        ("hardened", {"helpers": 1, "duplication": True, "max_episodes": 1}),
        ("hardened", {"helpers": 1}),
    ],
)
def test_fast_checker_matches_a_naive_bfs(variant, options):
    """An independent obvious BFS over the same step counts the same raw space."""
    raw = explore(variant, prune=False, **options)
    assert naive_explore(variant, **options) == (raw.states, raw.transitions)
