"""End-to-end engine behaviour: convergence, safety, tracking, Figure 1(a), determinism."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from desim import simulate
from desim.engine import build_world
from desim.geometry import cell_centroids
from desim.rng import run_seed_sequence
from scenarios import load


def _cvt_residual(points: np.ndarray, fixed: list[int] | None = None) -> float:
    c = cell_centroids(points)
    free = [i for i in range(len(points)) if i not in (fixed or [])]
    return float(np.max(np.hypot(*(c[free] - points[free]).T)))


def test_fault_free_fleet_converges_to_centroidal_voronoi() -> None:
    sc = load("random", ["fleet.count=6", "timing.duration=40"])
    res = simulate(sc, seed=3, baseline=False)
    assert _cvt_residual(res.final_positions) < 0.01
    cost = res.timeseries.groupby("t")["cost"].first().to_numpy()
    assert cost[-1] < cost[0]
    # Lloyd-type descent: the cost never rises by more than a navigation detour's worth.
    rises = np.diff(cost)
    assert rises.max() < 2e-3, rises.max()
    assert (rises > 1e-6).mean() < 0.1


def _step_through(sc, seed: int, check) -> None:
    world = build_world(sc, run_seed_sequence(seed), help_enabled=False)
    dt = sc.timing.motion_step
    t = 0.0
    while t < sc.timing.duration:
        t += dt
        world.env.run(until=t)
        check(world)


def test_no_collisions_no_exit_no_obstacle_entry() -> None:
    sc = load(
        "random",
        [
            "fleet.count=8",
            "timing.duration=20",
            "obstacles=[{center=[0.5, 0.5], radius=0.08}, {center=[0.25, 0.75], radius=0.05}]",
        ],
    )
    r = sc.fleet.radius
    worst = {"pair": np.inf, "obstacle": np.inf, "outside": -np.inf}

    def check(world) -> None:
        p = world.pos
        d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        worst["pair"] = min(worst["pair"], d.min())
        gap = np.hypot(*(p[:, None, :] - world.obst_c[None]).transpose(2, 0, 1)) - world.obst_r
        worst["obstacle"] = min(worst["obstacle"], gap.min())
        worst["outside"] = max(worst["outside"], float((p @ world.normals.T - world.offsets).max()))

    _step_through(sc, 11, check)
    assert worst["pair"] >= 2 * r, worst
    assert worst["obstacle"] >= r, worst
    assert worst["outside"] <= 1e-12, worst


def _distance_to_polyline(q: np.ndarray, path: np.ndarray) -> float:
    a, b = path[:-1], path[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    s = np.clip(np.einsum("ij,ij->i", q - a, ab) / L2, 0, 1)
    return float(np.min(np.hypot(*(a + s[:, None] * ab - q).T)))


def test_unicycle_tracks_its_path_within_stated_error() -> None:
    """Tracking error bound: 2 lookahead + one step at v_max (feedback linearization of the
    point ℓ ahead, vertex passed within 2ℓ), after the initial turn-in (2 s)."""
    sc = load(
        "random",
        ["fleet.count=4", "fleet.model='unicycle'", "timing.duration=25", "fleet.lookahead=0.02"],
    )
    bound = 2 * sc.fleet.lookahead + sc.fleet.max_speed * sc.timing.motion_step
    errs: list[float] = []

    def check(world) -> None:
        if world.env.now < 2.0:
            return
        for i in range(world.n):
            path = world.plans.paths[i]
            if world.plans.active[i] and len(path) >= 2:
                errs.append(_distance_to_polyline(world.pos[i], path))

    _step_through(sc, 5, check)
    assert errs and max(errs) <= bound + 0.01, (max(errs), bound)
    res = simulate(sc, seed=5, baseline=False)
    assert _cvt_residual(res.final_positions) < 0.03


def test_paper_fig1_stuck_centre_vehicle_ends_in_poor_configuration() -> None:
    """Figure 1(a): the centre vehicle cannot move and the fleet settles around it in a
    configuration clearly worse than the fault-free fleet reaches from the same start.

    Finding (see README): with uniform φ on the unit square the seed's exact Figure 1(a)
    picture is not a resting configuration: the two others deploy upward around the
    blocked vehicle; the coverage loss is the cost gap measured here.
    """
    sc = load("paper-fig1")
    res = simulate(sc, baseline=False)
    final = res.final_positions
    assert np.allclose(final[0], [0.5, 0.4])  # it never moved
    assert _cvt_residual(final, fixed=[0]) < 0.01  # the others settled: a local minimum
    healthy = simulate(load("paper-fig1", ["faults=[]"]), baseline=False)
    assert _cvt_residual(healthy.final_positions) < 0.01
    assert res.run["final_cost"] > 1.15 * healthy.run["final_cost"], (
        res.run["final_cost"],
        healthy.run["final_cost"],
    )


def test_same_seed_same_tables_different_seed_differs() -> None:
    sc = load("random", ["fleet.count=5", "timing.duration=10", "sensing.noise_sigma=0.002"])
    a = simulate(sc, seed=7, baseline=False)
    b = simulate(sc, seed=7, baseline=False)
    c = simulate(sc, seed=8, baseline=False)
    assert a.run["event_digest"] == b.run["event_digest"]
    pd.testing.assert_frame_equal(a.events, b.events)
    pd.testing.assert_frame_equal(a.timeseries, b.timeseries)
    assert a.run["event_digest"] != c.run["event_digest"]


def test_simulate_rejects_non_scenarios() -> None:
    with pytest.raises(TypeError, match="Scenario"):
        simulate({"fleet": {}})  # type: ignore[arg-type]
