"""The region Q and the points P validated at the boundary (desim.region; seed Section II)."""

from __future__ import annotations

import numpy as np
import pytest

from desim import geometry as G
from desim import polygon as pg
from desim import region as R


def test_validate_region():
    ccw = R.validate_region([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]])  # closing vertex
    assert ccw.shape == (4, 2)
    assert len(R.validate_region([[0, 0], [0.5, 0], [1, 0], [1, 1], [0, 1]])) == 4  # collinear
    cw = R.validate_region([[0, 0], [0, 1], [1, 1], [1, 0]])  # clockwise in, CCW out
    assert pg.polygon_area(cw) == pytest.approx(1.0)
    assert {tuple(v) for v in cw.tolist()} == {(0, 0), (0, 1), (1, 1), (1, 0)}
    bad = [
        ([[0, 0, 0], [1, 1, 1], [2, 0, 0]], "region must have shape"),
        ([[0, 0], [1, 1]], "at least 3 distinct"),
        ([[0, 0], [1, np.nan], [1, 1]], "region has non-finite"),
        ([[0, 0], [1, 1], [2, 2]], "region is degenerate"),
        ([[0, 0], [2, 0], [1, 0.2], [1, 2]], "region is not convex"),
        ([[0, 0], [1, 1], [1, 0], [0, 1]], "region is (degenerate|not convex)"),  # bow tie
        ([[0, 0], [0, 0], [1, 1]], "at least 3 distinct"),
        ([[np.cos(a), np.sin(a)] for a in np.arange(5) * 4 * np.pi / 5], "self-intersecting"),
    ]
    for reg, msg in bad:
        with pytest.raises(ValueError, match=msg):
            R.validate_region(reg)


@pytest.mark.parametrize("n", [3, 50])
def test_validate_points_errors_name_the_index(n):
    P = np.random.default_rng(0).random((n, 2)) * 0.8 + 0.1
    assert np.array_equal(R.validate_points(P), P)
    for k, val, msg in [
        (1, [np.nan, 0.5], r"points\[1\] is not finite"),
        (2, [1.5, 0.5], r"points\[2\] = .* outside the region"),
        (2, P[0], r"points\[0\] and points\[2\] coincide"),
    ]:
        Q = P.copy()
        Q[k] = val
        with pytest.raises(ValueError, match=msg):
            R.validate_points(Q)
        with pytest.raises(ValueError, match=msg):
            G.tessellate(Q)
    with pytest.raises(ValueError, match="shape"):
        G.voronoi_cells(np.zeros((3, 3)))
    # coincident points are fine when one of them is inactive
    Q = P.copy()
    Q[2] = Q[0]
    G.voronoi_cells(Q, active=[0, 1])
    # points on the boundary and within rounding outside are accepted
    R.validate_points([[1.0 + 1e-13, 0.5], [0.0, 0.0]])


def test_active_and_index_errors():
    P = [[0.1, 0.1], [0.9, 0.9], [0.5, 0.2]]
    for active, msg in [
        ([0, 3], "active index 3 out of range"),
        ([-1], "active index -1 out of range"),
        ([0, 0], "duplicate index 0"),
        ([0.5], "integer indices"),
        (np.array([True, False]), "mask must have shape"),
    ]:
        with pytest.raises(ValueError, match=msg):
            G.voronoi_cells(P, active=active)
    for i in (3, -1, 1.0, True):
        with pytest.raises(ValueError, match="i must be an index"):
            G.voronoi_cell(P, i)
    assert len(G.voronoi_cells(P, active={0, 2})[2]) > 0  # any iterable of ints


def test_region_is_cached_by_value_not_identity():
    a = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 1.0]])
    first = R.as_region(a)
    assert R.as_region(a.copy()) is first  # same vertices, same prepared region
    a[1, 0] = 3.0  # mutated in place: a new key, so validated and prepared again
    second = R.as_region(a)
    assert second is not first
    assert second.area == pytest.approx(1.5)
    assert R.as_region(R.UNIT_SQUARE).area == pytest.approx(1.0)


def test_region_normals_point_outward_and_offsets_hold_the_vertices():
    rng = np.random.default_rng(4)
    ang = np.sort(rng.uniform(0, 2 * np.pi, 7))
    reg = R.as_region(np.column_stack([np.cos(ang), np.sin(ang)]) * 2 + 5)
    assert np.allclose(np.hypot(*reg.normals.T), 1.0)
    # every vertex is on or inside every edge's half-plane, its own two edges exactly on it
    s = reg.verts @ reg.normals.T - reg.offsets
    assert np.all(s <= 1e-12)
    k = len(reg.verts)
    for e in range(k):
        assert abs(s[e, e]) < 1e-12 and abs(s[(e + 1) % k, e]) < 1e-12
    # the centre is strictly inside: outward normals
    assert np.all(reg.normals @ reg.centre - reg.offsets < 0)


def test_prepare_returns_sorted_int_indices_and_checks_only_active_coincidence():
    P = [[0.1, 0.1], [0.9, 0.9], [0.1, 0.1]]
    pts, reg, act = R.prepare(P, R.UNIT_SQUARE, [2, 1])
    assert pts.shape == (3, 2)
    assert act.tolist() == [1, 2] and act.dtype == np.int64
    assert reg.area == pytest.approx(1.0)
    with pytest.raises(ValueError, match=r"points\[0\] and points\[2\] coincide"):
        R.prepare(P, R.UNIT_SQUARE, None)
    assert R.check_index(np.int64(2), 3) == 2
    with pytest.raises(ValueError, match="helper must be an index in"):
        R.check_index(3, 3, "helper")


# ------------------------------------------------------------- separate_coincident


def _min_gap(P: np.ndarray) -> float:
    d = np.linalg.norm(P[:, None] - P[None], axis=2)
    return float(d[np.triu_indices(len(P), 1)].min())


def test_distinct_points_are_returned_as_they_are() -> None:
    P = np.array([[0.1, 0.1], [0.9, 0.9], [0.5, 0.5]])
    assert R.separate_coincident(P, R.UNIT_SQUARE) is P


@pytest.mark.parametrize(
    "spot",
    [[0.3, 0.7], [1.0, 0.0], [0.5, 0.5], [0.0, 0.4]],
    ids=["inside", "vertex", "centre", "edge"],
)
@pytest.mark.parametrize("k", [2, 3, 5])
def test_coincident_points_are_moved_apart_inside_q_later_index_first(spot, k) -> None:
    P = np.array([[0.2, 0.2]] + [spot] * k + [[0.8, 0.9]])
    out = R.separate_coincident(P, R.UNIT_SQUARE)
    assert out is not P and np.array_equal(P[1], spot)  # the input is not modified
    assert np.array_equal(out[[0, 1, -1]], P[[0, 1, -1]])  # the first of a cluster stays
    moved = np.linalg.norm(out - P, axis=1)
    assert 0 < moved[2:-1].min() and moved.max() < 1e-7  # tiny moves, only duplicates
    assert _min_gap(out[1:-1]) > 1e-9  # now far beyond the coincidence tolerance
    R.validate_points(out, R.UNIT_SQUARE)  # inside Q and accepted by the checked functions
    assert np.array_equal(R.separate_coincident(P, R.UNIT_SQUARE), out)  # deterministic


def test_only_active_points_are_separated() -> None:
    P = np.array([[0.3, 0.3], [0.3, 0.3], [0.6, 0.6], [0.6, 0.6]])
    out = R.separate_coincident(P, R.UNIT_SQUARE, active=[0, 2, 3])
    assert np.array_equal(out[:3], P[:3]) and not np.array_equal(out[3], P[3])
    assert R.separate_coincident(P, R.UNIT_SQUARE, active=[0, 2]) is P


def test_a_cell_of_two_coincident_generators_is_split_between_them() -> None:
    P = R.separate_coincident(np.array([[0.5, 0.5], [0.5, 0.5]]), R.UNIT_SQUARE)
    tess = G.tessellate(P, R.UNIT_SQUARE)
    assert tess.mass == pytest.approx([0.5, 0.5], rel=1e-6)  # two half-squares
    assert tess.total_cost == pytest.approx(1.0 / 6, rel=1e-6)  # as one generator there
