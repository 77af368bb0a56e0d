"""On-demand motion: the same fixed-step trajectory, whoever looks and whenever."""

from __future__ import annotations

import math

import numpy as np
import pytest

from desim import simulate
from desim.engine import build_world, no_help_final_cost
from desim.rng import run_seed_sequence
from desim.vehicles import Plans, advance_single_integrator, step_single_integrator
from scenarios import load

from .test_vehicles import _plans


@pytest.mark.parametrize("n", [1, 3, 12, 13, 40])  # scalar path up to 12, arrays above
def test_advance_equals_repeated_single_steps_bit_for_bit(n: int) -> None:
    rng = np.random.default_rng(n)
    for _ in range(20):
        pos_a, plans_a = _plans(rng, n)
        pos_b, plans_b = pos_a.copy(), Plans(n)
        for i in range(n):
            plans_b.set(i, plans_a.paths[i])
        moving = rng.random(n) < 0.8
        steps = int(rng.integers(1, 40))
        advance_single_integrator(pos_a, plans_a, moving, 0.1, 0.01, steps)
        for _ in range(steps):
            step_single_integrator(pos_b, plans_b, moving, 0.1, 0.01)
        assert np.array_equal(pos_a, pos_b)
        assert np.array_equal(plans_a.index, plans_b.index)
        assert np.array_equal(plans_a.active, plans_b.active)


def _observer(env, world, period: float, offset: float):
    yield env.timeout(offset)
    while True:
        world.pos  # noqa: B018 - a read is the point: it steps the fleet
        yield env.timeout(period)


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("paper-fig5", ["sensing.noise_sigma=0.001", "timing.duration=15"]),
        ("random", ["fleet.count=5", "fleet.model=unicycle", "timing.duration=8"]),
    ],
)
def test_observing_the_world_does_not_move_it(name: str, overrides: list[str]) -> None:
    """An extra reader of the positions (every 7 ms, off the motion grid) leaves the run
    bit-identical: motion is stepped on demand, so looks must not change the physics."""
    sc = load(name, overrides)
    a = build_world(sc, run_seed_sequence(4))
    b = build_world(sc, run_seed_sequence(4))
    b.env.process(_observer(b.env, b, 0.007, 0.0033))
    a.env.run(until=sc.timing.duration)
    b.env.run(until=sc.timing.duration)
    assert np.array_equal(a.pos, b.pos)
    assert a.rec.events == b.rec.events


def test_positions_at_a_time_include_every_step_due_by_then() -> None:
    sc = load("paper-fig1", ["timing.duration=2"])
    world = build_world(sc, run_seed_sequence(1), help_enabled=False)
    world.env.run(until=1.0)
    p1 = world.pos.copy()
    assert world.motion.t_next > 1.0 >= world.motion.t_next - sc.timing.motion_step
    world.env.run(until=1.5)
    moved = np.hypot(*(world.pos - p1).T)
    # Nobody outruns v_max over the 0.5 s, and the fleet did move.
    assert moved.max() <= sc.fleet.max_speed * 0.5 + 1e-12 and moved.max() > 0


def test_light_baseline_equals_the_full_no_help_run() -> None:
    sc = load("paper-fig5", ["sensing.noise_sigma=0.001", "timing.duration=20"])
    seq = run_seed_sequence(9)
    full = simulate(sc, seed_sequence=seq, baseline=False, help_enabled=False)
    assert no_help_final_cost(sc, run_seed_sequence(9)) == full.run["final_cost"]
    with_help = simulate(sc, seed_sequence=run_seed_sequence(9))
    assert with_help.run["no_help_final_cost"] == full.run["final_cost"]


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("fig5-corridor", ["sensing.noise_sigma=0.001", "timing.duration=30"]),
        ("paper-fig1", ["timing.duration=20"]),
        ("random", ["fleet.count=5", "fleet.model=unicycle", "timing.duration=10",
                    "obstacles=[{center=[0.5, 0.5], radius=0.08}]"]),
        ("random", ["fleet.count=30", "timing.duration=4", "sensing.noise_sigma=0.001"]),
        # Dead just before a tick, back just after one: two periods on one old plan.
        ("random", ["fleet.count=8", "timing.duration=6",
                    "faults=[{vehicle=0, kind='total', start=0.299, end=1.401},"
                    " {vehicle=3, kind='total', start=0.51, end=2.0}]"]),
    ],
)  # fmt: skip
def test_plans_cut_at_the_horizon_move_the_fleet_exactly_as_full_plans(name, overrides) -> None:
    """Between detector samples a plan stops at the world's horizon; the vehicles must
    not notice: same positions, same events (detections, help), bit for bit."""
    sc = load(name, overrides)
    cut = build_world(sc, run_seed_sequence(2))
    full = build_world(sc, run_seed_sequence(2))
    full.planner.horizon = math.inf
    cut.env.run(until=sc.timing.duration)
    full.env.run(until=sc.timing.duration)
    assert np.array_equal(cut.pos, full.pos)
    assert cut.rec.events == full.rec.events
    assert cut.rec.detector == full.rec.detector


def test_a_cut_plan_has_no_s_i() -> None:
    from desim.flow import flow_core
    from desim.navigation import NavigationConfig

    p = flow_core(0.0, 0.0, 1.0, 0.0, np.array([[0.5, 0.01]]), np.array([0.05]),
                  NavigationConfig(), None, horizon=0.1)  # fmt: skip
    assert p.partial and p.points[0].tolist() == [0.0, 0.0]
    assert np.hypot(*p.end) >= 0.1
    with pytest.raises(ValueError, match="partial"):
        _ = p.length_to_goal
    whole = flow_core(0.0, 0.0, 1.0, 0.0, np.array([[0.5, 0.01]]), np.array([0.05]),
                      NavigationConfig(), None)  # fmt: skip
    assert not whole.partial and whole.converged
    k = len(p.points)
    assert np.array_equal(whole.points[:k], p.points)


def test_a_vehicle_that_outruns_its_cut_plan_gets_the_full_one() -> None:
    """Dead at every tick and alive in between (found in review), a vehicle follows one
    cut plan for ten periods; when it would run out, the world completes the plan from
    the same inputs, so it goes on exactly as on the full plan."""
    base = ["fleet.count=8", "timing.duration=1.3"]
    checked = 0
    for seed in range(2, 10):
        probe = build_world(load("random", base), run_seed_sequence(seed))
        probe.env.run(until=0.15)
        # a cut plan is kept as the kernel's tuple (no FlowPath built for it)
        cut_now = [i for i in range(8) if type(probe.planner._last_path[i]) is tuple]
        if not cut_now:
            continue
        v = cut_now[0]
        flaps = ", ".join(f"{{vehicle={v}, kind='total', start={k / 10 - 0.005:.3f}, "
                          f"end={k / 10 + 0.005:.3f}}}" for k in range(2, 12))  # fmt: skip
        sc = load("random", [*base, f"faults=[{flaps}]"])
        cut = build_world(sc, run_seed_sequence(seed))
        full = build_world(sc, run_seed_sequence(seed))
        full.planner.horizon = math.inf
        cut.env.run(until=sc.timing.duration)
        full.env.run(until=sc.timing.duration)
        assert np.array_equal(cut.pos, full.pos), (seed, v)
        assert cut.rec.events == full.rec.events
        checked += 1
    assert checked >= 2
