"""Quadrature rules behind the Gaussian and callable densities' cell moments.

docs/reading.md 3.1; the error bounds are stated in :class:`desim.density.GaussianMixture`
and :class:`desim.density.CallableDensity`.  For a whitened Gaussian component the
divergence theorem leaves one smooth 1-D integral per cell edge for the mass, done by
composite Gauss-Legendre (:func:`edge_mass_integrals`, :func:`gl_sum`,
:func:`whitened_moments`); small cells and callable densities use a positive triangle rule
on the cell's fan (:func:`fan_quadrature`).  The constants are shared with
:mod:`desim.gauss_cell`, the per-cell kernel of the sensing tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache

import numpy as np
from scipy.special import ndtr, roots_jacobi

from desim.polygon import next_index

__all__ = [
    "GL_C0",
    "GL_P",
    "GL_RHO",
    "GL_TIERS",
    "SMALL_CELL",
    "TINY",
    "TRI_MAX_SUB",
    "TRI_RHO",
    "TWO_PI",
    "dphi",
    "edge_mass_integrals",
    "fan_quadrature",
    "gl_sum",
    "whitened_moments",
]

TWO_PI = 2.0 * math.pi
INV_SQRT_2PI = 1.0 / math.sqrt(TWO_PI)

# ------------------------------------------------------------------ gaussian mixture

# Composite Gauss-Legendre for the mass edge integrals: GL_P nodes per sub-interval and
# sub-intervals of whitened length <= min(1, GL_RHO / (r_max + GL_C0)). See GaussianMixture.
GL_P = 12
GL_RHO = 8.0
GL_C0 = 3.0
TINY = 1e-300  # masses below this are subnormal-adjacent and imprecise: reported as 0
SMALL_CELL = 0.15  # fan rule when whitened diam * (r_max + 2) <= this (see GaussianMixture)
GL_X, GL_W = np.polynomial.legendre.leggauss(GL_P)
# Cheaper single-interval rules for short edges: (nodes, max ell * (r_max + 3)).
GL_TIERS = ((4, 0.3), (6, 1.0))  # measured: no loss of accuracy (1e-13)
GL_RULES = {p: np.polynomial.legendre.leggauss(p) for p, _ in GL_TIERS}


def dphi(t1: np.ndarray, t2: np.ndarray) -> np.ndarray:
    """Φ(t2) - Φ(t1) for t1 <= t2, evaluated on the side of the tail that keeps precision."""
    # Φ(b) - Φ(a) = Φ(-a) - Φ(-b): flip intervals on the right so both ends are <= -|.|
    right = t1 >= 0.0
    lo = np.where(right, -t2, t1)
    hi = np.where(right, -t1, t2)
    return ndtr(hi) - ndtr(lo)


def edge_mass_integrals(
    ell: np.ndarray, t1: np.ndarray, d: np.ndarray, rmax: np.ndarray, split: np.ndarray
) -> np.ndarray:
    """Per edge, ``∫_{t1}^{t1+ell} k(x) dτ`` with ``x = (d² + τ²)/2`` and
    ``k = e^{-x}/x`` (negated; split form) or ``(1 - e^{-x})/x`` (unsplit form).

    Composite Gauss-Legendre: an edge with ``ell (rmax + 3) <= rho`` and ``ell <= 1`` for
    a tier ``(p, rho)`` of GL_TIERS is one sub-interval with p nodes; other edges get
    GL_P nodes on sub-intervals of length ``<= min(1, GL_RHO / (rmax + GL_C0))``
    (see GaussianMixture for the error bound).
    """
    out = np.zeros(len(ell))
    load = ell * (rmax + GL_C0)
    todo = np.ones(len(ell), dtype=bool)
    for p, rho in GL_TIERS:
        sel = np.flatnonzero(todo & (load <= rho) & (ell <= 1.0))
        todo[sel] = False
        if len(sel):
            x, w = GL_RULES[p]
            out[sel] = 0.5 * ell[sel] * gl_sum(t1[sel], ell[sel], d[sel], split[sel], x, w)
    rest = np.flatnonzero(todo)
    if len(rest):
        ell, t1, d, rmax, split = ell[rest], t1[rest], d[rest], rmax[rest], split[rest]
        nsub = np.ceil(ell * np.maximum((rmax + GL_C0) / GL_RHO, 1.0)).astype(np.int64)
        edge = np.repeat(np.arange(len(ell)), nsub)
        h = (ell / nsub)[edge]
        j = np.arange(len(edge)) - np.repeat(np.cumsum(nsub) - nsub, nsub)
        vals = gl_sum(t1[edge] + h * j, h, d[edge], split[edge], GL_X, GL_W)
        out[rest] = np.bincount(edge, weights=0.5 * h * vals, minlength=len(ell))
    return out


def gl_sum(
    a: np.ndarray, h: np.ndarray, d: np.ndarray, split: np.ndarray, x: np.ndarray, w: np.ndarray
) -> np.ndarray:
    """``Σ_k w_k k(τ_k)`` on the intervals ``[a, a + h]`` (nodes ``x`` on [-1, 1])."""
    tau = (a + 0.5 * h)[:, None] + (0.5 * h)[:, None] * x
    xx = 0.5 * (tau * tau + (d * d)[:, None])
    vals = np.empty(len(a))
    if split.any():
        xs = xx[split]
        with np.errstate(under="ignore"):
            vals[split] = -(np.exp(-xs) / xs) @ w
    if not split.all():
        xu = xx[~split]
        with np.errstate(invalid="ignore", divide="ignore"):
            ku = np.where(xu < 1e-8, 1.0 - 0.5 * xu, -np.expm1(-xu) / xu)
        vals[~split] = ku @ w
    return vals


def whitened_moments(
    W: np.ndarray, starts: np.ndarray, nxt: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Moments of the standard normal over whitened polygons (see GaussianMixture).

    Returns mass (c,), first (c, 2) about the origin, second (c, 3) as (sxx, sxy, syy).
    """
    A = W
    e = W[nxt] - A
    ell = np.hypot(e[:, 0], e[:, 1])
    safe = np.where(ell > 0, ell, 1.0)
    ux, uy = e[:, 0] / safe, e[:, 1] / safe
    nx, ny = uy, -ux
    d = A[:, 0] * nx + A[:, 1] * ny
    t1 = A[:, 0] * ux + A[:, 1] * uy
    t2 = t1 + ell
    with np.errstate(under="ignore"):
        phid = INV_SQRT_2PI * np.exp(-0.5 * d * d)
        i0 = phid * dphi(t1, t2)
        i1 = phid * INV_SQRT_2PI * (np.exp(-0.5 * t1 * t1) - np.exp(-0.5 * t2 * t2))
    # Which form of the mass integrand: distance from the mean (origin) to the polygon.
    tstar = np.clip(0.0, t1, t2)
    seg2 = d * d + tstar * tstar
    inside = np.minimum.reduceat(d, starts) >= 0.0
    r0 = np.sqrt(np.minimum.reduceat(seg2, starts))
    counts = np.diff(np.append(starts, len(W)))
    split = np.repeat(~inside & (r0 >= 1.0), counts)
    rmax = np.sqrt(np.maximum(A[:, 0] ** 2 + A[:, 1] ** 2, W[nxt, 0] ** 2 + W[nxt, 1] ** 2))
    edge_mass = d * edge_mass_integrals(ell, t1, d, rmax, split) / (2.0 * TWO_PI)
    mass = np.add.reduceat(edge_mass, starts)
    mass[~(mass >= TINY)] = 0.0
    first = -np.add.reduceat(np.stack([nx * i0, ny * i0], axis=1), starts, axis=0)
    first[mass == 0.0] = 0.0
    # ∫_e w φ₂ ds = d n I0 + u I1 ; S = M I - Σ (∫_e w φ₂) n_eᵀ (symmetrized)
    wx = d * nx * i0 + ux * i1
    wy = d * ny * i0 + uy * i1
    flux = np.add.reduceat(np.stack([wx * nx, 0.5 * (wx * ny + wy * nx), wy * ny], 1), starts, 0)
    second = np.stack([mass - flux[:, 0], -flux[:, 1], mass - flux[:, 2]], axis=1)
    second[mass == 0.0] = 0.0
    return mass, first, second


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
