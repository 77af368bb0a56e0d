"""Convex-polygon kernels of desim.polygon: clipping, areas, exact uniform moments, cells.

The cells are those of eq. (1) and the moments the closed-form uniform integrals of
eq. (2) (docs/reading.md 3.1).  References are independent of the kernels: hand-computed
polygons, shapely, brute-force nearest-generator assignment, and each kernel's other
flavour (plain Python on tuples against the batched numpy one).
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from scipy.spatial import ConvexHull
from shapely.geometry import Polygon

from desim import polygon as pg
from desim.kernels.poly import uniform_moments

SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
TOL = 1e-12


def convex(rng: np.random.Generator, k: int = 8, scale: float = 1.0) -> np.ndarray:
    """A random convex polygon, counter-clockwise (scipy's hull of k random points)."""
    raw = rng.random((k, 2)) * scale
    return raw[ConvexHull(raw).vertices]


def tuples(poly: np.ndarray, label: int = 0) -> list[tuple[float, float, int]]:
    return [(x, y, label) for x, y in poly.tolist()]


def region_tuples(poly: np.ndarray) -> list[tuple[float, float, int]]:
    """The labelled region polygon: the edge leaving vertex e is edge ``-(e + 1)``."""
    return [(x, y, -(e + 1)) for e, (x, y) in enumerate(poly.tolist())]


def halfplanes(poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals and offsets of a CCW convex polygon's edges."""
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    return normals, np.einsum("ij,ij->i", normals, poly)


def sym_diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(Polygon(a).symmetric_difference(Polygon(b)).area)


# ------------------------------------------------------------------ polygon_area


def test_polygon_area_hand_computed_cases_and_orientation_sign():
    # unit square: 1; right triangle with legs 2 and 1: 2 * 1 / 2 = 1; 3 x 0.5 rectangle
    assert pg.polygon_area(SQUARE) == 1.0
    assert pg.polygon_area([[0, 0], [2, 0], [0, 1]]) == 1.0
    assert pg.polygon_area([[0, 0], [3, 0], [3, 0.5], [0, 0.5]]) == 1.5
    # the shoelace formula is signed: clockwise gives the negative area
    assert pg.polygon_area(SQUARE[::-1]) == -1.0
    # fewer than three vertices enclose nothing
    for few in (np.zeros((0, 2)), [[0.0, 0.0]], [[0.0, 0.0], [1.0, 1.0]]):
        assert pg.polygon_area(few) == 0.0


def test_polygon_area_is_invariant_under_rigid_motion_and_scales_quadratically():
    rng = np.random.default_rng(11)
    for _ in range(20):
        poly = convex(rng)
        a = pg.polygon_area(poly)
        assert a == pytest.approx(Polygon(poly).area, rel=1e-12)
        th = rng.uniform(0, 2 * np.pi)
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        moved = poly @ rot.T + rng.normal(size=2)
        assert pg.polygon_area(moved) == pytest.approx(a, rel=1e-12)
        assert pg.polygon_area(3.0 * poly) == pytest.approx(9.0 * a, rel=1e-12)
        # a cyclic shift of the vertex list is the same polygon
        assert pg.polygon_area(np.roll(poly, 3, axis=0)) == pytest.approx(a, rel=1e-12)


@pytest.mark.parametrize(
    ("bad", "msg"),
    [
        ("abc", r"poly must be an array of shape \(k, 2\)"),
        ([[0, "a"]], r"poly must be an array of shape \(k, 2\)"),
        ([[0, 0, 0], [1, 1, 1], [2, 0, 0]], r"poly must have shape \(k, 2\), got \(3, 3\)"),
        ([0.0, 1.0, 2.0], r"poly must have shape \(k, 2\), got \(3,\)"),
        ([[0, 0], [1, np.inf], [0, 1]], "poly has non-finite vertices"),
    ],
)
def test_polygon_area_rejects_bad_polygons_naming_the_argument(bad, msg):
    with pytest.raises(ValueError, match=msg):
        pg.polygon_area(bad)


# ---------------------------------------------------------------- clip_halfplane


def test_clip_halfplane_hand_computed_cuts():
    # x <= 1/4 (normal (2, 0), offset 1/2: not unit length): the strip [0, 1/4] x [0, 1]
    strip = pg.clip_halfplane(SQUARE, [2.0, 0.0], 0.5)
    assert {tuple(v) for v in strip.tolist()} == {(0, 0), (0.25, 0), (0.25, 1), (0, 1)}
    assert pg.polygon_area(strip) == 0.25
    # x + y <= 1 passes through two corners: the lower-left triangle, with exactly its
    # three vertices (the corners on the line are kept, no near-duplicate created)
    tri = pg.clip_halfplane(SQUARE, [1.0, 1.0], 1.0)
    assert tri.shape == (3, 2)
    assert {tuple(v) for v in tri.tolist()} == {(0, 0), (1, 0), (0, 1)}
    assert pg.polygon_area(tri) == 0.5  # counter-clockwise kept
    # a half-plane that contains the polygon returns it; one that only touches a vertex
    # (x + y <= 0) or misses it leaves nothing with an interior
    assert np.array_equal(pg.clip_halfplane(SQUARE, [1.0, 1.0], 2.0), SQUARE)
    assert pg.clip_halfplane(SQUARE, [1.0, 1.0], 0.0).shape == (0, 2)
    assert pg.clip_halfplane(SQUARE, [1.0, 1.0], -5.0).shape == (0, 2)


def test_clip_halfplane_complementary_halves_partition_the_polygon():
    """P ∩ {n·q <= o} and P ∩ {-n·q <= -o} have areas summing to |P|, each piece lies in
    its half-plane and inside P, and scaling (n, o) by c > 0 changes nothing."""
    rng = np.random.default_rng(5)
    for _ in range(40):
        poly = convex(rng)
        nrm = rng.normal(size=2)
        off = float(nrm @ rng.random(2))
        lo = pg.clip_halfplane(poly, nrm, off)
        hi = pg.clip_halfplane(poly, -nrm, -off)
        total = pg.polygon_area(lo) + pg.polygon_area(hi)
        assert total == pytest.approx(pg.polygon_area(poly), rel=1e-12, abs=1e-15)
        for piece, sign in ((lo, 1.0), (hi, -1.0)):
            if len(piece):
                assert pg.polygon_area(piece) > 0  # counter-clockwise
                assert np.all(sign * (piece @ nrm - off) <= 1e-12)
                assert Polygon(poly).buffer(1e-12).contains(Polygon(piece))
        scaled = pg.clip_halfplane(poly, 7.5 * nrm, 7.5 * off)
        assert scaled.shape == lo.shape
        if len(lo):
            assert sym_diff(scaled, lo) < 1e-13


@pytest.mark.parametrize(
    ("normal", "offset", "msg"),
    [
        ([0.0, 0.0], 1.0, "normal must be a finite non-zero vector"),
        ([1.0, np.nan], 1.0, "normal must be a finite non-zero vector"),
        ([1.0, 0.0, 0.0], 1.0, "normal must be a finite non-zero vector"),
        ([1.0, 0.0], np.inf, "offset must be finite, got inf"),
        ([1.0, 0.0], np.nan, "offset must be finite, got nan"),
    ],
)
def test_clip_halfplane_rejects_bad_half_planes(normal, offset, msg):
    with pytest.raises(ValueError, match=msg):
        pg.clip_halfplane(SQUARE, normal, offset)


# ----------------------------------------------------------- convex_intersection


def test_convex_intersection_hand_computed_cases():
    # the square and its copy shifted by (1/2, 1/2) overlap in a 1/2 x 1/2 square
    got = pg.convex_intersection(SQUARE, SQUARE + 0.5)
    assert {tuple(v) for v in got.tolist()} == {(0.5, 0.5), (1, 0.5), (1, 1), (0.5, 1)}
    assert pg.polygon_area(got) == 0.25
    # sharing an edge only, or apart: no interior
    assert pg.convex_intersection(SQUARE, SQUARE + np.array([1.0, 0.0])).shape == (0, 2)
    assert pg.convex_intersection(SQUARE, SQUARE + np.array([3.0, 0.0])).shape == (0, 2)
    # a polygon inside the other is the intersection, whichever is clipped
    inner = 0.25 + 0.5 * SQUARE
    assert sym_diff(pg.convex_intersection(SQUARE, inner), inner) == 0.0
    assert sym_diff(pg.convex_intersection(inner, SQUARE), inner) == 0.0
    # an empty operand gives an empty intersection
    assert pg.convex_intersection(np.zeros((0, 2)), SQUARE).shape == (0, 2)
    assert pg.convex_intersection(SQUARE, SQUARE[:2]).shape == (0, 2)


def test_convex_intersection_matches_shapely_and_is_symmetric():
    rng = np.random.default_rng(8)
    for _ in range(40):
        a, b = convex(rng), convex(rng) + rng.normal(scale=0.3, size=2)
        ab, ba = pg.convex_intersection(a, b), pg.convex_intersection(b, a)
        ref = Polygon(a).intersection(Polygon(b))
        if ref.area < 1e-12:
            assert ab.shape == ba.shape == (0, 2)
            continue
        assert pg.polygon_area(ab) == pytest.approx(ref.area, rel=1e-11)
        assert pg.polygon_area(ba) == pytest.approx(ref.area, rel=1e-11)
        assert float(Polygon(ab).symmetric_difference(ref).area) < 1e-12
        assert sym_diff(ab, ba) < 1e-12


def test_convex_intersection_names_the_bad_operand():
    with pytest.raises(ValueError, match="a must have shape"):
        pg.convex_intersection(np.zeros((3, 3)), SQUARE)
    with pytest.raises(ValueError, match="b has non-finite vertices"):
        pg.convex_intersection(SQUARE, [[0, 0], [1, 0], [np.nan, 1]])


# ----------------------------------------------------------- exact uniform moments


def test_moments_of_the_unit_square_hand_computed():
    # about the origin: |V| = 1, ∫x = ∫y = 1/2, ∫(x² + y²) = 1/3 + 1/3
    a, fx, fy, s2 = uniform_moments(np.ascontiguousarray(SQUARE, dtype=float), 0.0, 0.0)
    assert (a, fx, fy) == pytest.approx((1.0, 0.5, 0.5), rel=1e-15)
    assert s2 == pytest.approx(2.0 / 3.0, rel=1e-15)
    # about the centroid: no first moment, polar moment 2 * (1/12) = 1/6 (the cost
    # of one generator at the centre of Q, eq. (2))
    a, fx, fy, s2 = uniform_moments(np.ascontiguousarray(SQUARE, dtype=float), 0.5, 0.5)
    assert a == 1.0 and abs(fx) < 1e-16 and abs(fy) < 1e-16
    assert s2 == pytest.approx(1.0 / 6.0, rel=1e-15)


def test_moments_obey_the_parallel_axis_theorem():
    """∫||q - p||² = ∫||q - c||² + |V| ||c - p||² with c the centroid, and the first
    moment about p is |V| (c - p)."""
    rng = np.random.default_rng(3)
    for _ in range(30):
        poly = convex(rng)
        area, fx, fy, _ = uniform_moments(np.ascontiguousarray(poly, dtype=float), 0.0, 0.0)
        cx, cy = fx / area, fy / area
        _, _, _, s_c = uniform_moments(np.ascontiguousarray(poly, dtype=float), cx, cy)
        px, py = rng.normal(size=2)
        a_p, fx_p, fy_p, s_p = uniform_moments(np.ascontiguousarray(poly, dtype=float), px, py)
        assert a_p == pytest.approx(area, rel=1e-12)
        assert (fx_p, fy_p) == pytest.approx((area * (cx - px), area * (cy - py)), rel=1e-10)
        assert s_p == pytest.approx(s_c + area * ((cx - px) ** 2 + (cy - py) ** 2), rel=1e-10)
        assert area == pytest.approx(pg.polygon_area(poly), rel=1e-12)
        centroid = Polygon(poly).centroid
        assert (cx, cy) == pytest.approx((centroid.x, centroid.y), rel=1e-10)


def test_batched_moments_and_areas_equal_the_plain_python_ones():
    rng = np.random.default_rng(4)
    polys = [convex(rng, k=int(rng.integers(3, 10))) for _ in range(25)]
    about = rng.normal(size=(len(polys), 2))
    counts = np.array([len(p) for p in polys])
    starts = np.cumsum(counts) - counts
    verts = np.concatenate(polys)
    area, first, second = pg.moments_batch(verts, starts, about)
    areas = pg.areas_batch(verts, starts)
    for k, poly in enumerate(polys):
        a, fx, fy, s2 = uniform_moments(np.ascontiguousarray(poly, dtype=float), *about[k])
        assert area[k] == pytest.approx(a, rel=1e-12)
        assert first[k] == pytest.approx((fx, fy), rel=1e-12, abs=1e-15)
        assert second[k] == pytest.approx(s2, rel=1e-12)
        assert areas[k] == pytest.approx(pg.polygon_area(poly), rel=1e-12)
        assert pg.area_py(tuples(poly)) == pytest.approx(areas[k], rel=1e-12)


# ------------------------------------------------------------ batch bookkeeping


def test_next_index_and_ranges_hand_computed():
    # two polygons stored flat, of 3 and 2 vertices: each vertex's successor wraps round
    assert pg.next_index(np.array([0, 3]), 5).tolist() == [1, 2, 0, 4, 3]
    assert pg.next_index(np.array([0]), 1).tolist() == [0]
    # ranges: arange(2, 5), arange(9, 10), nothing, arange(0, 2)
    got = pg.ranges(np.array([2, 9, 4, 0]), np.array([3, 1, 0, 2]))
    assert got.tolist() == [2, 3, 4, 9, 0, 1]
    assert pg.ranges(np.array([5]), np.array([0])).tolist() == []


def test_ranges_equals_concatenated_aranges():
    rng = np.random.default_rng(9)
    for _ in range(50):
        k = int(rng.integers(1, 8))
        starts = rng.integers(0, 50, size=k)
        counts = rng.integers(0, 6, size=k)
        want = np.concatenate([np.arange(s, s + c) for s, c in zip(starts, counts, strict=True)])
        assert pg.ranges(starts, counts).tolist() == want.tolist()


def test_batched_clip_equals_the_plain_python_clip_vertex_for_vertex():
    """clip_batch is the vectorized clip_py: the same vertices in the same order and the
    same labels (new edges along the line get the clip's label, old ones keep theirs)."""
    rng = np.random.default_rng(12)
    for _ in range(30):
        polys = [convex(rng, k=int(rng.integers(3, 9))) for _ in range(6)]
        labelled = [[(x, y, 10 * k + e) for e, (x, y) in enumerate(p.tolist())]
                    for k, p in enumerate(polys)]  # fmt: skip
        nrm = rng.normal(size=2)
        off = float(nrm @ rng.random(2))
        counts = np.array([len(p) for p in polys])
        starts = np.cumsum(counts) - counts
        verts = np.concatenate(polys)
        labels = np.array([lab for p in labelled for _, _, lab in p])
        bv, bl, bc = pg.clip_batch(verts, labels, starts, nrm, off, -7, TOL)
        assert bc.sum() == len(bv) == len(bl)
        pos = 0
        for k, p in enumerate(labelled):
            want = pg.clip_py(p, float(nrm[0]), float(nrm[1]), off, -7, TOL)
            got_v, got_l = bv[pos : pos + bc[k]], bl[pos : pos + bc[k]]
            pos += bc[k]
            if not want:  # nothing with an interior: the batch may keep a point or two
                assert bc[k] < 3
                continue
            assert bc[k] == len(want)
            assert got_l.tolist() == [lab for _, _, lab in want]
            assert np.allclose(got_v, [(x, y) for x, y, _ in want], rtol=0, atol=1e-15)


def test_clip_py_returns_its_input_when_nothing_is_cut_and_labels_the_new_edge():
    poly = [(0.0, 0.0, -1), (1.0, 0.0, -2), (1.0, 1.0, -3), (0.0, 1.0, -4)]
    assert pg.clip_py(poly, 1.0, 0.0, 2.0, 5, TOL) is poly  # same object: nothing cut
    assert pg.clip_py(poly, 1.0, 0.0, -1.0, 5, TOL) == []
    # x <= 1/2: the bottom edge keeps its label -1 up to the cut, the new vertical edge
    # at x = 1/2 (leaving (1/2, 0)) is labelled 5, the top edge keeps -3
    cut = pg.clip_py(poly, 1.0, 0.0, 0.5, 5, TOL)
    assert cut == [(0.0, 0.0, -1), (0.5, 0.0, 5), (0.5, 1.0, -3), (0.0, 1.0, -4)]


# ----------------------------------------------------------------- Voronoi cells


def _cell_reference(P: np.ndarray, i: int, region: np.ndarray) -> np.ndarray:
    """Region clipped by the bisector half-plane of every other generator (no early exit)."""
    cell = region
    for j in range(len(P)):
        if j != i:
            nrm = P[j] - P[i]
            cell = pg.clip_halfplane(cell, nrm, float(0.5 * nrm @ (P[i] + P[j])))
    return cell


def _cell(P: np.ndarray, i: int, region: np.ndarray) -> list[tuple[float, float, int]]:
    px, py = P[i].tolist()
    cand = sorted(((P[j] - P[i]) @ (P[j] - P[i]), j) for j in range(len(P)) if j != i)
    return pg.clip_cell_py(px, py, [(float(d), j) for d, j in cand], P.tolist(),
                           region_tuples(region), TOL)  # fmt: skip


@pytest.mark.parametrize("n", [2, 4, 5, 30])  # up to 4 competitors without the early exit
def test_clip_cell_py_is_the_cell_clipped_by_every_bisector(n):
    rng = np.random.default_rng(n)
    region = convex(rng, k=7, scale=2.0)
    P = rng.dirichlet(np.ones(len(region)), size=n) @ region
    cells = [_cell(P, i, region) for i in range(n)]
    for i, cell in enumerate(cells):
        got = np.array([(x, y) for x, y, _ in cell])
        assert sym_diff(got, _cell_reference(P, i, region)) < 1e-12
    total = sum(pg.area_py(c) for c in cells)
    assert total == pytest.approx(pg.polygon_area(region), rel=1e-12)


def test_clip_cell_py_labels_name_the_edge_leaving_each_vertex():
    """A label j >= 0 marks a piece of the bisector of p_i and p_j (both ends equidistant
    from them); a label -(e + 1) a piece of region edge e (both ends on its line)."""
    rng = np.random.default_rng(21)
    region = convex(rng, k=6, scale=2.0)
    normals, offsets = halfplanes(region)
    P = rng.dirichlet(np.ones(len(region)), size=12) @ region
    for i in range(len(P)):
        cell = _cell(P, i, region)
        for (x0, y0, lab), (x1, y1, _) in zip(cell, cell[1:] + cell[:1], strict=True):
            for q in (np.array([x0, y0]), np.array([x1, y1])):
                if lab >= 0:
                    assert np.hypot(*(q - P[i])) == pytest.approx(np.hypot(*(q - P[lab])),
                                                                  abs=1e-12)  # fmt: skip
                else:
                    e = -lab - 1
                    assert normals[e] @ q == pytest.approx(offsets[e], abs=1e-12)


def test_voronoi_flat_equals_plain_clipping_and_partitions_the_region():
    """The Delaunay-based batch of cells equals the per-cell clipping, cell for cell, with
    symmetric neighbour labels; coordinates centred on the region as callers do."""
    rng = np.random.default_rng(2)
    region = convex(rng, k=7, scale=2.0)
    c0 = region.mean(axis=0)
    region = region - c0
    normals, offsets = halfplanes(region)
    diam = float(np.max(np.hypot(*(region[:, None] - region[None]).T)))
    m = 60
    X = rng.dirichlet(np.ones(len(region)), size=m) @ region
    verts, labels, starts, counts = pg.voronoi_flat(X, normals, offsets, TOL, 8.0 * diam)
    assert len(starts) == len(counts) == m and counts.sum() == len(verts) == len(labels)
    areas = pg.areas_batch(verts, starts)
    assert np.all(areas > 0)
    assert areas.sum() == pytest.approx(pg.polygon_area(region), rel=1e-12)
    assert labels.max() < m  # no sentinel edge survives the clipping to Q
    nbrs = []
    for k in range(m):
        cell = verts[starts[k] : starts[k] + counts[k]]
        assert sym_diff(cell, np.array([(x, y) for x, y, _ in _cell(X, k, region)])) < 1e-12
        nbrs.append({int(j) for j in labels[starts[k] : starts[k] + counts[k]] if j >= 0})
    for k in range(m):
        for j in nbrs[k]:
            assert k in nbrs[j]


def test_voronoi_flat_raises_degenerate_for_coincident_generators():
    normals, offsets = halfplanes(SQUARE - 0.5)
    X = np.array([[0.1, 0.1], [-0.2, 0.3], [0.1, 0.1], [0.3, -0.3]])
    with pytest.raises(pg.Degenerate, match="merged"):
        pg.voronoi_flat(X, normals, offsets, TOL, 12.0)


def test_clip_halfplane_against_shapely():
    rng = np.random.default_rng(6)
    for _ in range(50):
        raw = rng.random((8, 2))
        poly = raw[ConvexHull(raw).vertices]
        nrm = rng.normal(size=2)
        off = float(nrm @ rng.random(2))
        got = pg.clip_halfplane(poly, nrm, off)
        big = 10.0
        t = np.array([-nrm[1], nrm[0]]) / np.linalg.norm(nrm)
        base = nrm * off / (nrm @ nrm)
        u = big * nrm / np.linalg.norm(nrm)
        half = Polygon([base + big * t, base - big * t, base - big * t - u, base + big * t - u])
        ref = Polygon(poly).intersection(half)
        if ref.area < 1e-12:
            assert got.shape == (0, 2)
        else:
            assert pg.polygon_area(got) == pytest.approx(ref.area, rel=1e-12)
            assert (
                float(
                    shapely.area(shapely.symmetric_difference(Polygon(got), ref, grid_size=1e-12))
                )
                < 1e-12
            )
    sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert pg.clip_halfplane(sq, [1, 0], 2.0).shape == (4, 2)  # untouched
    assert pg.clip_halfplane(sq, [1, 0], 0.0).shape == (0, 2)  # only an edge remains
    assert pg.clip_halfplane(np.zeros((0, 2)), [1, 0], 0.0).shape == (0, 2)
    with pytest.raises(ValueError, match="normal"):
        pg.clip_halfplane(sq, [0, 0], 1.0)
    with pytest.raises(ValueError, match="poly"):
        pg.clip_halfplane([[0, 0], [1]], [1, 0], 1.0)
