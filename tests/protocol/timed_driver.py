"""A tiny timed driver for the protocol machines (test helper, not the simulator).

It runs one requester and ``helpers`` helpers on a heap of timed events, with a
lossy, duplicating, delaying network and exact timers, feeding every step to a
:class:`protocol.invariants.Monitor`.  Randomness comes from the Generator given.
"""

from __future__ import annotations

import heapq
import itertools

import numpy as np

from protocol.config import ProtocolConfig
from protocol.invariants import Monitor
from protocol.machine import initial_state, step
from protocol.messages import (
    FaultDetected,
    Received,
    RecoveryDetected,
    Request,
    Response,
    Send,
    SetWaypoint,
    StartTimer,
    TimerFired,
    WaypointReached,
)


def simulate(
    config: ProtocolConfig,
    rng: np.random.Generator,
    *,
    helpers: int = 2,
    loss: float = 0.0,
    dup: float = 0.0,
    latency: tuple[float, float] = (0.05, 0.5),
    horizon: float = 30.0,
    p_better: float = 0.7,
    recover_at: float | None = None,
) -> tuple[Monitor, list[tuple]]:
    """Run until ``horizon``; return the monitor and the log of (t, vehicle, transitions)."""
    n = helpers + 1
    machines = [initial_state(v, config) for v in range(n)]
    monitor = Monitor(config)
    heap: list[tuple] = []
    seq = itertools.count()
    better: dict[tuple[int, int], bool] = {}
    log: list[tuple] = []

    def push(t: float, v: int, event: object) -> None:
        heapq.heappush(heap, (t, next(seq), v, event))

    def cost(m: object) -> float | None:
        if isinstance(m, Request):
            return 1.0
        if isinstance(m, Response):
            key = (m.src, m.episode)
            if key not in better:
                better[key] = bool(rng.random() < p_better)
            return 0.5 if better[key] else 1.5
        return None

    push(1.0, 0, FaultDetected((0.5, 0.5)))
    if recover_at is not None:
        push(recover_at, 0, RecoveryDetected())
    t = 0.0
    while heap:
        t, _, v, event = heapq.heappop(heap)
        if t > horizon:
            t = horizon
            break
        machines[v], actions, transitions = step(machines[v], event, config)
        monitor.observe(t, v, event, transitions, actions, machines[v])
        log.append((t, v, tuple((x.from_state, x.to_state) for x in transitions)))
        for a in actions:
            if isinstance(a, Send):
                m = a.message
                dsts = [d for d in range(n) if d != m.src] if isinstance(m, Request) else [m.dst]
                for d in dsts:
                    copies = 0 if rng.random() < loss else 1 + int(rng.random() < dup)
                    for _ in range(copies):
                        monitor.in_flight(d, m)
                        push(t + rng.uniform(*latency), d, Received(m, cost(m)))
            elif isinstance(a, StartTimer):
                push(t + a.delay, v, TimerFired(a.name, a.token))
            elif isinstance(a, SetWaypoint) and config.exit_on_waypoint:
                push(t + rng.uniform(1.0, 8.0), v, WaypointReached())
    monitor.finish(t)
    return monitor, log
