"""desim.flow: the -∇η flow path and its length S_i (seed Section V.B, docs/reading.md 3.2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import desim.flow as flow_mod
from desim.flow import FlowPath, flow_path
from desim.navigation import (
    NavigationConfig,
    eta,
    eta_gradient,
)

from .test_navigation import CFG, NONE_C, NONE_R, SQUARE, WALL_C, WALL_R, D, K, clearance


def fine(config: NavigationConfig, step: float) -> NavigationConfig:
    return config.model_copy(update={"step": step, "max_steps": 10**6})


def segment_clearance(points: np.ndarray, c: np.ndarray, r: np.ndarray) -> float:
    """Smallest clearance of the polyline's segments (not just vertices) to the discs."""
    a, b = points[:-1], points[1:]
    best = math.inf
    for cj, rj in zip(c, r, strict=True):
        ab = b - a
        n2 = np.einsum("ij,ij->i", ab, ab)
        t = np.clip(np.einsum("ij,ij->i", cj - a, ab) / np.where(n2 > 0, n2, 1.0), 0.0, 1.0)
        p = a + t[:, None] * ab
        best = min(best, float(np.min(np.hypot(*(p - cj).T)) - rj))
    return best


coord = st.floats(0.0, 1.0, allow_nan=False)
point = st.tuples(coord, coord).map(np.array)
obstacles = st.lists(
    st.tuples(coord, coord, st.floats(0.0, 0.2, allow_nan=False)), min_size=0, max_size=4
).map(lambda rows: (np.array([r[:2] for r in rows]).reshape(-1, 2), np.array([r[2] for r in rows])))


# ------------------------------------------------------------------ flow_path


def test_straight_line_without_obstacles_is_exact_and_one_jump():
    path = flow_path([0.1, 0.1], [0.8, 0.3], NONE_C, NONE_R, CFG)
    assert isinstance(path, FlowPath)
    assert path.length == pytest.approx(math.hypot(0.7, 0.2), rel=1e-15)
    assert path.points.shape == (2, 2) and path.steps == 0
    assert path.converged and not path.stalled
    np.testing.assert_array_equal(path.end, [0.8, 0.3])
    with pytest.raises(ValueError):
        path.points[0, 0] = 1.0  # read-only


def test_start_at_the_goal_is_a_converged_empty_path():
    path = flow_path([0.4, 0.4], [0.4, 0.4], [[0.5, 0.5]], [0.05], CFG)
    assert path.converged and not path.stalled and path.length == 0.0
    assert path.points.shape == (1, 2)


def test_obstacles_out_of_range_of_the_segment_do_not_bend_it():
    c, r = np.array([[0.5, 0.5 + 0.1 + D + 1e-3], [0.9, 0.9]]), np.array([0.1, 0.05])
    path = flow_path([0.1, 0.5], [0.8, 0.5], c, r, CFG)
    assert path.length == pytest.approx(0.7, rel=1e-14) and path.steps == 0


def test_path_goes_around_an_obstacle_without_entering_it_and_reaches_the_goal():
    c, r = np.array([[0.5, 0.55]]), np.array([0.1])
    path = flow_path([0.2, 0.5], [0.8, 0.5], c, r, CFG)
    assert path.converged and not path.stalled
    assert path.length > 0.6 + 1e-3  # it did bend
    assert segment_clearance(path.points, c, r) > 0.0
    np.testing.assert_array_equal(path.points[0], [0.2, 0.5])
    np.testing.assert_array_equal(path.end, [0.8, 0.5])
    assert path.length == pytest.approx(np.sum(np.hypot(*np.diff(path.points, axis=0).T)))


# (start, goal, centres, radii): converged paths for the accuracy study
ACCURACY_CASES = [
    ([0.2, 0.5], [0.8, 0.5], [[0.5, 0.45], [0.62, 0.35]], [0.1, 0.05]),
    ([0.2, 0.5], [0.8, 0.5], [[0.5, 0.55]], [0.1]),
    ([0.15, 0.2], [0.85, 0.75], [[0.4, 0.4], [0.65, 0.6]], [0.07, 0.07]),
    ([0.9, 0.5], [0.6, 0.5], [[0.5, 0.5]], [0.1]),  # goal on the obstacle boundary
    # a short path hugging an obstacle: the worst relative error seen in the benchmark
    ([0.2797, 0.3178], [0.3012, 0.2845], [[0.1852, 0.2461], [0.4769, 0.4787]], [0.1, 0.1]),
]


@pytest.mark.parametrize(("start", "goal", "c", "r"), ACCURACY_CASES)
def test_length_matches_a_fine_step_reference(start, goal, c, r):
    """Stated accuracy (module docstring): |error| <= 40 h², O(h²) convergence."""
    c, r = np.array(c), np.array(r)
    ref = flow_path(start, goal, c, r, fine(CFG, 2e-5), SQUARE)
    assert ref.converged
    errors = []
    for step in (0.01, 0.0025):
        path = flow_path(start, goal, c, r, fine(CFG, step), SQUARE)
        assert path.converged
        errors.append(abs(path.length - ref.length))
        assert errors[-1] <= 40 * step**2
    # 4x smaller step: an O(h²) method gains ~16x; demand a clear 4x (or be at roundoff)
    assert errors[1] < max(errors[0] / 4, 1e-7)


def test_trap_between_touching_obstacles_is_reported_as_stalled_at_a_local_minimum():
    goal = np.array([0.8, 0.5])
    path = flow_path([0.2, 0.47], goal, WALL_C, WALL_R, CFG)
    assert path.stalled and not path.converged
    assert np.hypot(*(path.end - goal)) > 0.3
    assert (clearance(path.points, WALL_C, WALL_R) > 0).all()
    # the end is a real local minimum of η: η rises on a small ring around it
    ang = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    ring = path.end + 1e-3 * np.c_[np.cos(ang), np.sin(ang)]
    assert (eta(ring, goal, WALL_C, WALL_R, K, D) > eta(path.end, goal, WALL_C, WALL_R, K, D)).all()
    # a larger k removes this trap (Koditschek-Rimon: k large enough)
    assert flow_path([0.2, 0.47], goal, WALL_C, WALL_R, NavigationConfig(k=8.0)).converged


def test_goal_exactly_behind_an_obstacle_stalls_at_the_saddle():
    c, r = np.array([[0.5, 0.5]]), np.array([0.1])
    path = flow_path([0.2, 0.5], [0.8, 0.5], c, r, CFG)
    assert path.stalled and not path.converged
    assert path.end[1] == 0.5 and 0.25 < path.end[0] < 0.4  # on the axis, in front
    g = eta_gradient(path.end, [0.8, 0.5], c, r, K, D)
    assert abs(g[0]) < 1e-2 * abs(eta_gradient([0.2, 0.5], [0.8, 0.5], c, r, K, D)[0])


def test_path_stays_in_the_region():
    # The obstacle sits near the bottom edge, so the cheap way round goes below y = 0.
    c, r = np.array([[0.5, 0.12]]), np.array([0.1])
    start, goal = [0.2, 0.05], [0.8, 0.05]
    free = flow_path(start, goal, c, r, CFG)
    assert free.points[:, 1].min() < -1e-3  # without a region the flow leaves Q
    boxed = flow_path(start, goal, c, r, CFG, SQUARE)
    assert boxed.points[:, 1].min() >= 0.0 and boxed.points[:, 0].min() >= 0.0
    assert (boxed.points <= 1.0).all()
    assert segment_clearance(boxed.points, c, r) > -1e-12 or boxed.stalled


def test_region_accepts_clockwise_vertices_and_projects_start_and_goal():
    path = flow_path([-0.2, 0.5], [1.3, 0.5], NONE_C, NONE_R, CFG, SQUARE[::-1])
    np.testing.assert_array_equal(path.points[0], [-0.2, 0.5])  # the start as given
    np.testing.assert_array_equal(path.points[1], [0.0, 0.5])  # then onto Q
    np.testing.assert_array_equal(path.end, [1.0, 0.5])  # goal projected onto Q
    assert path.converged and path.length == pytest.approx(1.2)


def test_start_in_collision_steps_out_without_nan():
    c, r = np.array([[0.5, 0.5]]), np.array([0.1])
    for start in ([0.55, 0.52], [0.5, 0.5]):  # inside, and exactly at the centre
        path = flow_path(start, [0.9, 0.5], c, r, CFG)
        assert np.isfinite(path.points).all() and math.isfinite(path.length)
        np.testing.assert_array_equal(path.points[0], start)
        out = path.points[1]
        assert clearance(out[None], c, r)[0, 0] == pytest.approx(0.5 * min(CFG.step, D))
        assert (clearance(path.points[1:], c, r) > 0).all()
        assert path.converged


def test_start_trapped_inside_overlapping_discs_ends_stalled():
    c = np.array([[0.5, 0.5], [0.5 + 0.01, 0.5], [0.5 - 0.01, 0.5], [0.5, 0.51], [0.5, 0.49]])
    r = np.full(5, 0.2)
    path = flow_path([0.5, 0.5], [0.95, 0.95], c, r, CFG)
    assert np.isfinite(path.points).all()
    assert path.stalled or path.converged


def test_max_steps_bounds_the_work():
    c, r = np.array([[0.5, 0.55]]), np.array([0.1])
    path = flow_path([0.2, 0.5], [0.8, 0.5], c, r, CFG.model_copy(update={"max_steps": 5}))
    assert path.steps == 5 and not path.converged and not path.stalled


def test_length_to_goal_adds_the_remainder_of_a_stalled_path():
    goal = np.array([0.8, 0.5])
    trapped = flow_path([0.2, 0.47], goal, WALL_C, WALL_R, CFG)
    assert trapped.length_to_goal == pytest.approx(trapped.length + np.hypot(*(trapped.end - goal)))
    ok = flow_path([0.2, 0.3], goal, NONE_C, NONE_R, CFG)
    assert ok.length_to_goal == ok.length


def test_numpy_prefilter_for_many_obstacles_is_exact(monkeypatch):
    rng = np.random.default_rng(7)
    c = rng.uniform(0, 1, (60, 2))
    r = np.full(60, 0.012)
    for _ in range(5):
        s, g = rng.uniform(0.05, 0.95, (2, 2))
        if (clearance(np.array([s, g]), c, r) <= 0).any():
            continue
        fast = flow_path(s, g, c, r, CFG, SQUARE)
        monkeypatch.setattr(flow_mod, "MANY_OBSTACLES", 10**9)  # every obstacle, pure Python
        slow = flow_path(s, g, c, r, CFG, SQUARE)
        monkeypatch.undo()
        np.testing.assert_array_equal(fast.points, slow.points)
        assert (fast.converged, fast.stalled) == (slow.converged, slow.stalled)


@settings(max_examples=60, deadline=None)
@given(
    start=point,
    goal=point,
    obs=obstacles,
    k=st.floats(1.0, 6.0),
)
def test_flow_path_invariants(start, goal, obs, k):
    c, r = obs
    config = NavigationConfig(k=k)
    path = flow_path(start, goal, c, r, config, SQUARE)
    pts = path.points
    assert np.isfinite(pts).all() and pts.shape[1] == 2
    np.testing.assert_array_equal(pts[0], start)
    assert ((pts >= -1e-12) & (pts <= 1 + 1e-12)).all()
    assert path.length >= np.hypot(*(path.end - pts[0])) - 1e-12
    assert not (path.converged and path.stalled)
    if path.converged:
        assert np.hypot(*(path.end - goal)) <= config.goal_tolerance
    if c.shape[0] and (clearance(pts[:1], c, r) > 0).all():
        # a collision-free start never gets into collision, and η never increases
        assert (clearance(pts, c, r) > -1e-12).all()
        values = eta(pts, path.goal, c, r, k, D)
        assert (np.diff(values) <= 1e-9).all()


def test_short_jump_is_bit_identical_to_the_integrator(monkeypatch):
    """flow_core's straight jump for a goal within one step and goal_tolerance of a
    clear start (desim.flow._short_jump) returns exactly what the escape and the
    integrator return, near obstacles, near contact and on the boundary."""
    import desim.flow as flow
    from desim.navigation import NavigationConfig, obstacle_tuples

    cfg = NavigationConfig()
    poly = flow.region_edges(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]))
    rng = np.random.default_rng(7)
    taken = 0
    for trial in range(600):
        m = int(rng.integers(0, 14))
        s = rng.uniform(-0.01, 1.01, 2) if trial % 5 == 0 else rng.uniform(0.0, 1.0, 2)
        g = s + rng.normal(0.0, 6e-4, 2)
        c = s + rng.normal(0.0, 0.06, (m, 2))
        rho = rng.uniform(0.01, 0.06, m)
        if trial % 7 == 0 and m:  # touching the first obstacle, up to rounding
            rho[0] = float(np.hypot(*(s - c[0])))
        tuples = obstacle_tuples(c, rho, cfg.d) if m <= 8 and trial % 2 else None
        args = (*s.tolist(), *g.tolist(), c, rho, cfg, poly, tuples)
        fast = flow.flow_core(*args)
        taken += flow._short_jump(*args) is not None
        with monkeypatch.context() as mp:
            mp.setattr(flow, "_short_jump", lambda *a: None)
            slow = flow.flow_core(*args)
        assert fast.points.tobytes() == slow.points.tobytes(), trial
        assert (fast.length, fast.converged, fast.stalled, fast.steps) == (
            slow.length, slow.converged, slow.stalled, slow.steps), trial  # fmt: skip
        assert fast.goal.tobytes() == slow.goal.tobytes()
    assert 100 < taken < 600  # both branches exercised
