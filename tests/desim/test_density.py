"""Densities φ and their polygon moments (eq. 2, Section II.C, docs/reading.md 3.1).

References: shapely (areas, centroids), closed forms for rectangles (products of 1-D
normal integrals), scipy's adaptive ``dblquad`` on triangles, scipy.stats for the pdf.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy import integrate
from scipy.spatial import ConvexHull
from scipy.special import ndtr
from scipy.stats import multivariate_normal
from shapely.geometry import Polygon

from desim import geometry as G
from desim.density import CallableDensity, Density, GaussianMixture, Uniform, as_density


def dblquad_moments(phi, poly, about=(0.0, 0.0), which=range(4)):
    """(∫φ, ∫(q-a)φ, ∫||q-a||²φ) by adaptive quadrature on the fan of a convex polygon.

    ``phi(x, y) -> float`` is a scalar function (fast in scipy's callbacks).
    """
    ax, ay = map(float, about)
    cx, cy = poly.mean(0).tolist()
    out = np.zeros(4)
    for k in range(len(poly)):
        ux, uy = (poly[k] - (cx, cy)).tolist()
        vx, vy = (poly[(k + 1) % len(poly)] - (cx, cy)).tolist()
        jac = abs(ux * vy - uy * vx)
        for m in which:

            def f(t, s, m=m, ux=ux, uy=uy, vx=vx, vy=vy, jac=jac):
                x, y = cx + s * ux + t * vx, cy + s * uy + t * vy
                w = phi(x, y) * jac
                rx, ry = x - ax, y - ay
                return (w, w * rx, w * ry, w * (rx * rx + ry * ry))[m]

            out[m] += integrate.dblquad(f, 0, 1, 0, lambda s: 1 - s, epsabs=0, epsrel=1e-10)[0]
    return out[0], out[1:3], out[3]


def scalar_mixture(weights, means, covs):
    """Independent scalar pdf of a Gaussian mixture, for dblquad references."""
    comps = []
    for w, mu, c in zip(weights, means, covs, strict=True):
        inv = np.linalg.inv(c)
        comps.append(
            (w / (2 * np.pi * np.sqrt(np.linalg.det(c))), *mu, inv[0, 0], 2 * inv[0, 1], inv[1, 1])
        )

    def phi(x, y):
        tot = 0.0
        for k, mx, my, a, b, c in comps:
            dx, dy = x - mx, y - my
            tot += k * math.exp(-0.5 * (a * dx * dx + b * dx * dy + c * dy * dy))
        return tot

    return phi


def dphi(a, b):
    """Φ(b) - Φ(a), on the precise side of the tail."""
    return ndtr(-a) - ndtr(-b) if a > 0 else ndtr(b) - ndtr(a)


def rect_reference(mu, sig, lo, hi, about):
    """Exact moments of N(mu, diag(sig²)) on [lo, hi] (a product of 1-D integrals)."""
    one = []
    for k in range(2):
        z0, z1 = (lo[k] - mu[k]) / sig[k], (hi[k] - mu[k]) / sig[k]
        D = dphi(z0, z1)
        p0, p1 = (
            np.exp(-0.5 * z0 * z0) / np.sqrt(2 * np.pi),
            np.exp(-0.5 * z1 * z1) / np.sqrt(2 * np.pi),
        )
        b = mu[k] - about[k]
        F = b * D + sig[k] * (p0 - p1)
        S = sig[k] ** 2 * (D + z0 * p0 - z1 * p1) + 2 * sig[k] * b * (p0 - p1) + b * b * D
        one.append((D, F, S))
    (Mx, Fx, Sx), (My, Fy, Sy) = one
    return Mx * My, np.array([Fx * My, Fy * Mx]), Sx * My + Sy * Mx


def test_uniform_moments_are_exact():
    rng = np.random.default_rng(0)
    for _ in range(20):
        raw = rng.random((9, 2))
        poly = raw[ConvexHull(raw).vertices]
        ref = Polygon(poly)
        m, f, s = Uniform(2.5).moments(poly)
        assert m == pytest.approx(2.5 * ref.area, rel=1e-13)
        assert np.allclose(f / m, [ref.centroid.x, ref.centroid.y], atol=1e-13)
        _, _, s_ref = dblquad_moments(lambda x, y: 2.5, poly) if _ < 2 else (0, 0, s)
        assert s == pytest.approx(s_ref, rel=1e-9)
    # rectangle [0,a]x[0,b]: ∫ x² + y² = ab(a² + b²)/3
    m, f, s = Uniform().moments(np.array([[0, 0], [2.0, 0], [2.0, 3.0], [0, 3.0]]))
    assert (m, s) == (pytest.approx(6.0), pytest.approx(6.0 * 13 / 3))
    assert np.allclose(f, [6.0, 9.0])
    m, f, s = Uniform().moments(np.zeros((0, 2)))
    assert m == 0.0 and s == 0.0 and np.array_equal(f, [0, 0])


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf, "1"])
def test_uniform_rejects_bad_value(bad):
    with pytest.raises(ValueError, match="value"):
        Uniform(bad)


def test_gaussian_pdf_matches_scipy():
    w = np.array([0.3, 1.2])
    mu = np.array([[0.2, 0.3], [0.7, 0.6]])
    cov = np.array([[[0.02, 0.005], [0.005, 0.01]], [[0.05, -0.01], [-0.01, 0.03]]])
    g = GaussianMixture(w, mu, cov)
    q = np.random.default_rng(1).random((50, 2))
    ref = sum(w[k] * multivariate_normal(mu[k], cov[k]).pdf(q) for k in range(2))
    assert np.allclose(g(q), ref, rtol=1e-12)
    assert g.length_scale == pytest.approx(np.sqrt(min(np.linalg.eigvalsh(c).min() for c in cov)))


@settings(max_examples=80, deadline=None)
@given(
    st.floats(0.01, 2.0),
    st.floats(0.3, 3.0),
    st.tuples(st.floats(-25, 25), st.floats(-25, 25)),
    st.tuples(st.floats(0, 1), st.floats(0, 1)),
    st.tuples(st.floats(1e-3, 0.4), st.floats(1e-3, 0.4)),
    st.floats(0, 2 * np.pi),
)
def test_gaussian_rectangles_exact_including_far_tails(sig, aspect, off, lo, size, angle):
    """Rotated rectangle + rotated covariance == axis-aligned closed form, up to 25 sigma."""
    sig2 = np.array([sig, sig * aspect])
    lo, hi = np.array(lo), np.array(lo) + np.array(size)
    mu = lo - np.array(off) * sig2  # the rectangle starts `off` standard deviations away
    about = lo + 0.3 * (hi - lo)
    M, F, S = rect_reference(mu, sig2, lo, hi, about)
    assume(M > 1e-280)  # beyond that the mass underflows (reported as 0, tested below)
    R = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    rect = np.array([lo, [hi[0], lo[1]], hi, [lo[0], hi[1]]]) @ R.T
    g = GaussianMixture([1.0], [R @ mu], [R @ np.diag(sig2**2) @ R.T])
    m, f, s = g.cell_moments(rect, np.array([0]), (R @ about)[None])
    assert m[0] == pytest.approx(M, rel=1e-9)
    # Centroid error: 1e-9 of the cell size, plus the closed-form reference's own rounding
    # (b·D + σ(φ0 - φ1) cancels ~|μ - a|/size digits for thin cells far out; checked against
    # dblquad and 60-digit arithmetic offline, where the implementation agrees to 1e-15).
    err = np.linalg.norm(R.T @ (f[0] / m[0]) - F / M)
    assert err <= 1e-9 * max(size) + 1e-10 * (np.linalg.norm(mu - about) + sig2.max())
    assert s[0] == pytest.approx(S, rel=1e-7)


def test_gaussian_general_polygons_match_dblquad():
    rng = np.random.default_rng(2)
    cov = np.array([[0.01, 0.006], [0.006, 0.02]])
    g = GaussianMixture([1.0, 0.5], [[0.3, 0.4], [0.9, 0.1]], [cov, 0.3 * cov])
    for k in range(5):
        raw = rng.random((7, 2)) * 0.3 + rng.random(2) * (0.7 if k < 4 else 0.0)
        poly = raw[ConvexHull(raw).vertices]
        about = poly.mean(0)
        m, f, s = g.cell_moments(poly, np.array([0]), about[None])
        M, F, S = dblquad_moments(scalar_mixture(g.weights, g.means, g.covariances), poly, about)
        assert m[0] == pytest.approx(M, rel=1e-9)
        assert np.allclose(f[0], F, rtol=1e-8, atol=1e-10 * M)
        assert s[0] == pytest.approx(S, rel=1e-8)
        m0, f0, s0 = g.moments(poly)  # protocol form: about the origin
        assert m0 == pytest.approx(M, rel=1e-12)
        assert np.allclose(f0, F + M * about, rtol=1e-10)
        assert s0 == pytest.approx(S + 2 * about @ F + (about @ about) * M, rel=1e-9)


def test_gaussian_voronoi_centroids_within_1e4_for_sigma_005():
    """The brief's acceptance criterion, on cells far into the tail (up to ~20 sigma)."""
    P = np.random.default_rng(3).random((5, 2))
    g = GaussianMixture.isotropic([[0.35, 0.45]], 0.05)
    t = G.tessellate(P, density=g)
    assert min(np.linalg.norm(c - g.means[0], axis=1).min() for c in t.cells) / 0.05 > 0
    for i, cell in enumerate(t.cells):
        phi = scalar_mixture(g.weights, g.means, g.covariances)
        M, F, _ = dblquad_moments(phi, cell, P[i], which=range(3))
        c_ref = P[i] + F / M
        assert np.linalg.norm(t.centroid[i] - c_ref) < 1e-4
        assert np.linalg.norm(t.centroid[i] - c_ref) < 1e-8  # what it actually achieves
        assert t.mass[i] == pytest.approx(M, rel=1e-9)


def test_gaussian_mixture_is_linear_in_components():
    cells = G.voronoi_cells(np.random.default_rng(4).random((30, 2)))
    verts = np.vstack(cells)
    starts = np.cumsum([0] + [len(c) for c in cells[:-1]])
    about = np.random.default_rng(5).random((30, 2))
    a = GaussianMixture.isotropic([[0.2, 0.2]], 0.1, weights=[2.0])
    b = GaussianMixture([0.5], [[0.8, 0.5]], [[[0.04, 0.01], [0.01, 0.02]]])
    ab = GaussianMixture([2.0, 0.5], [[0.2, 0.2], [0.8, 0.5]], [0.01 * np.eye(2), b.covariances[0]])
    for x, y, z in zip(
        a.cell_moments(verts, starts, about),
        b.cell_moments(verts, starts, about),
        ab.cell_moments(verts, starts, about),
        strict=True,
    ):
        assert np.allclose(x + y, z, rtol=1e-12, atol=1e-300)
    # the cells partition Q: their masses add up to ∫_Q φ (a closed form for component a)
    assert a.cell_moments(verts, starts, about)[0].sum() == pytest.approx(
        2.0 * dphi(-2.0, 8.0) ** 2, rel=1e-12
    )


def test_gaussian_underflow_reports_zero_mass_and_area_centroid():
    g = GaussianMixture.isotropic([[0.0, 0.0]], 0.005)  # far corner at 280 sigma
    P = np.array([[0.05, 0.05], [0.9, 0.9]])
    t = G.tessellate(P, density=g)
    assert t.mass[1] == 0.0 and t.cost[1] == 0.0
    area_c = Polygon(t.cells[1]).centroid
    assert np.allclose(t.centroid[1], [area_c.x, area_c.y])
    assert t.mass[0] == pytest.approx(0.25)  # the mean sits on the corner of Q


def test_gaussian_validation():
    ok = dict(weights=[1.0], means=[[0.5, 0.5]], covariances=[np.eye(2) * 0.01])
    for key, val, msg in [
        ("weights", [0.0], r"weights must be > 0, got weights\[0\] = 0.0"),
        ("weights", [], "weights must have shape"),
        ("means", [[0.5, 0.5, 0.5]], "means must have shape"),
        ("means", [[np.nan, 0.5]], "means must be finite"),
        ("covariances", [[[1, 0.0], [0.5, 1]]], "symmetric"),
        ("covariances", [[[1, 2.0], [2.0, 1]]], "positive definite"),
        ("covariances", [np.zeros((2, 2))], "positive definite"),
        ("covariances", [np.eye(3)], "covariances must have shape"),
        ("covariances", [[[1e200, 1e200], [1e200, 1e200]]], "positive definite"),  # singular
    ]:
        with pytest.raises(ValueError, match=msg):
            GaussianMixture(**{**ok, key: val})
    with pytest.raises(ValueError, match="sigmas"):
        GaussianMixture.isotropic([[0, 0]], 0.0)
    huge = GaussianMixture(**{**ok, "covariances": [np.eye(2) * 1e200]})  # a*d overflows
    assert huge.cholesky[0, 0, 0] == pytest.approx(1e100)
    g = GaussianMixture(**ok)
    with pytest.raises(AttributeError):
        g.weights = np.ones(1)  # type: ignore[misc]
    with pytest.raises(ValueError):
        g.means[0, 0] = 1.0
    assert g == GaussianMixture(**ok) and g != GaussianMixture(**{**ok, "weights": [2.0]})


def test_callable_density_is_exact_for_polynomials():
    """Degree-9 rule: φ of degree 4 gives exact mass, first and second moments."""
    fn = lambda q: 1.0 + q[:, 0] + 2.0 * q[:, 1] ** 2 + q[:, 0] ** 3 * q[:, 1]  # noqa: E731
    d = CallableDensity(fn)
    rng = np.random.default_rng(6)
    raw = rng.random((8, 2))
    poly = raw[ConvexHull(raw).vertices]
    about = np.array([0.3, 0.7])
    m, f, s = d.cell_moments(poly, np.array([0]), about[None])
    M, F, S = dblquad_moments(lambda x, y: fn(np.array([[x, y]]))[0], poly, about)
    assert m[0] == pytest.approx(M, rel=1e-12)
    assert np.allclose(f[0], F, rtol=1e-11, atol=1e-14)
    assert s[0] == pytest.approx(S, rel=1e-12)


@pytest.mark.parametrize("ratio", [1.0, 0.5])
def test_callable_density_error_bound_on_gaussian(ratio):
    """Sub-triangles <= length_scale: relative moment error ~ 2 C (δ/ℓ)^8 / 8! (see class)."""
    g = GaussianMixture.isotropic([[0.5, 0.5]], 0.1)
    d = CallableDensity(g, length_scale=0.1 * ratio)
    P = np.random.default_rng(7).random((12, 2))
    exact = G.tessellate(P, density=g)
    approx = G.tessellate(P, density=d)
    near = exact.mass > 1e-3  # the bound is relative to max φ on the cell
    rel = np.abs(approx.mass - exact.mass)[near] / exact.mass[near]
    assert rel.max() < (1e-4 if ratio == 1.0 else 1e-6)
    assert np.abs(approx.centroid - exact.centroid)[near].max() < (1e-4 if ratio == 1 else 1e-6)


def test_callable_density_validation():
    with pytest.raises(ValueError, match="callable"):
        CallableDensity(3.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="length_scale"):
        CallableDensity(lambda q: q[:, 0], length_scale=0.0)
    bad = CallableDensity(lambda q: np.ones(3))
    with pytest.raises(ValueError, match="returned shape"):
        bad.moments(G.UNIT_SQUARE)


def test_as_density():
    assert as_density(None) == Uniform()
    assert as_density(2.0) == Uniform(2.0)
    g = GaussianMixture.isotropic([[0.5, 0.5]], 0.1)
    assert as_density(g) is g
    fn = lambda q: np.ones(len(q))  # noqa: E731
    c = as_density(fn)
    assert isinstance(c, CallableDensity) and c.fn is fn
    assert isinstance(c, Density) and isinstance(g, Density) and isinstance(Uniform(), Density)
    for bad in ("uniform", True, [1.0]):
        with pytest.raises(ValueError, match="density must be"):
            as_density(bad)

    # a user object implementing only the protocol is used as is by the geometry
    class Half:
        def __call__(self, q):
            return np.full(len(q), 0.5)

        def moments(self, poly):
            m, f, s = Uniform(0.5).moments(poly)
            return m, f, s

    h = Half()
    assert as_density(h) is h
    t = G.tessellate([[0.25, 0.5], [0.75, 0.5]], density=h)
    assert t.total_cost == pytest.approx(0.5 * G.coverage_cost([[0.25, 0.5], [0.75, 0.5]]))
