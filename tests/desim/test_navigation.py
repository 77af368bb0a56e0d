"""desim.navigation: η (docs/reading.md 3.2), its gradient and the goal projection."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from desim.flow import flow_path
from desim.navigation import (
    NavigationConfig,
    descent_direction,
    eta,
    eta_gradient,
    project_goal,
)

CFG = NavigationConfig()
K, D = CFG.k, CFG.d
SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
NONE_C, NONE_R = np.empty((0, 2)), np.empty(0)
# A wall of two touching discs (they meet at (0.5, 0.5)): a concave crevice, a real trap.
WALL_C, WALL_R = np.array([[0.5, 0.44], [0.5, 0.56]]), np.array([0.06, 0.06])


# ------------------------------------------------------------------ η


def clearance(points: np.ndarray, c: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Clearance of every point to every disc, shape (s, o)."""
    return np.hypot(points[:, None, 0] - c[None, :, 0], points[:, None, 1] - c[None, :, 1]) - r


coord = st.floats(0.0, 1.0, allow_nan=False)
point = st.tuples(coord, coord).map(np.array)
obstacles = st.lists(
    st.tuples(coord, coord, st.floats(0.0, 0.2, allow_nan=False)), min_size=0, max_size=4
).map(lambda rows: (np.array([r[:2] for r in rows]).reshape(-1, 2), np.array([r[2] for r in rows])))


@settings(max_examples=200, deadline=None)
@given(q=point, goal=point, obs=obstacles, k=st.floats(0.5, 8.0))
def test_eta_is_in_unit_interval(q, goal, obs, k):
    value = eta(q, goal, obs[0], obs[1], k, D)
    assert 0.0 <= value <= 1.0 + 1e-12


def test_eta_zero_at_goal_one_at_and_inside_contact():
    c, r = np.array([[0.5, 0.5]]), np.array([0.1])
    goal = np.array([0.9, 0.2])
    assert eta(goal, goal, c, r, K, D) == 0.0
    contact = np.array([0.6, 0.5])  # clearance exactly 0
    assert eta(contact, goal, c, r, K, D) == pytest.approx(1.0, abs=1e-12)
    inside = np.array([[0.55, 0.5], [0.5, 0.5]])
    np.testing.assert_allclose(eta(inside, goal, c, r, K, D), 1.0, atol=1e-12)
    np.testing.assert_array_equal(eta_gradient(inside, goal, c, r, K, D), 0.0)


def test_eta_at_goal_on_an_obstacle_boundary_is_zero_not_nan():
    c, r = np.array([[0.5, 0.5]]), np.array([0.1])
    goal = np.array([0.6, 0.5])  # γ = 0 and β = 0 at once
    assert eta(goal, goal, c, r, K, D) == 0.0
    np.testing.assert_array_equal(eta_gradient(goal, goal, c, r, K, D), [0.0, 0.0])


def test_obstacles_beyond_range_do_not_change_eta():
    goal = np.array([0.2, 0.2])
    c, r = np.array([[0.5, 0.5]]), np.array([0.1])
    q = np.array([[0.5, 0.5 + 0.1 + D], [0.5 + 0.1 + D + 0.05, 0.5]])  # clearance d, > d
    np.testing.assert_allclose(eta(q, goal, c, r, K, D), eta(q, goal, NONE_C, NONE_R, K, D))


def test_beta_is_c1_at_range_d():
    """η and ∇η are continuous across r = d (β_j = 1 with zero slope there)."""
    goal = np.array([0.1, 0.1])
    c, r = np.array([[0.5, 0.5]]), np.array([0.1])
    jumps, grad_jumps = [], []
    for eps in (1e-3, 1e-4, 1e-5):
        inner = np.array([0.5 + 0.1 + D - eps, 0.5])
        outer = np.array([0.5 + 0.1 + D + eps, 0.5])
        jumps.append(abs(eta(inner, goal, c, r, K, D) - eta(outer, goal, c, r, K, D)))
        g_in, g_out = eta_gradient(inner, goal, c, r, K, D), eta_gradient(outer, goal, c, r, K, D)
        grad_jumps.append(float(np.hypot(*(g_in - g_out))))
    # both shrink linearly with eps: no jump in value or slope
    assert jumps[2] < 1e-4 and grad_jumps[2] < 1e-3
    assert jumps[0] / jumps[2] > 50 and grad_jumps[0] / grad_jumps[2] > 50


def _fd_gradient(q, goal, c, r, k, h=1e-6):
    ex, ey = np.array([h, 0.0]), np.array([0.0, h])
    return np.array(
        [
            (eta(q + ex, goal, c, r, k, D) - eta(q - ex, goal, c, r, k, D)) / (2 * h),
            (eta(q + ey, goal, c, r, k, D) - eta(q - ey, goal, c, r, k, D)) / (2 * h),
        ]
    )


@settings(max_examples=150, deadline=None)
@given(q=point, goal=point, obs=obstacles, k=st.floats(1.0, 6.0))
def test_gradient_matches_central_differences(q, goal, obs, k):
    c, r = obs
    if c.shape[0] and (clearance(q[None], c, r) < 1e-3).any():
        return  # inside / on an obstacle η is clamped; checked separately
    if np.hypot(*(q - goal)) < 1e-3:
        return  # γ^(1 - 1/k) is not smooth at the goal for k < 2
    analytic = eta_gradient(q, goal, c, r, k, D)
    numeric = _fd_gradient(q, goal, c, r, k)
    np.testing.assert_allclose(analytic, numeric, rtol=1e-4, atol=1e-5)


def test_gradient_vectorised_matches_pointwise_and_fd_without_obstacles():
    rng = np.random.default_rng(3)
    q = rng.uniform(0, 1, (50, 2))
    goal = np.array([0.3, 0.7])
    grads = eta_gradient(q, goal, NONE_C, NONE_R, K, D)
    assert grads.shape == (50, 2)
    for qi, gi in zip(q, grads, strict=True):
        np.testing.assert_allclose(gi, _fd_gradient(qi, goal, NONE_C, NONE_R, K), rtol=1e-5)


def test_descent_direction_is_unit_negative_gradient():
    rng = np.random.default_rng(4)
    c, r = np.array([[0.5, 0.5], [0.3, 0.6]]), np.array([0.08, 0.05])
    goal = np.array([0.8, 0.4])
    for q in rng.uniform(0.2, 0.8, (30, 2)):
        if (clearance(q[None], c, r) <= 0).any():
            continue
        g = eta_gradient(q, goal, c, r, K, D)
        u = descent_direction(q, goal, c, r, K, D)
        np.testing.assert_allclose(u, -g / np.hypot(*g), atol=1e-9)
    np.testing.assert_array_equal(descent_direction(goal, goal, c, r, K, D), [0.0, 0.0])
    inside = np.array([0.52, 0.5])  # η is clamped to 1 there: no direction
    np.testing.assert_array_equal(descent_direction(inside, goal, c, r, K, D), [0.0, 0.0])


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: eta([0.1, 0.2, 0.3], [0, 0], NONE_C, NONE_R, K, D), "q"),
        (lambda: eta([0.1, 0.2], [0, np.nan], NONE_C, NONE_R, K, D), "goal"),
        (lambda: eta([0.1, 0.2], [0, 0], [[0, 0]], [-1.0], K, D), "radii"),
        (lambda: eta([0.1, 0.2], [0, 0], [[0, 0, 0]], [1.0], K, D), "centres"),
        (lambda: eta_gradient([0.1, 0.2], [0, 0], NONE_C, NONE_R, 0.0, D), "k"),
        (lambda: descent_direction([0.1, 0.2], [0, 0], NONE_C, NONE_R, K, -1.0), "d"),
        (lambda: flow_path([0, 0], [1, 1], NONE_C, NONE_R, {"k": 2}), "config"),
        (lambda: flow_path([0, 0], [1, 1], NONE_C, NONE_R, CFG, [[0, 0], [1, 1]]), "region"),
    ],
)
def test_bad_inputs_raise_value_error_naming_the_argument(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="k"):
        NavigationConfig(k=0)
    with pytest.raises(ValueError, match="step"):
        NavigationConfig(step=-0.1)
    with pytest.raises(ValueError, match="extra"):
        NavigationConfig(kk=2)


# ------------------------------------------------------------------ project_goal


def test_project_goal():
    c, r = np.array([[0.5, 0.5], [0.9, 0.9]]), np.array([0.1, 0.05])
    np.testing.assert_allclose(project_goal([0.55, 0.5], c, r), [0.6, 0.5])
    np.testing.assert_allclose(project_goal([0.5, 0.47], c, r), [0.5, 0.4])
    np.testing.assert_array_equal(project_goal([0.2, 0.2], c, r), [0.2, 0.2])  # outside
    np.testing.assert_allclose(project_goal([0.5, 0.5], c, r), [0.6, 0.5])  # at a centre: +x
    np.testing.assert_array_equal(project_goal([0.2, 0.2], NONE_C, NONE_R), [0.2, 0.2])


# ------------------------------------------------------------- the rest distance


def test_rest_distance_fixed_is_the_tolerance_and_fleet_shrinks_as_one_over_n():
    from desim.navigation import SETTLE_KAPPA, NavigationConfig, rest_distance

    fixed = NavigationConfig(settle="fixed")
    fleet = NavigationConfig()
    assert fleet.settle == "fleet"  # the default
    assert rest_distance(fixed, 1.0, 200) == fixed.goal_tolerance
    # small fleets (the seed's three-vehicle figures) keep goal_tolerance
    assert rest_distance(fleet, 1.0, 3) == fleet.goal_tolerance
    assert rest_distance(fleet, 1.0, 100) == pytest.approx(SETTLE_KAPPA / 100)
    assert rest_distance(fleet, 4.0, 100) == pytest.approx(2 * SETTLE_KAPPA / 100)
    assert rest_distance(fleet, 1.0, 10**9) == pytest.approx(1e-6)  # the length floor


def _settled_run(n: int, settle: str):
    from desim.engine import build_world, run_seed_sequence
    from scenarios import load

    sc = load("random", [f"fleet.count={n}", f"navigation.settle={settle}",
                         "recording.interval=60.0"])  # fmt: skip
    w = build_world(sc, run_seed_sequence(sc.seed))
    start = w.pos.copy()
    w.env.run(until=sc.timing.duration)
    return start, float(w.tessellation().total_cost), bool(w.plans.active.any())


@pytest.mark.parametrize("n", [50, 100])
def test_fault_free_fleet_ends_within_half_a_percent_of_the_best_configuration(n):
    """The ``fleet`` rest distance lets Lloyd's slow modes settle (README, convergence):
    the run's final cost is within 0.5 % of the best configuration the solver reaches
    from the same start, and the fleet is at rest at the end (plans reused again)."""
    from analysis.optimum import lloyd

    start, cost, moving = _settled_run(n, "fleet")
    _, best, _, _ = lloyd(start, np.ones(n, bool), max_iter=20000, tol=1e-10)
    assert cost <= 1.005 * best, cost / best
    assert not moving
    if n == 100:  # the fixed rule freezes 2.3 % above it: the test tells the rules apart
        assert _settled_run(n, "fixed")[1] > 1.02 * best
