"""desim.spatial and the indexed paths of large fleets: the same results as the plain
all-fleet paths, and per-vehicle work that stays local (no step over the whole fleet).

The plain paths are the ones these replaced: every live vehicle as an obstacle of every
plan (``ArrayPlanner.obstacles_for``) and random placement checking each candidate
against every kept point (``_placement_reference`` below).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import desim.planning as planning
from desim.engine import simulate
from desim.flow import flow_core
from desim.planning import ArrayPlanner
from desim.rng import Streams, run_seed_sequence
from desim.scenario import (
    FleetConfig,
    ObstacleConfig,
    RegionConfig,
    Scenario,
    TimingConfig,
)
from desim.spatial import FleetIndex, reachable_vehicles
from desim.world import World, _halfplanes, initial_positions


def _square(side: float) -> RegionConfig:
    return RegionConfig(vertices=[(0.0, 0.0), (side, 0.0), (side, side), (0.0, side)])


def _fleet_scenario(n: int, side: float, obstacles=(), duration: float = 2.0) -> Scenario:
    return Scenario(
        region=_square(side),
        fleet=FleetConfig(placement="random", count=n, radius=0.015),
        obstacles=list(obstacles),
        timing=TimingConfig(duration=duration),
    )


def _plain(planner: ArrayPlanner, i: int) -> tuple[np.ndarray, np.ndarray]:
    w = planner.w
    known = w.alive.copy()
    known[i] = True
    return planner.obstacles_for(i, w.pos, known)


def _same_flow(planner: ArrayPlanner, i: int, goal: np.ndarray) -> None:
    w = planner.w
    sx, sy = w.pos[i].tolist()
    gx, gy = goal.tolist()
    nav = w.sc.navigation
    a = flow_core(sx, sy, gx, gy, *planner.indexed_obstacles(i, (sx, sy), (gx, gy)), nav,
                  planner.edges)  # fmt: skip
    b = flow_core(sx, sy, gx, gy, *_plain(planner, i), nav, planner.edges)
    assert a.points.tobytes() == b.points.tobytes()
    same = ("length", "stalled", "converged", "steps")
    assert [getattr(a, k) for k in same] == [getattr(b, k) for k in same]


@pytest.mark.parametrize(
    ("n", "side", "obstacles"),
    [
        (60, 1.0, ()),  # dense: most of the fleet is within reach
        (300, 1.7, ()),  # 100 per unit area: a few dozen within reach
        (150, 1.5, (ObstacleConfig(center=(0.75, 0.75), radius=0.1),)),
    ],
)
def test_indexed_obstacles_give_the_plans_of_the_whole_fleet(n, side, obstacles, monkeypatch):
    monkeypatch.setattr(planning, "INDEXED_FLEET", 8)  # the index at every size
    w = World(_fleet_scenario(n, side, obstacles), Streams(run_seed_sequence(n)))
    planner = w.planner
    assert isinstance(planner, ArrayPlanner)
    rng = np.random.default_rng(n)
    tess = w.tessellation()
    for i in range(n):
        _same_flow(planner, i, tess.centroid[i])  # the goal the planner heads for
        far = rng.uniform(0.0, side, size=2)  # a protocol waypoint far away
        _same_flow(planner, i, far)


def test_a_start_in_collision_passes_the_whole_fleet(monkeypatch):
    monkeypatch.setattr(planning, "INDEXED_FLEET", 8)
    sc = _fleet_scenario(40, 1.0)
    w = World(sc, Streams(run_seed_sequence(1)))
    w.pos[1] = w.pos[0] + (0.01, 0.0)  # closer than two body radii (0.03)
    index = FleetIndex()
    index.update("k", w.pos, w.alive)
    start, goal = tuple(w.pos[0].tolist()), (0.5, 0.5)
    assert reachable_vehicles(index, w.pos, 0, start, goal, 0.03, [], sc.navigation) is None
    _same_flow(w.planner, 0, np.array(goal))  # ArrayPlanner falls back to the plain path


def test_whole_runs_are_the_same_with_and_without_the_index(monkeypatch):
    obstacles = [ObstacleConfig(center=(0.9, 0.9), radius=0.08)]
    sc = _fleet_scenario(80, 1.8, obstacles, duration=3.0)
    monkeypatch.setattr(planning, "INDEXED_FLEET", 8)
    fast = simulate(sc, seed=3)

    def plain(self, i, start, goal):
        return _plain(self, i)

    monkeypatch.setattr(ArrayPlanner, "indexed_obstacles", plain)
    slow = simulate(sc, seed=3)
    assert fast.run["event_digest"] == slow.run["event_digest"]
    assert fast.final_positions.tobytes() == slow.final_positions.tobytes()


def test_a_tick_of_2000_vehicles_visits_only_nearby_vehicles(monkeypatch):
    """One tick of the whole fleet: plans are given the discs near them, not the whole
    fleet (at most 1 % of them, for a goal far across Q), and one tree serves them all.
    Counts, not timings."""
    n = 2000
    w = World(_fleet_scenario(n, math.sqrt(n / 100)), Streams(run_seed_sequence(4)))
    assert isinstance(w.planner, ArrayPlanner)
    sizes: list[int] = []
    real_flow = planning.flow_arrays

    def counting_flow(sx, sy, tx, ty, c, rho, *args, **kw):
        sizes.append(len(rho))
        return real_flow(sx, sy, tx, ty, c, rho, *args, **kw)

    whole = []

    def counted(self, *args, **kw):  # every live vehicle as an obstacle
        whole.append(1)
        return real_whole(self, *args, **kw)

    real_whole = ArrayPlanner.obstacles_for

    monkeypatch.setattr(planning, "flow_arrays", counting_flow)
    monkeypatch.setattr(ArrayPlanner, "obstacles_for", counted)
    builds = []
    real_update = FleetIndex.update

    def counting_update(self, key, pos, alive):
        builds.append(key != self.key)
        real_update(self, key, pos, alive)

    monkeypatch.setattr(FleetIndex, "update", counting_update)
    for i in range(n):
        w.sense(i)
    # ~30 within reach at this density; more for the few whose goal is far at t = 0
    assert len(sizes) == n and np.mean(sizes) < 60 and max(sizes) < n / 10
    assert sum(builds) == 1  # one tree for the whole tick (nothing moved in between)
    assert len(whole) <= n // 100  # only a goal far across Q may take the whole fleet


def _placement_reference(scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
    """Random placement as it was: every candidate against every kept point."""
    fleet = scenario.fleet
    region = scenario.region.array()
    normals, offsets = _halfplanes(region)
    lo, hi = region.min(axis=0), region.max(axis=0)
    n = fleet.size
    nxt = np.roll(region, -1, axis=0)
    area = 0.5 * abs(float((region[:, 0] * nxt[:, 1] - nxt[:, 0] * region[:, 1]).sum()))
    sep = max(3 * fleet.radius, min(max(4 * fleet.radius, 0.01), 0.5 * np.sqrt(area / n)))
    centres = np.array([o.center for o in scenario.obstacles], float).reshape(-1, 2)
    radii = np.array([o.radius for o in scenario.obstacles], float)
    pts: list[np.ndarray] = []
    while len(pts) < n:
        q = rng.uniform(lo, hi)
        if np.any(normals @ q - offsets > -fleet.margin):
            continue
        if len(radii) and np.any(np.hypot(*(centres - q).T) <= radii + fleet.radius + 1e-9):
            continue
        if pts and np.min(np.hypot(*(np.asarray(pts) - q).T)) < sep:
            continue
        pts.append(q)
    return np.asarray(pts)


@pytest.mark.parametrize("n", [3, 40, 400])
def test_grid_placement_keeps_the_points_of_the_plain_one(n):
    obstacles = [ObstacleConfig(center=(0.5, 0.5), radius=0.1)]
    sc = Scenario(fleet=FleetConfig(placement="random", count=n, radius=0.005),
                  obstacles=obstacles)  # fmt: skip
    for seed in range(3):
        a = initial_positions(sc, np.random.default_rng(seed))
        b = _placement_reference(sc, np.random.default_rng(seed))
        assert a.tobytes() == b.tobytes()


def test_remembered_plans_are_the_plans(monkeypatch):
    """A plan whose inputs are the same bytes as last time is reused: same run."""
    # The seed's fixed rest distance: the fleet comes to rest within the run, so inputs
    # repeat (the fleet-size rule of navigation.settle keeps 60 vehicles moving longer).
    sc = _fleet_scenario(60, 0.8, duration=6.0)
    sc = sc.model_copy(update={"navigation": sc.navigation.model_copy(update={"settle": "fixed"})})
    monkeypatch.setattr(planning, "INDEXED_FLEET", 8)
    worlds = []
    real_build = planning.ArrayPlanner.__init__

    def keep(self, world):
        real_build(self, world)
        worlds.append(self)

    monkeypatch.setattr(planning.ArrayPlanner, "__init__", keep)
    fast = simulate(sc, seed=5)
    assert worlds[-1].memo_hits > 0
    monkeypatch.setattr(planning, "MEMO_DISCS", -1)  # nothing remembered
    slow = simulate(sc, seed=5)
    assert worlds[-1].memo_hits == 0
    assert fast.run["event_digest"] == slow.run["event_digest"]
    assert fast.final_positions.tobytes() == slow.final_positions.tobytes()
