"""Gaussian-mixture moments of convex cells, compiled (the method of GaussianMixture).

:class:`desim.density.GaussianMixture` states the method and its error bound; this is
its one implementation.  Per component c of ``φ = Σ_c w_c N(μ_c, L_c L_cᵀ)`` a cell is
whitened (``w = L_c⁻¹ (q - μ_c)``) and, by the divergence theorem,

* ``∫ w φ₂ = -Σ_e n_e ∫_e φ₂ ds`` and ``∫ w wᵀ φ₂ = M I - Σ_e (∫_e w φ₂ ds) n_eᵀ`` in
  closed form (Φ and φ₁, each difference taken on the side of the tail that keeps
  precision);
* ``M = Σ_e d_e ∫_e G dτ``, one smooth 1-D integral per edge by composite Gauss-Legendre
  (:func:`_edge_mass`: ``GL_P`` nodes on sub-intervals of whitened length
  ``<= min(1, GL_RHO / (r_max + GL_C0))``, or one interval of 4 or 6 nodes for a short
  edge, ``GL_TIERS``), in the split form ``-e^{-r²/2} / (2π r²)`` for a cell at whitened
  distance ``>= 1`` from the mean (tail cells keep full relative precision);
* a cell tiny against σ (whitened ``diam (r_max + 2) <= SMALL_CELL``) takes the degree-9
  fan rule instead (:func:`_fan`: the nodes of ``desim.quadrature.subdivided_rule(1)``).

Masses below ``TINY`` are reported as 0 (with their first and second moments).  The
Python and numpy kernels this replaces are ``tests/desim/kernels_reference.py``.
"""

from __future__ import annotations

import math

import numpy as np

from desim.kernels import jit

__all__ = [
    "GL_C0",
    "GL_P",
    "GL_RHO",
    "GL_TIERS",
    "SMALL_CELL",
    "TINY",
    "mass_first",
    "mixture_moments",
    "pack",
]

TWO_PI = 2.0 * math.pi
INV_SQRT_2PI = 1.0 / math.sqrt(TWO_PI)
INV_SQRT_2 = 1.0 / math.sqrt(2.0)

# Composite Gauss-Legendre for the mass edge integrals: GL_P nodes per sub-interval and
# sub-intervals of whitened length <= min(1, GL_RHO / (r_max + GL_C0)). See GaussianMixture.
GL_P = 12
GL_RHO = 8.0
GL_C0 = 3.0
TINY = 1e-300  # masses below this are subnormal-adjacent and imprecise: reported as 0
SMALL_CELL = 0.15  # fan rule when whitened diam * (r_max + 2) <= this (see GaussianMixture)
# Cheaper single-interval rules for short edges: (nodes, max ell * (r_max + 3)).
GL_TIERS = ((4, 0.3), (6, 1.0))  # measured: no loss of accuracy (1e-13)
# The nodes are module constants: numba freezes them into the compiled code, and a
# change of any of the numbers above changes this file, which invalidates the cache.
_X4, _W4 = np.polynomial.legendre.leggauss(GL_TIERS[0][0])
_X6, _W6 = np.polynomial.legendre.leggauss(GL_TIERS[1][0])
_XP, _WP = np.polynomial.legendre.leggauss(GL_P)
_RHO4, _RHO6 = GL_TIERS[0][1], GL_TIERS[1][1]

#: Columns of a packed component row (:func:`pack`).
N_PACKED = 11


def pack(weights: np.ndarray, means: np.ndarray, inv: np.ndarray, chol: np.ndarray) -> np.ndarray:
    """One row per component: ``w, μx, μy, L⁻¹ (4, row-major), L (4, row-major)``."""
    out = np.column_stack([weights, means, inv.reshape(-1, 4), chol.reshape(-1, 4)])
    return np.ascontiguousarray(out, dtype=np.float64)


@jit
def _ndtr(x):
    return 0.5 * math.erfc(-x * INV_SQRT_2)


@jit
def _dphi(t1, t2):
    """Φ(t2) - Φ(t1) for t1 <= t2, on the side of the tail that keeps precision."""
    if t1 >= 0.0:
        return _ndtr(-t1) - _ndtr(-t2)
    return _ndtr(t2) - _ndtr(t1)


@jit
def _gl(a, h, d2, split, x, w):
    """``Σ_k w_k k(τ_k)`` on ``[a, a + h]``, k the split (negated) or unsplit integrand."""
    mid = a + 0.5 * h
    half = 0.5 * h
    acc = 0.0
    if split:
        for n in range(x.size):
            tau = mid + half * x[n]
            xx = 0.5 * (tau * tau + d2)
            acc += w[n] * (math.exp(-xx) / xx)
        return -acc
    for n in range(x.size):
        tau = mid + half * x[n]
        xx = 0.5 * (tau * tau + d2)
        acc += w[n] * ((1.0 - 0.5 * xx) if xx < 1e-8 else -math.expm1(-xx) / xx)
    return acc


@jit
def _edge_mass(ell, t1, d, rmax, split):
    """``∫_{t1}^{t1+ell} k dτ`` of one whitened edge (``x = (d² + τ²) / 2``)."""
    load = ell * (rmax + GL_C0)
    d2 = d * d
    if ell <= 1.0:
        if load <= _RHO4:
            return 0.5 * ell * _gl(t1, ell, d2, split, _X4, _W4)
        if load <= _RHO6:
            return 0.5 * ell * _gl(t1, ell, d2, split, _X6, _W6)
    nsub = math.ceil(ell * max((rmax + GL_C0) / GL_RHO, 1.0))
    h = ell / nsub
    acc = 0.0
    for j in range(nsub):
        acc += 0.5 * h * _gl(t1 + h * j, h, d2, split, _XP, _WP)
    return acc


@jit
def _whitened(wx, wy, k, s, second):
    """Standard-normal moments of the whitened polygon ``(wx, wy)[:k]``.

    ``s`` is scratch of shape (9, >= k).  Returns ``(M, f0, f1, sxx, sxy, syy)`` (the
    second moment only if ``second``; zeros when M < TINY).
    """
    inside = True
    seg_min = math.inf
    for j in range(k):
        jn = j + 1 if j + 1 < k else 0
        ax, ay = wx[j], wy[j]
        ex, ey = wx[jn] - ax, wy[jn] - ay
        ell = math.hypot(ex, ey)
        safe = ell if ell > 0 else 1.0
        ux, uy = ex / safe, ey / safe
        nx, ny = uy, -ux
        d = ax * nx + ay * ny
        t1 = ax * ux + ay * uy
        t2 = t1 + ell
        ts = min(max(0.0, t1), t2)  # np.clip(0, t1, t2)
        seg_min = min(seg_min, d * d + ts * ts)
        inside = inside and d >= 0.0
        s[0, j], s[1, j], s[2, j], s[3, j] = ell, t1, t2, d
        s[4, j], s[5, j], s[6, j], s[7, j] = nx, ny, ux, uy
        s[8, j] = max(ax * ax + ay * ay, wx[jn] * wx[jn] + wy[jn] * wy[jn])
    split = not inside and math.sqrt(seg_min) >= 1.0
    m = f0 = f1 = 0.0
    q0 = q1 = q2 = 0.0
    for j in range(k):
        ell, t1, t2, d = s[0, j], s[1, j], s[2, j], s[3, j]
        nx, ny = s[4, j], s[5, j]
        phid = INV_SQRT_2PI * math.exp(-0.5 * d * d)
        i0 = phid * _dphi(t1, t2)
        f0 -= nx * i0
        f1 -= ny * i0
        m += d * _edge_mass(ell, t1, d, math.sqrt(s[8, j]), split) / (2.0 * TWO_PI)
        if second:
            ux, uy = s[6, j], s[7, j]
            i1 = phid * INV_SQRT_2PI * (math.exp(-0.5 * t1 * t1) - math.exp(-0.5 * t2 * t2))
            ex = d * nx * i0 + ux * i1  # ∫_e w φ₂ ds = d n I0 + u I1
            ey = d * ny * i0 + uy * i1
            q0 += ex * nx
            q1 += 0.5 * (ex * ny + ey * nx)
            q2 += ey * ny
    if not m >= TINY:  # underflowed (or cancelled to nothing): reported as 0
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    if not second:
        return m, f0, f1, 0.0, 0.0, 0.0
    return m, f0, f1, m - q0, -q1, m - q2


@jit
def _fan(vx, vy, k, row, bary, fw, ax, ay):
    """One component's moments about (ax, ay) by the fan rule: ``(M, F0, F1, S)``."""
    w, mx, my = row[0], row[1], row[2]
    i00, i01, i10, i11 = row[3], row[4], row[5], row[6]
    norm = w / (TWO_PI * row[7] * row[10])
    cx = cy = 0.0
    for j in range(k):
        cx += vx[j]
        cy += vy[j]
    cx /= k
    cy /= k
    m = f0 = f1 = s2 = 0.0
    for j in range(k):
        jn = j + 1 if j + 1 < k else 0
        bx, by, dx, dy = vx[j], vy[j], vx[jn], vy[jn]
        area = 0.5 * ((bx - cx) * (dy - cy) - (by - cy) * (dx - cx))
        pm = pf0 = pf1 = ps = 0.0
        for n in range(fw.size):
            qx = bary[n, 0] * cx + bary[n, 1] * bx + bary[n, 2] * dx
            qy = bary[n, 0] * cy + bary[n, 1] * by + bary[n, 2] * dy
            z0 = (qx - mx) * i00 + (qy - my) * i01
            z1 = (qx - mx) * i10 + (qy - my) * i11
            phi = norm * math.exp(-0.5 * (z0 * z0 + z1 * z1)) * fw[n]
            rx, ry = qx - ax, qy - ay
            pm += phi
            pf0 += phi * rx
            pf1 += phi * ry
            ps += phi * (rx * rx + ry * ry)
        m += area * pm
        f0 += area * pf0
        f1 += area * pf1
        s2 += area * ps
    return m, f0, f1, s2


@jit
def _cell(vx, vy, k, comps, bary, fw, ax, ay, wx, wy, s, second):
    """Mixture moments of one cell about (ax, ay): ``(M, F0, F1, S)`` (see module doc)."""
    mass = fx = fy = sec = 0.0
    for c in range(comps.shape[0]):
        row = comps[c]
        w, mx, my = row[0], row[1], row[2]
        i00, i01, i10, i11 = row[3], row[4], row[5], row[6]
        l00, l01, l10, l11 = row[7], row[8], row[9], row[10]
        cx = cy = 0.0
        for j in range(k):
            px, py = vx[j] - mx, vy[j] - my
            wx[j] = px * i00 + py * i01
            wy[j] = px * i10 + py * i11
            cx += wx[j]
            cy += wy[j]
        cx /= k
        cy /= k
        rad2 = r2 = 0.0
        for j in range(k):
            rad2 = max(rad2, (wx[j] - cx) ** 2 + (wy[j] - cy) ** 2)
            r2 = max(r2, wx[j] * wx[j] + wy[j] * wy[j])
        if 2.0 * math.sqrt(rad2) * (math.sqrt(r2) + 2.0) <= SMALL_CELL:
            # Tiny against σ: the edge formulas would cancel O(1) terms down to the mass.
            m, f0, f1, s2 = _fan(vx, vy, k, row, bary, fw, ax, ay)
            mass += m
            fx += f0
            fy += f1
            sec += s2
            continue
        m, g0, g1, sxx, sxy, syy = _whitened(wx, wy, k, s, second)
        # Back from whitened coordinates: ∫ (q - a) φ_c = w (b m + L f), b = μ - a.
        bx, by = mx - ax, my - ay
        lf0 = g0 * l00 + g1 * l01
        lf1 = g0 * l10 + g1 * l11
        mass += w * m
        fx += w * (bx * m + lf0)
        fy += w * (by * m + lf1)
        if second:
            # tr(L S Lᵀ) = tr(Lᵀ L S) with S symmetric
            h00 = l00 * l00 + l10 * l10
            h01 = l00 * l01 + l10 * l11
            h11 = l01 * l01 + l11 * l11
            tr = h00 * sxx + 2.0 * h01 * sxy + h11 * syy
            sec += w * ((bx * bx + by * by) * m + 2.0 * (bx * lf0 + by * lf1) + tr)
    return mass, fx, fy, sec


@jit
def mixture_moments(verts, starts, counts, about, comps, bary, fw):
    """Mass (c,), ``∫ (q - a) φ`` (c, 2) and ``∫ ||q - a||² φ`` (c,) of flat cells.

    ``verts (N, 2)`` holds the cells one after the other, cell i from ``starts[i]``
    with ``counts[i]`` vertices; ``about (c, 2)`` the reference points; ``comps`` the
    :func:`pack`-ed mixture; ``bary (K, 3)``, ``fw (K,)`` the fan rule.
    """
    nc = starts.size
    mass = np.zeros(nc)
    first = np.zeros((nc, 2))
    second = np.zeros(nc)
    kmax = 1
    for i in range(nc):
        kmax = max(kmax, counts[i])
    vx, vy = np.empty(kmax), np.empty(kmax)
    wx, wy = np.empty(kmax), np.empty(kmax)
    s = np.empty((9, kmax))
    for i in range(nc):
        k = counts[i]
        if k < 3:
            continue
        for j in range(k):
            vx[j] = verts[starts[i] + j, 0]
            vy[j] = verts[starts[i] + j, 1]
        m, f0, f1, s2 = _cell(vx, vy, k, comps, bary, fw, about[i, 0], about[i, 1], wx, wy, s,
                              True)  # fmt: skip
        mass[i] = m
        first[i, 0] = f0
        first[i, 1] = f1
        second[i] = max(s2, 0.0)
    return mass, first, second


@jit
def mass_first(verts, comps, bary, fw):
    """``(∫_V φ, ∫_V x φ, ∫_V y φ)`` of one cell ``verts (k, 2)`` (a sensing tick's centroid)."""
    k = verts.shape[0]
    if k < 3:
        return 0.0, 0.0, 0.0
    vx = np.ascontiguousarray(verts[:, 0])
    vy = np.ascontiguousarray(verts[:, 1])
    wx, wy = np.empty(k), np.empty(k)
    s = np.empty((9, k))
    m, f0, f1, _ = _cell(vx, vy, k, comps, bary, fw, 0.0, 0.0, wx, wy, s, False)
    return m, f0, f1
