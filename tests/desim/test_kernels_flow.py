"""The compiled flow path (desim.kernels.flow) equals the Python flow it replaced.

The reference is ``tests/desim/flow_reference.py``: ``flow_core`` with its Python field,
projection, first entry and obstacle filters as they were.  Thousands of random paths
(few and many obstacles, with and without a region, with a horizon) and degenerate ones
(a start on an obstacle's boundary or inside it, a goal inside an obstacle, a vehicle on
an edge or a vertex of Q, outside Q, a zero-length path, coincident obstacles) must
give the same polyline at 1e-12, the same flags and the same number of steps.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from desim.flow import flow_core, region_edges
from desim.kernels.flow import field
from desim.navigation import NavigationConfig
from tests.desim import flow_reference as ref

SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
CORRIDOR = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 1.0], [0.0, 1.0]])
HEXAGON = np.array([[math.cos(a), math.sin(a)] for a in np.arange(6) * math.pi / 3]) * 0.5 + 0.5
CONFIGS = [
    NavigationConfig(),
    NavigationConfig(k=4.0, d=0.1, step=0.02),
    NavigationConfig(k=1.0, d=0.3, step=0.005, max_steps=300),
    NavigationConfig(k=7.5, d=0.05, goal_tolerance=1e-2, max_steps=40),
]


def same(region, s, g, c, r, cfg, horizon=math.inf) -> None:
    """Kernel and reference agree on one path (1e-12 on every vertex and the length)."""
    c = np.asarray(c, float).reshape(-1, 2)
    r = np.asarray(r, float)
    poly_ref = ref.edges_ref(ref_polygon(region)) if region is not None else None
    poly = region_edges(region) if region is not None else None
    want = ref.flow_core_ref(*s, *g, c, r, cfg, poly_ref, horizon=horizon)
    got = flow_core(*s, *g, c, r, cfg, poly, horizon=horizon)
    assert got.points.shape == want.points.shape
    np.testing.assert_allclose(got.points, want.points, rtol=0, atol=1e-12)
    assert got.length == pytest.approx(want.length, rel=1e-12, abs=1e-12)
    assert (got.converged, got.stalled, got.partial, got.steps) == (
        want.converged, want.stalled, want.partial, want.steps)  # fmt: skip
    if want.goal is None:
        assert got.goal is None
    else:
        np.testing.assert_allclose(got.goal, want.goal, rtol=0, atol=1e-12)


def ref_polygon(region) -> list[tuple[float, float]]:
    from desim.navigation import convex_polygon

    return convex_polygon(region)


@pytest.mark.parametrize("seed", range(4))
def test_random_paths_few_obstacles(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cfg = CONFIGS[seed]
    for _ in range(500):
        o = int(rng.integers(0, 9))
        region = [SQUARE, HEXAGON, None][int(rng.integers(0, 3))]
        c = rng.uniform(-0.1, 1.1, (o, 2))
        r = rng.uniform(0.0, 0.15, o)
        s, g = rng.uniform(-0.1, 1.1, (2, 2))
        horizon = [math.inf, 0.05, 0.3][int(rng.integers(0, 3))]
        same(region, s, g, c, r, cfg, horizon)


@pytest.mark.parametrize("seed", range(2))
def test_random_paths_many_obstacles(seed: int) -> None:
    """Above MANY_OBSTACLES the reference prunes with numpy (_reachable, _Local)."""
    rng = np.random.default_rng(100 + seed)
    for _ in range(200):
        o = int(rng.integers(9, 80))
        c = rng.uniform(0.0, 3.0, (o, 2)) * [1.0, 1.0 / 3.0]
        r = np.full(o, 0.04)
        s, g = rng.uniform(0.0, 1.0, (2, 2)) * [3.0, 1.0]
        same(CORRIDOR, s, g, c, r, CONFIGS[0], [math.inf, 0.1][int(rng.integers(0, 2))])


def test_fleet_like_paths() -> None:
    """Vehicles among peers (radius 2r) heading for a nearby centroid: the engine's case."""
    rng = np.random.default_rng(5)
    for _ in range(800):
        n = int(rng.integers(2, 25))
        P = rng.uniform(0.0, 1.0, (n, 2))
        s = P[0]
        g = s + rng.normal(0.0, 0.1, 2)
        same(SQUARE, s, g, P[1:], np.full(n - 1, 0.04), CONFIGS[0], [math.inf, 0.02][_ % 2])


def test_degenerate_paths() -> None:
    c1, r1 = [[0.5, 0.5]], [0.1]
    cases = [
        ([0.6, 0.5], [0.9, 0.9], c1, r1),  # start on an obstacle's boundary
        ([0.5 + 0.1 * math.cos(1.0), 0.5 + 0.1 * math.sin(1.0)], [0.1, 0.1], c1, r1),
        ([0.55, 0.5], [0.9, 0.5], c1, r1),  # start inside an obstacle
        ([0.5, 0.5], [0.9, 0.5], c1, r1),  # start at an obstacle's centre
        ([0.5, 0.5], [0.5, 0.5], c1, r1),  # ... with the goal there too
        ([0.1, 0.1], [0.52, 0.5], c1, r1),  # goal inside an obstacle
        ([0.1, 0.1], [0.5, 0.5], c1, r1),  # goal at its centre
        ([0.0, 0.3], [0.9, 0.6], c1, r1),  # start on an edge of Q
        ([1.0, 1.0], [0.2, 0.3], c1, r1),  # start on a vertex of Q
        ([0.5, 0.0], [0.5, 1.0], c1, r1),  # on an edge, an obstacle between
        ([-0.3, 0.5], [1.4, 0.5], c1, r1),  # start and goal outside Q
        ([0.3, 0.3], [0.3, 0.3], c1, r1),  # zero-length path
        ([0.3, 0.3], [0.3, 0.3], [], []),  # zero-length path, no obstacles
        ([0.2, 0.2], [0.8, 0.8], [], []),  # straight jump
        ([0.2, 0.5], [0.8, 0.5], [[0.5, 0.5], [0.5, 0.5]], [0.1, 0.1]),  # coincident
        ([0.5, 0.5], [0.9, 0.5], [[0.5, 0.5], [0.52, 0.5]], [0.1, 0.1]),  # overlapping
        # enclosed: the escape fails
        ([0.5, 0.5], [0.9, 0.5], [[0.45, 0.5], [0.55, 0.5], [0.5, 0.45], [0.5, 0.55]], [0.2] * 4),
        ([0.2, 0.47], [0.8, 0.5], [[0.5, y] for y in np.linspace(0.3, 0.7, 9)], [0.03] * 9),
        ([0.5, 0.39], [0.5, 0.9], c1, [0.11]),  # start on the boundary, goal behind
        ([0.5, 0.5 - 0.1 - 0.15], [0.5, 0.9], c1, r1),  # start on the zone's edge
        ([0.0, 0.0], [1.0, 1.0], [[0.5, 0.5]], [0.0]),  # a point obstacle on the way
    ]
    for region in (SQUARE, None):
        for cfg in CONFIGS:
            for s, g, c, r in cases:
                for horizon in (math.inf, 0.01, 0.2):
                    same(region, s, g, c, r, cfg, horizon)


def test_field_matches_the_python_field() -> None:
    rng = np.random.default_rng(9)
    for _ in range(2000):
        o = int(rng.integers(0, 6))
        c = rng.uniform(0, 1, (o, 2))
        rho = rng.uniform(0, 0.2, o)
        q, g = rng.uniform(0, 1, (2, 2))
        k, d = float(rng.uniform(1, 8)), float(rng.uniform(0.02, 0.3))
        lam = (1.0 + d**4) / d**4
        want = ref.field_at(*q, *g, ref.obstacle_tuples(c, rho, d), 1.0 / k, d, d * d, lam)
        got = field(*q, *g, c[:, 0].copy(), c[:, 1].copy(), rho, (rho + d) ** 2, o, 1.0 / k,
                    d * d, lam)  # fmt: skip
        assert got[2:5] == want[2:5]
        np.testing.assert_allclose(got[:2], want[:2], rtol=1e-12, atol=1e-300)
        assert got[5] == pytest.approx(want[5], rel=1e-12) or got[5] == want[5]
