"""Exact coverage geometry: bounded Voronoi cells, neighbours, moments and the eq. (5) terms.

Seed Sections II-III, docs/reading.md 3.1, 3.3. Q is a convex polygon (default the unit square),
``P (n, 2)`` the positions, ``I`` the active index set. All functions are pure numpy/scipy.

* ``V_i(P, I)`` (eq. 1) is Q clipped by one bisector half-plane per competing generator.
  Up to ``_SMALL_N`` active points each cell is clipped in plain Python (nearest
  generators first, stopping once ``||p_j - p_i|| > 2 max_{q in V} ||q - p_i||``); above,
  one ``scipy.spatial.Delaunay`` of the points plus four far sentinels gives every cell as
  the circumcentres of its fan of triangles, and only cells poking out of Q are clipped
  (vectorized). Both paths label each cell edge with the generator across it, which gives
  ``N_i`` (frontiers shorter than ``1e-9 diam(Q)`` count as points).
* :func:`tessellate` returns cells, masses, centroids and per-cell costs (eq. 2) in one
  pass; densities come from :mod:`desim.density`.
* :func:`move_cost_terms` evaluates the two lines of eq. (5) (docs/reading.md 3.3), ``exact`` or
  ``local`` (the neighbour sets the agents actually know).

Polygons are float arrays ``(k, 2)``, counter-clockwise, no repeated closing vertex; an
empty cell is ``(0, 2)``. Bad input raises a one-line ``ValueError`` naming the argument.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from desim import polygon as pg
from desim.density import Density, Uniform, as_density
from desim.polygon import clip_halfplane

__all__ = [
    "UNIT_SQUARE",
    "MoveCostTerms",
    "Tessellation",
    "cell_centroids",
    "clip_halfplane",
    "coverage_cost",
    "move_cost_line1",
    "move_cost_line2",
    "move_cost_terms",
    "neighbours",
    "project_outside_discs",
    "tessellate",
    "validate_points",
    "validate_region",
    "voronoi_cell",
    "voronoi_cells",
]

UNIT_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
UNIT_SQUARE.setflags(write=False)

_SMALL_N = 20  # plain-Python clipping up to this many active points (measured crossover)
_EMPTY = np.zeros((0, 2))
_EMPTY.setflags(write=False)


# ---------------------------------------------------------------------------- region


class _Region:
    """A validated convex region with everything the kernels need precomputed."""

    __slots__ = (
        "area",
        "centre",
        "diam",
        "edges",
        "len_tol",
        "lim",
        "normals",
        "offsets",
        "poly",
        "tol",
        "verts",
    )

    def __init__(self, verts: np.ndarray) -> None:
        self.verts = verts
        self.verts.setflags(write=False)
        e = np.roll(verts, -1, axis=0) - verts
        nrm = np.column_stack([e[:, 1], -e[:, 0]])
        nrm /= np.hypot(nrm[:, 0], nrm[:, 1])[:, None]
        self.normals = nrm
        self.offsets = np.einsum("ij,ij->i", nrm, verts)
        self.centre = verts.mean(axis=0)
        self.diam = float(np.max(np.linalg.norm(verts[:, None] - verts[None], axis=2)))
        # Rounding in n·q - c grows with |q|, hence the absolute coordinate term.
        self.tol = 1e-12 * (self.diam + float(np.max(np.abs(verts))))
        self.len_tol = 1e-9 * self.diam
        self.area = pg.polygon_area(verts)
        self.poly = [(x, y, -(e + 1)) for e, (x, y) in enumerate(verts.tolist())]
        self.edges = list(
            zip(nrm[:, 0].tolist(), nrm[:, 1].tolist(), self.offsets.tolist(), strict=True)
        )
        self.lim = 1e3 * self.tol  # points this far outside Q (1e-9 diam) are still accepted


_REGIONS: dict[bytes, _Region] = {}


def _region(region: object) -> _Region:
    if region is UNIT_SQUARE:
        return _UNIT
    arr = np.asarray(region, dtype=float)
    key = arr.tobytes() + bytes(str(arr.shape), "ascii")
    reg = _REGIONS.get(key)
    if reg is None:
        reg = _Region(_check_region(arr))
        if len(_REGIONS) > 64:
            _REGIONS.clear()
        _REGIONS[key] = reg
    return reg


def _check_region(arr: np.ndarray) -> np.ndarray:
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"region must have shape (k, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"region has non-finite vertices: {arr.tolist()}")
    v = arr.copy()
    if len(v) > 1 and np.array_equal(v[0], v[-1]):
        v = v[:-1]
    keep = np.any(v != np.roll(v, -1, axis=0), axis=1)
    v = v[keep]
    if len(v) < 3:
        raise ValueError(f"region needs at least 3 distinct vertices, got {arr.tolist()}")
    scale = float(np.max(np.abs(v - v.mean(0))))
    x, y = v[:, 0], v[:, 1]
    area = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
    if abs(area) <= 1e-12 * scale * scale:
        raise ValueError(f"region is degenerate (zero area): {arr.tolist()}")
    if area < 0:
        v = v[::-1].copy()
    for _ in range(len(v)):
        ein = v - np.roll(v, 1, axis=0)
        eout = np.roll(v, -1, axis=0) - v
        cross = ein[:, 0] * eout[:, 1] - ein[:, 1] * eout[:, 0]
        bad = np.flatnonzero(cross < -1e-12 * scale * scale)
        if len(bad):
            raise ValueError(f"region is not convex: reflex vertex {v[bad[0]].tolist()}")
        flat = np.abs(cross) <= 1e-12 * scale * scale
        if not flat.any():
            break
        v = v[~flat] if (~flat).sum() >= 3 else v  # drop collinear vertices
        if len(v) < 3:
            raise ValueError(f"region is degenerate: {arr.tolist()}")
    ein = v - np.roll(v, 1, axis=0)
    eout = np.roll(v, -1, axis=0) - v
    turn = np.arctan2(
        ein[:, 0] * eout[:, 1] - ein[:, 1] * eout[:, 0], np.einsum("ij,ij->i", ein, eout)
    )
    if abs(float(turn.sum()) - 2 * math.pi) > 1e-6:
        raise ValueError(
            f"region is self-intersecting (winds {turn.sum() / (2 * math.pi):.0f} times)"
        )
    return v


_UNIT = _Region(UNIT_SQUARE.copy())


def validate_region(region: object) -> np.ndarray:
    """Check that ``region (k, 2)`` is a convex non-degenerate polygon; return it CCW.

    A repeated closing vertex, repeated consecutive vertices and collinear vertices are
    dropped; clockwise input is reversed. Raises ``ValueError`` otherwise.
    """
    return _region(region).verts.copy()


# ---------------------------------------------------------------------------- points


def _points_array(points: object) -> np.ndarray:
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        if pts.size == 0:
            return np.zeros((0, 2))
        raise ValueError(f"points must have shape (n, 2), got {pts.shape}")
    return pts


def _check_points(pts: np.ndarray, reg: _Region, act: np.ndarray | None) -> None:
    """Finite, inside Q (within ``reg.lim``), no coincident pair among ``act``."""
    n = len(pts)
    if n == 0:
        return
    if n <= 8:  # plain Python beats numpy's per-call overhead here
        lst = pts.tolist()
        lim, edges = reg.lim, reg.edges
        for k, (x, y) in enumerate(lst):
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError(f"points[{k}] is not finite: {[x, y]}")
            for nx, ny, off in edges:
                if nx * x + ny * y - off > lim:
                    raise ValueError(f"points[{k}] = {[x, y]} is outside the region")
        idx = range(n) if act is None else act.tolist()
        tol2 = reg.tol * reg.tol
        seen = [(lst[k][0], lst[k][1], k) for k in idx]
        for a, (xa, ya, ka) in enumerate(seen):
            for xb, yb, kb in seen[a + 1 :]:
                if (xa - xb) ** 2 + (ya - yb) ** 2 <= tol2:
                    raise ValueError(f"points[{ka}] and points[{kb}] coincide: {[xa, ya]}")
        return
    if not math.isfinite(float(pts.sum())):
        bad = np.flatnonzero(~np.isfinite(pts).all(axis=1))
        if len(bad):
            raise ValueError(f"points[{bad[0]}] is not finite: {pts[bad[0]].tolist()}")
    x, y = pts[:, 0], pts[:, 1]
    for nx, ny, off in reg.edges:  # k cheap 1-D passes beat an (n, 2) @ (2, k) matmul
        s = nx * x + ny * y
        if s.max() > off + reg.lim:
            k = int(np.argmax(s > off + reg.lim))
            raise ValueError(f"points[{k}] = {pts[k].tolist()} is outside the region")
    sub = pts if act is None else pts[act]
    pair = _coincident(sub, reg.tol)
    if pair is not None:
        a, b = pair if act is None else (int(act[pair[0]]), int(act[pair[1]]))
        raise ValueError(f"points[{a}] and points[{b}] coincide: {pts[a].tolist()}")


def _coincident(P: np.ndarray, tol: float) -> tuple[int, int] | None:
    """A pair of rows closer than ``tol``, found from the x-sorted gaps (fast when none)."""
    if not np.any(np.diff(np.sort(P[:, 0])) <= tol):
        return None
    order = np.argsort(P[:, 0], kind="stable")
    close = np.diff(P[order, 0]) <= tol
    cand = np.unique(np.concatenate([order[:-1][close], order[1:][close]]))
    for a, b in sorted(cKDTree(P[cand]).query_pairs(tol)):
        return int(cand[a]), int(cand[b])
    return None


def _active(active: object, n: int) -> np.ndarray:
    if active is None:
        return np.arange(n)
    if not isinstance(active, np.ndarray):
        active = list(active)  # type: ignore[call-overload]
    arr = np.asarray(active)
    if arr.dtype == bool:
        if arr.shape != (n,):
            raise ValueError(f"active as a mask must have shape ({n},), got {arr.shape}")
        return np.flatnonzero(arr)
    arr = arr.ravel()
    if arr.size == 0:
        return np.zeros(0, dtype=np.int64)
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"active must hold integer indices, got {arr.tolist()}")
    bad = np.flatnonzero((arr < 0) | (arr >= n))
    if len(bad):
        raise ValueError(f"active index {int(arr[bad[0]])} out of range for {n} points")
    srt = np.sort(arr)
    dup = np.flatnonzero(srt[1:] == srt[:-1])
    if len(dup):
        raise ValueError(f"active has duplicate index {int(srt[dup[0]])}")
    return srt.astype(np.int64)


def _index(i: object, n: int, name: str = "i") -> int:
    if isinstance(i, bool) or not isinstance(i, int | np.integer) or not 0 <= i < n:
        raise ValueError(f"{name} must be an index in [0, {n}), got {i!r}")
    return int(i)


def _prepare(
    points: object, region: object, active: object
) -> tuple[np.ndarray, _Region, np.ndarray]:
    reg = _region(region)
    pts = _points_array(points)
    act = _active(active, len(pts))
    _check_points(pts, reg, None if active is None else act)
    return pts, reg, act


def validate_points(points: object, region: object = UNIT_SQUARE) -> np.ndarray:
    """Check ``points (n, 2)``: finite, inside the region (boundary ok, tolerance
    ``1e-9 diam``), no two closer than ``1e-12 diam``. Returns a float copy."""
    pts, _, _ = _prepare(points, region, None)
    return pts.copy()


# ------------------------------------------------------------------------------ cells

Poly = list[tuple[float, float, int]]


def _clip_cell(px: float, py: float, cand: list[tuple[float, int]], P: list, reg: _Region) -> Poly:
    """Cell of the generator at (px, py) against ``cand`` = sorted (d², j) pairs."""
    return pg.clip_cell_py(px, py, cand, P, reg.poly, reg.tol)


def _cells_small(P: list, reg: _Region, act: list[int]) -> list[Poly]:
    out = []
    for i in act:
        px, py = P[i]
        cand = sorted([((P[j][0] - px) ** 2 + (P[j][1] - py) ** 2, j) for j in act if j != i])
        out.append(_clip_cell(px, py, cand, P, reg))
    return out


def _cells_knn(pts: np.ndarray, reg: _Region, act: np.ndarray) -> list[Poly]:
    """Robust fallback: Python clipping against k nearest neighbours (k doubled as needed)."""
    sub = pts[act]
    tree = cKDTree(sub)
    P = pts.tolist()
    m = len(act)
    out = []
    for a, i in enumerate(act.tolist()):
        k = min(m, 16)
        while True:
            d, idx = tree.query(sub[a], k=k)
            d, idx = np.atleast_1d(d).tolist(), np.atleast_1d(idx).tolist()
            cand = [(dd * dd, int(act[j])) for dd, j in zip(d, idx, strict=True) if j != a]
            poly = _clip_cell(P[i][0], P[i][1], cand, P, reg)
            r2 = max(((x - P[i][0]) ** 2 + (y - P[i][1]) ** 2 for x, y, _ in poly), default=0.0)
            if k >= m or cand[-1][0] > 4.0 * r2:  # farther generators cannot clip
                break
            k = min(m, 2 * k)
        out.append(poly)
    return out


@dataclass(frozen=True)
class _Flat:
    """Cells of the active generators stored flat (see desim.polygon)."""

    act: np.ndarray  # (m,) global index of each cell's generator
    verts: np.ndarray  # (N, 2)
    labels: np.ndarray  # (N,) label of the edge leaving each vertex
    starts: np.ndarray  # (m,)
    counts: np.ndarray  # (m,)

    @staticmethod
    def from_polys(act: np.ndarray, polys: list[Poly]) -> _Flat:
        counts = np.array([len(p) for p in polys], dtype=np.int64)
        flat = [v for p in polys for v in p]
        verts = np.array([(x, y) for x, y, _ in flat], dtype=float).reshape(-1, 2)
        labels = np.array([lab for _, _, lab in flat], dtype=np.int64)
        return _Flat(act, verts, labels, np.cumsum(counts) - counts, counts)


def _cells_delaunay(pts: np.ndarray, reg: _Region, act: np.ndarray) -> _Flat:
    """All active cells from one Delaunay triangulation (see module doc)."""
    m = len(act)
    c0 = reg.centre
    verts, labels, starts, counts = pg.voronoi_flat(
        pts[act] - c0, reg.normals, reg.offsets - reg.normals @ c0, reg.tol, 8.0 * reg.diam
    )
    gl = np.where(labels >= m, -(10**9), act[np.clip(labels, 0, m - 1)])
    labels = np.where(labels < 0, labels, gl)
    verts += c0
    area = pg.areas_batch(verts, starts)
    if abs(float(area.sum()) - reg.area) > 1e-9 * reg.area or not np.all(area > 0):
        raise pg.Degenerate("cells do not partition the region")
    return _Flat(act, verts, labels, starts, counts)


def _flat_cells(pts: np.ndarray, reg: _Region, act: np.ndarray) -> _Flat:
    if len(act) <= _SMALL_N:
        return _Flat.from_polys(act, _cells_small(pts.tolist(), reg, act.tolist()))
    try:
        return _cells_delaunay(pts, reg, act)
    except pg.Degenerate:
        return _Flat.from_polys(act, _cells_knn(pts, reg, act))


def _split(flat: _Flat, n: int, readonly: bool = False) -> list[np.ndarray]:
    """Per-generator views into the flat vertex buffer (read-only views if ``readonly``)."""
    if readonly:
        flat.verts.setflags(write=False)  # views inherit it: one call instead of n
    out = [_EMPTY if readonly else _EMPTY.copy() for _ in range(n)]
    ends = (flat.starts + flat.counts).tolist()
    for i, s, e in zip(flat.act.tolist(), flat.starts.tolist(), ends, strict=True):
        out[i] = flat.verts[s:e]
    return out


def voronoi_cells(
    points: object, region: object = UNIT_SQUARE, active: object = None
) -> list[np.ndarray]:
    """Bounded Voronoi cells ``V_i(P, I)`` of eq. (1), one per point.

    Parameters
    ----------
    points : (n, 2) array_like
    region : (k, 2) array_like, convex (default :data:`UNIT_SQUARE`)
    active : None, int indices or bool mask (n,)
        The index set I (default all); cells of points not in I are empty ``(0, 2)``.

    Returns
    -------
    list of n arrays (k_i, 2), counter-clockwise.
    """
    pts, reg, act = _prepare(points, region, active)
    n = len(pts)
    if len(act) <= _SMALL_N:
        polys = _cells_small(pts.tolist(), reg, act.tolist())
        out = [_EMPTY.copy() for _ in range(n)]
        for i, poly in zip(act.tolist(), polys, strict=True):
            out[i] = np.array([(x, y) for x, y, _ in poly]).reshape(-1, 2)
        return out
    return _split(_flat_cells(pts, reg, act), n)


def voronoi_cell(
    points: object, i: int, region: object = UNIT_SQUARE, active: object = None
) -> np.ndarray:
    """One cell ``V_i(P, I)`` (eq. 1), ``(k, 2)`` CCW; empty ``(0, 2)`` if ``i`` not in I.

    Cost ~O(n log n) for the distance sort plus a few Python clips: the agent's own cell,
    computed every sensing tick.
    """
    pts, reg, act = _prepare(points, region, active)
    n = len(pts)
    i = _index(i, n)
    px, py = pts[i].tolist()
    if len(act) <= _SMALL_N:
        idx = act.tolist()
        if active is not None and i not in idx:
            return _EMPTY.copy()
        P = pts.tolist()
        cand = sorted([((P[j][0] - px) ** 2 + (P[j][1] - py) ** 2, j) for j in idx if j != i])
        poly = _clip_cell(px, py, cand, P, reg)
    else:
        if active is not None and not np.any(act == i):
            return _EMPTY.copy()
        poly = _cell_among_many(pts, i, act[act != i], reg)
    return np.array([(x, y) for x, y, _ in poly]).reshape(-1, 2)


def _cell_among_many(pts: np.ndarray, i: int, others: np.ndarray, reg: _Region) -> Poly:
    """One cell against many generators: clip by the nearest 24 first, more only if needed."""
    px, py = pts[i].tolist()
    d2 = ((pts[others] - pts[i]) ** 2).sum(axis=1)
    m = len(others)
    k = min(m, 24)
    while True:
        near = np.argpartition(d2, k - 1)[:k] if k < m else np.arange(m)
        near = near[np.argsort(d2[near], kind="stable")]
        js = others[near]
        cand = list(zip(d2[near].tolist(), js.tolist(), strict=True))
        P = dict(zip(js.tolist(), pts[js].tolist(), strict=True))
        poly = _clip_cell(px, py, cand, P, reg)  # type: ignore[arg-type]
        r2 = max(((x - px) ** 2 + (y - py) ** 2 for x, y, _ in poly), default=0.0)
        if k >= m or cand[-1][0] > 4.0 * r2:  # every farther bisector misses the cell
            return poly
        k = min(m, 4 * k)


def _neighbour_sets(flat: _Flat, reg: _Region, n: int) -> list[frozenset[int]]:
    nxt = pg.next_index(flat.starts, len(flat.verts))
    ln = np.linalg.norm(flat.verts[nxt] - flat.verts, axis=1)
    ok = (flat.labels >= 0) & (ln > reg.len_tol)
    owner = np.repeat(flat.act, flat.counts)[ok]
    other = flat.labels[ok]
    sets: list[set[int]] = [set() for _ in range(n)]
    for a, b in zip(owner.tolist(), other.tolist(), strict=True):
        sets[a].add(b)
        sets[b].add(a)  # frontier seen from one side suffices: symmetric by construction
    return [frozenset(s) for s in sets]


def neighbours(
    points: object, region: object = UNIT_SQUARE, active: object = None
) -> list[frozenset[int]]:
    """``N_i(P, I)``: generators whose cells share a frontier of non-zero length within Q.

    Frontiers shorter than ``1e-9 diam(Q)`` (e.g. the diagonal of four cocircular points)
    count as points. Inactive points have no neighbours.
    """
    pts, reg, act = _prepare(points, region, active)
    return _neighbour_sets(_flat_cells(pts, reg, act), reg, len(pts))


# ----------------------------------------------------------------------- tessellation


@dataclass(frozen=True, eq=False)
class Tessellation:
    """Cells and their moments for one configuration (eq. 1-2, Section II.C).

    Attributes
    ----------
    cells : tuple of n arrays (k_i, 2); empty ``(0, 2)`` for inactive points
    mass : (n,) ``∫_{V_i} φ``, 0 for inactive points
    centroid : (n, 2) ``C_{V_i}``; NaN rows for inactive points. A cell whose mass
        underflows to 0 (far in a Gaussian tail) gets its area centroid.
    cost : (n,) ``∫_{V_i} φ ||q - p_i||²``, 0 for inactive points
    total_cost : J(P, I) of eq. (2)
    """

    cells: tuple[np.ndarray, ...]
    mass: np.ndarray
    centroid: np.ndarray
    cost: np.ndarray
    total_cost: float


def _batch_moments(density: Density, flat: _Flat, about: np.ndarray):
    fn = getattr(density, "cell_moments", None)
    if fn is not None:
        return fn(flat.verts, flat.starts, about)
    m = np.zeros(len(flat.act))
    f = np.zeros((len(flat.act), 2))
    s = np.zeros(len(flat.act))
    for k, (st, c) in enumerate(zip(flat.starts.tolist(), flat.counts.tolist(), strict=True)):
        mass, first, second = density.moments(flat.verts[st : st + c])
        a = about[k]
        first = np.asarray(first, dtype=float)
        m[k], f[k] = mass, first - mass * a
        s[k] = second - 2.0 * float(a @ first) + float(a @ a) * mass
    return m, f, s


def tessellate(
    points: object, region: object = UNIT_SQUARE, density: object = None, active: object = None
) -> Tessellation:
    """Cells, masses, centroids and costs of all active generators in one pass.

    ``density`` is anything :func:`desim.density.as_density` accepts (None = uniform).
    This is the engine's hot path; see ``benchmarks/geometry.py`` for timings.
    """
    pts, reg, act = _prepare(points, region, active)
    dens = as_density(density)
    n = len(pts)
    mass = np.zeros(n)
    centroid = np.full((n, 2), np.nan)
    cost = np.zeros(n)
    if len(act) <= _SMALL_N and type(dens) is Uniform:
        P = pts.tolist()
        polys = _cells_small(P, reg, act.tolist())
        cells = [_EMPTY] * n
        v = float(dens.value)
        for i, poly in zip(act.tolist(), polys, strict=True):
            a, fx, fy, s2 = pg.moments_py(poly, P[i][0], P[i][1])
            cells[i] = np.array([(x, y) for x, y, _ in poly]).reshape(-1, 2)
            cells[i].setflags(write=False)
            mass[i], cost[i] = v * a, v * s2
            centroid[i] = (P[i][0] + fx / a, P[i][1] + fy / a)
        return _freeze(tuple(cells), mass, centroid, cost)
    flat = _flat_cells(pts, reg, act)
    if len(act):
        gen = pts[act]
        m, f, s = _batch_moments(dens, flat, gen)
        mass[act], cost[act] = m, s
        with np.errstate(invalid="ignore", divide="ignore"):
            c = gen + f / m[:, None]
        zero = ~(m > 0)
        if zero.any():
            area, af, _ = pg.moments_batch(flat.verts, flat.starts, gen)
            c[zero] = gen[zero] + af[zero] / area[zero, None]
        centroid[act] = c
    return _freeze(tuple(_split(flat, n, readonly=True)), mass, centroid, cost)


def _freeze(cells, mass, centroid, cost) -> Tessellation:
    """Read-only arrays (the cells already are) in an immutable value object."""
    for arr in (mass, centroid, cost):
        arr.setflags(write=False)
    return Tessellation(cells, mass, centroid, cost, float(cost.sum()))


def cell_centroids(
    points: object, region: object = UNIT_SQUARE, density: object = None, active: object = None
) -> np.ndarray:
    """Centroids ``C_{V_i}`` (n, 2) of the cells (Section II.C); NaN rows for inactive."""
    return tessellate(points, region, density, active).centroid.copy()


def coverage_cost(
    points: object, region: object = UNIT_SQUARE, density: object = None, active: object = None
) -> float:
    """``J(P, I) = Σ_i ∫_{V_i(P, I)} φ(q) ||q - p_i||² dq`` (eq. 2)."""
    return tessellate(points, region, density, active).total_cost


# ------------------------------------------------------------------------- eq. (5)


@dataclass(frozen=True)
class MoveCostTerms:
    """The two lines of eq. (5) for helper ``helper`` moving to a target.

    ``line1`` = J_ij (computed by the requester ``j``), ``line2`` = J_ji (computed by the
    helper). ``j`` is the agent whose cell ``V_j(P, I \\ {helper})`` contains the target
    (-1 if the helper is alone).
    """

    line1: float
    line2: float
    j: int
    helper: int

    @property
    def delta(self) -> float:
        """``line1 - line2``; equals ``J(P', I) - J(P, I)`` under the exact scope."""
        return self.line1 - self.line2

    @property
    def move(self) -> bool:
        """The seed's criterion: move iff ``line1 < line2``."""
        return self.line1 < self.line2


def _target(target: object, reg: _Region) -> tuple[float, float]:
    t = np.asarray(target, dtype=float)
    if t.shape != (2,) or not np.all(np.isfinite(t)):
        raise ValueError(f"target must be a finite point of shape (2,), got {target!r}")
    if np.max(reg.normals @ t - reg.offsets) > reg.tol * 1e3:
        raise ValueError(f"target {t.tolist()} is outside the region")
    return float(t[0]), float(t[1])


def _eq5_lines(
    pts: np.ndarray, reg: _Region, dens: Density, i: int, tgt: tuple[float, float], K: np.ndarray
) -> tuple[float, float]:
    """(line1, line2) of eq. (5) with generator set K (which contains i); see docs/reading.md 3.3.

    With V = V_i(P, K), V' = V_i(P', K), W = V ∩ V' and ψ_{K\\i} integrated cell by cell
    over V_k(P, K \\ {i}):  line1 = ∫_{V'} ψ(q,p') - ∫_{V'} ψ_{K\\i} + ∫_W ψ_{K\\i}  and
    line2 = ∫_V ψ(q,p_i) - ∫_V ψ_{K\\i} + ∫_W ψ_{K\\i}  (∫_{A\\B} = ∫_A - ∫_{A∩B}).
    """
    P = pts.tolist()
    others = [k for k in K.tolist() if k != i]
    # A target on another generator k: i would share k's cell, covering nothing k does
    # not, so V' is empty (line1 = 0) and line1 - line2 = J(P \ i) - J(P) >= 0, which
    # is exactly ΔJ.  (Seen in runs: a re-request naming a p* a helper already holds.)
    occupied = any((P[k][0] - tgt[0]) ** 2 + (P[k][1] - tgt[1]) ** 2 <= reg.tol**2 for k in others)
    px, py = P[i]

    def cell_of(x: float, y: float) -> Poly:
        cand = sorted(((P[k][0] - x) ** 2 + (P[k][1] - y) ** 2, k) for k in others)
        return _clip_cell(x, y, cand, P, reg)

    V, V2 = cell_of(px, py), ([] if occupied else cell_of(*tgt))
    W = pg.intersect_py(V2, [(x, y) for x, y, _ in V]) if V and V2 else []
    # Each term: (polygon, reference point, weight in line1, weight in line2).
    terms: list[tuple[Poly, tuple[float, float], float, float]] = [
        (V2, tgt, 1.0, 0.0),
        (V, (px, py), 0.0, 1.0),
    ]
    if others:
        flat = _flat_cells(pts, reg, np.array(others, dtype=np.int64))
        pieces = [(q, s1, s2) for q, s1, s2 in ((V2, -1.0, 0.0), (V, 0.0, -1.0), (W, 1.0, 1.0))]
        boxes = [_bbox(q) for q, _, _ in pieces]
        ends = (flat.starts + flat.counts).tolist()
        for k, st, en in zip(others, flat.starts.tolist(), ends, strict=True):
            cv = flat.verts[st:en]
            cbox = (*cv.min(axis=0).tolist(), *cv.max(axis=0).tolist())
            for (piece, s1, s2), box in zip(pieces, boxes, strict=True):
                if box is None or not _overlap(box, cbox):
                    continue
                inter = pg.intersect_py(piece, cv.tolist())
                terms.append((inter, (P[k][0], P[k][1]), s1, s2))
    terms = [t for t in terms if len(t[0]) >= 3]
    if not terms:
        return 0.0, 0.0
    fl = _Flat.from_polys(np.arange(len(terms)), [t[0] for t in terms])
    _, _, second = _batch_moments(dens, fl, np.array([t[1] for t in terms]))
    w1 = np.array([t[2] for t in terms])
    w2 = np.array([t[3] for t in terms])
    return float(w1 @ second), float(w2 @ second)


def _bbox(poly: Poly) -> tuple[float, float, float, float] | None:
    if len(poly) < 3:
        return None
    xs = [x for x, _, _ in poly]
    ys = [y for _, y, _ in poly]
    return min(xs), min(ys), max(xs), max(ys)


def _overlap(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]


def _eq5_prepare(points, region, density, i, target, known):
    pts, reg, K = _prepare(points, region, known)
    i = _index(i, len(pts))
    if not np.any(K == i):
        raise ValueError(f"known must contain the helper i = {i}, got {K.tolist()}")
    return pts, reg, as_density(density), i, _target(target, reg), K


def move_cost_line1(
    points: object, region: object, density: object, i: int, target: object, known: object = None
) -> float:
    """Line 1 of eq. (5), J_ij: ``∫_{V'∩V} ψ(q,p')φ + ∫_{V'\\V} [ψ(q,p') - ψ_{K\\i}(P,q)]φ``.

    ``V = V_i(P, K)``, ``V' = V_i(P', K)`` with ``P'`` = P with ``p_i`` at ``target``;
    ``K = known`` (indices, default all points) must contain ``i``.
    """
    pts, reg, dens, i, tgt, K = _eq5_prepare(points, region, density, i, target, known)
    return _eq5_lines(pts, reg, dens, i, tgt, K)[0]


def move_cost_line2(
    points: object, region: object, density: object, i: int, target: object, known: object = None
) -> float:
    """Line 2 of eq. (5), J_ji: ``∫_{V∩V'} ψ(q,p_i)φ + ∫_{V\\V'} [ψ(q,p_i) - ψ_{K\\i}(P,q)]φ``.

    Same conventions as :func:`move_cost_line1`.
    """
    pts, reg, dens, i, tgt, K = _eq5_prepare(points, region, density, i, target, known)
    return _eq5_lines(pts, reg, dens, i, tgt, K)[1]


def move_cost_terms(
    points: object,
    region: object,
    density: object,
    i: int,
    target: object,
    scope: str = "exact",
    active: object = None,
) -> MoveCostTerms:
    """Both lines of eq. (5) for helper ``i`` moving to ``target`` (docs/reading.md 3.3).

    scope="exact": both lines use K = I, so ``delta == J(P', I) - J(P, I)``.
    scope="local": ``j`` = owner of the target in ``V(P, I \\ {i})``; line 1 (by j) uses
    ``{i, j} ∪ N_j(P, I)``, line 2 (by i) uses ``{i, j} ∪ N_i(P, I)``.
    """
    if scope not in ("exact", "local"):
        raise ValueError(f"scope must be 'exact' or 'local', got {scope!r}")
    pts, reg, dens, i, tgt, I = _eq5_prepare(points, region, density, i, target, active)
    others = I[I != i]
    if len(others):
        d2 = ((pts[others] - np.array(tgt)) ** 2).sum(axis=1)
        j = int(others[np.argmin(d2)])  # lowest index among equidistant owners
    else:
        j = -1
    if scope == "exact":
        l1, l2 = _eq5_lines(pts, reg, dens, i, tgt, I)
        return MoveCostTerms(l1, l2, j, i)
    if j < 0:
        raise ValueError(f"scope='local' needs another active agent besides i = {i}")
    nb = _neighbour_sets(_flat_cells(pts, reg, I), reg, len(pts))
    K1 = np.array(sorted({i, j, *nb[j]}), dtype=np.int64)
    K2 = np.array(sorted({i, j, *nb[i]}), dtype=np.int64)
    l1 = _eq5_lines(pts, reg, dens, i, tgt, K1)[0]
    l2 = _eq5_lines(pts, reg, dens, i, tgt, K2)[1]
    return MoveCostTerms(l1, l2, j, i)


# ------------------------------------------------------------------------- obstacles


def project_outside_discs(point: ArrayLike, centres: ArrayLike, radii: ArrayLike) -> np.ndarray:
    """Nearest point to ``point (2,)`` outside every open disc ``(centres (m, 2), radii (m,))``.

    docs/reading.md 3.1: a goal inside a static obstacle moves to the obstacle's boundary. A point
    already outside (or on a boundary) is returned unchanged. With overlapping discs the
    answer is the nearest point of the boundary of their union: a radial projection onto
    one circle or an intersection point of two circles. A point at a disc's exact centre is
    pushed along +x (every direction is equally near). The result may lie outside Q.
    """
    p = np.asarray(point, dtype=float)
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise ValueError(f"point must be a finite point of shape (2,), got {point!r}")
    c = np.asarray(centres, dtype=float).reshape(-1, 2) if np.size(centres) else np.zeros((0, 2))
    r = np.asarray(radii, dtype=float).reshape(-1)
    if len(r) != len(c):
        raise ValueError(f"radii must have shape ({len(c)},), got {np.shape(radii)}")
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(r))) or np.any(r <= 0):
        raise ValueError(f"centres must be finite and radii finite and > 0, got radii {r.tolist()}")
    if len(c) == 0:
        return p.copy()
    d = np.hypot(*(p - c).T)
    if not np.any(d < r):
        return p.copy()
    u = np.where(d[:, None] > 0, (p - c) / np.where(d > 0, d, 1.0)[:, None], [1.0, 0.0])
    cand = [c + r[:, None] * u]
    for a in range(len(c)):
        for b in range(a + 1, len(c)):
            cand.append(_circle_intersections(c[a], r[a], c[b], r[b]))
    q = np.vstack(cand)
    free = np.all(
        np.hypot(*(q[:, None, :] - c[None]).transpose(2, 0, 1)) >= r * (1 - 1e-12), axis=1
    )
    if free.any():  # rounding could in principle reject every candidate
        q = q[free]
    return q[np.argmin(np.hypot(*(q - p).T))].copy()


def _circle_intersections(c0: np.ndarray, r0: float, c1: np.ndarray, r1: float) -> np.ndarray:
    dv = c1 - c0
    d = float(np.hypot(*dv))
    if d == 0 or d > r0 + r1 or d < abs(r0 - r1):
        return np.zeros((0, 2))
    a = (r0 * r0 - r1 * r1 + d * d) / (2 * d)
    h = math.sqrt(max(r0 * r0 - a * a, 0.0))
    m = c0 + a * dv / d
    perp = np.array([-dv[1], dv[0]]) / d
    return np.array([m + h * perp, m - h * perp])
