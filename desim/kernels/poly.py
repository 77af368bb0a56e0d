"""Bounded Voronoi cells of few generators and their uniform moments, compiled (eq. 1-2).

A cell ``V_i`` is the region Q clipped by the bisector half-plane of each competing
generator, nearest first (Sutherland-Hodgman on one convex polygon, :func:`_clip`); a
bisector farther than twice the cell's radius about ``p_i`` cannot cut it, so clipping
stops there (:func:`cell`).  Every vertex carries the label of the edge leaving it: the
generator across a bisector edge, ``-(e + 1)`` for edge e of Q (docs/reading.md 3.1).
Vertices within ``tol * ||p_j - p_i||`` of a line count as on it, so clipping never
creates near-duplicate vertices.  The moments are the shoelace formulas, relative to
the reference point so that the cost term of eq. (2) does not cancel.

Same steps, same order, as the plain-Python kernels they replace
(``tests/desim/kernels_reference.py``), so the cells are equal vertex for vertex.
"""

from __future__ import annotations

import math

import numpy as np

from desim.kernels import jit

__all__ = ["cell", "cells_flat", "own_cell", "own_centroid_uniform", "uniform_moments"]


@jit
def _clip(vx, vy, vl, n, nx, ny, off, label, tol, ox, oy, ol, s):
    """Keep ``nx x + ny y - off <= tol`` of the polygon ``(vx, vy, vl)[:n]`` in ``o*``.

    Returns the new vertex count, -1 when nothing is cut (the input stands), 0 when
    nothing with an interior is left.  The new edge along the line gets ``label``.
    """
    smax = -math.inf
    smin = math.inf
    for j in range(n):
        s[j] = nx * vx[j] + ny * vy[j] - off
        smax = max(smax, s[j])
        smin = min(smin, s[j])
    if smax <= tol:
        return -1
    if smin >= -tol:
        return 0
    m = 0
    for j in range(n):
        jn = j + 1 if j + 1 < n else 0
        sa, sb = s[j], s[jn]
        if sa < -tol:
            ox[m], oy[m], ol[m] = vx[j], vy[j], vl[j]
            m += 1
            if sb > tol:
                t = sa / (sa - sb)
                ox[m], oy[m] = vx[j] + t * (vx[jn] - vx[j]), vy[j] + t * (vy[jn] - vy[j])
                ol[m] = label
                m += 1
        elif sa <= tol:
            # On the line: the edge leaving it runs along the line if the next vertex is out.
            ox[m], oy[m] = vx[j], vy[j]
            ol[m] = label if sb > tol else vl[j]
            m += 1
        elif sb < -tol:
            t = sa / (sa - sb)
            ox[m], oy[m] = vx[j] + t * (vx[jn] - vx[j]), vy[j] + t * (vy[jn] - vy[j])
            ol[m] = vl[j]
            m += 1
    return m


@jit
def _radius2(vx, vy, n, px, py):
    r2 = 0.0
    for j in range(n):
        r2 = max(r2, (vx[j] - px) ** 2 + (vy[j] - py) ** 2)
    return r2


@jit
def cell(px, py, cd2, cxy, cj, region, rlab, tol):
    """Cell of the generator at (px, py) against candidates sorted by squared distance.

    ``cd2 (m,)`` the squared distances, ``cxy (m, 2)`` the positions, ``cj (m,)`` the
    labels (generator indices) of the candidates; ``region (k, 2)`` and ``rlab (k,)`` the
    labelled region.  Returns ``(verts (k', 2), labels (k',))``, empty when nothing
    with an interior is left.
    """
    cap = 2 * (region.shape[0] + cd2.size) + 4
    ax, ay, al = np.empty(cap), np.empty(cap), np.empty(cap, np.int64)
    bx, by, bl = np.empty(cap), np.empty(cap), np.empty(cap, np.int64)
    s = np.empty(cap)
    n = region.shape[0]
    for j in range(n):
        ax[j], ay[j], al[j] = region[j, 0], region[j, 1], rlab[j]
    r2 = _radius2(ax, ay, n, px, py)
    for k in range(cd2.size):
        d2 = cd2[k]
        if d2 > 4.0 * r2:
            break  # the bisector of every farther generator misses the cell's disc
        qx, qy = cxy[k, 0], cxy[k, 1]
        nx, ny = qx - px, qy - py
        off = 0.5 * (nx * (px + qx) + ny * (py + qy))
        got = _clip(ax, ay, al, n, nx, ny, off, cj[k], tol * math.sqrt(d2), bx, by, bl, s)
        if got < 0:
            continue
        if got == 0:
            return np.empty((0, 2)), np.empty(0, np.int64)
        ax, ay, al, bx, by, bl = bx, by, bl, ax, ay, al
        n = got
        r2 = _radius2(ax, ay, n, px, py)
    out = np.empty((n, 2))
    for j in range(n):
        out[j, 0], out[j, 1] = ax[j], ay[j]
    return out, al[:n].copy()


@jit
def _candidates(P, use, i):
    """Generators ``j != i`` with ``use[j]``, nearest first (ties by index), as arrays."""
    px, py = P[i, 0], P[i, 1]
    m = 0
    for j in range(P.shape[0]):
        if use[j] and j != i:
            m += 1
    d2 = np.empty(m)
    js = np.empty(m, np.int64)
    m = 0
    for j in range(P.shape[0]):
        if use[j] and j != i:
            d2[m] = (P[j, 0] - px) ** 2 + (P[j, 1] - py) ** 2
            js[m] = j
            m += 1
    order = np.argsort(d2, kind="mergesort")  # stable: equal distances keep index order
    d2, js = d2[order], js[order]
    xy = np.empty((m, 2))
    for k in range(m):
        xy[k, 0], xy[k, 1] = P[js[k], 0], P[js[k], 1]
    return d2, xy, js


@jit
def own_cell(P, known, i, region, rlab, tol, tol2):
    """Vehicle i's cell among the generators ``known`` (its sensing tick).

    Returns ``(verts, labels, clash)``: ``clash`` is the first known peer ``j`` (by
    index) within ``sqrt(tol2)`` of ``P[i]``, else -1 (then the cell is not computed).
    """
    d2, xy, js = _candidates(P, known, i)
    for k in range(js.size):
        if d2[k] <= tol2:
            clash = js.max()
            for kk in range(js.size):
                if d2[kk] <= tol2:
                    clash = min(clash, js[kk])
            return np.empty((0, 2)), np.empty(0, np.int64), clash
    verts, labels = cell(P[i, 0], P[i, 1], d2, xy, js, region, rlab, tol)
    return verts, labels, -1


@jit
def cells_flat(P, act, region, rlab, tol):
    """Cells of the generators ``act`` (indices into ``P``), each against all the others,
    stored flat: ``(verts (N, 2), labels (N,), starts (m,), counts (m,))``."""
    use = np.zeros(P.shape[0], np.bool_)
    for a in act:
        use[a] = True
    m = act.size
    parts_v = []
    parts_l = []
    counts = np.zeros(m, np.int64)
    for a in range(m):
        i = act[a]
        d2, xy, js = _candidates(P, use, i)
        v, lab = cell(P[i, 0], P[i, 1], d2, xy, js, region, rlab, tol)
        parts_v.append(v)
        parts_l.append(lab)
        counts[a] = v.shape[0]
    total = counts.sum()
    verts = np.empty((total, 2))
    labels = np.empty(total, np.int64)
    starts = np.zeros(m, np.int64)
    pos = 0
    for a in range(m):
        starts[a] = pos
        for j in range(counts[a]):
            verts[pos + j, 0] = parts_v[a][j, 0]
            verts[pos + j, 1] = parts_v[a][j, 1]
            labels[pos + j] = parts_l[a][j]
        pos += counts[a]
    return verts, labels, starts, counts


@jit
def uniform_moments(verts, px, py):
    """``(area, ∫(x - px), ∫(y - py), ∫||q - p||²)`` of a CCW polygon (shoelace)."""
    k = verts.shape[0]
    a = fx = fy = s2 = 0.0
    if k == 0:
        return a, fx, fy, s2
    x0, y0 = verts[k - 1, 0] - px, verts[k - 1, 1] - py
    for j in range(k):
        x1, y1 = verts[j, 0] - px, verts[j, 1] - py
        c = x0 * y1 - x1 * y0
        a += c
        fx += (x0 + x1) * c
        fy += (y0 + y1) * c
        s2 += c * (x0 * x0 + x0 * x1 + x1 * x1 + y0 * y0 + y0 * y1 + y1 * y1)
        x0, y0 = x1, y1
    return 0.5 * a, fx / 6.0, fy / 6.0, s2 / 12.0


@jit
def own_centroid_uniform(P, known, i, region, rlab, tol, tol2):
    """Centroid of vehicle i's own cell under a uniform density (its sensing tick, eq. 3):
    :func:`own_cell` then :func:`uniform_moments` in one call (no array returned).

    Returns ``(cx, cy, clash)``: ``P[i]`` itself for an empty or degenerate cell, and
    for a clash (``clash >= 0``, the caller separates the generators first).
    """
    px, py = P[i, 0], P[i, 1]
    verts, _, clash = own_cell(P, known, i, region, rlab, tol, tol2)
    if clash >= 0 or verts.shape[0] < 3:
        return px, py, clash
    a, fx, fy, _ = uniform_moments(verts, px, py)
    if not a > 0.0:
        return px, py, -1
    cx, cy = px + fx / a, py + fy / a
    if not (math.isfinite(cx) and math.isfinite(cy)):
        return px, py, -1
    return cx, cy, -1
