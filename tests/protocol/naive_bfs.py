"""An independent, naive breadth-first explorer: the oracle for the fast checker.

Same model as :func:`protocol.checker.explore` with ``prune=False`` (one requester,
unordered delivery, loss, one duplicate, timers firing at any time, two cost
outcomes per Response, drift on Offers) but written the obvious way: global
states hold the MachineState objects and a multiset of messages, and every
successor calls :func:`protocol.machine.step` afresh (no interning, no memo).
The test suite checks that both count the same states and transitions; the
benchmark uses it as the baseline.
"""

from __future__ import annotations

from collections import Counter, deque

from protocol._space import J_DRIFT, J_IJ, J_JI, canonical, point_of
from protocol.config import ProtocolConfig
from protocol.machine import initial_state, step
from protocol.messages import FaultDetected, Offer, Received, Request, Response, Send, TimerFired


def _costs(m) -> list:
    if isinstance(m, Request):
        return [J_JI]
    if isinstance(m, Response):
        return list(J_IJ.values())
    return [None]


def naive_explore(
    variant: str,
    helpers: int = 2,
    loss: bool = False,
    duplication: bool = False,
    max_episodes: int = 2,
    drift: bool = True,
    max_states: int = 10**7,
) -> tuple[int, int]:
    """(states, transitions) of the raw model."""
    cfg = ProtocolConfig(variant=variant)
    n = helpers + 1
    init = (tuple(initial_state(v, cfg) for v in range(n)), frozenset(), int(duplication))
    seen = {init}
    queue = deque([init])
    edges = 0

    def run(machines, v, event, net: Counter):
        s2, actions, _ = step(machines[v], event, cfg)
        ms = list(machines)
        ms[v] = canonical(s2)
        net = Counter(net)
        for a in actions:
            if isinstance(a, Send):
                m = a.message
                for d in [d for d in range(n) if d != m.src] if isinstance(m, Request) else [m.dst]:
                    net[(d, m)] += 1
        return tuple(ms), net

    while queue and len(seen) < max_states:
        machines, frozen, dups = queue.popleft()
        net = Counter(dict(frozen))
        succ = []
        for item in sorted(net, key=repr):
            rest = Counter(net)
            rest[item] -= 1
            rest = +rest
            if loss:
                succ.append((machines, rest, dups))
            if dups:
                more = Counter(net)
                more[item] += 1
                succ.append((machines, more, dups - 1))
            dst, m = item
            costs = _costs(m) + ([J_DRIFT] if isinstance(m, Offer) and drift else [])
            for c in costs:
                succ.append((*run(machines, dst, Received(m, c), rest), dups))
        for v, s in enumerate(machines):
            budget = max_episodes if v == 0 else 1
            for name, tok in s.timers:
                if name == "rerequest" and s.episode_counter >= budget:
                    continue
                succ.append((*run(machines, v, TimerFired(name, tok), net), dups))
            if v == 0 and not s.faulty and s.episode_counter == 0:
                succ.append((*run(machines, 0, FaultDetected(point_of(0)), net), dups))
        for ms, nt, d in succ:
            edges += 1
            g = (ms, frozenset(nt.items()), d)
            if g not in seen:
                seen.add(g)
                queue.append(g)
    return len(seen), edges
