"""Convex-polygon kernels: half-plane clipping, exact uniform moments, batched Voronoi cells.

These are the building blocks of the bounded Voronoi cells of eq. (1) (a cell is the region
Q clipped by one half-plane per competing generator) and of the closed-form integrals used
for a uniform density in eq. (2) (docs/reading.md 3.1); :func:`voronoi_flat` builds all cells at
once from one Delaunay triangulation. desim.geometry is the public, validated API on top.
Two flavours of each kernel exist:

* a plain-Python one on lists of ``(x, y, label)`` tuples, which beats numpy for the
  handful of vertices of a single cell (numpy's per-call overhead is ~1 µs);
* a vectorized one on a *batch* of polygons stored flat: ``verts (N, 2)`` with the
  polygons concatenated, ``starts (c,)`` the index of each polygon's first vertex.

Polygons are counter-clockwise, without a repeated closing vertex. Each vertex carries an
integer *label* naming the edge that leaves it (a generator index for a bisector edge,
``-(e + 1)`` for edge ``e`` of the region), which is how Voronoi neighbours are read off.

One concept; each plain-Python kernel sits next to its batched numpy twin, which the
tests hold equal.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "Degenerate",
    "clip_cell_py",
    "clip_halfplane",
    "convex_intersection",
    "polygon_area",
    "voronoi_flat",
]

_EMPTY = np.zeros((0, 2))
_EMPTY.setflags(write=False)


def _as_poly(poly: object, name: str = "poly") -> np.ndarray:
    try:
        arr = np.asarray(poly, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of shape (k, 2), got {poly!r}") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (k, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite vertices: {arr.tolist()}")
    return arr


def _scale(poly: np.ndarray) -> float:
    return float(np.max(np.abs(poly))) if len(poly) else 0.0


def clip_halfplane(poly: object, normal: object, offset: float) -> np.ndarray:
    """Keep the part of a convex polygon inside the half-plane ``{q : normal · q <= offset}``.

    Parameters
    ----------
    poly : array_like, shape (k, 2)
        Convex polygon, counter-clockwise, no repeated closing vertex; ``(0, 2)`` is empty.
    normal : array_like, shape (2,)
        Outward normal of the half-plane (need not be unit length; must be non-zero).
    offset : float
        The half-plane is ``normal · q <= offset``.

    Returns
    -------
    numpy.ndarray, shape (k', 2)
        The clipped polygon (counter-clockwise), or shape ``(0, 2)`` if less than a
        non-degenerate triangle is left. Vertices within a relative ``1e-12`` of the line
        count as on it, so clipping never creates near-duplicate vertices.
    """
    arr = _as_poly(poly)
    nrm = np.asarray(normal, dtype=float)
    if nrm.shape != (2,) or not np.all(np.isfinite(nrm)) or not np.any(nrm):
        raise ValueError(f"normal must be a finite non-zero vector of shape (2,), got {normal!r}")
    if not np.isfinite(offset):
        raise ValueError(f"offset must be finite, got {offset!r}")
    if len(arr) < 3:
        return _EMPTY.copy()
    nx, ny = float(nrm[0]), float(nrm[1])
    tol = 1e-12 * (abs(nx) + abs(ny)) * max(_scale(arr), abs(offset) / max(abs(nx), abs(ny)))
    out = clip_py([(x, y, 0) for x, y in arr.tolist()], nx, ny, float(offset), 0, tol)
    if len(out) < 3:
        return _EMPTY.copy()
    return np.array([(x, y) for x, y, _ in out])


def clip_py(
    poly: list[tuple[float, float, int]], nx: float, ny: float, off: float, label: int, tol: float
) -> list[tuple[float, float, int]]:
    """Sutherland-Hodgman step on one convex polygon of ``(x, y, label)`` tuples.

    Keeps ``nx*x + ny*y - off <= tol``. A vertex within ``tol`` of the line is kept as is
    and no intersection point is created next to it. The new edge along the line gets
    ``label``; kept pieces of old edges keep theirs. Returns ``poly`` itself (same object)
    when nothing is cut, and ``[]`` when nothing with an interior is left.
    """
    s = [nx * x + ny * y - off for x, y, _ in poly]
    if max(s) <= tol:
        return poly
    if min(s) >= -tol:
        return []
    out: list[tuple[float, float, int]] = []
    for pa, pb, sa, sb in zip(poly, poly[1:] + poly[:1], s, s[1:] + s[:1], strict=True):
        if sa < -tol:
            out.append(pa)
            if sb > tol:
                t = sa / (sa - sb)
                out.append((pa[0] + t * (pb[0] - pa[0]), pa[1] + t * (pb[1] - pa[1]), label))
        elif sa <= tol:
            # On the line: the edge leaving it runs along the line if the next vertex is out.
            out.append((pa[0], pa[1], label) if sb > tol else pa)
        elif sb < -tol:
            t = sa / (sa - sb)
            out.append((pa[0] + t * (pb[0] - pa[0]), pa[1] + t * (pb[1] - pa[1]), pa[2]))
    return out


def area_py(poly: list[tuple[float, float, int]]) -> float:
    """Signed area (positive for counter-clockwise) of a tuple polygon."""
    acc = 0.0
    xp, yp, _ = poly[-1]
    for x, y, _ in poly:
        acc += xp * y - x * yp
        xp, yp = x, y
    return 0.5 * acc


def polygon_area(poly: object) -> float:
    """Area of a counter-clockwise polygon ``(k, 2)`` (shoelace formula); 0 if empty."""
    arr = _as_poly(poly)
    if len(arr) < 3:
        return 0.0
    x, y = arr[:, 0], arr[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def convex_intersection(a: object, b: object) -> np.ndarray:
    """Intersection of two convex counter-clockwise polygons ``(k, 2)`` and ``(l, 2)``.

    Clips ``a`` by the supporting half-plane of every edge of ``b``. Returns ``(0, 2)`` if
    the intersection has no interior.
    """
    pa, pb = _as_poly(a, "a"), _as_poly(b, "b")
    if len(pa) < 3 or len(pb) < 3:
        return _EMPTY.copy()
    out = intersect_py([(x, y, 0) for x, y in pa.tolist()], pb.tolist())
    if len(out) < 3:
        return _EMPTY.copy()
    return np.array([(x, y) for x, y, _ in out])


def intersect_py(
    poly: list[tuple[float, float, int]], other: list[list[float]] | list[tuple[float, float]]
) -> list[tuple[float, float, int]]:
    """Clip a tuple polygon by every edge of the convex CCW vertex list ``other``."""
    scale = max(max(abs(x), abs(y)) for x, y, _ in poly)
    k = len(other)
    for e in range(k):
        x0, y0 = other[e]
        x1, y1 = other[e + 1 if e + 1 < k else 0]
        nx, ny = y1 - y0, x0 - x1  # outward normal of a CCW edge
        norm = abs(nx) + abs(ny)
        if norm == 0.0:
            continue
        poly = clip_py(poly, nx, ny, nx * x0 + ny * y0, -(e + 1), 1e-12 * norm * scale)
        if len(poly) < 3:
            return []
    return poly


# --------------------------------------------------------------------- batched (numpy)


def next_index(starts: np.ndarray, n_total: int) -> np.ndarray:
    """Index of the next vertex (cyclically within its polygon) for flat batch storage."""
    nxt = np.arange(1, n_total + 1)
    ends = np.append(starts[1:], n_total)
    nxt[ends - 1] = starts
    return nxt


def clip_batch(
    verts: np.ndarray,
    labels: np.ndarray,
    starts: np.ndarray,
    normal: np.ndarray,
    offset: float,
    label: int,
    tol: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorized :func:`clip_py` of a batch of convex polygons by one half-plane.

    Parameters
    ----------
    verts : (N, 2) float array, labels : (N,) int array
        Polygons stored flat; every polygon has at least one vertex.
    starts : (c,) int array
        Index of each polygon's first vertex (increasing, ``starts[0] == 0``).
    normal : (2,), offset : float
        Keep ``normal · q - offset <= tol``.
    label : int
        Label of the new edges along the clipping line.

    Returns
    -------
    verts (N', 2), labels (N',), counts (c,)
        The clipped polygons in the same order; a polygon may come out with fewer than
        three vertices (fully clipped), which the caller must treat as empty.
    """
    n_total = len(verts)
    nxt = next_index(starts, n_total)
    s = verts @ normal - offset
    s_n = s[nxt]
    inside = s < -tol
    outside = s > tol
    keep = ~outside
    cross = (inside & (s_n > tol)) | (outside & (s_n < -tol))
    lab_keep = np.where(~inside & (s_n > tol), label, labels)
    ci = np.flatnonzero(cross)
    t = s[ci] / (s[ci] - s_n[ci])
    x_pts = verts[ci] + t[:, None] * (verts[nxt[ci]] - verts[ci])
    x_lab = np.where(inside[ci], label, labels[ci])
    per = keep.astype(np.int64) + cross
    pos = np.cumsum(per) - per
    total = int(pos[-1] + per[-1]) if n_total else 0
    out_v = np.empty((total, 2))
    out_l = np.empty(total, dtype=labels.dtype)
    kk = np.flatnonzero(keep)
    out_v[pos[kk]] = verts[kk]
    out_l[pos[kk]] = lab_keep[kk]
    xi = pos[ci] + keep[ci]
    out_v[xi] = x_pts
    out_l[xi] = x_lab
    counts = np.add.reduceat(per, starts) if len(starts) else np.zeros(0, np.int64)
    return out_v, out_l, counts


def moments_batch(
    verts: np.ndarray, starts: np.ndarray, about: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact uniform (φ = 1) moments of a batch of polygons, about one point each.

    Parameters
    ----------
    verts : (N, 2), starts : (c,)
        Flat batch of counter-clockwise polygons, each with at least 3 vertices.
    about : (c, 2)
        Reference point ``a`` of each polygon.

    Returns
    -------
    area (c,), first (c, 2), second (c,)
        ``|V|``, ``∫_V (q - a) dq`` and ``∫_V ||q - a||² dq`` (shoelace formulas, summed per
        polygon with ``np.add.reduceat``).
    """
    n_total = len(verts)
    counts = np.diff(np.append(starts, n_total))
    rel = verts - np.repeat(about, counts, axis=0)
    nxt = next_index(starts, n_total)
    x0, y0 = rel[:, 0], rel[:, 1]
    x1, y1 = x0[nxt], y0[nxt]
    c = x0 * y1 - x1 * y0
    stack = np.empty((4, n_total))
    stack[0] = c
    stack[1] = (x0 + x1) * c
    stack[2] = (y0 + y1) * c
    stack[3] = c * (x0 * (x0 + x1) + x1 * x1 + y0 * (y0 + y1) + y1 * y1)
    sums = np.add.reduceat(stack, starts, axis=1)
    return 0.5 * sums[0], sums[1:3].T / 6.0, sums[3] / 12.0


def areas_batch(verts: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Signed areas (c,) of a flat batch of polygons (shoelace)."""
    nxt = next_index(starts, len(verts))
    x, y = verts[:, 0], verts[:, 1]
    return 0.5 * np.add.reduceat(x * y[nxt] - x[nxt] * y, starts)


# ----------------------------------------------------------------- Voronoi cells


def clip_cell_py(
    px: float,
    py: float,
    cand: list[tuple[float, int]],
    P: list[list[float]],
    region: list[tuple[float, float, int]],
    tol: float,
) -> list[tuple[float, float, int]]:
    """Bounded Voronoi cell (eq. 1) of the generator at ``(px, py)``, in plain Python.

    ``cand`` lists the competing generators as ``(squared distance, index j)`` sorted by
    distance, ``P[j]`` their positions, ``region`` the labelled region polygon. Clips by
    the bisector half-plane of each; stops once ``d_j > 2 max_{q in V} ||q - p||`` since
    farther bisectors miss the cell. Bisector edges are labelled ``j``. ``[]`` if empty.
    """
    poly = region
    clip = clip_py
    if len(cand) <= 4:  # too few to be worth the early-exit bookkeeping
        for d2, j in cand:
            qx, qy = P[j]
            nx, ny = qx - px, qy - py
            poly = clip(
                poly, nx, ny, 0.5 * (nx * (px + qx) + ny * (py + qy)), j, tol * math.sqrt(d2)
            )
            if not poly:
                return []
        return poly
    r2 = max((x - px) ** 2 + (y - py) ** 2 for x, y, _ in poly)
    for d2, j in cand:
        if d2 > 4.0 * r2:
            break  # the bisector of every farther generator misses the cell's disc
        qx, qy = P[j]
        nx, ny = qx - px, qy - py
        new = clip(poly, nx, ny, 0.5 * (nx * (px + qx) + ny * (py + qy)), j, tol * math.sqrt(d2))
        if new is not poly:
            if not new:
                return []
            poly = new
            r2 = max((x - px) ** 2 + (y - py) ** 2 for x, y, _ in poly)
    return poly


class Degenerate(Exception):
    """The fast path cannot handle this input (the caller falls back to plain clipping)."""


def voronoi_flat(
    X: np.ndarray, normals: np.ndarray, offsets: np.ndarray, tol: float, radius: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bounded Voronoi cells of all generators ``X (m, 2)`` in a convex region, vectorized.

    The region is ``{q : normals @ q <= offsets}`` (outward unit normals ``(k, 2)``); it must
    lie within ``radius / 8`` of the origin (callers centre their coordinates). One
    ``scipy.spatial.Delaunay`` of X plus four sentinels at distance ~radius makes every
    cell bounded; the sentinels are farther from any point of the region than any
    generator, so inside the region the cells are exact. A cell is the circumcentres of
    its fan of triangles in angular order; cells with a vertex outside the region are then
    clipped by each region edge (vectorized Sutherland-Hodgman).

    Returns
    -------
    verts (N, 2), labels (N,), starts (m,), counts (m,)
        Flat cells; a label is the local index of the generator across the edge (>= m for a
        sentinel, which cannot survive clipping), or ``-(e + 1)`` for region edge e.

    Raises
    ------
    Degenerate
        If qhull merges points or produces a flat triangle, or a cell degenerates.
    """
    m = len(X)
    sent = radius * np.array([[1.0, 0.3], [-0.3, 1.0], [-1.0, -0.3], [0.3, -1.0]])
    X = np.vstack([X, sent])
    # lazily: scipy.spatial costs ~0.3 s of CPU per process
    from scipy.spatial import Delaunay, QhullError

    try:
        tri = Delaunay(X)
    except QhullError as exc:
        raise Degenerate(str(exc)) from exc
    if len(tri.coplanar):
        raise Degenerate("points merged by qhull")
    S = tri.simplices
    a, b, c = X[S[:, 0]], X[S[:, 1]], X[S[:, 2]]
    ba, ca = b - a, c - a
    cr = ba[:, 0] * ca[:, 1] - ba[:, 1] * ca[:, 0]
    neg = cr < 0
    if neg.any():
        S = S.copy()
        S[neg, 1], S[neg, 2] = S[neg, 2], S[neg, 1].copy()
        ba[neg], ca[neg] = ca[neg], ba[neg].copy()
        cr = np.abs(cr)
    if not np.all(cr > 0):
        raise Degenerate("flat triangle")
    nb, nc = (ba**2).sum(1), (ca**2).sum(1)
    cc = (
        a
        + np.column_stack([ca[:, 1] * nb - ba[:, 1] * nc, ba[:, 0] * nc - ca[:, 0] * nb])
        / (2.0 * cr)[:, None]
    )
    v = S.ravel()
    t = np.repeat(np.arange(len(S)), 3)
    # Around vertex v of CCW triangle (v, x, y), the next triangle CCW shares edge (v, y):
    # the Voronoi edge leaving this circumcentre is the bisector with y (the previous vertex).
    prev = S[:, [2, 0, 1]].ravel()
    keep = v < m
    v, t, prev = v[keep], t[keep], prev[keep]
    # Fan triangles around v never overlap, so their centroids' angles order them strictly
    # (circumcentres may coincide for cocircular points; centroids cannot).
    g = (a + b + c)[t] / 3.0 - X[v]
    # One float key (vertex, angle) sorts ~10x faster than lexsort; its angle resolution,
    # ~1e-16 * 8m rad, only matters for slivers, whose misordering the caller's partition
    # check would catch (the cell area changes), falling back to plain clipping.
    order = np.argsort(v * 8.0 + np.arctan2(g[:, 1], g[:, 0]))
    verts = cc[t[order]]
    labels = prev[order]
    counts = np.bincount(v, minlength=m)
    if np.any(counts < 3):
        raise Degenerate("vertex with fewer than 3 triangles")
    starts = np.cumsum(counts) - counts
    verts, labels, starts, counts = _clip_to_region(
        verts, labels, starts, counts, normals, offsets, tol
    )
    verts, labels, starts, counts = _dedupe(verts, labels, starts, counts, tol * 10)
    if np.any(counts < 3):
        raise Degenerate("empty cell")
    return verts, labels, starts, counts


def _clip_to_region(verts, labels, starts, counts, normals, offs, tol):
    """Clip (vectorized) only the cells with a vertex outside Q; keep the others as is."""
    s = np.max(verts @ normals.T - offs, axis=1)
    outside = np.maximum.reduceat(s, starts) > tol
    if not outside.any():
        return verts, labels, starts, counts
    cells = np.flatnonzero(outside)
    sel = (
        np.concatenate([np.arange(starts[k], starts[k] + counts[k]) for k in cells])
        if len(cells) < 8
        else ranges(starts[cells], counts[cells])
    )
    bv, bl, bc = verts[sel], labels[sel], counts[cells]
    bs = np.cumsum(bc) - bc
    for e in range(len(offs)):
        bv, bl, bc = clip_batch(bv, bl, bs, normals[e], offs[e], -(e + 1), tol)
        if np.any(bc == 0):
            raise Degenerate("cell clipped away")
        bs = np.cumsum(bc) - bc
    new_counts = counts.copy()
    new_counts[cells] = bc
    new_starts = np.cumsum(new_counts) - new_counts
    total = int(new_counts.sum())
    out_v = np.empty((total, 2))
    out_l = np.empty(total, dtype=labels.dtype)
    inner = np.flatnonzero(~outside)
    src = ranges(starts[inner], counts[inner])
    dst = ranges(new_starts[inner], counts[inner])
    out_v[dst], out_l[dst] = verts[src], labels[src]
    dst_b = ranges(new_starts[cells], bc)
    out_v[dst_b], out_l[dst_b] = bv, bl
    return out_v, out_l, new_starts, new_counts


def ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(s, s + c)`` for each (s, c), vectorized."""
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    step = np.ones(total, dtype=np.int64)
    heads = np.cumsum(counts) - counts
    nz = counts > 0
    step[heads[nz]] = starts[nz] - np.concatenate([[0], (starts + counts - 1)[nz][:-1]])
    step[0] = starts[nz][0]
    return np.cumsum(step)


def _dedupe(verts, labels, starts, counts, tol: float):
    """Drop vertex k when it coincides with vertex k+1 (zero-length edge k)."""
    nxt = next_index(starts, len(verts))
    d = np.abs(verts - verts[nxt]).max(axis=1)
    keep = d > tol
    if keep.all():
        return verts, labels, starts, counts
    counts = np.add.reduceat(keep.astype(np.int64), starts)
    return verts[keep], labels[keep], np.cumsum(counts) - counts, counts
