"""Bounded Voronoi cells, neighbours, moments and cost (seed Section II, docs/reading.md 3.1).

References are independent of the implementation: shapely for areas, unions and
containment; brute-force nearest-generator assignment on grids for cells, J and
centroids; power diagrams for the optimality of the Voronoi partition.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, assume, given, note, settings
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context
from scipy.spatial import ConvexHull
from shapely.geometry import Point, Polygon

from desim import geometry as G
from desim import polygon as pg
from desim import region as R
from desim.density import GaussianMixture, Uniform

FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def grid(region: np.ndarray, m: int) -> tuple[np.ndarray, float]:
    """Midpoints of an m x m grid over the region's bounding box, kept if inside; cell area."""
    lo, hi = region.min(0), region.max(0)
    h = (hi - lo) / m
    xs = lo[0] + h[0] * (np.arange(m) + 0.5)
    ys = lo[1] + h[1] * (np.arange(m) + 0.5)
    q = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    inside = shapely.contains_xy(Polygon(region), q[:, 0], q[:, 1])
    return q[inside], float(h[0] * h[1])


def sym_diff(a, b) -> float:
    """Area of the symmetric difference, on a 1e-12 grid (GEOS overlay robustness)."""
    b = b if isinstance(b, shapely.Geometry) else Polygon(b)
    return float(shapely.area(shapely.symmetric_difference(a, b, grid_size=1e-12)))


def nearest(q: np.ndarray, P: np.ndarray, act: np.ndarray) -> np.ndarray:
    d2 = ((q[:, None, :] - P[act][None]) ** 2).sum(-1)
    return act[np.argmin(d2, axis=1)]


@st.composite
def configs(draw, max_n: int = 30, convex: bool = False):
    """(points, region, active): random points, some snapped to the boundary."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    if convex:
        raw = rng.random((draw(st.integers(3, 9)), 2)) * 2.0 - 0.5
        hull = ConvexHull(raw)
        region = raw[hull.vertices]
        assume(Polygon(region).area > 0.05)
    else:
        region = R.UNIT_SQUARE
    n = draw(st.integers(1, max_n))
    w = rng.dirichlet(np.ones(len(region)) * 0.7, size=n)
    P = w @ region
    snap = rng.random(n) < 0.15  # some generators on an edge of Q
    e = rng.integers(len(region), size=n)
    t = rng.random(n)
    P[snap] = (region[e] + t[:, None] * (np.roll(region, -1, 0)[e] - region[e]))[snap]
    active = None
    if draw(st.booleans()):
        mask = rng.random(n) < 0.7
        mask[rng.integers(n)] = True
        active = np.flatnonzero(mask)
    return P, region, active


def check_cells(P, region, active, cells):
    if currently_in_test_context():
        note(f"P={np.asarray(P).tolist()!r} region={np.asarray(region).tolist()!r} {active=!r}")
    n = len(P)
    act = np.arange(n) if active is None else np.asarray(active)
    Q = Polygon(region)
    assert len(cells) == n
    polys = {}
    for i in range(n):
        if i not in act:
            assert cells[i].shape == (0, 2)
            continue
        c = cells[i]
        assert c.shape[1] == 2 and len(c) >= 3
        assert pg.polygon_area(c) > 0  # counter-clockwise, non-degenerate
        poly = Polygon(c)
        assert poly.is_valid
        assert poly.distance(Point(P[i])) <= 1e-9  # contains its generator
        assert Q.buffer(1e-9).contains(poly)
        polys[i] = poly
    total = sum(p.area for p in polys.values())
    assert total == pytest.approx(Q.area, rel=1e-9)
    # Pairwise overlaps of zero area. GEOS 3.14's floating overlay is not robust for cells
    # sharing an edge whose ends differ by an ulp (union_all lost 8% of Q, an intersection
    # returned a whole cell, on hypothesis examples), so snap to a 1e-12 grid.
    arr = np.array(list(polys.values()), dtype=object)
    overlap = shapely.area(shapely.intersection(arr[:, None], arr[None, :], grid_size=1e-12))
    np.fill_diagonal(overlap, 0.0)
    assert overlap.max(initial=0.0) < 1e-12
    # Cells are the Voronoi cells: sample points lie in the cell of their nearest generator.
    rng = np.random.default_rng(0)
    q = rng.dirichlet(np.ones(len(region)), size=400) @ region
    own = nearest(q, P, act)
    for i, poly in polys.items():
        sel = own == i
        d = shapely.distance(poly, shapely.points(q[sel]))
        assert np.all(d <= 1e-9)


@FAST
@given(configs())
def test_cells_partition_unit_square(cfg):
    P, region, active = cfg
    check_cells(P, region, active, G.voronoi_cells(P, region, active))


@FAST
@given(configs(convex=True))
def test_cells_partition_random_convex_region(cfg):
    P, region, active = cfg
    check_cells(P, region, active, G.voronoi_cells(P, region, active))


@pytest.mark.parametrize("path", ["python", "delaunay", "knn"])
@pytest.mark.parametrize("n", [1, 2, 3, 25, 120])
def test_every_path_gives_the_same_cells(path, n, monkeypatch):
    rng = np.random.default_rng(n)
    P = rng.random((n, 2))
    ref = [Polygon(c) for c in G.voronoi_cells(P)]
    if path == "python":
        monkeypatch.setattr(G, "_SMALL_N", 10**9)
    else:
        monkeypatch.setattr(G, "_SMALL_N", 0)
    if path == "knn":

        def fail(*a, **k):
            raise pg.Degenerate("forced")

        monkeypatch.setattr(pg, "voronoi_flat", fail)
    cells = G.voronoi_cells(P)
    check_cells(P, R.UNIT_SQUARE, None, cells)
    for c, r in zip(cells, ref, strict=True):
        assert sym_diff(Polygon(c), r) < 1e-12


def test_voronoi_cell_matches_all_cells():
    rng = np.random.default_rng(1)
    for n in (1, 2, 5, 40, 300):
        P = rng.random((n, 2))
        act = np.sort(rng.choice(n, size=max(1, n // 2), replace=False))
        cells = G.voronoi_cells(P, active=act)
        for i in range(n):
            one = G.voronoi_cell(P, i, active=act)
            if i in act:
                assert sym_diff(Polygon(one), Polygon(cells[i])) < 1e-12
            else:
                assert one.shape == (0, 2)


def test_known_values():
    assert G.coverage_cost([[0.5, 0.5]]) == pytest.approx(1 / 6, rel=1e-14)
    quarter = [[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]]
    assert G.coverage_cost(quarter) == pytest.approx(1 / 24, rel=1e-14)
    c = G.cell_centroids(quarter)
    assert np.allclose(c, quarter, atol=1e-14)
    # A corner generator owns the whole square: J = ∫∫ x² + y² = 2/3.
    assert G.coverage_cost([[0.0, 0.0]]) == pytest.approx(2 / 3, rel=1e-14)
    # Uniform value scales mass and cost, not centroids.
    t = G.tessellate(quarter, density=Uniform(3.0))
    assert np.allclose(t.mass, 0.75) and t.total_cost == pytest.approx(3 / 24)


def test_degenerate_configurations():
    # n = 2: the bisector splits the square.
    cells = G.voronoi_cells([[0.2, 0.5], [0.8, 0.5]])
    assert Polygon(cells[0]).equals(Polygon([(0, 0), (0.5, 0), (0.5, 1), (0, 1)]))
    # collinear generators: vertical strips
    P = np.column_stack([np.linspace(0.05, 0.95, 30), np.full(30, 0.5)])
    for cells in (G.voronoi_cells(P), G.voronoi_cells(P[:5])):
        check_cells(P[: len(cells)], R.UNIT_SQUARE, None, cells)
        assert all(np.ptp(c[:, 1]) == pytest.approx(1.0) for c in cells)
    # generators at the corners and on edges
    B = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0], [0, 0.5], [1, 0.5], [0.5, 1]])
    for extra in (0, 30):
        P = np.vstack([B, np.random.default_rng(2).random((extra, 2)) * 0.8 + 0.1])
        check_cells(P, R.UNIT_SQUARE, None, G.voronoi_cells(P))
    # lattice (cocircular quadruples everywhere)
    L = np.stack(np.meshgrid((np.arange(7) + 0.5) / 7, (np.arange(7) + 0.5) / 7), -1).reshape(-1, 2)
    t = G.tessellate(L)
    assert t.total_cost == pytest.approx(49 * (1 / 7) ** 4 / 6, rel=1e-12)
    assert all(len(c) == 4 for c in t.cells)
    # empty active set and n = 0
    t = G.tessellate(L, active=[])
    assert all(c.shape == (0, 2) for c in t.cells) and t.total_cost == 0.0
    assert np.isnan(t.centroid).all()
    assert G.voronoi_cells(np.zeros((0, 2))) == []
    # bool mask for active
    m = np.zeros(len(L), bool)
    m[[3, 10]] = True
    assert [len(c) > 0 for c in G.voronoi_cells(L, active=m)] == list(m)


def test_neighbours_match_shared_frontiers():
    rng = np.random.default_rng(4)
    for n in (2, 3, 8, 60):
        P = rng.random((n, 2))
        nb = G.neighbours(P)
        cells = [Polygon(c) for c in G.voronoi_cells(P)]
        for i in range(n):
            for k in range(n):
                if i == k:
                    continue
                shared = cells[i].boundary.intersection(cells[k].buffer(1e-12)).length
                assert (k in nb[i]) == (shared > 1e-9), (i, k, shared)
    # four cocircular points: diagonal cells meet at a point only
    quarter = [[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]]
    assert G.neighbours(quarter) == [{1, 2}, {0, 3}, {0, 3}, {1, 2}]
    assert G.neighbours(quarter, active=[0, 3]) == [{3}, set(), set(), {0}]


@settings(max_examples=8, deadline=None)
@given(configs(max_n=12), st.sampled_from(["uniform", "gauss"]))
def test_cost_and_centroids_match_grid(cfg, kind):
    P, region, active = cfg
    note(f"P={P.tolist()!r} {active=!r}")
    dens = Uniform() if kind == "uniform" else GaussianMixture.isotropic([[0.4, 0.6]], 0.15)
    t = G.tessellate(P, region, dens, active)
    act = np.arange(len(P)) if active is None else active
    q, h = grid(region, 300)
    w = dens(q) * h
    own = nearest(q, P, act)
    d2 = ((q - P[own]) ** 2).sum(1)
    # Midpoint rule: ψ is continuous, so J is O(h²). A cell's mass is off by at most the
    # pixels its boundary crosses: h/2 x perimeter x max φ, and that bound is reached
    # when a cell edge is axis-aligned (two generators on one edge of Q), so use it.
    assert t.total_cost == pytest.approx(float(w @ d2), rel=2e-4, abs=1e-6)
    hl = np.sqrt(h)
    for i in act:
        sel = own == i
        mass = w[sel].sum()
        per = Polygon(t.cells[i]).length
        phimax = w[sel].max() / h if sel.any() else 0.0
        assert abs(t.mass[i] - mass) <= 0.5 * hl * per * phimax * 1.2 + 1e-9
        if mass > 1e-2:
            c = (w[sel, None] * q[sel]).sum(0) / mass
            assert np.allclose(t.centroid[i], c, atol=3e-3)


def power_cells(P: np.ndarray, wts: np.ndarray) -> list[np.ndarray]:
    """Power diagram: {q : |q-p_i|² - w_i <= |q-p_j|² - w_j}, a different partition of Q."""
    out = []
    for i in range(len(P)):
        c = R.UNIT_SQUARE.copy()
        for j in range(len(P)):
            if j != i:
                nrm = P[j] - P[i]
                off = 0.5 * (P[j] @ P[j] - P[i] @ P[i] - wts[j] + wts[i])
                c = pg.clip_halfplane(c, nrm, off)
        out.append(c)
    return out


@FAST
@given(st.integers(2, 10), st.integers(0, 10**6), st.sampled_from(["uniform", "gauss"]))
def test_voronoi_partition_minimises_cost(n, seed, kind):
    """Seed II.B: for fixed P, the Voronoi partition has the least cost (claim (c))."""
    rng = np.random.default_rng(seed)
    P = rng.random((n, 2))
    dens = Uniform() if kind == "uniform" else GaussianMixture.isotropic([[0.3, 0.3]], 0.2)
    J = G.coverage_cost(P, density=dens)
    wts = rng.normal(scale=0.05, size=n)
    other = 0.0
    for i, c in enumerate(power_cells(P, wts)):
        if len(c):
            m, f, s = dens.moments(c)
            other += s - 2 * P[i] @ f + (P[i] @ P[i]) * m
    assert J <= other + 1e-12
    # Discrete form on a grid: nearest assignment beats any reassignment of grid points.
    q, h = grid(R.UNIT_SQUARE, 80)
    w = dens(q) * h
    a = nearest(q, P, np.arange(n))
    b = a.copy()
    flip = rng.random(len(q)) < 0.2
    b[flip] = rng.integers(n, size=flip.sum())
    cost = lambda lab: float(w @ ((q - P[lab]) ** 2).sum(1))  # noqa: E731
    assert cost(a) <= cost(b)
    if np.any(a != b):
        assert cost(a) < cost(b)


def test_tessellation_is_immutable_and_consistent():
    P = np.random.default_rng(3).random((40, 2))
    t = G.tessellate(P)
    with pytest.raises(ValueError):
        t.mass[0] = 1.0
    with pytest.raises(ValueError):
        t.cells[0][0, 0] = 1.0
    with pytest.raises(AttributeError):
        t.total_cost = 0.0  # type: ignore[misc]
    assert t.total_cost == pytest.approx(t.cost.sum())
    assert np.allclose(G.cell_centroids(P), t.centroid)
    assert G.coverage_cost(P) == t.total_cost
    assert t.mass.sum() == pytest.approx(1.0)


def test_project_outside_discs():
    p = np.array([0.5, 0.5])
    assert np.array_equal(G.project_outside_discs(p, np.zeros((0, 2)), []), p)
    assert np.array_equal(G.project_outside_discs(p, [[2.0, 2.0]], [0.1]), p)
    got = G.project_outside_discs([0.55, 0.5], [[0.5, 0.5]], [0.2])
    assert np.allclose(got, [0.7, 0.5])
    assert np.allclose(G.project_outside_discs(p, [[0.5, 0.5]], [0.2]), [0.7, 0.5])  # centre: +x
    # overlapping discs: the nearest free point is where the circles cross
    c = np.array([[0.4, 0.5], [0.6, 0.5]])
    got = G.project_outside_discs([0.5, 0.5], c, [0.15, 0.15])
    assert np.allclose(got, [0.5, 0.5 + np.sqrt(0.15**2 - 0.1**2)]) or np.allclose(
        got, [0.5, 0.5 - np.sqrt(0.15**2 - 0.1**2)]
    )
    rng = np.random.default_rng(8)
    for _ in range(30):
        cs, rs = rng.random((4, 2)), rng.random(4) * 0.3 + 0.02
        q = rng.random(2)
        got = G.project_outside_discs(q, cs, rs)
        assert np.all(np.hypot(*(got - cs).T) >= rs * (1 - 1e-9))
        if np.all(np.hypot(*(q - cs).T) >= rs):
            assert np.array_equal(got, q)
            continue
        # no free point is nearer: sample the neighbourhood densely
        ang = np.linspace(0, 2 * np.pi, 720, endpoint=False)
        for r in np.linspace(0, np.hypot(*(got - q)), 40)[:-1]:
            ring = q + r * np.column_stack([np.cos(ang), np.sin(ang)])
            d = np.hypot(ring[:, None, 0] - cs[None, :, 0], ring[:, None, 1] - cs[None, :, 1])
            assert not np.any(np.all(d >= rs * (1 + 1e-9), axis=1))
    with pytest.raises(ValueError, match="radii"):
        G.project_outside_discs(p, [[0, 0]], [-1.0])
    with pytest.raises(ValueError, match="point"):
        G.project_outside_discs([np.nan, 0], [[0, 0]], [1.0])
