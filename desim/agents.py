"""The SimPy processes of a run: plain generator functions, world and streams explicit.

Per vehicle: a sensing loop (own period and phase: measure, goal, replan; every
``detector.period`` it also feeds the sign-test detector) and, when enabled, beacon and
protocol loops (:mod:`desim.radio`).  Fleet-wide: the fault schedule (plus one
process per waypoint-triggered fault) and the timeseries sampler.  Motion has no process
of its own: the fixed-step integrator runs on demand (:meth:`desim.world.World.sync`),
which gives the same trajectory as a process ticking every ``motion_step`` because the
dynamics are decoupled given the plans and the plans change only at events.
"""

from __future__ import annotations

from collections.abc import Generator

import numpy as np
import simpy

from desim.world import World

__all__ = [
    "fault_process",
    "sampler_process",
    "sensing_process",
    "waypoint_fault_process",
]

Proc = Generator[simpy.Event, object, None]


def sensing_process(env: simpy.Environment, world: World, i: int, phase: float) -> Proc:
    """Vehicle i's sensing loop (seed II.C-D and V.B).

    Detector samples are taken on sensing ticks: every ``round(detector.period /
    sensing_period)``-th tick, so the sample reuses the plan of that very tick (the -∇η
    path length with the others held fixed at the measured positions).
    """
    timing = world.sc.timing
    every = max(1, round(world.sc.detector.period / timing.sensing_period))
    tick = 0
    if phase > 0:
        yield env.timeout(phase)
    while True:
        if world.alive[i]:
            sample = tick % every == 0
            path = world.tick(i, full=sample)  # S_i only where the detector reads it
            if sample:
                assert path is not None  # a full plan
                world.detector_sample(i, path, path.points[0])
            tick += 1
        yield env.timeout(timing.sensing_period)


def sampler_process(env: simpy.Environment, world: World) -> Proc:
    """Timeseries rows at a fixed interval (docs/reading.md 5)."""
    interval = world.sc.recording.interval
    while True:
        world.record_sample()
        yield env.timeout(interval)


def fault_process(env: simpy.Environment, world: World) -> Proc:
    """Carry out the fault schedule, given as data (docs/reading.md 3.6), in time then input order.

    Faults with ``trigger = "waypoint"`` each get a :func:`waypoint_fault_process` (in
    input order); the time-triggered ones are carried out here, as they always were.
    """
    changes: list[tuple[float, int, int, str, bool]] = []
    for k, f in enumerate(world.sc.faults):
        if f.trigger == "waypoint":
            env.process(waypoint_fault_process(env, world, k))
            continue
        changes.append((f.start, k, f.vehicle, f.kind, True))
        if f.end is not None:
            changes.append((f.end, k, f.vehicle, f.kind, False))
    changes.sort(key=lambda c: (c[0], c[1], not c[4]))
    for t, _, vehicle, kind, start in changes:
        if t > env.now:
            yield env.timeout(t - env.now)
        world.apply_fault(vehicle, kind, start)


def waypoint_fault_process(env: simpy.Environment, world: World, k: int) -> Proc:
    """Fault ``k`` with ``trigger = "waypoint"`` (:class:`desim.scenario.FaultConfig`).

    Armed at ``start``; begins then if the vehicle already heads for a protocol
    waypoint, else at its next :meth:`~desim.world.World.set_waypoint` (the SimPy event
    of :meth:`~desim.world.World.waypoint_event`, processed at that same time); lasts
    ``end - start`` from then.  If no waypoint comes before the run ends the process is
    still waiting when the run stops: the fault never began and nothing is recorded.
    """
    f = world.sc.faults[k]
    if f.start > env.now:
        yield env.timeout(f.start - env.now)
    if world.waypoint[f.vehicle] is None:
        yield world.waypoint_event(f.vehicle)
    world.apply_fault(f.vehicle, f.kind, True)  # syncs the steps due first
    if f.duration is not None:
        yield env.timeout(f.duration)
        world.apply_fault(f.vehicle, f.kind, False)


def phases(world: World) -> np.ndarray:
    """Per-vehicle sensing phase: all zero (aligned) or seeded uniform in one period."""
    timing = world.sc.timing
    if timing.sensing_phase == "aligned":
        return np.zeros(world.n)
    return world.streams.get("phase").uniform(0.0, timing.sensing_period, size=world.n)
