"""Vehicle dynamics of desim.vehicles: plans, single integrator, unicycle, clamping.

Seed Section VI: a low-level controller follows the planner's piecewise-linear path.
The single integrator moves ``v_max * dt`` of arc length per step along the plan; the
unicycle drives the point ``ℓ`` ahead of its axle (feedback linearization) within
``|v| <= v_max``, ``|ω| <= ω_max``; clamping keeps vehicles in Q (docs/reading.md 3.2).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from desim.vehicles import (
    REST,
    Plans,
    advance_single_integrator,
    clamp_list,
    clamp_to_region,
    step_single_integrator,
    step_unicycle,
)

# unit square {q : normals @ q <= offsets}
NORMALS = np.array([[0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
OFFSETS = np.array([0.0, 1.0, 1.0, 0.0])
HALFPLANES = [(*n, o) for n, o in zip(NORMALS.tolist(), OFFSETS.tolist(), strict=True)]


def _plans(rng: np.random.Generator, n: int) -> tuple[np.ndarray, Plans]:
    pos = rng.uniform(0, 1, (n, 2))
    plans = Plans(n)
    for i in range(n):
        k = int(rng.integers(1, 6))  # polylines of 1-5 segments, some very short
        pts = np.vstack([pos[i], pos[i] + np.cumsum(rng.normal(0, 0.02, (k, 2)), axis=0)])
        plans.set(i, pts)
    return pos, plans


def _arc(path: np.ndarray) -> np.ndarray:
    """Cumulative arc length at each vertex of a polyline."""
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])


def _point_at(path: np.ndarray, s: float) -> np.ndarray:
    """The point at arc length s along a polyline (its end beyond its length)."""
    arc = _arc(path)
    if s >= arc[-1]:
        return path[-1]
    k = int(np.searchsorted(arc, s, side="right")) - 1
    t = (s - arc[k]) / (arc[k + 1] - arc[k])
    return path[k] + t * (path[k + 1] - path[k])


# ------------------------------------------------------------------------- Plans


def test_plans_set_starts_at_the_second_vertex_and_short_plans_are_at_rest():
    plans = Plans(4, rest=0.01)
    assert not plans.active.any()  # no plan yet: every vehicle at rest
    path = np.array([[0.0, 0.0], [0.3, 0.0], [0.3, 0.4]])
    plans.set(0, path)
    assert plans.active[0] and plans.index[0] == 1 and plans.target[0].tolist() == [0.3, 0.0]
    plans.set(1, path[:1])  # a single point: nowhere to go
    plans.set(2, np.array([[0.5, 0.5], [0.505, 0.495]]))  # one segment within `rest`
    plans.set(3, np.array([[0.5, 0.5], [0.52, 0.5]]))  # one segment beyond it
    assert plans.active.tolist() == [True, False, False, True]
    # replacing an active plan by a resting one stops the vehicle
    plans.set(0, np.zeros((0, 2)))
    assert not plans.active[0]
    assert Plans(1).rest == REST


def test_plans_advance_walks_the_vertices_then_stops():
    plans = Plans(1)
    path = np.array([[0.0, 0.0], [0.1, 0.0], [0.1, 0.1], [0.2, 0.1]])
    plans.set(0, path)
    seen = [plans.target[0].tolist()]
    assert not plans.at_last_vertex(0)
    while plans.advance(0):
        seen.append(plans.target[0].tolist())
    assert seen == path[1:].tolist()
    assert plans.at_last_vertex(0) and not plans.active[0]
    assert not plans.advance(0)  # stays exhausted


def test_plans_extend_completes_a_partial_plan_only_when_it_runs_out():
    full = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.3, 0.0]])
    calls: list[int] = []

    def extend(i: int) -> np.ndarray:
        calls.append(i)
        return full

    plans = Plans(1)
    plans.extend = extend
    plans.set(0, full[:2], partial=True)
    assert plans.partial[0] and calls == []
    # heading for the cut's last vertex, which is not the full plan's last: extended
    assert not plans.at_last_vertex(0)
    assert calls == [0] and plans.paths[0] is full and not plans.partial[0]
    assert plans.advance(0) and plans.target[0].tolist() == [0.2, 0.0]
    assert plans.advance(0) and not plans.advance(0)
    assert calls == [0]  # a full plan is never extended again


# -------------------------------------------------------------- single integrator


def test_single_integrator_hand_computed_steps_carry_the_budget_across_vertices():
    # plan (0,0) -> (0.05,0) -> (0.05,1); v_max dt = 0.1: the step reaches the corner
    # after 0.05 and goes on 0.05 up the second segment: (0.05, 0.05)
    pos = np.array([[0.0, 0.0]])
    plans = Plans(1)
    plans.set(0, np.array([[0.0, 0.0], [0.05, 0.0], [0.05, 1.0]]))
    assert step_single_integrator(pos, plans, np.ones(1, bool), 0.1, 1.0)
    assert pos[0].tolist() == [0.05, 0.05]
    assert plans.index[0] == 2
    # 0.3 more: (0.05, 0.35); then 9 steps of 0.1 can cover at most the 0.65 left
    step_single_integrator(pos, plans, np.ones(1, bool), 0.3, 1.0)
    assert pos[0] == pytest.approx([0.05, 0.35], abs=1e-15)
    for _ in range(9):
        step_single_integrator(pos, plans, np.ones(1, bool), 0.1, 1.0)
    assert pos[0].tolist() == [0.05, 1.0] and not plans.active[0]
    # at rest now: nothing moves and the step says so
    assert not step_single_integrator(pos, plans, np.ones(1, bool), 0.1, 1.0)


@pytest.mark.parametrize("n", [3, 30])  # scalar path (<= 12 vehicles) and arrays above
def test_single_integrator_moves_exactly_v_max_dt_of_arc_length_along_the_plan(n):
    """After k steps a vehicle is at arc length min(k v dt, L) along its plan."""
    rng = np.random.default_rng(n)
    pos, plans = _plans(rng, n)
    paths = [p.copy() for p in plans.paths]
    moving = np.ones(n, bool)
    v, dt = 0.1, 0.01
    for k in range(1, 80):
        step_single_integrator(pos, plans, moving, v, dt)
        for i in range(n):
            want = _point_at(paths[i], k * v * dt)
            assert pos[i] == pytest.approx(want, abs=1e-12), (k, i)
    for i in range(n):  # everyone arrived: at the final vertex exactly, at rest
        if _arc(paths[i])[-1] < 79 * v * dt:
            assert pos[i].tolist() == paths[i][-1].tolist()
            assert not plans.active[i]


def test_single_integrator_array_path_equals_the_scalar_path():
    """13 vehicles stepped together (numpy) move as each stepped alone (Python floats)."""
    rng = np.random.default_rng(13)
    pos_all, plans_all = _plans(rng, 13)
    pos_one, plans_one = pos_all.copy(), Plans(13)
    for i in range(13):
        plans_one.set(i, plans_all.paths[i])
    for _ in range(40):
        step_single_integrator(pos_all, plans_all, np.ones(13, bool), 0.1, 0.01)
        for i in range(13):
            alone = np.zeros(13, bool)
            alone[i] = True
            step_single_integrator(pos_one, plans_one, alone, 0.1, 0.01)
        assert np.allclose(pos_all, pos_one, rtol=0, atol=1e-15)
        assert np.array_equal(plans_all.index, plans_one.index)


def test_vehicles_that_may_not_move_do_not() -> None:
    pos, plans = _plans(np.random.default_rng(0), 3)
    before = pos.copy()
    assert not advance_single_integrator(pos, plans, np.zeros(3, bool), 0.1, 0.01, 10)
    assert np.array_equal(pos, before)


def test_advance_with_no_steps_or_only_some_vehicles_moving():
    pos, plans = _plans(np.random.default_rng(1), 5)
    before = pos.copy()
    moving = np.ones(5, bool)
    assert not advance_single_integrator(pos, plans, moving, 0.1, 0.01, 0)
    assert np.array_equal(pos, before)
    moving[[1, 3]] = False
    assert advance_single_integrator(pos, plans, moving, 0.1, 0.01, 5)
    assert np.array_equal(pos[[1, 3]], before[[1, 3]])
    assert np.all(np.hypot(*(pos - before).T)[[0, 2, 4]] > 0)


# ----------------------------------------------------------------------- unicycle


def test_unicycle_aligned_with_a_straight_plan_drives_straight_at_full_speed():
    # heading 0 on the plan (0,0) -> (1,0): q = p + ℓ(1, 0), u = (v_max, 0), so
    # v = v_max, ω = 0: one step is (v_max dt, 0), the heading unchanged
    pos, heading = np.array([[0.0, 0.0]]), np.array([0.0])
    plans = Plans(1)
    plans.set(0, np.array([[0.0, 0.0], [1.0, 0.0]]))
    assert step_unicycle(pos, heading, plans, np.ones(1, bool), 0.1, 3.0, 0.02, 0.01)
    assert pos[0].tolist() == [0.1 * 0.01, 0.0] and heading[0] == 0.0


def test_unicycle_facing_across_the_plan_turns_at_the_rate_limit():
    # heading π/2, plan (0,0) -> (1,0), ℓ = 0.02: q = (0, ℓ), err = (1, -ℓ), so
    # u = v_max (1, -ℓ) / sqrt(1 + ℓ²); v = sin θ u_y = -v_max ℓ / sqrt(1 + ℓ²) and
    # ω = -cos(0) u_x / ℓ ≈ -5 rad/s, clipped to -ω_max = -3: the heading drops by
    # 3 dt first, then the body moves by v dt along the new heading (slightly backward)
    v_max, w_max, ell, dt = 0.1, 3.0, 0.02, 0.01
    pos, heading = np.array([[0.0, 0.0]]), np.array([math.pi / 2])
    plans = Plans(1)
    plans.set(0, np.array([[0.0, 0.0], [1.0, 0.0]]))
    step_unicycle(pos, heading, plans, np.ones(1, bool), v_max, w_max, ell, dt)
    h = math.pi / 2 - w_max * dt
    assert heading[0] == pytest.approx(h, abs=1e-15)
    v = -v_max * ell / math.sqrt(1 + ell**2)
    assert pos[0] == pytest.approx([v * math.cos(h) * dt, v * math.sin(h) * dt], abs=1e-15)


def test_unicycle_respects_its_limits_and_rests_within_lookahead_of_the_goal():
    rng = np.random.default_rng(7)
    n, v_max, w_max, ell, dt = 6, 0.1, 3.0, 0.02, 0.01
    pos = rng.uniform(0.2, 0.8, (n, 2))
    heading = rng.uniform(-np.pi, np.pi, n)
    plans = Plans(n)
    goals = []
    for i in range(n):
        pts = np.vstack([pos[i], pos[i] + np.cumsum(rng.normal(0, 0.05, (3, 2)), axis=0)])
        plans.set(i, pts)
        goals.append(pts[-1])
    moving = np.ones(n, bool)
    moving[0] = False  # one vehicle may not move at all
    start0 = pos[0].copy()
    for _ in range(1500):
        before, h_before = pos.copy(), heading.copy()
        step_unicycle(pos, heading, plans, moving, v_max, w_max, ell, dt)
        assert np.all(np.hypot(*(pos - before).T) <= v_max * dt * (1 + 1e-12))
        assert np.all(np.abs(heading - h_before) <= w_max * dt * (1 + 1e-12))
    assert pos[0].tolist() == start0.tolist()
    for i in range(1, n):
        assert np.hypot(*(pos[i] - goals[i])) <= ell + 1e-6, i


@pytest.mark.parametrize("model", ["single_integrator", "unicycle"])
def test_a_partial_plan_is_completed_exactly_where_it_would_run_out(model: str) -> None:
    """Plans level: following a cut plan with ``extend`` is following the full plan, bit
    for bit, for both models (the unicycle passes the cut's last vertex, which is an
    intermediate one of the full plan, instead of tracking it as final)."""
    full = np.cumsum(np.vstack([[0.2, 0.2], np.tile([[0.03, 0.01], [0.01, 0.03]], (4, 1))]), 0)
    full.flags.writeable = False
    runs = []
    for cut in (None, 3):
        plans = Plans(1)
        if cut is None:
            plans.set(0, full)
        else:
            plans.set(0, full[:cut], partial=True)
            plans.extend = lambda i: full
        pos, heading = full[:1].copy(), np.array([0.3])
        moving = np.ones(1, bool)
        for _ in range(300):
            if model == "unicycle":
                step_unicycle(pos, heading, plans, moving, 0.1, 2.0, 0.01, 0.01)
            else:
                advance_single_integrator(pos, plans, moving, 0.1, 0.01, 1)
        runs.append((pos.copy(), heading.copy(), int(plans.index[0]), plans.paths[0]))
    (pa, ha, ia, _), (pb, hb, ib, fb) = runs
    assert np.array_equal(pa, pb) and np.array_equal(ha, hb) and ia == ib
    assert fb is full and ia >= 3  # it did get past the cut, on the full plan


# ----------------------------------------------------------------------- clamping


def test_clamp_to_region_projects_onto_the_violated_edges():
    pos = np.array([[0.5, 0.5], [1.2, 0.5], [0.3, -0.1], [1.3, 1.4], [1.0, 1.0]])
    inside = pos[[0, 4]].copy()
    clamp_to_region(pos, NORMALS, OFFSETS)
    # inside (and on the boundary): untouched; past one edge: its foot on that edge;
    # past a corner: the corner
    assert pos[[0, 4]].tolist() == inside.tolist()
    assert pos[1].tolist() == [1.0, 0.5]
    assert pos[2].tolist() == [0.3, 0.0]
    assert pos[3].tolist() == [1.0, 1.0]


def _halfplanes(region: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
    edges = np.roll(region, -1, axis=0) - region
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    offsets = np.einsum("ij,ij->i", normals, region)
    return normals, offsets, [(*n, o) for n, o in zip(normals.tolist(), offsets.tolist(),
                                                      strict=True)]  # fmt: skip


def test_clamp_list_equals_clamp_to_region_and_both_land_in_a_rectangle():
    """The list flavour makes the same passes: the same points.  At right-angled corners
    one projection per violated edge reaches the corner, so every point lands in Q (an
    axis-aligned square and a rectangle rotated by 30 degrees)."""
    rng = np.random.default_rng(17)
    c, s = math.cos(math.pi / 6), math.sin(math.pi / 6)
    rotated = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 0.5], [0.0, 0.5]]) @ [[c, s], [-s, c]]
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    for region in (square, rotated):
        normals, offsets, halfplanes = _halfplanes(region)
        lo, hi = region.min(axis=0) - 0.5, region.max(axis=0) + 0.5
        pts = rng.uniform(lo, hi, (300, 2))
        arr, lst = pts.copy(), pts.tolist()
        clamp_to_region(arr, normals, offsets)
        clamp_list(lst, halfplanes)
        assert np.allclose(arr, lst, rtol=0, atol=1e-15)
        assert np.all(arr @ normals.T - offsets <= 1e-12)
        was_inside = np.all(pts @ normals.T - offsets <= 0, axis=1)
        assert was_inside.any() and (~was_inside).any()
        assert np.array_equal(arr[was_inside], pts[was_inside])  # inside: untouched
    one = [[1.5, 0.25]]
    clamp_list(one, HALFPLANES)
    assert one == [[1.0, 0.25]]


def test_clamping_lands_in_the_region_at_an_acute_corner():
    region = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.5]])
    normals, offsets, halfplanes = _halfplanes(region)
    arr = np.array([[-0.01, 0.0]])
    lst = arr.tolist()
    clamp_to_region(arr, normals, offsets)
    clamp_list(lst, halfplanes)
    assert np.all(arr @ normals.T - offsets <= 1e-12)
    assert np.all(np.array(lst) @ normals.T - offsets <= 1e-12)
    # ... and at its nearest point, the corner (0, 0): docs/reading.md 3.2.
    assert np.allclose(arr, [[0.0, 0.0]], atol=1e-12) and np.allclose(lst, [[0.0, 0.0]], atol=1e-12)


def test_nearest_in_region_is_the_nearest_point_of_random_convex_polygons():
    """Against shapely's nearest point, on random hulls (acute corners included)."""
    from scipy.spatial import ConvexHull
    from shapely.geometry import Point, Polygon
    from shapely.ops import nearest_points

    from desim.vehicles import nearest_in_region

    rng = np.random.default_rng(5)
    for _ in range(40):
        raw = rng.random((6, 2))
        region = raw[ConvexHull(raw).vertices]  # counter-clockwise
        _, _, halfplanes = _halfplanes(region)
        poly = Polygon(region)
        for p in rng.uniform(-0.5, 1.5, (10, 2)):
            got = nearest_in_region(float(p[0]), float(p[1]), halfplanes)
            want = nearest_points(poly, Point(p))[0]
            assert math.dist(got, (want.x, want.y)) < 1e-9
            assert all(nx * got[0] + ny * got[1] - off <= 1e-12 for nx, ny, off in halfplanes)
