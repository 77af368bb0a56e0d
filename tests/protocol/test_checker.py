"""The exhaustive checker: state counts, findings on paper and hardened, none on robust,
planted bugs, reductions checked against the raw space, replayable traces."""

from __future__ import annotations

import pytest

from protocol._space import Model
from protocol.checker import CHECKED, _search_compiled, explore, replay
from protocol.config import ProtocolConfig
from protocol.counterexample import EXIT_INCOMPLETE, TraceStep
from protocol.explorer import Explorer
from protocol.fsm import VARIANTS, go
from protocol.messages import Offer, Request

from .naive_bfs import naive_explore

# Measured with the default options (one requester, 2 helpers, 2 episodes, drift,
# pruning of dead messages, symmetry).  A change of the tables or of the model changes
# these: look at why.
MEASURED = {
    ("paper", False, False): (16_348, 91_174),
    ("hardened", False, False): (3_875, 24_863),
    ("robust", False, False): (6_083, 38_716),
}


@pytest.mark.parametrize(("variant", "loss", "dup"), list(MEASURED))
def test_state_space_size_is_the_measured_one(variant, loss, dup):
    report = explore(variant, loss=loss, duplication=dup)
    assert report.complete
    assert (report.states, report.transitions) == MEASURED[(variant, loss, dup)]


def test_without_symmetry_the_one_requester_space_is_the_first_checkers(monkeypatch):
    """With the first checker's tie rule (candidates of equal cost by id) the restructured
    checker explores exactly the space the first one did."""
    from protocol import machine

    def by_id(d):
        rest = [c for c in d.candidates if c[0] != d.msg.src]
        rest.append((d.msg.src, d.msg.j_ji, d.event.cost))
        d.candidates = tuple(sorted(rest, key=lambda c: (c[2] - c[1], c[0])))
        machine._note_responder(d)

    monkeypatch.setitem(machine.EFFECTS, "add_candidate", by_id)
    got = [
        (r.states, r.transitions)
        for r in (
            explore("paper", symmetry=False, engine="python"),
            explore("hardened", symmetry=False, engine="python"),
        )
    ]
    assert got == [(26_997, 149_991), (6_659, 42_628)]


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["hardened", "robust"])
def test_one_requester_is_safe_with_loss_and_duplication(variant):
    report = explore(variant, loss=True, duplication=True)
    assert report.complete and report.violations == () and dict(report.counts) == {}
    assert report.exit_code == 0 and report.ok


@pytest.mark.parametrize("variant", ["hardened", "robust"])
@pytest.mark.parametrize(
    "options",
    [
        {"recoveries": 1, "loss": True, "max_episodes": 1},
        {"helper_faults": 1, "max_episodes": 1},
        {"helpers": 3, "max_episodes": 1, "loss": True},
        {"max_episodes": 1, "loss": True, "duplication": True},
        {"exit_on_waypoint": True, "loss": True},
    ],
)
def test_one_requester_is_safe_under_recovery_helper_faults_and_more_helpers(variant, options):
    if variant == "hardened" and "recoveries" in options:
        pytest.skip("hardened forgets its helper on recovery (orphan): tested below")
    exit_on = options.pop("exit_on_waypoint", False)
    cfg = ProtocolConfig(variant=variant, exit_on_waypoint=exit_on)
    report = explore(variant, config=cfg, **options)
    assert report.complete
    assert report.violations == (), report.summary()


def test_paper_lets_a_late_accept_put_two_vehicles_on_one_point():
    """Finding: the seed's protocol, read literally, double-assigns p* (docs/reading.md 3.4)."""
    report = explore("paper")
    assert report.exit_code == 1
    assert set(report.counts) == {"double_assignment", "double_assignment_across_episodes",
                                  "orphan"}  # fmt: skip
    same = next(v for v in report.violations if v.property == "double_assignment")
    # shortest: both respond, offer to 1, reply timeout, offer to 2, both accept
    assert same.trace == (
        "FaultDetected at 0",
        "deliver Request(0, e0.1) to 1",
        "deliver Response(1->0, e0.1) to 0 [i's move better]",
        "deliver Request(0, e0.1) to 2",
        "deliver Response(2->0, e0.1) to 0 [i's move better]",
        "timeout:response at 0",
        "deliver Offer(0->1, e0.1) to 1",
        "timeout:reply at 0",
        "deliver Offer(0->2, e0.1) to 2",
    )
    assert "v1 MovingToWaypoint e0.1" in same.state[1]
    assert "v2 MovingToWaypoint e0.1" in same.state[2]
    across = next(v for v in report.violations if v.property != "double_assignment"
                  and v.property != "orphan")  # fmt: skip
    assert across.property == "double_assignment_across_episodes"
    assert "timeout:rerequest at 0" in across.trace
    assert "double_assignment: vehicles 1 and 2 head for e0.1  (9 steps)" in report.summary()


# The two-requester model of corridor-swarm's run 341 (hardened): requester 0 may
# re-request, requester 1 may recover once, one helper.
RUN341 = dict(requesters=2, helpers=1, recoveries=(0, 1), max_episodes=(2, 1))


def test_hardened_sends_two_vehicles_to_one_point_for_two_requesters():
    report = explore("hardened", **RUN341)
    assert report.complete and set(report.counts) == {"double_point", "orphan"}
    cx = next(v for v in report.violations if v.property == "double_point")
    text = "\n".join(cx.trace)
    # 1 helps 0, fails on the way and asks for the point it was sent to; 2 helps 1;
    # 1 recovers (forgetting 2) and is elected by 0 for the same point
    for step in (
        "FaultDetected at 1",
        "deliver Request(1, e1.1) to 2",
        "RecoveryDetected at 1",
        "deliver Confirm(1->2, e1.1) to 2",
        "deliver Confirm(0->1, e0.2) to 1",
    ):
        assert step in text
    assert cx.steps[-1].format() == "deliver Confirm(0->1, e0.2) to 1"
    seen = replay("hardened", cx.steps, **RUN341)
    assert (len(cx.steps) - 1, "double_point") in {(i, p) for i, p, _ in seen}
    assert all(p != "double_point" for i, p, _ in seen if i < len(cx.steps) - 1)


@pytest.mark.slow
def test_robust_is_safe_in_the_run341_model():
    report = explore("robust", **RUN341)
    assert report.complete and report.violations == (), report.summary()


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["hardened", "robust"])
def test_two_requesters_two_helpers_default_model(variant):
    report = explore(variant, requesters=2)
    assert report.complete and report.violations == (), report.summary()


def test_two_requesters_naming_one_point_defeat_every_variant():
    """No protocol avoids it: each pair (requester, helper) may finish before it hears
    of the other (docs/protocol.md, "What no protocol avoids")."""
    for variant in ("hardened", "robust"):
        report = explore(variant, requesters=2, helpers=2, points="shared", max_states=400_000)
        assert "double_point" in report.counts
        cx = next(v for v in report.violations if v.property == "double_point")
        text = "\n".join(cx.trace)
        assert "to 2" in text and "to 3" in text and "Request(1" in text and "Request(0" in text


def test_robust_never_names_a_waypoint():
    """``fault_point``: the driver model of robust equals its distinct-points model."""
    a = explore("robust", requesters=2, helpers=1, helper_faults=1)
    b = explore("robust", requesters=2, helpers=1, helper_faults=1, points="distinct")
    assert (a.states, a.transitions) == (b.states, b.transitions) and a.ok
    p = explore("hardened", requesters=2, helpers=1, helper_faults=1)
    q = explore("hardened", requesters=2, helpers=1, helper_faults=1, points="distinct")
    assert p.states != q.states  # hardened names its waypoint when it fails on the way


def test_paper_and_hardened_and_robust_take_every_modelled_transition():
    """Coverage: the model exercises every table edge except a driver-fed p* refresh."""
    for name in VARIANTS:
        covered: set = set()
        for opts in (
            {"recoveries": 1, "config": ProtocolConfig(variant=name, exit_on_waypoint=True)},
            {"helper_faults": 1, "max_episodes": 1},
            {"requesters": 2, "helpers": 1, "recoveries": 1, "max_episodes": 1, "loss": True},
            {"faults": 2, "recoveries": 1},
            {
                "requesters": 2,
                "helpers": 1,
                "faults": (1, 2),
                "recoveries": (0, 1),
                "max_episodes": 1,
            },
        ):
            covered |= explore(name, **opts).covered
        edges = {
            (s, r.target, k)
            for (s, k), rows in VARIANTS[name].table.items()
            for r in rows
            if r.target in VARIANTS[name].roles
        }
        missing = edges - covered
        assert missing <= {("Waiting", "SendingRequest", "FaultDetected")}, (name, missing)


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
    with_graph = explore("paper", table=bug, graph=True)
    assert with_graph.graph.number_of_nodes() == report.states


def test_planted_move_before_confirm_breaks_hardened():
    moving = go("MovingToWaypoint", "send_accept", "set_waypoint", "arm_waypoint")
    bug = _planted("hardened", ("AcceptingOffer", "auto"), moving)
    report = explore("hardened", table=bug)
    assert "double_assignment" in report.counts
    assert len(next(v for v in report.violations if v.property == "double_assignment").trace) == 9


def test_planted_requester_that_forgets_its_helper_on_recovery_breaks_robust():
    rows = VARIANTS["robust"].table[("Waiting", "RecoveryDetected")]
    forget = go("AcceptingRequests", "cancel_rerequest", "clear_served", "close_episode",
                "become_healthy")  # fmt: skip
    bug = _planted("robust", ("Waiting", "RecoveryDetected"), forget, *rows[1:])
    report = explore("robust", table=bug, faults=2, recoveries=1)
    # the helper on its way is no longer counted; failing again, the requester asks anew
    assert {"orphan", "double_assignment_across_episodes"} <= set(report.counts)
    assert explore("robust", faults=2, recoveries=1).ok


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
        "deliver Request(0, e0.1) to 1   <-- accept_without_offer",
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
        ("robust", {"duplication": True, "max_episodes": 1, "recoveries": 1}),
        ("paper", {"helpers": 1, "duplication": True, "loss": True}),
        ("robust", {"requesters": 2, "helpers": 1, "max_episodes": 1, "loss": True}),
    ],
)
def test_pruning_dead_messages_is_sound(variant, options):
    pruned = explore(variant, **options)
    raw = explore(variant, prune=False, **options)
    assert raw.states >= pruned.states
    assert set(raw.counts) == set(pruned.counts)
    assert raw.covered == pruned.covered


def _orbit_check(variant: str, **options) -> tuple[int, int]:
    """The canonical images of the raw space are exactly the reduced space's states."""
    cfg = ProtocolConfig(variant=variant)
    model = Model(**{"requesters": 1, "helpers": 2, **options})
    sym = Explorer(VARIANTS[variant], cfg, model, False, 0, True, True)
    sym.close()
    raw = Explorer(VARIANTS[variant], cfg, model, False, 0, True, False)
    raw.sp = sym.sp  # one numbering of local states and items for both
    reduced = _search_compiled(sym, 10**8, False, None)
    full = _search_compiled(raw, 10**8, False, None)
    images = {sym.encode(*raw.decode(full.key(i))) for i in range(full.states)}
    assert {reduced.key(i) for i in range(reduced.states)} == images
    return reduced.states, full.states


@pytest.mark.parametrize(
    ("variant", "options"),
    [
        ("paper", {"episodes": 1}),
        ("hardened", {"episodes": 2}),
        ("robust", {"episodes": 1, "recoveries": 1}),
        ("robust", {"requesters": 2, "helpers": 1, "episodes": 1}),
        ("hardened", {"requesters": 2, "helpers": 2, "episodes": 1, "faults": (1, 0)}),
        # with ties broken by vehicle id this one was not symmetric (429,518 orbits)
        ("paper", {"requesters": 2, "helpers": 2, "episodes": 1, "drift": False}),
    ],
)
def test_symmetry_reduction_keeps_exactly_the_orbits(variant, options):
    _orbit_check(variant, **options)


def test_graph_mode_reports_acyclic_space():
    report = explore("hardened", graph=True, max_episodes=1, loss=True)
    assert report.acyclic is True
    assert report.graph.number_of_nodes() == report.states


def test_truncation_is_incomplete_never_clean():
    report = explore("robust", max_states=100)
    assert report.truncated and not report.complete and report.states == 100
    assert not report.ok and report.exit_code == EXIT_INCOMPLETE == 3
    assert "INCOMPLETE" in report.summary() and "no violation, no deadlock" not in report.summary()
    found = explore("paper", max_states=2_000)
    assert found.violations and found.exit_code == 1  # what was found is real


def test_bad_arguments():
    with pytest.raises(ValueError, match="variant"):
        explore("seed")
    with pytest.raises(ValueError, match="helpers"):
        explore("paper", helpers=0)
    with pytest.raises(ValueError, match=r"config\.variant"):
        explore("paper", config=ProtocolConfig(variant="hardened"))
    with pytest.raises(ValueError, match="recoveries must be an int >= 0 or one per requester"):
        explore("paper", requesters=2, recoveries=(0, 1, 1))
    with pytest.raises(ValueError, match="points='shared' needs requesters >= 2"):
        explore("paper", points="shared")
    with pytest.raises(ValueError, match="points must be one of"):
        explore("paper", points="same")
    assert "deadlock" in CHECKED and "liveness" not in CHECKED


def test_replay_refuses_a_step_that_is_not_enabled():
    steps = (TraceStep("fault", 0), TraceStep("deliver", 1, Offer(0, 1, 0.5, 1)))
    with pytest.raises(ValueError, match="step 2 of the trace is not enabled: deliver Offer"):
        replay("paper", steps)
    ok = replay(
        "paper", (TraceStep("fault", 0), TraceStep("deliver", 1, Request(0, (0.5, 0.5), 1)))
    )
    assert ok == []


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
    raw = explore(variant, prune=False, symmetry=False, **options)
    assert naive_explore(variant, **options) == (raw.states, raw.transitions)


@pytest.mark.parametrize("variant", ["paper", "hardened", "robust"])
@pytest.mark.parametrize(
    "options",
    [
        {},
        {"loss": True, "duplication": True, "max_episodes": 1},
        {"requesters": 2, "helpers": 1},
        {"requesters": 2, "helpers": 1, "points": "shared", "loss": True},
        {"recoveries": 1, "faults": 2, "max_episodes": 1},
    ],
)
def test_the_compiled_search_explores_exactly_what_the_python_one_does(variant, options):
    """The compiled search is held to the Python reference: the same states, edges,
    counts, covered transitions and the same shortest counterexample of each property."""
    py = explore(variant, engine="python", max_states=400_000, **options)
    co = explore(variant, engine="compiled", max_states=400_000, **options)
    assert py.complete and co.complete
    assert (co.states, co.transitions, co.final_states) == (
        py.states, py.transitions, py.final_states)  # fmt: skip
    assert dict(co.counts) == dict(py.counts)
    assert co.covered == py.covered
    assert [(c.property, c.steps, c.state) for c in co.violations] == [
        (c.property, c.steps, c.state) for c in py.violations]  # fmt: skip
