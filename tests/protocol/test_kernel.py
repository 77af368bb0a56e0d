"""protocol._kernel: the compiled breadth-first search, on tiny hand-made tables.

protocol.checker tabulates a LocalSpace (``tabulate``) and drives ``bfs`` with
``rehash`` (docs/architecture.md section 5, "Checker"); its parity with the Python
search is tested in tests/protocol/test_checker.py.  Here the kernel is driven the way
the checker drives it, on toy models small enough to count by hand: the states it
stores (machines, fault budgets, recovery budgets, duplicates, then the sorted messages
in flight), its edges and final states, the state properties, symmetry, loss,
duplication, pruning of dead messages, and its pause / grow / overflow statuses.
"""

from __future__ import annotations

import numpy as np
import pytest

from protocol import _kernel as K

# The array types the checker passes (protocol.checker._search_compiled /
# _kernel.tabulate): the compiled search is cached for exactly these.
I32, I64, B = np.int32, np.int64, np.bool_


def _tables(n: int, K_: int, E: int, steps: dict, *, items=(), perms=None, ren_state=None,
            faulty=None, waiting=None, unarmed=None, heads=None, timers=None,
            fault_eid=None, flags=None, dead=None) -> K.Tables:  # fmt: skip
    """Tables of a toy model.

    steps: {(k, e): (k2, [sent items])}; items: [(dst, [delivery events])]; heads:
    {k: (requester, episode, point)}; timers: {k: [events]}.
    """
    I_ = len(items)
    step_k2 = np.full((K_, E), -1, I32)
    send_start = np.zeros((K_, E), I32)
    send_len = np.zeros((K_, E), np.int16)
    data: list[int] = []
    for (k, e), (k2, sent) in steps.items():
        step_k2[k, e] = k2
        send_start[k, e] = len(data)
        send_len[k, e] = len(sent)
        data.extend(sent)
    step_flags = np.zeros((K_, E), I64)
    for (k, e), bits in (flags or {}).items():
        step_flags[k, e] = bits
    t_start, t_len, t_eid = np.zeros(K_, I32), np.zeros(K_, I32), []
    for k in range(K_):
        t_start[k] = len(t_eid)
        t_eid += (timers or {}).get(k, [])
        t_len[k] = len(t_eid) - t_start[k]
    head_req, head_ep, head_pt = (np.full(K_, -1, I64) for _ in range(3))
    for k, (r, e, p) in (heads or {}).items():
        head_req[k], head_ep[k], head_pt[k] = r, e, p
    d_start, d_len, d_eid = np.zeros(I_, I32), np.zeros(I_, I32), []
    for it, (_, evs) in enumerate(items):
        d_start[it] = len(d_eid)
        d_eid += evs
        d_len[it] = len(evs)
    perms = [list(range(n))] if perms is None else perms
    P = len(perms)
    if ren_state is None:
        ren_state = [list(range(K_))] * P
    return K.Tables(
        n=n, perms=np.array(perms, I32), step_k2=step_k2, step_send_start=send_start,
        step_send_len=send_len, send_data=np.array(data, I32), step_flags=step_flags,
        timer_start=t_start, timer_len=t_len, timer_eid=np.array(t_eid, I32),
        timer_rerequest=np.zeros(len(t_eid), B),
        fault_eid=np.array(fault_eid if fault_eid is not None else [0] * K_, I32),
        fault_ok=np.ones(K_, B), faulty=np.array(faulty or [False] * K_, B),
        episodes=np.zeros(K_, I32), waiting=np.array(waiting or [False] * K_, B),
        unarmed=np.array(unarmed or [False] * K_, B), head_req=head_req, head_ep=head_ep,
        head_pt=head_pt, served_h=np.full(K_, -1, I64), served_ep=np.full(K_, -1, I64),
        item_dst=np.array([d for d, _ in items], I32), item_src=np.zeros(I_, I32),
        item_ep=np.zeros(I_, I64), deliv_start=d_start, deliv_len=d_len,
        deliv_eid=np.array(d_eid, I32),
        dead=np.zeros((K_, I_), B) if dead is None else np.array(dead, B),
        acts=np.zeros((K_, I_), B), ren_state=np.array(ren_state, I32),
        ren_item=np.zeros((P, I_), I32), recover_eid=E + 100, reached_eid=E + 101,
    )  # fmt: skip


def _search(T: K.Tables, first_row: list[int], *, loss=False, prune=False,
            max_states=10**6, budget=200_000, store=None) -> dict:  # fmt: skip
    """Drive bfs as protocol.checker does (set-up, rehash, pause and grow handling)."""
    cap = min(max_states, 1 << 16) + 8192
    if store is None:
        store = np.zeros(cap * (len(first_row) + 8), np.uint16)
    offs = np.zeros(cap + 1, I64)
    parent = np.full(cap, -1, I32)
    table = np.zeros(1 << max(17, (2 * cap - 1).bit_length()), I64)
    store[: len(first_row)] = first_row
    offs[1] = len(first_row)
    K.rehash(store, offs, 1, table)
    state = np.array([0, 1, 0, 0, 0, 0], I64)
    counts = np.zeros(len(K.PROPS), I64)
    first = np.full(len(K.PROPS), -1, I64)
    used = np.zeros(T.step_k2.shape, B)
    statuses = []
    while True:
        status = K.bfs(
            T.perms, T.step_k2, T.step_send_start, T.step_send_len, T.send_data, T.step_flags,
            T.timer_start, T.timer_len, T.timer_eid, T.timer_rerequest, T.fault_eid,
            T.fault_ok, T.faulty, T.episodes, T.waiting, T.unarmed, T.head_req, T.head_ep,
            T.head_pt, T.served_h, T.served_ep, T.item_dst, T.item_src, T.item_ep,
            T.deliv_start, T.deliv_len, T.deliv_eid, T.dead, T.acts, T.ren_state, T.ren_item,
            T.recover_eid, T.reached_eid, T.n, loss, False, prune, -1,
            max_states, budget, store, offs, table, parent, state, counts, first, used,
        )  # fmt: skip
        statuses.append(int(status))
        if status == K.STATUS_PAUSE:
            continue
        if status == K.STATUS_GROW:
            n_states = int(state[1])
            if int(offs[n_states]) + 100_000 > len(store):
                store = np.concatenate([store, np.zeros(len(store), np.uint16)])
            continue
        break
    n_states = int(state[1])
    return {
        "status": statuses[-1],
        "statuses": statuses,
        "states": n_states,
        "edges": int(state[2]),
        "final": int(state[3]),
        "truncated": bool(state[4]),
        "rows": [store[offs[i] : offs[i + 1]].tolist() for i in range(n_states)],
        "parent": parent[:n_states].tolist(),
        "counts": {K.PROPS[i]: int(c) for i, c in enumerate(counts) if c},
        "first": {K.PROPS[i]: int(f) for i, f in enumerate(first) if f >= 0},
        "used": sorted(zip(*np.nonzero(used), strict=True)),
    }


# One vehicle (states 0 healthy, 1 failed, 2 failed and served) whose failure (event 0)
# sends item 0 to itself; delivering it (event 1) takes 1 to 2 and is a no-op in 2.
MESSAGE = dict(
    steps={(0, 0): (1, [0]), (1, 1): (2, []), (2, 1): (2, [])},
    items=[(0, [1])],
    faulty=[False, True, True],
)


def test_a_failure_that_leaves_a_waiting_vehicle_is_one_deadlock():
    # head = [machine, fault budget, recovery budget, duplicates]: [0, 1, 0, 0] fails to
    # [1, 0, 0, 0], where nothing is enabled while the vehicle waits: a deadlock
    T = _tables(1, 2, 1, {(0, 0): (1, [])}, faulty=[False, True], waiting=[False, True],
                unarmed=[False, True])  # fmt: skip
    got = _search(T, [0, 1, 0, 0])
    assert got["status"] == K.STATUS_DONE
    assert got["rows"] == [[0, 1, 0, 0], [1, 0, 0, 0]]
    assert (got["states"], got["edges"], got["final"]) == (2, 1, 1)
    assert got["parent"] == [-1, 0]
    assert got["counts"] == {"deadlock": 1, "timer_not_armed": 1}
    assert got["first"] == {"deadlock": 1, "timer_not_armed": 1}
    assert got["used"] == [(0, 0)]
    # the same end without a waiting state is a plain final state
    T = _tables(1, 2, 1, {(0, 0): (1, [])}, faulty=[False, True])
    assert _search(T, [0, 1, 0, 0])["counts"] == {}


def test_the_initial_state_is_found_again_after_rehash():
    # a timer that fires back into the same state: one state, one edge, nothing final
    T = _tables(1, 1, 1, {(0, 0): (0, [])}, timers={0: [0]})
    got = _search(T, [0, 0, 0, 0])
    assert (got["states"], got["edges"], got["final"]) == (1, 1, 0)


@pytest.mark.parametrize(
    ("loss", "first_row", "rows", "edges", "final"),
    [
        # fail (sending item 0), then deliver it
        (False, [0, 1, 0, 0], [[0, 1, 0, 0], [1, 0, 0, 0, 0], [2, 0, 0, 0]], 2, 1),
        # ... or lose it: the failed vehicle is left with nothing in flight
        (True, [0, 1, 0, 0], [[0, 1, 0, 0], [1, 0, 0, 0, 0], [1, 0, 0, 0], [2, 0, 0, 0]],
         3, 2),
        # one duplication allowed: [1 | 0] duplicates to [1 | 0, 0] or delivers; the two
        # copies are one choice (the second is skipped), delivering one leaves the other
        (False, [0, 1, 0, 1],
         [[0, 1, 0, 1], [1, 0, 0, 1, 0], [1, 0, 0, 0, 0, 0], [2, 0, 0, 1], [2, 0, 0, 0, 0],
          [2, 0, 0, 0]], 5, 2),
    ],
)  # fmt: skip
def test_messages_are_delivered_lost_and_duplicated(loss, first_row, rows, edges, final):
    got = _search(_tables(1, 3, 2, **MESSAGE), first_row, loss=loss)
    assert got["status"] == K.STATUS_DONE
    assert got["rows"] == rows
    assert (got["states"], got["edges"], got["final"]) == (len(rows), edges, final)
    assert all(p < i for i, p in enumerate(got["parent"]) if i)  # breadth-first order


def test_pruning_drops_a_message_that_is_dead_where_it_goes():
    # item 0 is dead for state 2 (a no-op there and after): entering state 2 with the
    # duplicate still in flight drops it, so [2 | 0] is never stored
    dead = [[False], [False], [True]]
    raw = _search(_tables(1, 3, 2, **MESSAGE), [0, 1, 0, 1])
    pruned = _search(_tables(1, 3, 2, **MESSAGE, dead=dead), [0, 1, 0, 1], prune=True)
    assert [0, 0, 0, 0] not in pruned["rows"]
    assert pruned["rows"] == [r for r in raw["rows"] if r != [2, 0, 0, 0, 0]]
    assert (pruned["states"], pruned["edges"], pruned["final"]) == (5, 4, 2)


# Two vehicles that may each fail once (local state 0 healthy, 1 failed); a failed one
# heads for requester 5's episode 7 at point 0.
PAIR = dict(faulty=[False, True], heads={1: (5, 7, 0)})


def test_symmetry_stores_one_state_per_orbit():
    # raw: (0,0), (1,0), (0,1), (1,1); swapping the vehicles merges (1,0) and (0,1)
    raw = _search(_tables(2, 2, 1, {(0, 0): (1, [])}, **PAIR), [0, 0, 1, 1, 0, 0, 0])
    sym = _search(_tables(2, 2, 1, {(0, 0): (1, [])}, perms=[[0, 1], [1, 0]], **PAIR),
                  [0, 0, 1, 1, 0, 0, 0])  # fmt: skip
    assert (raw["states"], raw["edges"], raw["final"]) == (4, 4, 1)
    assert (sym["states"], sym["edges"], sym["final"]) == (3, 3, 1)
    # the stored image is the least: machines (0, 1) with budgets (1, 0) beats (1, 0)
    assert sym["rows"] == [[0, 0, 1, 1, 0, 0, 0], [0, 1, 1, 0, 0, 0, 0], [1, 1, 0, 0, 0, 0, 0]]
    # both failed: two vehicles head for one episode (double assignment), and with no
    # message between them and the requester each heading one counts as an orphan
    assert raw["counts"] == {"double_assignment": 1, "orphan": 1 + 1 + 2}
    assert raw["first"] == {"double_assignment": 3, "orphan": 1}
    assert sym["counts"] == {"double_assignment": 1, "orphan": 1 + 2}
    assert sym["first"] == {"double_assignment": 2, "orphan": 1}


def test_step_flags_are_counted_on_the_state_they_leave():
    bit = 1 << K.PROPS.index("accept_without_offer")
    T = _tables(1, 3, 2, **MESSAGE, flags={(1, 1): bit})
    got = _search(T, [0, 1, 0, 0])
    assert got["counts"] == {"accept_without_offer": 1}
    assert got["first"] == {"accept_without_offer": 1}  # the step from state 1


def test_pausing_and_growing_resume_to_the_same_search():
    T = _tables(1, 3, 2, **MESSAGE)
    whole = _search(T, [0, 1, 0, 1])
    paused = _search(T, [0, 1, 0, 1], budget=1)
    assert paused["statuses"].count(K.STATUS_PAUSE) == whole["states"] - 1
    tiny = _search(T, [0, 1, 0, 1], store=np.zeros(16, np.uint16))
    assert tiny["statuses"][0] == K.STATUS_GROW
    for got in (paused, tiny):
        assert got["status"] == K.STATUS_DONE
        assert {k: got[k] for k in ("rows", "edges", "final", "parent")} == {
            k: whole[k] for k in ("rows", "edges", "final", "parent")}  # fmt: skip


def test_the_search_stops_at_max_states_and_says_so():
    got = _search(_tables(1, 3, 2, **MESSAGE), [0, 1, 0, 0], loss=True, max_states=2)
    assert got["states"] == 2 and got["truncated"]
    assert not _search(_tables(1, 3, 2, **MESSAGE), [0, 1, 0, 0])["truncated"]


def test_too_many_messages_or_a_missing_step_stop_the_search():
    flood = _tables(1, 2, 2, {(0, 0): (1, [0] * (K.MAXNET + 1))}, items=[(0, [1])],
                    faulty=[False, True])  # fmt: skip
    assert _search(flood, [0, 1, 0, 0])["status"] == K.STATUS_NETFULL
    # MAXNET copies fit; delivering them one by one (a no-op) empties the net again:
    # the initial state, then 120, 119, ..., 0 copies in flight
    at_limit = _tables(1, 2, 2, {(0, 0): (1, [0] * K.MAXNET), (1, 1): (1, [])},
                       items=[(0, [1])], faulty=[False, True])  # fmt: skip
    got = _search(at_limit, [0, 1, 0, 0])
    assert got["status"] == K.STATUS_DONE
    assert (got["states"], got["edges"], got["final"]) == (K.MAXNET + 2, K.MAXNET + 1, 1)
    assert [len(r) - 4 for r in got["rows"]] == [0, *range(K.MAXNET, -1, -1)]
    # delivering item 0 in state 1 has no table entry: the search reports -1
    missing = _tables(1, 2, 2, {(0, 0): (1, [0])}, items=[(0, [1])], faulty=[False, True])
    assert _search(missing, [0, 1, 0, 0])["status"] == -1
