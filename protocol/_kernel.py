"""The checker's breadth-first search compiled with numba: the same model, on int tables.

:class:`protocol.explorer.Explorer` defines the model in Python (one successor function,
one global-state layout, the reductions).  Its local machines are few (hundreds to a few
thousand local states, a few hundred in-flight items): :func:`tabulate` computes every
local step they can take, the dead-message table, the renamings and the facts the
properties read, once, in Python, by calling :func:`protocol.machine.step` through the
Explorer's :class:`~protocol._space.LocalSpace`.  :func:`bfs` then runs the global search
on those tables in compiled code, with the Explorer's successor order, state layout
(machines, budgets, sorted messages) and canonical form, so the states it stores are
exactly the Explorer's encoded states (the tests compare the two searches state for
state).  Counterexamples are rebuilt and checked by the Explorer, in Python, from the
parent links this search returns.

The state properties are evaluated here on per-local-state facts that mirror
:mod:`protocol.properties` (headings, who a vehicle counts as assigned, unarmed timers);
(orphan's "in flight" clause uses :func:`protocol.properties.acts` itself, tabulated);
the tests check that both give the same counts on every configuration they explore.

One file on purpose: it is the compiled twin of :class:`protocol.explorer.Explorer` and
:mod:`protocol.checker`'s Python search, held equal by a test, and its numba functions
are compiled and cached together.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from protocol.properties import CHECKED
from protocol.properties import acts as _acts

if TYPE_CHECKING:
    from protocol.explorer import Explorer

__all__ = ["Tables", "bfs", "tabulate"]

PROPS = CHECKED
_P = {name: i for i, name in enumerate(PROPS)}
P_DOUBLE = _P["double_assignment"]
P_ACROSS = _P["double_assignment_across_episodes"]
P_POINT = _P["double_point"]
P_ORPHAN = _P["orphan"]
P_TIMER = _P["timer_not_armed"]
P_DEADLOCK = _P["deadlock"]

MAXNET = 120  # messages in flight at once (the search stops with an error beyond)
STATUS_DONE, STATUS_GROW, STATUS_PAUSE, STATUS_NETFULL = 0, 1, 2, 3


@dataclass
class Tables:
    """Every local fact the compiled search needs, as numpy arrays (see :func:`tabulate`)."""

    n: int
    perms: np.ndarray
    step_k2: np.ndarray
    step_send_start: np.ndarray
    step_send_len: np.ndarray
    send_data: np.ndarray
    step_flags: np.ndarray
    timer_start: np.ndarray
    timer_len: np.ndarray
    timer_eid: np.ndarray
    timer_rerequest: np.ndarray
    fault_eid: np.ndarray
    fault_ok: np.ndarray
    faulty: np.ndarray
    episodes: np.ndarray
    waiting: np.ndarray
    unarmed: np.ndarray
    head_req: np.ndarray
    head_ep: np.ndarray
    head_pt: np.ndarray
    served_h: np.ndarray
    served_ep: np.ndarray
    item_dst: np.ndarray
    item_src: np.ndarray
    item_ep: np.ndarray
    deliv_start: np.ndarray
    deliv_len: np.ndarray
    deliv_eid: np.ndarray
    dead: np.ndarray
    acts: np.ndarray
    ren_state: np.ndarray
    ren_item: np.ndarray
    recover_eid: int
    reached_eid: int


def tabulate(ex: Explorer) -> Tables:
    """Close the Explorer's local space and turn it into tables (pure Python).

    Every local state reachable from the initial ones under any event of the model's
    universe is stepped on every event it may see (:meth:`LocalSpace.local_events`);
    renaming under the symmetries is closed too.  Raises if the tables would not fit
    the compiled search's integer types.
    """
    sp = ex.sp
    perms = ex.perms
    ex.close()
    K, I, E = len(sp.states), len(sp.items), len(sp.events)
    if K >= 65535 or I >= 65535:
        raise ValueError(f"local space too large for the compiled search: {K} states, {I} items")
    step_k2 = np.full((K, E), -1, np.int32)
    send_start = np.zeros((K, E), np.int32)
    send_len = np.zeros((K, E), np.int16)
    flags = np.zeros((K, E), np.int64)
    data: list[int] = []
    for (k, e), (k2, sends, fl) in sp.memo.items():
        step_k2[k, e] = k2
        send_start[k, e] = len(data)
        send_len[k, e] = len(sends)
        data.extend(sends)
        bits = 0
        for name in fl:
            bits |= 1 << _P[name]
        flags[k, e] = bits
    # ---- per local state
    t_start = np.zeros(K, np.int32)
    t_len = np.zeros(K, np.int32)
    t_eid: list[int] = []
    t_rereq: list[bool] = []
    fault_eid = np.array(sp.fault, np.int32)
    fault_ok = np.array([sp.fault_ok(k) for k in range(K)], np.bool_)
    faulty = np.array(sp.faulty, np.bool_)
    episodes = np.array([s.episode_counter for s in sp.states], np.int32)
    waiting = np.array([s.role_state in ex.var.waiting for s in sp.states], np.bool_)
    unarmed = np.zeros(K, np.bool_)
    head_req = np.full(K, -1, np.int64)
    head_ep = np.full(K, -1, np.int64)
    head_pt = np.full(K, -1, np.int64)
    served_h = np.full(K, -1, np.int64)
    served_ep = np.full(K, -1, np.int64)
    points: dict[object, int] = {}
    for k, s in enumerate(sp.states):
        t_start[k] = len(t_eid)
        for name, e in sp.timers[k]:
            t_eid.append(e)
            t_rereq.append(name == "rerequest")
        t_len[k] = len(t_eid) - t_start[k]
        timer = ex.var.waiting.get(s.role_state)
        unarmed[k] = timer is not None and timer not in dict(s.timers)
        h = sp.heading[k]
        if h is not None:
            r, e, p = h
            head_req[k] = -2 if r is None else r
            head_ep[k] = -2 if e is None else e
            head_pt[k] = points.setdefault(p, len(points))
        if s.served is not None:
            served_h[k], served_ep[k] = s.served
    # ---- items
    item_dst = np.array(sp.item_dst, np.int32)
    item_src = np.array([m.src for _, m in sp.items], np.int32)
    item_ep = np.array([m.episode for _, m in sp.items], np.int64)
    d_start = np.zeros(I, np.int32)
    d_len = np.zeros(I, np.int32)
    d_eid: list[int] = []
    for it in range(I):
        d_start[it] = len(d_eid)
        d_eid.extend(e for _, e in sp.deliveries[it])
        d_len[it] = len(d_eid) - d_start[it]
    # ---- dead items (no-op now and in every local future) and items the receiver would
    # act on now (protocol.properties.acts: the orphan property's "in flight" clause)
    dead = np.zeros((K, I), np.bool_)
    acts = np.zeros((K, I), np.bool_)
    for it in range(I):
        dst, m = sp.items[it]
        for k in range(K):
            if sp.states[k].vehicle == dst:
                dead[k, it] = sp.dead(k, it)
                acts[k, it] = _acts(ex.var, ex.cfg, sp.states[k], m)
    # ---- renamings
    P = len(perms)
    ren_state = np.zeros((P, K), np.int32)
    ren_item = np.zeros((P, I), np.int32)
    for pi, perm in enumerate(perms):
        for k in range(K):
            ren_state[pi, k] = k if pi == 0 else sp.rename_state(perm, k)
        for it in range(I):
            ren_item[pi, it] = it if pi == 0 else sp.rename_item(perm, it)
    if len(sp.states) != K or len(sp.items) != I:
        raise RuntimeError("the local space grew while it was tabulated")
    return Tables(
        ex.n, np.array(perms, np.int32), step_k2, send_start, send_len,
        np.array(data, np.int32), flags, t_start, t_len, np.array(t_eid, np.int32),
        np.array(t_rereq, np.bool_), fault_eid, fault_ok, faulty, episodes, waiting,
        unarmed, head_req, head_ep, head_pt, served_h, served_ep, item_dst, item_src,
        item_ep, d_start, d_len, np.array(d_eid, np.int32), dead, acts, ren_state, ren_item,
        sp.recover_eid, sp.reached_eid,
    )  # fmt: skip


# --------------------------------------------------------------------------- compiled


@njit(cache=True)
def _hash(buf, start, length):
    h = np.uint64(14695981039346656037)
    for i in range(start, start + length):
        h ^= np.uint64(buf[i])
        h *= np.uint64(1099511628211)
    h ^= np.uint64(length)
    return h


@njit(cache=True)
def _insort(net, length, it):
    """Insert ``it`` into the sorted ``net[:length]``; returns the new length."""
    j = length
    while j > 0 and net[j - 1] > it:
        net[j] = net[j - 1]
        j -= 1
    net[j] = it
    return length + 1


@njit(cache=True)
def _sort(a, length):
    for i in range(1, length):
        x = a[i]
        j = i
        while j > 0 and a[j - 1] > x:
            a[j] = a[j - 1]
            j -= 1
        a[j] = x


@njit(cache=True)
def _less(a, la, b, lb):
    """Lexicographic a[:la] < b[:lb]."""
    m = la if la < lb else lb
    for i in range(m):
        if a[i] != b[i]:
            return a[i] < b[i]
    return la < lb


@njit(cache=True)
def _canon(T_perms, ren_state, ren_item, n, head, hl, net, nl, out, tmp, tmpnet):
    """Least image of (head, net) under the symmetries, written to ``out``; its length.

    ``head`` = machines (n), fault budgets (n), recovery budgets (n), duplicates (1).
    """
    P = T_perms.shape[0]
    for i in range(hl):
        out[i] = head[i]
    for i in range(nl):
        out[hl + i] = net[i]
    if P == 1:
        return hl + nl
    for p in range(1, P):
        for v in range(n):
            w = T_perms[p, v]
            tmp[w] = ren_state[p, head[v]]
            tmp[n + w] = head[n + v]
            tmp[2 * n + w] = head[2 * n + v]
        tmp[3 * n] = head[3 * n]
        # compare heads first
        c = 0
        for i in range(hl):
            if tmp[i] != out[i]:
                c = -1 if tmp[i] < out[i] else 1
                break
        if c > 0:
            continue
        for i in range(nl):
            tmpnet[i] = ren_item[p, net[i]]
        _sort(tmpnet, nl)
        if c == 0:
            # tie on heads: the least net decides
            smaller = False
            for i in range(nl):
                if tmpnet[i] != out[hl + i]:
                    smaller = tmpnet[i] < out[hl + i]
                    break
            if not smaller:
                continue
        for i in range(hl):
            out[i] = tmp[i]
        for i in range(nl):
            out[hl + i] = tmpnet[i]
    return hl + nl


@njit(cache=True)
def _lookup_insert(row, rl, store, offs, table, n_states, parent, src, max_states):
    """Index of ``row`` (inserted if new and room); -1 when new but max_states reached."""
    mask = np.uint64(table.shape[0] - 1)
    h = _hash(row, 0, rl) & mask
    while True:
        slot = table[h]
        if slot == 0:
            break
        idx = slot - 1
        a, b = offs[idx], offs[idx + 1]
        if b - a == rl:
            same = True
            for i in range(rl):
                if store[a + i] != row[i]:
                    same = False
                    break
            if same:
                return idx, n_states
        h = (h + np.uint64(1)) & mask
    if n_states >= max_states:
        return -1, n_states
    start = offs[n_states]
    for i in range(rl):
        store[start + i] = row[i]
    offs[n_states + 1] = start + rl
    parent[n_states] = src
    table[h] = n_states + 1
    return n_states, n_states + 1


@njit(cache=True)
def _state_props(
    T_head_req,
    T_head_ep,
    T_head_pt,
    T_served_h,
    T_served_ep,
    T_unarmed,
    item_src,
    item_dst,
    item_ep,
    T_acts,
    n,
    head,
    net,
    nl,
    counts,
    first,
    sid,
):
    for v in range(n):
        if T_unarmed[head[v]]:
            counts[P_TIMER] += 1
            if first[P_TIMER] < 0:
                first[P_TIMER] = sid
    for a in range(n):
        ka = head[a]
        if T_head_req[ka] == -1:
            continue
        for b in range(a + 1, n):
            kb = head[b]
            if T_head_req[kb] == -1:
                continue
            if T_head_req[ka] == T_head_req[kb] and T_head_ep[ka] == T_head_ep[kb]:
                p = P_DOUBLE
            elif T_head_pt[ka] != T_head_pt[kb]:
                continue
            elif T_head_req[ka] == T_head_req[kb]:
                p = P_ACROSS
            else:
                p = P_POINT
            counts[p] += 1
            if first[p] < 0:
                first[p] = sid
        r = T_head_req[ka]
        e = T_head_ep[ka]
        cand = True
        if 0 <= r < n:
            kr = head[r]
            cand = not (T_served_h[kr] == a and T_served_ep[kr] == e)
        if cand:
            linked = False
            for i in range(nl):
                it = net[i]
                if (
                    item_ep[it] == e
                    and T_acts[head[item_dst[it]], it]
                    and (
                        (item_src[it] == a and item_dst[it] == r)
                        or (item_src[it] == r and item_dst[it] == a)
                    )
                ):
                    linked = True
                    break
            if not linked:
                counts[P_ORPHAN] += 1
                if first[P_ORPHAN] < 0:
                    first[P_ORPHAN] = sid


@njit(cache=True)
def _apply(T_step_k2, T_send_start, T_send_len, T_send_data, T_dead, T_item_dst, prune,
           n, machines, v, e, net, nl, m2, net2, used):  # fmt: skip
    """Step machine v on event e: writes m2 and net2; returns (net length, k2) or k2 -1."""
    k = machines[v]
    k2 = T_step_k2[k, e]
    used[k, e] = True
    for i in range(n):
        m2[i] = machines[i]
    if k2 < 0:
        return -1, -1
    m2[v] = k2
    l2 = 0
    if k2 != k and prune:
        for i in range(nl):
            it = net[i]
            if T_item_dst[it] == v and T_dead[k2, it]:
                continue
            net2[l2] = it
            l2 += 1
    else:
        for i in range(nl):
            net2[l2] = net[i]
            l2 += 1
    s0 = T_send_start[k, e]
    for j in range(s0, s0 + T_send_len[k, e]):
        it = T_send_data[j]
        if prune and T_dead[m2[T_item_dst[it]], it]:
            continue
        if l2 >= MAXNET:
            return -2, k2
        l2 = _insort(net2, l2, it)
    return l2, k2


@njit(cache=True)
def bfs(T_perms, T_step_k2, T_send_start, T_send_len, T_send_data, T_step_flags,
        T_timer_start, T_timer_len, T_timer_eid, T_timer_rerequest, T_fault_eid, T_fault_ok,
        T_faulty, T_episodes, T_waiting, T_unarmed, T_head_req, T_head_ep, T_head_pt,
        T_served_h, T_served_ep, T_item_dst, T_item_src, T_item_ep, T_deliv_start,
        T_deliv_len, T_deliv_eid, T_dead, T_acts, T_ren_state, T_ren_item, recover_eid,
        reached_eid,
        n, loss, exit_on, prune, fleet_cap, max_states, budget_steps,
        store, offs, table, parent, state, counts, first, used):  # fmt: skip
    """Expand states from ``state[0]`` (head) on; returns a status.

    ``state`` = [head, n_states, n_edges, n_final, truncated, expanded]; the search stops
    to let the caller grow the arrays (STATUS_GROW), report progress (STATUS_PAUSE after
    ``budget_steps`` expansions) or when done (STATUS_DONE).
    """
    hl = 3 * n + 1
    head = np.zeros(hl, np.int64)
    env2 = np.zeros(hl, np.int64)
    net = np.zeros(MAXNET + 1, np.int64)
    rest = np.zeros(MAXNET + 1, np.int64)
    net2 = np.zeros(MAXNET + 1, np.int64)
    m2 = np.zeros(n, np.int64)
    out = np.zeros(hl + MAXNET + 1, np.int64)
    tmp = np.zeros(hl, np.int64)
    tmpnet = np.zeros(MAXNET + 1, np.int64)
    reserve = 64 * (hl + MAXNET + 1)
    steps = 0
    while state[0] < state[1]:
        if steps >= budget_steps:
            return STATUS_PAUSE
        n_states = state[1]
        if (offs[n_states] + reserve > store.shape[0] or n_states + 4096 > parent.shape[0]
                or 2 * (n_states + 4096) > table.shape[0]):  # fmt: skip
            return STATUS_GROW
        sid = state[0]
        a, b = offs[sid], offs[sid + 1]
        for i in range(hl):
            head[i] = store[a + i]
        nl = b - a - hl
        for i in range(nl):
            net[i] = store[a + hl + i]
        _state_props(T_head_req, T_head_ep, T_head_pt, T_served_h, T_served_ep, T_unarmed,
                     T_item_src, T_item_dst, T_item_ep, T_acts, n, head, net, nl, counts, first,
                     sid)  # fmt: skip
        room = True
        if fleet_cap >= 0:
            tot = 0
            for v in range(n):
                tot += T_episodes[head[v]]
            room = tot < fleet_cap
        nsucc = 0
        last = -1
        # Each successor is canonicalised and stored by the same few lines, written out
        # at every site: as njit helpers (even inline="always") the search measured 22 %
        # slower (two requesters, two helpers: 5.3 -> 6.5 s of CPU).
        # phase 1: in-flight items (lose, duplicate, deliver)
        for pos in range(nl):
            it = net[pos]
            if it == last:
                continue
            last = it
            rl = 0
            for i in range(nl):
                if i != pos:
                    rest[rl] = net[i]
                    rl += 1
            if loss:
                nsucc += 1
                L = _canon(
                    T_perms, T_ren_state, T_ren_item, n, head, hl, rest, rl, out, tmp, tmpnet
                )
                idx, state[1] = _lookup_insert(
                    out, L, store, offs, table, state[1], parent, sid, max_states
                )
                if idx < 0:
                    state[4] = 1
            if head[3 * n] > 0:
                for i in range(hl):
                    env2[i] = head[i]
                env2[3 * n] -= 1
                for i in range(nl):
                    net2[i] = net[i]
                l2 = _insort(net2, nl, it)
                nsucc += 1
                L = _canon(
                    T_perms, T_ren_state, T_ren_item, n, env2, hl, net2, l2, out, tmp, tmpnet
                )
                idx, state[1] = _lookup_insert(
                    out, L, store, offs, table, state[1], parent, sid, max_states
                )
                if idx < 0:
                    state[4] = 1
            dst = T_item_dst[it]
            for d in range(T_deliv_start[it], T_deliv_start[it] + T_deliv_len[it]):
                e = T_deliv_eid[d]
                l2, _ = _apply(
                    T_step_k2,
                    T_send_start,
                    T_send_len,
                    T_send_data,
                    T_dead,
                    T_item_dst,
                    prune,
                    n,
                    head,
                    dst,
                    e,
                    rest,
                    rl,
                    m2,
                    net2,
                    used,
                )
                if l2 < 0:
                    return STATUS_NETFULL if l2 == -2 else -1
                for i in range(hl):
                    env2[i] = head[i]
                for i in range(n):
                    env2[i] = m2[i]
                nsucc += 1
                fl = T_step_flags[head[dst], e]
                if fl:
                    for p in range(counts.shape[0]):
                        if fl & (1 << p):
                            counts[p] += 1
                            if first[p] < 0:
                                first[p] = sid
                L = _canon(
                    T_perms, T_ren_state, T_ren_item, n, env2, hl, net2, l2, out, tmp, tmpnet
                )
                idx, state[1] = _lookup_insert(
                    out, L, store, offs, table, state[1], parent, sid, max_states
                )
                if idx < 0:
                    state[4] = 1
        # phase 2: timers and the environment, vehicle by vehicle
        for v in range(n):
            k = head[v]
            n_ev = T_timer_len[k]
            for t in range(T_timer_start[k], T_timer_start[k] + n_ev + 3):
                # t within the timers, then three environment slots
                j = t - T_timer_start[k]
                change = -1  # which budget the event spends: index into the head
                if j < n_ev:
                    if T_timer_rerequest[t] and not room:
                        continue
                    e = T_timer_eid[t]
                elif j == n_ev:
                    if not T_faulty[k] or head[2 * n + v] == 0:
                        continue
                    e = recover_eid
                    change = 2 * n + v
                elif j == n_ev + 1:
                    if T_faulty[k] or head[n + v] == 0 or not room or not T_fault_ok[k]:
                        continue
                    e = T_fault_eid[k]
                    change = n + v
                else:
                    if not exit_on or T_head_req[k] == -1:
                        continue
                    e = reached_eid
                l2, _ = _apply(
                    T_step_k2,
                    T_send_start,
                    T_send_len,
                    T_send_data,
                    T_dead,
                    T_item_dst,
                    prune,
                    n,
                    head,
                    v,
                    e,
                    net,
                    nl,
                    m2,
                    net2,
                    used,
                )
                if l2 < 0:
                    return STATUS_NETFULL if l2 == -2 else -1
                for i in range(hl):
                    env2[i] = head[i]
                for i in range(n):
                    env2[i] = m2[i]
                if change >= 0:
                    env2[change] -= 1
                nsucc += 1
                fl = T_step_flags[k, e]
                if fl:
                    for p in range(counts.shape[0]):
                        if fl & (1 << p):
                            counts[p] += 1
                            if first[p] < 0:
                                first[p] = sid
                L = _canon(
                    T_perms, T_ren_state, T_ren_item, n, env2, hl, net2, l2, out, tmp, tmpnet
                )
                idx, state[1] = _lookup_insert(
                    out, L, store, offs, table, state[1], parent, sid, max_states
                )
                if idx < 0:
                    state[4] = 1
        state[2] += nsucc
        if nsucc == 0:
            state[3] += 1
            stuck = False
            for v in range(n):
                if T_waiting[head[v]]:
                    stuck = True
            if stuck:
                counts[P_DEADLOCK] += 1
                if first[P_DEADLOCK] < 0:
                    first[P_DEADLOCK] = sid
        state[0] += 1
        state[5] += 1
        steps += 1
    return STATUS_DONE


@njit(cache=True)
def rehash(store, offs, n_states, table):
    """Insert states 0..n_states-1 into the empty ``table``."""
    mask = np.uint64(table.shape[0] - 1)
    for idx in range(n_states):
        a, b = offs[idx], offs[idx + 1]
        h = _hash(store, a, b - a) & mask
        while table[h] != 0:
            h = (h + np.uint64(1)) & mask
        table[h] = idx + 1
