"""desim.agents: the SimPy processes of a run (sensing loop, fault schedule, sampler).

The sensing loop ticks every ``sensing_period`` after its phase and feeds the detector on
every ``round(detector.period / sensing_period)``-th tick it is alive (seed II.C-D, V.B);
the fault schedule is data, carried out in time then input order (docs/reading.md 3.6);
``trigger = "waypoint"`` faults wait for the vehicle's next waypoint.  The loop is driven
against a stand-in world that only records the calls; the schedule against a World.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import simpy

from desim.agents import (
    fault_process,
    phases,
    sampler_process,
    sensing_process,
    waypoint_fault_process,
)
from desim.detector import DetectorConfig
from desim.rng import Streams
from desim.scenario import FaultConfig, FleetConfig, RecordingConfig, Scenario, TimingConfig
from desim.world import World

POS = [(0.2, 0.2), (0.8, 0.3), (0.5, 0.8)]
START = np.array([0.25, 0.75])


def _scenario(**kw) -> Scenario:
    return Scenario(fleet=FleetConfig(positions=POS), **kw)


class _Recorder:
    """A world stand-in for sensing_process: records each tick and detector call."""

    def __init__(self, sc: Scenario, env: simpy.Environment) -> None:
        self.sc, self.env = sc, env
        self.alive = np.ones(sc.fleet.size, dtype=bool)
        self.calls: list[tuple[float, int, bool]] = []  # (t, vehicle, full)
        self.samples: list[tuple[float, int]] = []

    def tick(self, i: int, full: bool = True):
        self.calls.append((self.env.now, i, full))
        return SimpleNamespace(points=np.array([START, START + 0.1]))

    def detector_sample(self, i: int, path, P_i) -> None:
        assert np.array_equal(P_i, START)  # the sample reads its own tick's plan start
        self.samples.append((self.env.now, i))


def _run_sensing(sc: Scenario, until: float, phase: float = 0.0, flips=()) -> _Recorder:
    env = simpy.Environment()
    world = _Recorder(sc, env)
    env.process(sensing_process(env, world, 1, phase))  # type: ignore[arg-type]

    def toggle():
        for t, alive in flips:
            yield env.timeout(t - env.now)
            world.alive[1] = alive

    env.process(toggle())
    env.run(until=until)
    return world


def _events(world: World) -> list[tuple[float, int, str, str]]:
    """(t, vehicle, kind, detail) of the recorded events."""
    return [(e[2], e[3], e[4], e[11]) for e in world.rec.events]


# -------------------------------------------------------------------- sensing loop


def test_sensing_ticks_every_period_and_samples_every_detector_period():
    # sensing period 0.1 s, detector period 0.3 s: every 3rd tick is a full plan with a
    # detector sample; ticks at 0, 0.1, ..., 1.0 (the float sums of 0.1) before 1.05
    sc = _scenario(timing=TimingConfig(sensing_period=0.1), detector=DetectorConfig(period=0.3))
    w = _run_sensing(sc, until=1.05)
    assert [t for t, _, _ in w.calls] == pytest.approx([0.1 * k for k in range(11)])
    assert {i for _, i, _ in w.calls} == {1}
    assert [full for *_, full in w.calls] == [k % 3 == 0 for k in range(11)]
    assert [t for t, _ in w.samples] == pytest.approx([0.0, 0.3, 0.6, 0.9])


def test_sensing_starts_after_its_phase():
    sc = _scenario(timing=TimingConfig(sensing_period=0.1), detector=DetectorConfig(period=0.2))
    w = _run_sensing(sc, until=0.5, phase=0.05)
    assert [t for t, _, _ in w.calls] == pytest.approx([0.05, 0.15, 0.25, 0.35, 0.45])
    assert [t for t, _ in w.samples] == pytest.approx([0.05, 0.25, 0.45])


def test_a_dead_vehicle_neither_senses_nor_counts_its_ticks():
    # dead from 0.25 to 0.65: no ticks at 0.3 ... 0.6; the tick counter pauses, so the
    # samples fall on the 0th, 3rd and 6th live ticks: t = 0, 0.7 and 1.0
    sc = _scenario(timing=TimingConfig(sensing_period=0.1), detector=DetectorConfig(period=0.3))
    w = _run_sensing(sc, until=1.05, flips=[(0.25, False), (0.65, True)])
    assert [t for t, _, _ in w.calls] == pytest.approx([0.0, 0.1, 0.2, 0.7, 0.8, 0.9, 1.0])
    assert [t for t, _ in w.samples] == pytest.approx([0.0, 0.7, 1.0])


def test_a_detector_faster_than_sensing_samples_on_every_tick():
    # round(0.05 / 0.1) = 0, and at least every tick is sampled
    sc = _scenario(timing=TimingConfig(sensing_period=0.1), detector=DetectorConfig(period=0.05))
    w = _run_sensing(sc, until=0.35)
    assert [full for *_, full in w.calls] == [True] * 4
    assert len(w.samples) == 4


def test_the_sampler_records_at_its_interval_from_time_zero():
    sc = _scenario(recording=RecordingConfig(interval=0.4))
    env = simpy.Environment()
    times: list[float] = []
    world = SimpleNamespace(sc=sc, record_sample=lambda: times.append(env.now))
    env.process(sampler_process(env, world))  # type: ignore[arg-type]
    env.run(until=1.3)
    assert times == pytest.approx([0.0, 0.4, 0.8, 1.2])


# ------------------------------------------------------------------------- phases


def test_phases_are_aligned_or_seeded_within_one_period():
    def world(phase: str, seed: int) -> World:
        sc = _scenario(timing=TimingConfig(sensing_period=0.2, sensing_phase=phase))
        return World(sc, Streams(np.random.SeedSequence(seed)))

    assert phases(world("aligned", 0)).tolist() == [0.0, 0.0, 0.0]
    a, b, c = world("random", 3), world("random", 3), world("random", 4)
    pa = phases(a)
    assert np.all((pa >= 0.0) & (pa < 0.2)) and len(set(pa.tolist())) == 3
    assert np.array_equal(pa, phases(b))
    assert not np.array_equal(pa, phases(c))
    # drawn from their own stream: the other streams do not see the draw
    fresh = World(a.sc, Streams(np.random.SeedSequence(3)))
    assert np.array_equal(
        a.streams.get("initial").random(2), fresh.streams.get("initial").random(2)
    )


# ----------------------------------------------------------------- fault schedule


def _world_with(faults: list[FaultConfig]) -> World:
    return World(_scenario(faults=faults), Streams(np.random.SeedSequence(0)))


def test_the_schedule_runs_in_time_then_input_order():
    faults = [
        FaultConfig(vehicle=2, kind="navigation", start=2.0),  # listed first, later in time
        FaultConfig(vehicle=0, kind="total", start=1.0, end=2.0),
        FaultConfig(vehicle=1, kind="stuck", start=1.0, end=3.0),
    ]
    w = _world_with(faults)
    seen: list[tuple[float, list[bool], list[bool]]] = []
    orig = w.apply_fault

    def spy(i, kind, start):
        orig(i, kind, start)
        seen.append((w.env.now, w.alive.tolist(), w.nav_ok.tolist()))

    w.apply_fault = spy  # type: ignore[method-assign]
    w.env.process(fault_process(w.env, w))
    w.env.run(until=10.0)
    # at t = 1: fault 1 then fault 2 (input order); at t = 2 fault 0 begins before fault
    # 1 clears (input order again, whether a fault begins or ends)
    assert _events(w) == [
        (1.0, 0, "fault_injected", "total"),
        (1.0, 1, "fault_injected", "stuck"),
        (2.0, 2, "fault_injected", "navigation"),
        (2.0, 0, "fault_cleared", "total"),
        (3.0, 1, "fault_cleared", "stuck"),
    ]
    assert seen[-1] == (3.0, [True, True, True], [True, True, False])  # 2 is permanent


def test_waypoint_faults_begin_at_the_waypoint_or_at_arming_if_already_heading_there():
    faults = [
        FaultConfig(vehicle=0, kind="stuck", start=1.0, end=1.5, trigger="waypoint"),
        FaultConfig(vehicle=1, kind="total", start=1.0, end=3.0, trigger="waypoint"),
        FaultConfig(vehicle=2, kind="navigation", start=0.0, trigger="waypoint"),
    ]
    w = _world_with(faults)
    env = w.env

    def protocol():
        yield env.timeout(0.5)
        w.set_waypoint(1, (0.5, 0.5))  # before vehicle 1's fault is armed
        yield env.timeout(1.5)
        w.set_waypoint(0, (0.4, 0.4))  # at t = 2, after vehicle 0's fault is armed

    env.process(protocol())
    env.process(fault_process(env, w))
    env.run(until=10.0)
    # 0: armed at 1, waypoint at 2, lasts 0.5; 1: already heading for one at 1, lasts
    # 2; 2: never gets a waypoint, so its fault never begins
    assert _events(w) == [
        (1.0, 1, "fault_injected", "total"),
        (2.0, 0, "fault_injected", "stuck"),
        (2.5, 0, "fault_cleared", "stuck"),
        (3.0, 1, "fault_cleared", "total"),
    ]


def test_a_waypoint_fault_process_alone_waits_for_the_waypoint_event():
    w = _world_with([FaultConfig(vehicle=2, kind="total", start=0.0, trigger="waypoint")])
    proc = w.env.process(waypoint_fault_process(w.env, w, 0))
    w.env.run(until=5.0)
    assert proc.is_alive and w.alive.all()  # still waiting, nothing happened
    w.set_waypoint(2, (0.1, 0.1))
    w.env.run(until=6.0)
    assert not proc.is_alive and not w.alive[2]  # permanent: no clear
    assert _events(w) == [(5.0, 2, "fault_injected", "total")]
