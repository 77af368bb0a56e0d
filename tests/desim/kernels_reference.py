"""The Python and numpy kernels that desim.kernels replaced, kept as the reference.

Moved here verbatim (names aside) from ``desim/gauss_cell.py`` (the per-cell Gaussian
mass and first moment on floats, with numpy for long edges) and ``desim/quadrature.py``
(the vectorised whitened moments of :class:`desim.density.GaussianMixture`), and the
plain-Python polygon kernels of ``desim/polygon.py`` (``moments_py``; ``clip_cell_py``
is still there, for the eq. (5) terms).  ``tests/desim/test_kernels.py``
holds each compiled kernel to them at 1e-12; nothing in ``desim`` imports this file.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ndtr

from desim.density import GaussianMixture
from desim.kernels.gauss import GL_C0, GL_P, GL_RHO, GL_TIERS, SMALL_CELL, TINY
from desim.polygon import clip_cell_py, next_index, ranges  # noqa: F401 (re-exported)
from desim.quadrature import fan_quadrature

TWO_PI = 2.0 * math.pi
INV_SQRT_2PI = 1.0 / math.sqrt(TWO_PI)
_INV_SQRT_2 = 1.0 / math.sqrt(2.0)
GL_X, GL_W = np.polynomial.legendre.leggauss(GL_P)
GL_RULES = {p: np.polynomial.legendre.leggauss(p) for p, _ in GL_TIERS}

# ------------------------------------------------------------ Gaussian, vectorised (numpy)


def dphi_np(t1: np.ndarray, t2: np.ndarray) -> np.ndarray:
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
        i0 = phid * dphi_np(t1, t2)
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


def gaussian_cell_moments(
    self: GaussianMixture, verts: np.ndarray, starts: np.ndarray, about: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``GaussianMixture.cell_moments`` as it was: numpy over edges and cells."""
    ncell = len(starts)
    mass = np.zeros(ncell)
    first = np.zeros((ncell, 2))
    second = np.zeros(ncell)
    if ncell == 0:
        return mass, first, second
    counts = np.diff(np.append(starts, len(verts)))
    for k in range(len(self.weights)):
        W = (verts - self.means[k]) @ self.whitening[k].T
        # Cells tiny against σ: the fan rule is exact to ~1e-10 there and, unlike the
        # edge formulas, does not cancel O(1) edge terms down to the cell's mass.
        cen = np.repeat(np.add.reduceat(W, starts, axis=0) / counts[:, None], counts, axis=0)
        rad = np.sqrt(np.maximum.reduceat(((W - cen) ** 2).sum(1), starts))
        rmax = np.sqrt(np.maximum.reduceat((W**2).sum(1), starts))
        small = 2.0 * rad * (rmax + 2.0) <= SMALL_CELL
        if small.any():
            idx = np.flatnonzero(small)
            sv = verts[ranges(starts[idx], counts[idx])]
            ss = np.cumsum(counts[idx]) - counts[idx]
            m, f, s = fan_quadrature(self._component(k), sv, ss, about[idx], 1)
            mass[idx] += m
            first[idx] += f
            second[idx] += s
        if small.all():
            continue
        idx = np.flatnonzero(~small)
        sel = ranges(starts[idx], counts[idx]) if small.any() else slice(None)
        bs = np.cumsum(counts[idx]) - counts[idx]
        m, f, s = whitened_moments(W[sel], bs, next_index(bs, len(W[sel])))
        L = self.cholesky[k]
        b = self.means[k] - about[idx]  # (c', 2)
        lf = f @ L.T
        # tr(L S Lᵀ) with S symmetric 2x2 given as (sxx, sxy, syy)
        g = L.T @ L
        tr = g[0, 0] * s[:, 0] + 2.0 * g[0, 1] * s[:, 1] + g[1, 1] * s[:, 2]
        wk = self.weights[k]
        mass[idx] += wk * m
        first[idx] += wk * (b * m[:, None] + lf)
        bb = np.einsum("ij,ij->i", b, b)
        second[idx] += wk * (bb * m + 2.0 * np.einsum("ij,ij->i", b, lf) + tr)
    return mass, first, np.maximum(second, 0.0)


# ------------------------------------------------------ Gaussian, per cell (floats)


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


class GaussCellsRef:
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


def gaussian_cancellation_scales(
    gm: GaussianMixture, verts: np.ndarray, starts: np.ndarray, about: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per cell, the size of the terms each moment is summed from (edge-formula cells).

    The edge formulas add O(1) terms per edge that cancel down to a thin cell's mass (a
    sliver 1e-9 wide has mass ~1e-10 from terms ~0.1), so any two summation orders agree
    only to a few ulps of these sums, not of the result: the tests' error floor.  Cells
    tiny against σ take the fan rule, whose weights are positive but whose fan-triangle
    areas cancel for a sliver: there the floor is the area's cross-product terms times φ.
    """
    ncell = len(starts)
    counts = np.diff(np.append(starts, len(verts)))
    cell = np.repeat(np.arange(ncell), counts)
    s0, s1, s2 = np.zeros(ncell), np.zeros(ncell), np.zeros(ncell)
    for k in range(len(gm.weights)):
        W = (verts - gm.means[k]) @ gm.whitening[k].T
        cen = np.repeat(np.add.reduceat(W, starts, axis=0) / counts[:, None], counts, axis=0)
        rad = np.sqrt(np.maximum.reduceat(((W - cen) ** 2).sum(1), starts))
        rmax = np.sqrt(np.maximum.reduceat((W**2).sum(1), starts))
        edge_cells = ~(2.0 * rad * (rmax + 2.0) <= SMALL_CELL)
        nxt = next_index(starts, len(W))
        e = W[nxt] - W
        ell = np.hypot(e[:, 0], e[:, 1])
        safe = np.where(ell > 0, ell, 1.0)
        ux, uy = e[:, 0] / safe, e[:, 1] / safe
        d = W[:, 0] * uy - W[:, 1] * ux
        t1 = W[:, 0] * ux + W[:, 1] * uy
        r2 = np.maximum((W**2).sum(1), (W[nxt] ** 2).sum(1))
        ts = np.clip(0.0, t1, t1 + ell)
        inside = np.minimum.reduceat(d, starts) >= 0.0
        r0 = np.sqrt(np.minimum.reduceat(d * d + ts * ts, starts))
        split = np.repeat(~inside & (r0 >= 1.0), counts)  # the form the kernels use
        with np.errstate(under="ignore"):
            em = np.abs(d * edge_mass_integrals(ell, t1, d, np.sqrt(r2), split))
            i0 = INV_SQRT_2PI * np.exp(-0.5 * d * d) * np.abs(dphi_np(t1, t1 + ell))
        apex = np.add.reduceat(verts, starts, axis=0) / counts[:, None]
        ab, ac = verts - apex[cell], verts[nxt] - apex[cell]
        cross = 0.5 * (np.abs(ab[:, 0] * ac[:, 1]) + np.abs(ab[:, 1] * ac[:, 0]))
        fan = 2.0 * gm._component(k)(apex) * np.bincount(cell, cross, ncell) * ~edge_cells
        reach = np.hypot(*(apex - about).T) + 2.0 * np.sqrt(np.maximum.reduceat(
            ((verts - apex[cell]) ** 2).sum(1), starts))  # fmt: skip
        s0 += fan
        s1 += fan * reach
        s2 += fan * reach * reach
        c0 = np.bincount(cell, em, ncell) / (2.0 * TWO_PI)
        c1 = np.bincount(cell, i0 * (np.abs(d) + np.sqrt(r2) + 1.0), ncell)
        b = np.hypot(*(gm.means[k] - about).T)
        lnorm = float(np.abs(gm.cholesky[k]).sum())
        w = gm.weights[k] * edge_cells
        s0 += w * c0
        s1 += w * (b * c0 + lnorm * c1)
        s2 += w * (b + lnorm) ** 2 * (c0 + c1)
    return s0, s1, s2


# ------------------------------------------------------------ polygons (floats)

# clip_cell_py (imported above) is still desim.polygon's: the eq. (5) terms clip with it.


def moments_py(poly: list[tuple[float, float, int]], px: float, py: float) -> tuple[float, ...]:
    """Exact uniform moments of a tuple polygon about ``(px, py)``.

    Returns ``(area, ∫(x-px), ∫(y-py), ∫||q-p||²)``: the shoelace formulas for a polygon,
    computed in coordinates relative to ``p`` so that the cost term of eq. (2) does not
    suffer from cancellation.
    """
    a = fx = fy = s2 = 0.0
    x0, y0, _ = poly[-1]
    x0 -= px
    y0 -= py
    for x1, y1, _ in poly:
        x1 -= px
        y1 -= py
        c = x0 * y1 - x1 * y0
        a += c
        fx += (x0 + x1) * c
        fy += (y0 + y1) * c
        s2 += c * (x0 * x0 + x0 * x1 + x1 * x1 + y0 * y0 + y0 * y1 + y1 * y1)
        x0, y0 = x1, y1
    return 0.5 * a, fx / 6.0, fy / 6.0, s2 / 12.0
