"""Structure of the transition tables, checked from the tables themselves."""

from __future__ import annotations

import networkx as nx
import pytest

from protocol.fsm import AUTO, HELPER, IGNORE, REQUESTER, STAY, VARIANTS, Variant
from protocol.machine import EFFECTS, GUARDS

FIG2_REQUESTER = {
    "Waiting", "SendingRequest", "WaitingResponse", "AcceptingResponse", "EarlyReject",
    "SendingOffer", "WaitingReply", "DeclinePending",
}  # fmt: skip
FIG2_HELPER = {
    "AcceptingRequests", "SendingResponse", "WaitingOffer", "AcceptingOffer", "RejectingOffer",
    "MovingToWaypoint",
}  # fmt: skip
MESSAGES = {"Request", "Response", "Offer", "Accept", "Decline"}
ENVIRONMENT = {"FaultDetected", "RecoveryDetected", "WaypointReached"}


def graph(var: Variant) -> nx.MultiDiGraph:
    g = nx.MultiDiGraph()
    g.add_nodes_from(var.roles)
    for (state, kind), rows in var.table.items():
        for row in rows:
            if row.target not in (IGNORE, STAY):
                g.add_edge(state, row.target, kind=kind)
    return g


def test_states_are_figure_2():
    paper = VARIANTS["paper"]
    assert {s for s, r in paper.roles.items() if r == REQUESTER} == FIG2_REQUESTER
    assert {s for s, r in paper.roles.items() if r == HELPER} == FIG2_HELPER
    hardened = VARIANTS["hardened"]
    assert set(hardened.roles) == FIG2_REQUESTER | FIG2_HELPER | {"WaitingConfirm"}
    assert set(paper.waiting) == {"WaitingResponse", "WaitingReply", "WaitingOffer",
                                  "MovingToWaypoint"}  # fmt: skip


@pytest.mark.parametrize("name", ["paper", "hardened", "robust"])
def test_every_stable_state_lists_every_event_explicitly(name):
    var = VARIANTS[name]
    kinds = MESSAGES | ENVIRONMENT | ({"Confirm"} if name != "paper" else set())
    assert set(var.kinds) == kinds
    for state in var.roles:
        if state in var.transient:
            keys = {k for (s, k) in var.table if s == state}
            assert keys == {AUTO}, state
            assert len(var.table[(state, AUTO)]) == 1, state
        else:
            missing = {k for k in kinds if (state, k) not in var.table}
            assert missing == set(), f"{name}: {state} leaves {missing} implicit"


@pytest.mark.parametrize("name", ["paper", "hardened", "robust"])
def test_rows_name_known_guards_effects_and_targets(name):
    var = VARIANTS[name]
    for (state, _kind), rows in var.table.items():
        assert state in var.roles
        for row in rows:
            assert row.target in var.roles or row.target in (IGNORE, STAY)
            assert set(row.guards) <= set(GUARDS), row
            assert set(row.effects) <= set(EFFECTS), row
        # an unguarded row shadows everything after it
        assert all(r.guards for r in rows[:-1]), (state, rows)


def test_paper_guards_never_read_episode_ids_or_senders():
    used = {g for rows in VARIANTS["paper"].table.values() for r in rows for g in r.guards}
    assert used <= {"cost_better", "offer_better", "has_candidates", "exit_on_waypoint"}


@pytest.mark.parametrize("name", ["paper", "hardened"])
def test_no_unreachable_state_and_no_trap_state(name):
    var = VARIANTS[name]
    g = graph(var)
    reachable = nx.descendants(g, var.initial) | {var.initial}
    assert reachable == set(var.roles), f"unreachable: {set(var.roles) - reachable}"
    # from every state the vehicle can get back to an idle helper: no trap
    back = nx.ancestors(g, var.initial) | {var.initial}
    assert back == set(var.roles), f"traps: {set(var.roles) - back}"
    assert nx.is_strongly_connected(g)


@pytest.mark.parametrize("name", ["paper", "hardened"])
def test_every_waiting_state_has_a_timeout_way_out(name):
    var = VARIANTS[name]
    for state, timer in var.waiting.items():
        rows = var.table[(state, f"timeout:{timer}")]
        assert all(r.target not in (state, IGNORE, STAY) for r in rows), state


@pytest.mark.parametrize("name", ["paper", "hardened"])
def test_every_armed_timer_is_handled_where_it_lands(name):
    var = VARIANTS[name]

    def landing(target: str) -> str:
        while target in var.transient:
            target = var.table[(target, AUTO)][0].target
        return target

    for (state, _kind), rows in var.table.items():
        for row in rows:
            for eff in row.effects:
                if eff.startswith("arm_"):
                    timer = eff.removeprefix("arm_")
                    end = state if row.target == STAY else landing(row.target)
                    assert (end, f"timeout:{timer}") in var.table, (state, row)


def test_hardened_heads_for_p_star_only_after_confirm():
    var = VARIANTS["hardened"]
    setters = [
        (s, k) for (s, k), rows in var.table.items() for r in rows if "set_waypoint" in r.effects
    ]
    assert setters == [("WaitingConfirm", "Confirm")]
    paper = VARIANTS["paper"]
    assert [s for (s, _), rows in paper.table.items() for r in rows
            if "set_waypoint" in r.effects] == ["AcceptingOffer"]  # fmt: skip
