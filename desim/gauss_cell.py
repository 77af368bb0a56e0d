"""Mass and centroid of a Gaussian mixture over one convex cell, for a sensing tick.

A sensing tick needs the centroid of the vehicle's own cell (eq. 3) under φ: with a
Gaussian mixture, :meth:`desim.density.GaussianMixture.cell_moments` vectorises the
semi-analytic method over edges and cells, which pays off for a tessellation but costs
~0.4 ms of numpy overhead for one cell of five edges.  This is the same method, the same
formulas in the same order (whitening, closed-form first moments, composite
Gauss-Legendre for the mass edge integrals with the same node tiers and sub-intervals):
the per-edge geometry on Python floats, only the long edges' quadrature nodes (hundreds
for a cell far from a mean) in one numpy call.  ``tests/desim/test_gauss_cell.py`` holds
it to the vectorised kernel at 1e-12.  Only ``∫φ`` and ``∫qφ`` are computed: the
centroid needs no second moment.  Cells tiny against σ, where the vectorised kernel
switches to a fan rule, are left to it (:meth:`GaussCells.mass_first` returns None).

Pure: no SimPy.
"""

from __future__ import annotations

import math

import numpy as np

from desim.density import GaussianMixture
from desim.quadrature import GL_C0, GL_P, GL_RHO, GL_TIERS, SMALL_CELL, TINY, TWO_PI

__all__ = ["GaussCells"]

INV_SQRT_2PI = 1.0 / math.sqrt(TWO_PI)
_INV_SQRT_2 = 1.0 / math.sqrt(2.0)


def _rule(p: int) -> list[tuple[float, float]]:
    x, w = np.polynomial.legendre.leggauss(p)
    return list(zip(x.tolist(), w.tolist(), strict=True))


_TIERS = [(_rule(p), rho) for p, rho in GL_TIERS]
_FULL = _rule(GL_P)


def _ndtr(x: float) -> float:
    return 0.5 * math.erfc(-x * _INV_SQRT_2)


def dphi(t1: float, t2: float) -> float:
    """Φ(t2) - Φ(t1), on the side of the tail that keeps precision (as density.dphi)."""
    if t1 >= 0.0:
        return _ndtr(-t1) - _ndtr(-t2)
    return _ndtr(t2) - _ndtr(t1)


def _gl(a: float, h: float, d2: float, split: bool, rule: list) -> float:
    """Σ_k w_k k(τ_k) on [a, a + h] (density.gl_sum for one interval)."""
    mid, half = a + 0.5 * h, 0.5 * h
    acc = 0.0
    if split:
        for x, w in rule:
            tau = mid + half * x
            xx = 0.5 * (tau * tau + d2)
            acc += w * (math.exp(-xx) / xx)
        return -acc
    for x, w in rule:
        tau = mid + half * x
        xx = 0.5 * (tau * tau + d2)
        acc += w * ((1.0 - 0.5 * xx) if xx < 1e-8 else -math.expm1(-xx) / xx)
    return acc


def _edge_mass(ell: float, t1: float, d: float, rmax: float, split: bool) -> float:
    """``∫_{t1}^{t1+ell} k dτ`` of one edge (density.edge_mass_integrals)."""
    load = ell * (rmax + GL_C0)
    d2 = d * d
    if ell <= 1.0:
        for rule, rho in _TIERS:
            if load <= rho:
                return 0.5 * ell * _gl(t1, ell, d2, split, rule)
    nsub = math.ceil(ell * max((rmax + GL_C0) / GL_RHO, 1.0))
    h = ell / nsub
    return sum(0.5 * h * _gl(t1 + h * j, h, d2, split, _FULL) for j in range(nsub))


_XF = np.polynomial.legendre.leggauss(GL_P)[0]
_WF = np.polynomial.legendre.leggauss(GL_P)[1]


def _edge_masses(edges: list, split: bool) -> list[float]:
    """:func:`_edge_mass` of every edge; the composite-rule nodes of all edges at once.

    Short edges (one interval, 4 or 6 nodes) stay scalar; the long ones' sub-intervals
    are gathered so that their ~12 x (sub-intervals) exponentials take one numpy call
    (a cell far from a mean has hundreds).  Same nodes, same sums per sub-interval.
    """
    out = [0.0] * len(edges)
    long_k: list[int] = []
    t1s: list[float] = []
    hs: list[float] = []
    d2s: list[float] = []
    nsubs: list[int] = []
    for k, (ell, t1, _t2, d, _nx, _ny, rr) in enumerate(edges):
        rmax = math.sqrt(rr)
        load = ell * (rmax + GL_C0)
        if ell <= 1.0 and load <= _TIERS[-1][1]:
            out[k] = _edge_mass(ell, t1, d, rmax, split)
            continue
        nsub = math.ceil(ell * max((rmax + GL_C0) / GL_RHO, 1.0))
        long_k.append(k)
        t1s.append(t1)
        hs.append(ell / nsub)
        d2s.append(d * d)
        nsubs.append(nsub)
    if long_k:
        ns = np.array(nsubs)
        edge = np.repeat(np.arange(len(ns)), ns)
        h = np.array(hs)[edge]
        j = np.arange(len(edge)) - np.repeat(np.cumsum(ns) - ns, ns)
        a = np.array(t1s)[edge] + h * j
        tau = (a + 0.5 * h)[:, None] + (0.5 * h)[:, None] * _XF
        xx = 0.5 * (tau * tau + np.array(d2s)[edge][:, None])
        if split:
            with np.errstate(under="ignore"):
                vals = -(np.exp(-xx) / xx) @ _WF
        else:
            ku = np.where(xx < 1e-8, 1.0 - 0.5 * xx, -np.expm1(-xx) / np.maximum(xx, 1e-300))
            vals = ku @ _WF
        sums = np.bincount(edge, weights=0.5 * h * vals, minlength=len(ns)).tolist()
        for k, v in zip(long_k, sums, strict=True):
            out[k] = v
    return out


class GaussCells:
    """Per-component constants of one mixture, for :meth:`mass_first` on tuple cells."""

    def __init__(self, density: GaussianMixture) -> None:
        self._comps = [
            (float(w), mu.tolist(), inv.tolist(), chol.tolist())
            for w, mu, inv, chol in zip(density.weights, density.means, density.whitening,
                                        density.cholesky, strict=True)
        ]  # fmt: skip

    def mass_first(self, poly: list) -> tuple[float, float, float] | None:
        """``(∫_V φ, ∫_V x φ, ∫_V y φ)`` over a CCW polygon of ``(x, y, ...)`` tuples.

        None when some component sees the cell as tiny (the vectorised kernel's fan
        rule applies there).
        """
        mass = fx = fy = 0.0
        for wk, (mx, my), ((a, b), (c, e)), ((l00, l01), (l10, l11)) in self._comps:
            W = [(a * (x - mx) + b * (y - my), c * (x - mx) + e * (y - my)) for x, y, *_ in poly]
            k = len(W)
            cx = sum(p[0] for p in W) / k
            cy = sum(p[1] for p in W) / k
            rad2 = max((px - cx) ** 2 + (py - cy) ** 2 for px, py in W)
            r2 = [px * px + py * py for px, py in W]
            if 2.0 * math.sqrt(rad2) * (math.sqrt(max(r2)) + 2.0) <= SMALL_CELL:
                return None
            edges = []
            inside = True
            seg_min = math.inf
            for j in range(k):
                ax, ay = W[j]
                bx, by = W[(j + 1) % k]
                ex, ey = bx - ax, by - ay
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
                edges.append((ell, t1, t2, d, nx, ny, max(r2[j], r2[(j + 1) % k])))
            split = not inside and math.sqrt(seg_min) >= 1.0
            m = f0 = f1 = 0.0
            for _ell, t1, t2, d, nx, ny, _rr in edges:
                i0 = INV_SQRT_2PI * math.exp(-0.5 * d * d) * dphi(t1, t2)
                f0 -= nx * i0
                f1 -= ny * i0
            for (_ell, _t1, _t2, d, *_), em in zip(edges, _edge_masses(edges, split), strict=True):
                m += d * em / (2.0 * TWO_PI)
            if not m >= TINY:
                continue  # underflowed: the vectorised kernel reports 0 as well
            # Back from whitened coordinates: ∫ q φ_k = w (μ m + L f).
            mass += wk * m
            fx += wk * (mx * m + l00 * f0 + l01 * f1)
            fy += wk * (my * m + l10 * f0 + l11 * f1)
        return mass, fx, fy
