"""Exact coverage geometry: bounded Voronoi cells, neighbours and their moments.

Seed Sections II-III, docs/reading.md 3.1, 3.3. Q is a convex polygon (default the unit square),
``P (n, 2)`` the positions, ``I`` the active index set. All functions are pure numpy/scipy.

* ``V_i(P, I)`` (eq. 1) is Q clipped by one bisector half-plane per competing generator.
  Up to ``desim.sizes.DIRECT_CELLS`` active points each cell is clipped directly
  (compiled, nearest generators first, stopping once
  ``||p_j - p_i|| > 2 max_{q in V} ||q - p_i||``); above,
  one ``scipy.spatial.Delaunay`` of the points plus four far sentinels gives every cell as
  the circumcentres of its fan of triangles, and only cells poking out of Q are clipped
  (vectorized). Both paths label each cell edge with the generator across it, which gives
  ``N_i`` (frontiers shorter than ``1e-9 diam(Q)`` count as points).
* :func:`tessellate` returns cells, masses, centroids and per-cell costs (eq. 2) in one
  pass; densities come from :mod:`desim.density`.
* :func:`project_outside_discs` moves a goal out of the static obstacles.

Q and P are validated by :mod:`desim.region`; the eq. (5) terms built on these cells live
in :mod:`desim.movecost`.  The cell kernels (:func:`clip_cell`, :func:`flat_cells`,
:class:`FlatCells`, :func:`neighbour_sets`, :func:`batch_moments`) are public for that module.

Polygons are float arrays ``(k, 2)``, counter-clockwise, no repeated closing vertex; an
empty cell is ``(0, 2)``. Bad input raises a one-line ``ValueError`` naming the argument.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from desim import polygon as pg
from desim.density import Density, Uniform, as_density
from desim.kernels import poly as kpoly
from desim.region import UNIT_SQUARE, Region, check_index, prepare
from desim.sizes import DIRECT_CELLS

__all__ = [
    "FlatCells",
    "Poly",
    "Tessellation",
    "batch_moments",
    "cell_centroids",
    "clip_cell",
    "coverage_cost",
    "flat_cells",
    "neighbour_sets",
    "neighbours",
    "project_outside_discs",
    "tessellate",
    "tessellate_valid",
    "voronoi_cell",
    "voronoi_cells",
]

_SMALL_N = DIRECT_CELLS  # direct clipping up to this many active points (desim.sizes)
_EMPTY = np.zeros((0, 2))
_EMPTY.setflags(write=False)


# ------------------------------------------------------------------------------ cells

Poly = list[tuple[float, float, int]]


def clip_cell(px: float, py: float, cand: list[tuple[float, int]], P: list, reg: Region) -> Poly:
    """Cell of the generator at (px, py) against ``cand`` = sorted (d², j) pairs."""
    return pg.clip_cell_py(px, py, cand, P, reg.poly, reg.tol)


def _cells_knn(pts: np.ndarray, reg: Region, act: np.ndarray) -> list[Poly]:
    """Robust fallback: Python clipping against k nearest neighbours (k doubled as needed)."""
    from scipy.spatial import cKDTree  # lazily: scipy.spatial costs ~0.3 s of CPU per process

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
            poly = clip_cell(P[i][0], P[i][1], cand, P, reg)
            r2 = max(((x - P[i][0]) ** 2 + (y - P[i][1]) ** 2 for x, y, _ in poly), default=0.0)
            if k >= m or cand[-1][0] > 4.0 * r2:  # farther generators cannot clip
                break
            k = min(m, 2 * k)
        out.append(poly)
    return out


@dataclass(frozen=True)
class FlatCells:
    """Cells of the active generators stored flat (see desim.polygon)."""

    act: np.ndarray  # (m,) global index of each cell's generator
    verts: np.ndarray  # (N, 2)
    labels: np.ndarray  # (N,) label of the edge leaving each vertex
    starts: np.ndarray  # (m,)
    counts: np.ndarray  # (m,)

    @staticmethod
    def from_polys(act: np.ndarray, polys: list[Poly]) -> FlatCells:
        counts = np.array([len(p) for p in polys], dtype=np.int64)
        flat = [v for p in polys for v in p]
        verts = np.array([(x, y) for x, y, _ in flat], dtype=float).reshape(-1, 2)
        labels = np.array([lab for _, _, lab in flat], dtype=np.int64)
        return FlatCells(act, verts, labels, np.cumsum(counts) - counts, counts)


def _cells_delaunay(pts: np.ndarray, reg: Region, act: np.ndarray) -> FlatCells:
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
    return FlatCells(act, verts, labels, starts, counts)


def flat_cells(pts: np.ndarray, reg: Region, act: np.ndarray) -> FlatCells:
    if len(act) <= _SMALL_N:
        # compiled clipping (desim.kernels.poly), the cells of clip_cell vertex for vertex
        verts, labels, starts, counts = kpoly.cells_flat(pts, act, reg.verts, reg.labels, reg.tol)
        return FlatCells(act, verts, labels, starts, counts)
    try:
        return _cells_delaunay(pts, reg, act)
    except pg.Degenerate:
        return FlatCells.from_polys(act, _cells_knn(pts, reg, act))


def _split(flat: FlatCells, n: int, readonly: bool = False) -> list[np.ndarray]:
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
    pts, reg, act = prepare(points, region, active)
    return _split(flat_cells(pts, reg, act), len(pts))


def voronoi_cell(
    points: object, i: int, region: object = UNIT_SQUARE, active: object = None
) -> np.ndarray:
    """One cell ``V_i(P, I)`` (eq. 1), ``(k, 2)`` CCW; empty ``(0, 2)`` if ``i`` not in I.

    Cost ~O(n log n) for the distance sort plus a few Python clips: the agent's own cell,
    computed every sensing tick.
    """
    pts, reg, act = prepare(points, region, active)
    n = len(pts)
    i = check_index(i, n)
    px, py = pts[i].tolist()
    if len(act) <= _SMALL_N:
        idx = act.tolist()
        if active is not None and i not in idx:
            return _EMPTY.copy()
        P = pts.tolist()
        cand = sorted([((P[j][0] - px) ** 2 + (P[j][1] - py) ** 2, j) for j in idx if j != i])
        poly = clip_cell(px, py, cand, P, reg)
    else:
        if active is not None and not np.any(act == i):
            return _EMPTY.copy()
        poly = _cell_among_many(pts, i, act[act != i], reg)
    return np.array([(x, y) for x, y, _ in poly]).reshape(-1, 2)


def _cell_among_many(pts: np.ndarray, i: int, others: np.ndarray, reg: Region) -> Poly:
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
        poly = clip_cell(px, py, cand, P, reg)  # type: ignore[arg-type]
        r2 = max(((x - px) ** 2 + (y - py) ** 2 for x, y, _ in poly), default=0.0)
        if k >= m or cand[-1][0] > 4.0 * r2:  # every farther bisector misses the cell
            return poly
        k = min(m, 4 * k)


def neighbour_sets(flat: FlatCells, reg: Region, n: int) -> list[frozenset[int]]:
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
    pts, reg, act = prepare(points, region, active)
    return neighbour_sets(flat_cells(pts, reg, act), reg, len(pts))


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


def batch_moments(density: Density, flat: FlatCells, about: np.ndarray):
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
    pts, reg, act = prepare(points, region, active)
    return tessellate_valid(pts, reg, as_density(density), act)


def tessellate_valid(pts: np.ndarray, reg: Region, dens: Density, act: np.ndarray) -> Tessellation:
    """:func:`tessellate` on inputs already valid: ``pts (n, 2)`` finite and inside Q, no
    two of ``act`` (sorted int64 indices) coincident, ``reg`` and ``dens`` prepared.

    The engine's per-sample entry (desim.world.World.tessellation): its positions are
    clamped into Q and separated when they coincide, so checking them again at every
    recorded sample was a fifth of the tessellation's cost.
    """
    n = len(pts)
    mass = np.zeros(n)
    centroid = np.full((n, 2), np.nan)
    cost = np.zeros(n)
    flat = flat_cells(pts, reg, act)
    if len(act) <= _SMALL_N and type(dens) is Uniform:
        # a few cells: one compiled shoelace call each beats the batched numpy form
        v = float(dens.value)
        ends = (flat.starts + flat.counts).tolist()
        P = pts.tolist()
        for i, st, e in zip(act.tolist(), flat.starts.tolist(), ends, strict=True):
            a, fx, fy, s2 = kpoly.uniform_moments(flat.verts[st:e], P[i][0], P[i][1])
            mass[i], cost[i] = v * a, v * s2
            centroid[i] = (P[i][0] + fx / a, P[i][1] + fy / a)
        return _freeze(tuple(_split(flat, n, readonly=True)), mass, centroid, cost)
    if len(act):
        gen = pts[act]
        m, f, s = batch_moments(dens, flat, gen)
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
