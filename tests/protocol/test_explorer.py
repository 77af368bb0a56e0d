"""The checker's model (protocol.explorer): successors, budgets, canonical forms.

The whole-search properties (orbits, pruning, Python = compiled) are in test_checker.py;
these look at one global state at a time.
"""

from __future__ import annotations

import itertools

import pytest

from protocol._space import Model
from protocol.config import ProtocolConfig
from protocol.explorer import Explorer
from protocol.fsm import VARIANTS


def make(variant: str = "hardened", *, loss: bool = False, dups: int = 0, symmetry=True, **kw):
    cfg = ProtocolConfig(variant=variant)
    model = Model(**{"requesters": 1, "helpers": 2, **kw})
    return Explorer(VARIANTS[variant], cfg, model, loss, dups, True, symmetry)


def walk(ex: Explorer, depth: int):
    """Every (machines, net, env) reachable in at most ``depth`` steps, breadth first."""
    frontier = [ex.initial()]
    seen = {ex.encode(*frontier[0])}
    out = list(frontier)
    for _ in range(depth):
        nxt = []
        for ms, net, env in frontier:
            for _label, ms2, net2, env2, _ in ex.successors(ms, net, env):
                key = ex.encode(ms2, net2, env2)
                if key not in seen:
                    seen.add(key)
                    nxt.append((ms2, net2, env2))
        out += nxt
        frontier = nxt
    return out


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_from_the_initial_state_only_a_fault_can_happen(variant):
    ex = make(variant)
    labels = [s[0] for s in ex.successors(*ex.initial())]
    assert labels == [("fault", 0, 0)]  # vehicle 0, the one requester, nothing in flight


def test_encode_decode_round_trips_without_symmetry():
    ex = make(symmetry=False, loss=True)
    for state in walk(ex, 6):
        assert ex.decode(ex.encode(*state)) == state


def test_symmetric_images_share_one_stored_form():
    ex = make(loss=True)
    raw = make(loss=True, symmetry=False)
    raw.sp = ex.sp  # one numbering of local states for both
    states = walk(raw, 6)
    keys = set()
    for ms, net, env in states:
        key = ex.encode(ms, net, env)
        # The stored form decodes to a state of the same orbit, which encodes to itself.
        assert ex.encode(*ex.decode(key)) == key
        keys.add(key)
    # Two interchangeable helpers: mirror states share a form, so fewer forms than states.
    assert len(ex.perms) == 2
    assert len(keys) < len(states)


def test_loss_and_duplication_appear_only_when_enabled_and_spend_the_budget():
    for loss, dups in itertools.product([False, True], [0, 1]):
        ex = make(loss=loss, dups=dups)
        kinds = set()
        for ms, net, env in walk(ex, 5):
            for label, _ms2, net2, env2, _ in ex.successors(ms, net, env):
                kinds.add(label[0])
                if label[0] == "dup":
                    assert env2[-1] == env[-1] - 1 and len(net2) == len(net) + 1
                if label[0] == "lose":
                    assert len(net2) == len(net) - 1
        assert ("lose" in kinds) == loss
        assert ("dup" in kinds) == (dups > 0)


def test_faults_spend_the_fault_budget_and_stop_when_it_is_spent():
    ex = make(faults=1)
    for ms, net, env in walk(ex, 8):
        for label, _ms2, _net2, env2, _ in ex.successors(ms, net, env):
            if label[0] == "fault":
                v = label[1]
                assert env[v] == 1 and env2[v] == 0
    assert ex.env0[0] == 1


def test_show_state_names_every_machine_and_the_messages_in_flight():
    ex = make()
    (_, ms, net, _env, _), *_ = ex.successors(*ex.initial())
    shown = ex.show_state(ms, net)
    assert len(shown) == ex.n + 1 and shown[-1].startswith("in flight: [")
