"""Exhaustive state-space exploration of the help protocol (seed Section IV).

One requester (vehicle 0) and ``helpers`` healthy vehicles run the SAME
:func:`protocol.machine.step` the simulator uses.  The explorer enumerates every
interleaving, breadth first, of:

- delivery of any in-flight message (the network is a multiset: no order);
- loss of any in-flight message (``loss=True``) and duplication of one
  (``duplication=True``, at most ``max_duplicates`` per run);
- the firing of any armed timer, at any point (no timing assumptions at all:
  a timeout may fire before a message that is still "in time");
- the requester's fault detection (once); optionally its recovery (once), a
  helper's fault while helping (once), ``WaypointReached`` of a moving helper
  (when ``config.exit_on_waypoint``);
- abstract cost outcomes: when helper i's Response arrives, i's move is
  "better" (``J_ij < J_ji``) or "worse", both explored and then remembered for
  that (helper, episode); with ``drift=True`` a helper may also find on an Offer
  that its cost changed since it responded (the Offer is then rejected).

The requester opens at most ``max_episodes`` episodes (one fault episode and
one re-request by default) and a failed helper one, which bounds the space.  Because breadth-first
search reaches every state by a shortest path, every counterexample comes with
a shortest trace from the initial state; with ``graph=True`` the state graph is
also built with networkx, traces come from :func:`networkx.shortest_path` and
the report says whether the graph is acyclic (no livelock).

Safety properties, checked on every state or step reached:

``double_assignment``
    two vehicles head for the p* of the same (requester, episode);
``double_assignment_across_episodes``
    two vehicles head for the same p* for different episodes;
``accept_without_offer``
    an Accept sent other than in answer to an Offer to that helper, that episode;
``two_open_episodes``
    a requester broadcasts a new Request while an episode of it is open;
``timer_not_armed``
    a machine in a waiting state without that state's timer armed;
``closed_episode_effect`` (variants that use episodes)
    a message of an episode its receiver has closed causes a transition;
``unhandled_event``
    a step raised :class:`~protocol.machine.ProtocolError` (a table hole);
``deadlock``
    no event enabled (nothing in flight, no timer armed) but a machine waits.
"""

from __future__ import annotations

import itertools
from types import MappingProxyType

import networkx as nx

from protocol._space import LocalSpace
from protocol.config import ProtocolConfig
from protocol.fsm import HELPER, VARIANTS, Table, Variant
from protocol.machine import initial_state
from protocol.report import PROPERTIES, STEP_PROPERTIES, CheckReport, Counterexample
from protocol.report import describe as _describe
from protocol.report import label as _label
from protocol.report import show as _show

__all__ = ["PROPERTIES", "CheckReport", "Counterexample", "explore"]


def explore(
    variant: str = "paper",
    helpers: int = 2,
    loss: bool = False,
    duplication: bool = False,
    max_states: int = 5_000_000,
    table: Table | None = None,
    *,
    config: ProtocolConfig | None = None,
    max_episodes: int = 2,
    max_duplicates: int = 1,
    drift: bool = True,
    recovery: bool = False,
    helper_faults: bool = False,
    prune: bool = True,
    graph: bool = False,
) -> CheckReport:
    """Explore every interleaving of one requester and ``helpers`` helpers.

    Parameters
    ----------
    variant
        ``"paper"`` or ``"hardened"``.
    helpers
        Number of healthy vehicles (ids 1..helpers); the requester is vehicle 0.
    loss, duplication
        Let the network drop any message / duplicate one (``max_duplicates`` per run).
    max_states
        Stop (the report says ``truncated``) after this many global states.
    table
        Replace the variant's table (a test plants a bug this way).
    config
        Protocol configuration (timeouts are irrelevant here; ``exit_on_waypoint``
        enables ``WaypointReached``); default ``ProtocolConfig(variant=variant)``.
    max_episodes
        Episodes a requester may open (its fault episode and re-requests).
    drift
        A helper's cost may have changed between its Response and the Offer.
    recovery
        The requester may recover once, at any point.
    helper_faults
        One helper may detect its own failure while it is helping (then requests).
    prune
        Drop dead in-flight messages (sound; ``False`` gives the raw space).
    graph
        Also build the networkx state graph (traces by ``nx.shortest_path``, and
        ``acyclic``); slower, and memory grows with the transitions.

    Returns
    -------
    CheckReport
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {sorted(VARIANTS)}, got {variant!r}")
    for name, value, low in (
        ("helpers", helpers, 1),
        ("max_states", max_states, 1),
        ("max_episodes", max_episodes, 1),
        ("max_duplicates", max_duplicates, 0),
    ):
        if not isinstance(value, int) or isinstance(value, bool) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    cfg = config if config is not None else ProtocolConfig(variant=variant)
    if cfg.variant != variant:
        raise ValueError(f"config.variant={cfg.variant!r} differs from variant={variant!r}")
    var: Variant = VARIANTS[variant] if table is None else VARIANTS[variant].with_table(table)
    n = helpers + 1
    requesters = tuple(range(n)) if helper_faults else (0,)
    sp = LocalSpace(var, cfg, n, requesters, max_episodes, drift)
    states, items, deliveries, timers = sp.states, sp.items, sp.deliveries, sp.timers
    unarmed, heading, run, dead = sp.unarmed, sp.heading, sp.run, sp.dead
    outside = sp.outside
    roles, waiting = var.roles, var.waiting

    # global state: (machine ids, sorted in-flight item ids, env)
    # env = (recoveries left, helper faults left, duplicates left)
    env0 = (int(recovery), int(helper_faults), max_duplicates if duplication else 0)
    init = (tuple(sp.sid(initial_state(v, cfg)) for v in range(n)), (), env0)
    index: dict[tuple, int] = {init: 0}
    order: list[tuple] = [init]
    parent: list[int] = [-1]
    plabel: list[tuple] = [()]
    edges: list[tuple[int, int]] = []
    counts: dict[str, int] = {}
    first: dict[str, tuple[int, str, str]] = {}
    n_edges = n_final = 0
    truncated = False

    def flag(prop: str, sid: int, detail: str, step: str = "") -> None:
        counts[prop] = counts.get(prop, 0) + 1
        if prop not in first:
            first[prop] = (sid, detail, step)

    dead_memo = sp.dead_memo
    # the memo of local steps the exploration itself took (its keys give the coverage)
    used: dict[tuple[int, int], tuple[int, tuple[int, ...], tuple[str, ...]]] = {}
    item_dst = sp.item_dst

    def apply(machines: tuple[int, ...], v: int, e: int, net: tuple[int, ...]):
        """Step machine ``v`` on event ``e``: new machines, new net, flags."""
        k = machines[v]
        r = used.get((k, e))
        if r is None:
            r = used[(k, e)] = run(k, e)
        k2, sends, fl = r
        if k2 == k:
            ms2 = machines
        else:
            ms2 = (*machines[:v], k2, *machines[v + 1 :])
            if prune and net:
                # dead is monotone along a machine's run: only its own inbox can die now
                keep = []
                for it in net:
                    if item_dst[it] == v:
                        d = dead_memo.get((k2, it))
                        if d is None:
                            d = dead(k2, it)
                        if d:
                            continue
                    keep.append(it)
                if len(keep) != len(net):
                    net = tuple(keep)
        if sends:
            if prune:
                alive = []
                for it in sends:
                    kd = ms2[item_dst[it]]
                    d = dead_memo.get((kd, it))
                    if d is None:
                        d = dead(kd, it)
                    if not d:
                        alive.append(it)
                sends = tuple(alive)
            if sends:
                for it in sends:
                    if outside[it]:
                        raise RuntimeError(f"{items[it]} lies outside the checker's universe")
                net = tuple(sorted(net + sends))
        return ms2, net, fl

    exit_on = cfg.exit_on_waypoint
    head = 0
    while head < len(order):
        sid = head
        machines, net, env = order[head]
        head += 1
        recov, hfaults, dups = env

        # ---- state properties
        moving = []
        for v, k in enumerate(machines):
            if unarmed[k]:
                flag("timer_not_armed", sid, f"vehicle {v} in {states[k].role_state}")
            if heading[k] is not None:
                moving.append((v, heading[k]))
        for a in range(len(moving)):
            for b in range(a + 1, len(moving)):
                (va, (pa, ea, xa)), (vb, (pb, eb, xb)) = moving[a], moving[b]
                if (pa, ea) == (pb, eb):
                    flag("double_assignment", sid, f"vehicles {va} and {vb} head for e{ea}")
                elif xa == xb:
                    flag(
                        "double_assignment_across_episodes",
                        sid,
                        f"vehicles {va} (e{ea}) and {vb} (e{eb}) head for p*={xa}",
                    )

        # ---- successors: (label, next global state, flags)
        succ: list[tuple[tuple, tuple, tuple]] = []
        last = -1
        for pos, it in enumerate(net):
            if it == last:
                continue  # identical copies give identical successors
            last = it
            rest = net[:pos] + net[pos + 1 :]
            if loss:
                succ.append((("lose", it), (machines, rest, env), ()))
            if dups:
                dup = (machines, tuple(sorted((*net, it))), (recov, hfaults, dups - 1))
                succ.append((("dup", it), dup, ()))
            dst = items[it][0]
            for outcome, e in deliveries[it]:
                ms2, net2, fl = apply(machines, dst, e, rest)
                succ.append(
                    (("deliver", it, outcome), (ms2, net2, env), ((dst, fl),) if fl else ())
                )
        for v, k in enumerate(machines):
            for name, e in timers[k]:
                ms2, net2, fl = apply(machines, v, e, net)
                succ.append((("timer", v, name), (ms2, net2, env), ((v, fl),) if fl else ()))
            s = states[k]
            if v == 0:
                if not s.faulty and s.episode_counter == 0:
                    ms2, net2, fl = apply(machines, 0, sp.fault_eid[0], net)
                    succ.append((("fault", 0), (ms2, net2, env), ((0, fl),) if fl else ()))
                if recov and s.faulty:
                    ms2, net2, fl = apply(machines, 0, sp.recover_eid, net)
                    succ.append(
                        (("recover", 0), (ms2, net2, (0, hfaults, dups)), ((0, fl),) if fl else ())
                    )
            elif hfaults and not s.faulty and roles.get(s.role_state) == HELPER:
                if s.role_state != "AcceptingRequests":  # "a fault detected while helping"
                    ms2, net2, fl = apply(machines, v, sp.fault_eid[v], net)
                    succ.append(
                        (("fault", v), (ms2, net2, (recov, 0, dups)), ((v, fl),) if fl else ())
                    )
            if exit_on and s.role_state == "MovingToWaypoint":
                ms2, net2, fl = apply(machines, v, sp.reached_eid, net)
                succ.append((("reached", v), (ms2, net2, env), ((v, fl),) if fl else ()))

        if not succ:
            n_final += 1
            stuck = [v for v, k in enumerate(machines) if states[k].role_state in waiting]
            if stuck:
                flag("deadlock", sid, f"nothing enabled; vehicles {stuck} wait")
            continue

        for label, g2, flags in succ:
            for v, fl in flags:
                for f in fl:
                    text = _label(label, items)
                    flag(f, sid, f"vehicle {v} on {text}", text)
            n_edges += 1
            t = index.get(g2)
            if t is None:
                if len(order) >= max_states:
                    truncated = True
                    continue
                t = index[g2] = len(order)
                order.append(g2)
                parent.append(sid)
                plabel.append(label)
            if graph:
                edges.append((sid, t))

    G = None
    acyclic = None
    if graph:
        G = nx.DiGraph()
        G.add_nodes_from(range(len(order)))
        G.add_edges_from(edges)
        acyclic = nx.is_directed_acyclic_graph(G)

    def trace(target: int) -> tuple[str, ...]:
        if G is None:
            path = [target]
            while path[-1] > 0:
                path.append(parent[path[-1]])
            path.reverse()
        else:
            path = nx.shortest_path(G, 0, target)
        out = []
        for u, w in itertools.pairwise(path):
            label = plabel[w] if parent[w] == u else _find_label(u, w)
            out.append(_label(label, items))
        return tuple(out)

    def _find_label(u: int, w: int) -> tuple:
        # an edge off the BFS tree: regenerate u's successors and find the one to w
        machines, net, env = order[u]
        for pos, it in enumerate(net):
            rest = net[:pos] + net[pos + 1 :]
            if loss and index.get((machines, rest, env)) == w:
                return ("lose", it)
            if (
                env[2]
                and index.get((machines, tuple(sorted((*net, it))), (*env[:2], env[2] - 1))) == w
            ):
                return ("dup", it)
            for outcome, e in deliveries[it]:
                ms2, net2, _ = apply(machines, items[it][0], e, rest)
                if index.get((ms2, net2, env)) == w:
                    return ("deliver", it, outcome)
        for v, k in enumerate(machines):
            for name, e in timers[k]:
                ms2, net2, _ = apply(machines, v, e, net)
                if index.get((ms2, net2, env)) == w:
                    return ("timer", v, name)
        return ("env", u)

    violations = []
    for prop in PROPERTIES:
        if prop not in first:
            continue
        sid, detail, flagged = first[prop]
        tr = trace(sid)
        if prop in STEP_PROPERTIES:
            tr = (*tr, f"{flagged}   <-- {prop}")
        machines, net, _ = order[sid]
        shown = ", ".join(f"{_describe(items[i][1])} to {items[i][0]}" for i in net)
        end = (*(_show(states[k]) for k in machines), f"in flight: [{shown}]")
        violations.append(Counterexample(prop, detail, tr, end))
    options = {
        "loss": loss,
        "duplication": duplication,
        "max_episodes": max_episodes,
        "max_duplicates": max_duplicates if duplication else 0,
        "drift": drift,
        "recovery": recovery,
        "helper_faults": helper_faults,
        "exit_on_waypoint": exit_on,
        "prune": prune,
    }
    return CheckReport(
        variant=var.name,
        helpers=helpers,
        options=MappingProxyType(options),
        states=len(order),
        transitions=n_edges,
        final_states=n_final,
        local_states=len(states),
        truncated=truncated,
        violations=tuple(violations),
        counts=MappingProxyType(dict(sorted(counts.items()))),
        acyclic=acyclic,
        covered=frozenset(t for key in used for t in sp.transitions.get(key, ())),
        graph=G,
    )
