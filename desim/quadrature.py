"""The triangle rule behind the callable densities' cell moments (and tiny Gaussian cells).

docs/reading.md 3.1; the error bound is stated in :class:`desim.density.CallableDensity`.
A positive conical-product rule on the fan of each convex cell, each fan triangle
subdivided (:func:`subdivided_rule`, :func:`fan_quadrature`).  The Gaussian mixture's
edge quadrature is compiled in :mod:`desim.kernels.gauss`, which takes this rule's
nodes (``subdivided_rule(1)``) for cells tiny against σ.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache

import numpy as np

from desim.polygon import next_index

__all__ = ["TRI_MAX_SUB", "TRI_RHO", "TWO_PI", "fan_quadrature", "subdivided_rule"]

TWO_PI = 2.0 * math.pi

# ------------------------------------------------------------------ callable density

TRI_P = 5  # conical-product rule with 5x5 nodes: exact to degree 9, positive weights
TRI_DEGREE = 2 * TRI_P - 1
TRI_RHO = 1.0  # sub-triangle diameter <= TRI_RHO * length_scale
TRI_MAX_SUB = 48


@lru_cache(maxsize=64)
def subdivided_rule(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric nodes (K, 3) and weights (K,) summing to 1 for an m x m subdivision.

    Stroud's conical product rule (Gauss-Jacobi x Gauss-Legendre) on each of the m²
    congruent sub-triangles of the reference triangle.
    """
    from scipy.special import roots_jacobi  # lazily: scipy.special costs ~0.1 s per process

    gj_x, gj_w = roots_jacobi(TRI_P, 1.0, 0.0)  # weight (1 - x) on [-1, 1]
    gl_x, gl_w = np.polynomial.legendre.leggauss(TRI_P)
    u = 0.5 * (gj_x + 1.0)
    v = 0.5 * (gl_x + 1.0)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    ww = np.outer(gj_w, gl_w)
    x = (uu).ravel()
    y = (vv * (1.0 - uu)).ravel()
    w = ww.ravel() / ww.sum()
    subs = []
    for a in range(m):
        for b in range(m - a):
            subs.append(((a, b), (a + 1, b), (a, b + 1)))
            if a + b < m - 1:
                subs.append(((a + 1, b), (a + 1, b + 1), (a, b + 1)))
    corners = np.array(subs, dtype=float) / m  # (m², 3, 2) in (λ1, λ2)
    p0, p1, p2 = corners[:, 0], corners[:, 1], corners[:, 2]
    pts = (
        p0[:, None, :]
        + x[None, :, None] * (p1 - p0)[:, None, :]
        + y[None, :, None] * (p2 - p0)[:, None, :]
    )
    pts = pts.reshape(-1, 2)
    bary = np.column_stack([1.0 - pts[:, 0] - pts[:, 1], pts[:, 0], pts[:, 1]])
    weights = np.tile(w, len(subs)) / len(subs)
    bary.setflags(write=False)
    weights.setflags(write=False)
    return bary, weights


def fan_quadrature(
    fn: Callable[[np.ndarray], np.ndarray],
    verts: np.ndarray,
    starts: np.ndarray,
    about: np.ndarray,
    msub: np.ndarray | int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Moments of ``fn`` over flat convex polygons by the subdivided conical-product rule.

    Each polygon is fanned from its vertex mean; fan triangle t is split into ``msub[t]²``
    sub-triangles. Returns mass (c,), ∫(q - a) fn (c, 2), ∫||q - a||² fn (c,).
    """
    ncell = len(starts)
    counts = np.diff(np.append(starts, len(verts)))
    cell = np.repeat(np.arange(ncell), counts)
    apex = np.add.reduceat(verts, starts, axis=0) / counts[:, None]
    nxt = next_index(starts, len(verts))
    a, b, c = apex[cell], verts, verts[nxt]
    ab, ac = b - a, c - a
    area = 0.5 * (ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0])
    msub = np.broadcast_to(np.asarray(msub, dtype=np.int64), (len(verts),))
    mass = np.zeros(ncell)
    first = np.zeros((ncell, 2))
    second = np.zeros(ncell)
    for m in np.unique(msub):
        sel = np.flatnonzero(msub == m)
        bary, wts = subdivided_rule(int(m))
        q = (
            bary[None, :, 0:1] * a[sel][:, None, :]
            + bary[None, :, 1:2] * b[sel][:, None, :]
            + bary[None, :, 2:3] * c[sel][:, None, :]
        )
        phi = np.asarray(fn(q.reshape(-1, 2)), dtype=float).reshape(len(sel), -1) * wts
        rel = q - about[cell[sel]][:, None, :]
        ar = area[sel]
        np.add.at(mass, cell[sel], ar * phi.sum(1))
        np.add.at(first, cell[sel], ar[:, None] * np.einsum("tk,tkj->tj", phi, rel))
        np.add.at(second, cell[sel], ar * np.einsum("tk,tk->t", phi, (rel**2).sum(2)))
    return mass, first, second
