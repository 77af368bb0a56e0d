"""desim.planning: one sensing tick (measure, goal p*_i, replan; seed II.C-D).

Every behaviour is checked on both backends (the float one for small fleets, the array
one otherwise) on hand-computed cells: two vehicles at x = 0.2 and x = 0.6 on the unit
square split it at the bisector x = 0.4, so their cells are [0, 0.4] x [0, 1] and
[0.4, 1] x [0, 1], with centroids (0.2, 0.5) and (0.7, 0.5).
"""

from __future__ import annotations

import numpy as np
import pytest

from desim.planning import (
    GOAL_EVENT_DISTANCE,
    ArrayPlanner,
    FloatPlanner,
    Planner,
    make_planner,
)
from desim.rng import Streams
from desim.scenario import FleetConfig, ObstacleConfig, Scenario, SensingConfig
from desim.sensing import SMALL_FLEET
from desim.world import World

TWO = [(0.2, 0.5), (0.6, 0.5)]
# 0.1 apart, within the obstacle range d = 0.15: vehicle 1's plan is an integrated flow
# (not a straight jump) to the centroid (0.675, 0.5) of [0.35, 1] x [0, 1], 0.275 away
NEAR = [(0.3, 0.5), (0.4, 0.5)]
BACKENDS = ["float", "array"]


def _world(backend: str, positions=TWO, **kw) -> World:
    sc = Scenario(fleet=FleetConfig(positions=list(positions)), **kw)
    w = World(sc, Streams(np.random.SeedSequence(2)))
    if backend == "array":
        w.use_planner(ArrayPlanner(w))
    assert isinstance(w.planner, FloatPlanner if backend == "float" else ArrayPlanner)
    return w


def _goal_events(w: World) -> list[tuple[int, str]]:
    return [(e[3], e[11]) for e in w.rec.events if e[4] == "goal_changed"]


def test_the_backend_is_chosen_by_fleet_size():
    for n, cls in ((SMALL_FLEET, FloatPlanner), (SMALL_FLEET + 1, ArrayPlanner)):
        sc = Scenario(fleet=FleetConfig(placement="random", count=n))
        w = World(sc, Streams(np.random.SeedSequence(0)))
        assert type(w.planner) is cls and type(make_planner(w)) is cls
        assert w.plans.extend == w.planner.complete_plan  # cut plans complete from it
    with pytest.raises(NotImplementedError):
        Planner(w).plan(0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_goal_is_the_cell_centroid_and_the_plan_leads_there(backend):
    w = _world(backend)
    tol = w.sc.navigation.goal_tolerance
    for i in (0, 1):
        path = w.sense(i)
        assert path.points[0].tolist() == list(TWO[i])  # planned from where it is
    assert w.goal == pytest.approx(np.array([[0.2, 0.5], [0.7, 0.5]]), abs=1e-12)
    assert np.array_equal(w.target, w.goal)
    # vehicle 0 stands on its centroid: at rest; vehicle 1 goes 0.1 straight right (the
    # other vehicle is 0.4 away, beyond the obstacle range d = 0.15)
    assert not w.plans.active[0] and w.path_length[0] <= tol
    assert w.plans.active[1]
    assert np.hypot(*(w.plans.paths[1][-1] - [0.7, 0.5])) <= tol
    assert w.path_length[1] == pytest.approx(0.1, abs=tol)
    assert not w.stalled.any()


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_dead_peer_does_not_shape_the_cell(backend):
    w = _world(backend)
    w.apply_fault(0, "total", True)
    w.sense(1)
    assert w.goal[1] == pytest.approx([0.5, 0.5], abs=1e-12)  # all of Q is its cell


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_waypoint_is_the_target_while_the_goal_stays_the_centroid(backend):
    w = _world(backend)
    w.set_waypoint(1, (0.6, 0.9))
    path = w.sense(1)
    assert w.goal[1] == pytest.approx([0.7, 0.5], abs=1e-12)
    assert w.target[1].tolist() == [0.6, 0.9]
    assert np.hypot(*(path.end - [0.6, 0.9])) <= w.sc.navigation.goal_tolerance


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_centroid_inside_an_obstacle_is_projected_out_of_it(backend):
    # one vehicle: its cell is Q, centroid (0.5, 0.5), the obstacle's very centre; the
    # goal is pushed to the disc's boundary plus a body radius: 0.1 + 0.02 from it
    w = _world(backend, positions=[(0.2, 0.2)],
               obstacles=[ObstacleConfig(center=(0.5, 0.5), radius=0.1)])  # fmt: skip
    w.sense(0)
    assert np.hypot(*(w.goal[0] - [0.5, 0.5])) == pytest.approx(0.12, abs=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_goal_events_only_when_the_goal_moved_more_than_the_event_distance(backend):
    w = _world(backend)
    w.sense(1)
    assert _goal_events(w) == [(1, "0.7000,0.5000")]  # the first goal is always an event
    w.set_waypoint(1, (0.6, 0.9))
    w.sense(1)  # replanned (another target), the same goal: no event
    assert len(_goal_events(w)) == 1
    w.apply_fault(0, "total", True)
    w.env.run(until=0.05)
    assert w.pos[1, 1] > 0.5  # vehicle 1 moved (towards its waypoint)
    w.sense(1)  # its cell is now all of Q: the goal moves 0.2 > GOAL_EVENT_DISTANCE
    assert _goal_events(w)[1:] == [(1, "0.5000,0.5000")]
    assert 0.2 > GOAL_EVENT_DISTANCE


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_death_reshapes_the_goals_at_the_next_tick_even_if_nothing_moved(backend):
    w = _world(backend)
    w.sense(0)
    w.sense(1)
    w.apply_fault(0, "total", True)
    w.sense(1)
    assert w.goal[1] == pytest.approx([0.5, 0.5], abs=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_exact_knowledge_reuses_the_plan_until_the_world_changes(backend):
    w = _world(backend)
    first = w.sense(1)
    assert w.sense(1) is first  # nothing changed: the same plan
    w.env.run(until=0.2)  # vehicle 1 moves along its plan (the world steps it when read)
    assert w.pos[1, 0] > 0.6 and w.version > 0
    moved = w.sense(1)
    assert moved is not first and moved.points[0].tolist() == w.pos[1].tolist()
    noisy = _world(backend, sensing=SensingConfig(noise_sigma=1e-4))
    assert noisy.sense(1) is not noisy.sense(1)  # measurements differ every tick


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_cut_plan_is_the_start_of_the_full_one(backend):
    """A tick without a detector sample plans only to the horizon (0.08 here: two
    periods at v_max, the 0.05 threshold and a flow step), shorter than the 0.275 to go."""
    w = _world(backend, positions=NEAR)
    cut = w.sense(1, full=False)
    assert cut.partial and w.planner.horizon == pytest.approx(0.08)
    assert np.hypot(*(cut.end - cut.points[0])) >= w.planner.horizon
    assert w.plans.partial[1]
    full = w.planner.complete_plan(1)
    k = len(cut.points)
    assert np.array_equal(full[:k], cut.points) and len(full) > k
    assert np.hypot(*(full[-1] - [0.675, 0.5])) <= w.sc.navigation.goal_tolerance
    length = float(np.hypot(*np.diff(full, axis=0).T).sum())
    assert w.path_length[1] == pytest.approx(length, rel=1e-12) and length >= 0.275 - 1e-3
    # the plan cache now holds the completed plan: a full tick returns it as it is
    assert w.sense(1, full=True).points is full
    # a cached cut plan is never returned for a full tick
    w2 = _world(backend, positions=NEAR)
    cut2 = w2.sense(1, full=False)
    again = w2.sense(1, full=True)
    assert again is not cut2 and not again.partial


@pytest.mark.parametrize("backend", BACKENDS)
def test_reaching_a_near_waypoint_is_reported_once(backend):
    w = _world(backend)
    heard: list[tuple[int, str]] = []
    w.listeners.append(lambda i, kind: heard.append((i, kind)))
    w.set_waypoint(0, (0.2, 0.9))  # 0.4 away: not reached
    w.sense(0)
    w.set_waypoint(1, (0.62, 0.5))  # 0.02 away, within the detector's 0.05 threshold
    w.sense(1)
    assert heard == [(1, "waypoint_reached")]
    w.apply_fault(0, "total", True)  # the world changed: vehicle 1 replans ...
    w.sense(1)
    assert heard == [(1, "waypoint_reached")]  # ... and does not report it again
