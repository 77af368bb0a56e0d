"""Exhaustive state-space exploration of the help protocol (seed Section IV).

``requesters`` vehicles that may fail and ``helpers`` healthy ones run the SAME
:func:`protocol.machine.step` the simulator uses.  Every vehicle may be requester and
helper over time: a healthy vehicle fails in whatever helper state it is in (waiting
for an Offer, for a Confirm, moving to a waypoint), a failed one recovers in whatever
requester state it is in and may fail again, within per-vehicle budgets of faults,
recoveries and episodes (:class:`protocol._space.Model`).  The explorer enumerates
every interleaving, breadth first, of:

- delivery of any in-flight message (the network is a multiset: no order);
- loss of any in-flight message (``loss=True``) and duplication of one
  (``duplication=True``, at most ``max_duplicates`` per run);
- the firing of any armed timer, at any point (no timing assumptions at all:
  a timeout may fire before a message that is still "in time");
- fault detection, recovery and ``WaypointReached`` (when ``config.exit_on_waypoint``);
- abstract cost outcomes: when helper i's Response arrives, i's move is "better"
  (``J_ij < J_ji``) or "worse"; with ``drift=True`` a helper may also find on an
  Offer that its cost changed since it responded (the Offer is then rejected).

The p* a request names is each vehicle's own point, one point shared by requesters 0
and 1, or exactly what the simulator's driver passes (``points="driver"``: the same
:func:`protocol.machine.fault_point`).

Reductions: dead in-flight messages are dropped (:mod:`protocol._space`, sound), and
with ``symmetry=True`` a global state is stored as the least of its images under the
permutations of interchangeable vehicles (the helpers among themselves, the requesters
among themselves).  States are interned as small ints and packed into bytes.

Because breadth-first search reaches every state by a shortest path, every
counterexample comes with a shortest trace from the initial state, replayable with
:func:`replay`.  The properties are those of :mod:`protocol.properties` that the checker
evaluates (``CHECKED``); a run stopped by ``max_states`` is reported *incomplete*
(:attr:`CheckReport.complete` false), never as "no violation".

Longer than most because the Python search and the driver of the compiled one sit side
by side: a test holds them equal, state for state.
"""

from __future__ import annotations

import time
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import networkx as nx

from protocol._space import POINTS, Model
from protocol.config import ProtocolConfig
from protocol.counterexample import CheckReport, Counterexample, TraceStep
from protocol.explorer import Explorer
from protocol.fsm import VARIANTS, Table
from protocol.properties import (
    CHECKED,
    PROPERTIES,
)

__all__ = ["CHECKED", "CheckReport", "Counterexample", "explore", "replay"]

Progress = Callable[[int, int, float], None] | None


def explore(
    variant: str = "paper",
    helpers: int = 2,
    loss: bool = False,
    duplication: bool = False,
    max_states: int = 5_000_000,
    table: Table | None = None,
    *,
    requesters: int = 1,
    config: ProtocolConfig | None = None,
    faults: int | tuple[int, ...] = 1,
    recoveries: int | tuple[int, ...] = 0,
    helper_faults: int = 0,
    helper_recoveries: int = 0,
    max_episodes: int | tuple[int, ...] | None = None,
    fleet_episodes: int | None = None,
    max_polls: int | None = None,
    max_duplicates: int = 1,
    points: str = "driver",
    drift: bool = True,
    symmetry: bool = True,
    prune: bool = True,
    graph: bool = False,
    progress: Callable[[int, int, float], None] | None = None,
    engine: str = "compiled",
) -> CheckReport:
    """Explore every interleaving of ``requesters`` requesters and ``helpers`` helpers.

    Parameters
    ----------
    variant
        ``"paper"``, ``"hardened"`` or ``"robust"``.
    helpers, requesters
        Healthy vehicles (ids ``requesters ..``) and vehicles that may fail (ids ``0 ..``).
    loss, duplication
        Let the network drop any message / duplicate one (``max_duplicates`` per run).
    max_states
        Stop after this many global states: the report is then *incomplete*.
    table
        Replace the variant's table (a test plants a bug this way).
    config
        Protocol configuration (timeouts are irrelevant here; ``exit_on_waypoint``
        enables ``WaypointReached``); default ``ProtocolConfig(variant=variant)``.
    faults, recoveries
        Failures each requester may detect, recoveries it may detect.
    helper_faults, helper_recoveries
        The same for each helper (a helper fails in whatever state it is in).
    max_episodes
        Episodes each vehicle may open (its fault episodes and re-requests); default 2
        with one requester (its fault and a re-request), 1 with more (the product of
        two requesters' re-requests is tens of millions of states).
    fleet_episodes
        Episodes all vehicles together may open (``None``: no fleet-wide bound).
    max_polls
        Confirms a held vehicle may re-send to its helper (``robust``'s poll timer);
        default 1 with ``loss`` (a poll is what recovers a lost release), else 0.
    points
        ``"distinct"``, ``"shared"`` (requesters 0 and 1 name one point) or ``"driver"``.
    drift
        A helper's cost may have changed between its Response and the Offer.
    symmetry
        Store one state per orbit of interchangeable vehicles.
    prune
        Drop dead in-flight messages (sound; ``False`` gives the raw space).
    graph
        Also build the networkx state graph (``acyclic``: no livelock); more memory.
    progress
        Called now and then with (states, transitions, seconds).
    engine
        ``"compiled"``: the search of :mod:`protocol._kernel` on tables of the local
        steps; ``"python"``: the same search in Python (the reference; ``graph`` uses it).

    Returns
    -------
    CheckReport
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {sorted(VARIANTS)}, got {variant!r}")
    if max_polls is None:
        max_polls = 1 if loss else 0
    if max_episodes is None:
        max_episodes = 2 if requesters == 1 else 1
    for name, value, low in (
        ("helpers", helpers, 1),
        ("requesters", requesters, 1),
        ("max_states", max_states, 1),
        ("helper_faults", helper_faults, 0),
        ("helper_recoveries", helper_recoveries, 0),
        ("max_polls", max_polls, 0),
        ("max_duplicates", max_duplicates, 0),
    ):
        if not isinstance(value, int) or isinstance(value, bool) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    budgets: tuple[tuple[str, int | tuple[int, ...], int], ...] = (
        ("faults", faults, 0),
        ("recoveries", recoveries, 0),
        ("max_episodes", max_episodes, 1),
    )
    for name, budget, low in budgets:
        values = budget if isinstance(budget, tuple) else (budget,)
        bad = not values or any(
            not isinstance(x, int) or isinstance(x, bool) or x < low for x in values
        )
        if bad or (isinstance(budget, tuple) and len(budget) != requesters):
            raise ValueError(
                f"{name} must be an int >= {low} or one per requester ({requesters}), "
                f"got {budget!r}"
            )
    if points not in POINTS:
        raise ValueError(f"points must be one of {list(POINTS)}, got {points!r}")
    if points == "shared" and requesters < 2:
        raise ValueError(f"points='shared' needs requesters >= 2, got requesters={requesters}")
    cfg = config if config is not None else ProtocolConfig(variant=variant)
    if cfg.variant != variant:
        raise ValueError(f"config.variant={cfg.variant!r} differs from variant={variant!r}")
    var = VARIANTS[variant] if table is None else VARIANTS[variant].with_table(table)
    if fleet_episodes is not None and (
        not isinstance(fleet_episodes, int)
        or isinstance(fleet_episodes, bool)
        or fleet_episodes < 1
    ):
        raise ValueError(f"fleet_episodes must be None or an int >= 1, got {fleet_episodes!r}")
    model = Model(requesters, helpers, faults, recoveries, helper_faults, helper_recoveries,
                  max_episodes, max_polls, points, drift, fleet_episodes)  # fmt: skip
    dups = max_duplicates if duplication else 0
    ex = Explorer(var, cfg, model, loss, dups, prune, symmetry)
    if engine not in ("compiled", "python"):
        raise ValueError(f"engine must be 'compiled' or 'python', got {engine!r}")
    search = _search_python if (engine == "python" or graph) else _search_compiled
    ex.close()
    found = search(ex, max_states, graph, progress)
    violations = tuple(_counterexample(ex, found, p) for p in PROPERTIES if p in found.first)
    options = {
        "requesters": requesters, "loss": loss, "duplication": duplication,
        "faults": faults, "recoveries": recoveries, "helper_faults": helper_faults,
        "helper_recoveries": helper_recoveries, "max_episodes": max_episodes,
        "fleet_episodes": fleet_episodes, "max_polls": max_polls, "max_duplicates": dups,
        "points": points, "drift": drift,
        "exit_on_waypoint": ex.exit_on, "symmetry": symmetry, "prune": prune,
    }  # fmt: skip
    return CheckReport(
        variant=var.name,
        helpers=helpers,
        options=MappingProxyType(options),
        states=found.states,
        transitions=found.transitions,
        final_states=found.final,
        local_states=len(ex.sp.states),
        truncated=found.truncated,
        violations=violations,
        counts=MappingProxyType(dict(sorted(found.counts.items()))),
        seconds=found.seconds,
        acyclic=None if found.graph is None else nx.is_directed_acyclic_graph(found.graph),
        covered=found.covered,
        graph=found.graph,
    )


@dataclass
class Found:
    """What a search returns: sizes, property counts, first states, parent links."""

    states: int
    transitions: int
    final: int
    truncated: bool
    counts: dict[str, int]
    first: dict[str, int]  # property -> index of the first state (or the step's source)
    parent: Sequence[int]  # an int32 array in the compiled search
    key: Callable[[int], bytes]  # stored (canonical) form of state i
    seconds: float
    covered: frozenset[tuple[str, str, str]]
    graph: nx.DiGraph | None = None


def _search_python(ex: Explorer, max_states: int, graph: bool, progress: Progress) -> Found:
    """Breadth-first search in Python: the reference the compiled one is held to."""
    t0 = time.perf_counter()
    order = [ex.encode(*ex.initial())]
    index = {order[0]: 0}
    parent = array("i", [-1])
    edges: list[tuple[int, int]] = []
    counts: dict[str, int] = {}
    first: dict[str, int] = {}
    n_edges = n_final = 0
    truncated = False
    head = 0
    while head < len(order):
        sid = head
        machines, net, env = ex.decode(order[head])
        head += 1
        for f in ex.state_findings(machines, net):
            counts[f.property] = counts.get(f.property, 0) + 1
            first.setdefault(f.property, sid)
        n_succ = 0
        for _, ms2, net2, env2, flags in ex.successors(machines, net, env):
            n_succ += 1
            for _, props in flags:
                for p in props:
                    counts[p] = counts.get(p, 0) + 1
                    first.setdefault(p, sid)
            key = ex.encode(ms2, net2, env2)
            t = index.get(key)
            if t is None:
                if len(order) >= max_states:
                    truncated = True
                    continue
                t = index[key] = len(order)
                order.append(key)
                parent.append(sid)
            if graph:
                edges.append((sid, t))
        n_edges += n_succ
        if not n_succ:
            n_final += 1
            if ex.waiting(machines):
                counts["deadlock"] = counts.get("deadlock", 0) + 1
                first.setdefault("deadlock", sid)
        if progress is not None and head % 50_000 == 0:
            progress(len(order), n_edges, time.perf_counter() - t0)
    G = None
    if graph:
        G = nx.DiGraph()
        G.add_nodes_from(range(len(order)))
        G.add_edges_from(edges)
    taken = ex.taken if ex.taken is not None else set()
    covered = frozenset(t for key in taken for t in ex.sp.transitions.get(key, ()))
    return Found(len(order), n_edges, n_final, truncated, counts, first, parent,
                 order.__getitem__, time.perf_counter() - t0, covered, G)  # fmt: skip


def _search_compiled(ex: Explorer, max_states: int, graph: bool, progress: Progress) -> Found:
    """The same search on tables, compiled (:mod:`protocol._kernel`)."""
    import numpy as np

    from protocol import _kernel as K

    t0 = time.perf_counter()
    T = K.tabulate(ex)
    first_row = array("I", ex.encode(*ex.initial())).tolist()
    cap = min(max_states, 1 << 16) + 8192
    store = np.zeros(cap * (len(first_row) + 8), np.uint16)
    offs = np.zeros(cap + 1, np.int64)
    parent = np.full(cap, -1, np.int32)
    table = np.zeros(1 << max(17, (2 * cap - 1).bit_length()), np.int64)
    store[: len(first_row)] = first_row
    offs[1] = len(first_row)
    K.rehash(store, offs, 1, table)
    state = np.array([0, 1, 0, 0, 0, 0], np.int64)  # head, states, edges, final, trunc, done
    counts = np.zeros(len(K.PROPS), np.int64)
    first = np.full(len(K.PROPS), -1, np.int64)
    used = np.zeros(T.step_k2.shape, np.bool_)  # the local steps the search took
    fc = -1 if ex.model.fleet_episodes is None else ex.model.fleet_episodes
    while True:
        status = K.bfs(
            T.perms, T.step_k2, T.step_send_start, T.step_send_len, T.send_data, T.step_flags,
            T.timer_start, T.timer_len, T.timer_eid, T.timer_rerequest, T.fault_eid,
            T.fault_ok, T.faulty, T.episodes, T.waiting, T.unarmed, T.head_req, T.head_ep,
            T.head_pt, T.served_h, T.served_ep, T.item_dst, T.item_src, T.item_ep,
            T.deliv_start, T.deliv_len, T.deliv_eid, T.dead, T.acts, T.ren_state, T.ren_item,
            T.recover_eid, T.reached_eid, ex.n, ex.loss, ex.exit_on, ex.prune, fc,
            max_states, 200_000, store, offs, table, parent, state, counts, first, used,
        )  # fmt: skip
        if status == K.STATUS_DONE:
            break
        if status == K.STATUS_PAUSE:
            if progress is not None:
                progress(int(state[1]), int(state[2]), time.perf_counter() - t0)
            continue
        if status == K.STATUS_GROW:
            n_states = int(state[1])
            filled = int(offs[n_states])
            if filled + 100_000 > len(store):
                store = np.concatenate([store, np.zeros(len(store), np.uint16)])
            if n_states + 8192 > len(parent):
                grow = len(parent)
                parent = np.concatenate([parent, np.full(grow, -1, np.int32)])
                offs = np.concatenate([offs, np.zeros(grow, np.int64)])
            if 2 * (n_states + 8192) > len(table):
                table = np.zeros(2 * len(table), np.int64)
                K.rehash(store, offs, n_states, table)
            continue
        if status == K.STATUS_NETFULL:
            raise RuntimeError(f"more than {K.MAXNET} messages in flight at once")
        raise RuntimeError(f"the compiled search met a local step it has no table for ({status})")
    n_states = int(state[1])
    names = K.PROPS
    counts_d = {names[i]: int(c) for i, c in enumerate(counts) if c}
    first_d = {names[i]: int(f) for i, f in enumerate(first) if f >= 0}

    def key(i: int) -> bytes:
        return array("I", store[offs[i] : offs[i + 1]].tolist()).tobytes()

    ks, es = np.nonzero(used)
    covered = frozenset(
        t for k, e in zip(ks.tolist(), es.tolist(), strict=True)
        for t in ex.sp.transitions.get((k, e), ())
    )  # fmt: skip
    return Found(n_states, int(state[2]), int(state[3]), bool(state[4]), counts_d, first_d,
                 parent[:n_states].tolist(), key, time.perf_counter() - t0, covered)  # fmt: skip


def _path(parent: Sequence[int], target: int) -> list[int]:
    path = [target]
    while path[-1] > 0:
        path.append(int(parent[path[-1]]))
    return path[::-1]


def _counterexample(ex: Explorer, found: Found, prop: str) -> Counterexample:
    """A shortest trace to where ``prop`` breaks (plus the flagged step), in one naming.

    The stored states are canonical images; the trace follows concrete states instead:
    from the initial state, at each step the successor whose image is the next state on
    the path.  The property is checked again on the state reached (or on the flagged
    step), by :mod:`protocol.properties`.
    """
    sid = found.first[prop]
    machines, net, env = ex.initial()
    steps: list[TraceStep] = []
    for w in _path(found.parent, sid)[1:]:
        want = found.key(w)
        for lab, ms2, net2, env2, _ in ex.successors(machines, net, env):
            if ex.encode(ms2, net2, env2) == want:
                steps.append(ex.step_of(lab, machines))
                machines, net, env = ms2, net2, env2
                break
        else:  # pragma: no cover - the path is made of successors
            raise RuntimeError(f"no successor of a path state leads to state {w}")
    end = ex.show_state(machines, net)
    kind = PROPERTIES[prop].kind
    if kind == "state":
        detail = next(f.detail for f in ex.state_findings(machines, net) if f.property == prop)
        return Counterexample(prop, detail, tuple(steps), end)
    if kind == "terminal":
        stuck = ex.waiting(machines)
        if any(True for _ in ex.successors(machines, net, env)) or not stuck:
            raise RuntimeError(f"state {sid} is not a deadlock")
        return Counterexample(prop, f"nothing enabled; vehicles {stuck} wait", tuple(steps), end)
    for lab, _, _, _, flags in ex.successors(machines, net, env):
        for v, props in flags:
            if prop in props:
                return Counterexample(
                    prop, f"vehicle {v}", tuple(steps), end, ex.step_of(lab, machines)
                )
    raise RuntimeError(f"no step of state {sid} breaks {prop}")


def replay(
    variant: str,
    steps: tuple[TraceStep, ...],
    *,
    config: ProtocolConfig | None = None,
    **model: object,
) -> list[tuple[int, str, str]]:
    """Re-run a trace through :func:`protocol.machine.step`; the violations it shows.

    ``model`` takes the options of :func:`explore` that shape the model (``requesters``,
    ``helpers``, ``points``, ``drift``, budgets).  Every step must be enabled where it is
    taken.  Returns ``(step index, property, detail)`` of every state and step
    violation met along the trace (state properties after each step).

    Raises
    ------
    ValueError
        A step of the trace is not enabled (the protocol changed since it was recorded).
    """
    cfg = config if config is not None else ProtocolConfig(variant=variant)
    names = {"max_episodes": "episodes", "max_polls": "polls"}
    kw: dict[str, Any] = {
        names.get(k, k): v for k, v in model.items() if k not in ("loss", "duplication")
    }
    model_ = Model(**kw)
    ex = Explorer(VARIANTS[variant], cfg, model_, True, len(steps), True, False)
    machines, net, env = ex.initial()
    seen: list[tuple[int, str, str]] = []
    for i, want in enumerate(steps):
        for lab, ms2, net2, env2, flags in ex.successors(machines, net, env):
            if lab[0] == "lose" and want.what != "lose":
                continue
            if ex.step_of(lab, machines) == want:
                seen += [(i, p, f"vehicle {v}") for v, props in flags for p in props]
                machines, net, env = ms2, net2, env2
                break
        else:
            raise ValueError(f"step {i + 1} of the trace is not enabled: {want.format()}")
        seen += [(i, f.property, f.detail) for f in ex.state_findings(machines, net)]
    return seen
