"""Importance densities φ of the coverage cost, eq. (2), and their moments over cells.

Every density gives, for a convex polygon ``V`` and a reference point ``a``, the three
moments the coverage kernels need (seed Section II.B-C, docs/reading.md 3.1)::

    mass  = ∫_V φ(q) dq                 (the cell's weight)
    first = ∫_V (q - a) φ(q) dq         (centroid C_V = a + first / mass)
    second = ∫_V ||q - a||² φ(q) dq     (the cell's term of J when a = p_i)

* :class:`Uniform` - closed-form polygon (shoelace) moments: exact up to rounding.
* :class:`GaussianMixture` - semi-analytic: after whitening each component, the divergence
  theorem turns the first and second moments into closed-form erf/exp edge integrals and
  the mass into one smooth 1-D integral per edge, done by composite Gauss-Legendre. The
  measured relative error of every moment is ~1e-13 (bound in :class:`GaussianMixture`),
  uniformly over the region - including cells far in a component's tail, where a 2-D
  quadrature scaled by sigma alone loses all relative accuracy.
* :class:`CallableDensity` - any vectorized callable: triangle quadrature (degree 9,
  positive weights) on the fan of each convex cell, each fan triangle subdivided so that
  sub-triangles are no larger than the declared length scale (bound in the class).

``cell_moments(verts, starts, about)`` is the batched form used by the geometry hot path;
``moments(poly)`` is the single-polygon form of the :class:`Density` protocol.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from desim.kernels import gauss
from desim.polygon import moments_batch, next_index
from desim.quadrature import TRI_MAX_SUB, TRI_RHO, TWO_PI, fan_quadrature, subdivided_rule

__all__ = ["CallableDensity", "Density", "GaussianMixture", "Uniform", "as_density"]


@runtime_checkable
class Density(Protocol):
    """What the coverage kernels need from φ : Q -> R>=0 (eq. 2)."""

    def __call__(self, q: np.ndarray) -> np.ndarray:
        """Density at points ``q (m, 2)``; returns ``(m,)``. Also the grid-plotting API."""
        ...

    def moments(self, poly: np.ndarray) -> tuple[float, np.ndarray, float]:
        """``(∫φ, ∫qφ (2,), ∫||q||²φ)`` over a convex CCW polygon ``(k, 2)``."""
        ...


def _check_batch(verts: np.ndarray, starts: np.ndarray, about: np.ndarray) -> None:
    if verts.ndim != 2 or verts.shape[1] != 2:
        raise ValueError(f"verts must have shape (N, 2), got {verts.shape}")
    if about.shape != (len(starts), 2):
        raise ValueError(f"about must have shape ({len(starts)}, 2), got {about.shape}")


def _single(density: object, poly: object) -> tuple[float, np.ndarray, float]:
    """Protocol ``moments`` on top of a batched ``cell_moments``."""
    arr = np.asarray(poly, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"poly must have shape (k, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"poly has non-finite vertices: {arr.tolist()}")
    if len(arr) < 3:
        return 0.0, np.zeros(2), 0.0
    m, f, s = density.cell_moments(arr, np.zeros(1, np.int64), np.zeros((1, 2)))  # type: ignore[attr-defined]
    return float(m[0]), f[0], float(s[0])


# ----------------------------------------------------------------------------- uniform


@dataclass(frozen=True)
class Uniform:
    """Constant density φ(q) = value: moments in closed form (exact)."""

    value: float = 1.0

    def __post_init__(self) -> None:
        if not (isinstance(self.value, int | float) and math.isfinite(self.value)):
            raise ValueError(f"value must be a finite number, got {self.value!r}")
        if self.value <= 0:
            raise ValueError(f"value must be > 0, got {self.value!r}")

    def __call__(self, q: np.ndarray) -> np.ndarray:
        return np.full(len(np.asarray(q)), float(self.value))

    def moments(self, poly: np.ndarray) -> tuple[float, np.ndarray, float]:
        return _single(self, poly)

    def cell_moments(
        self, verts: np.ndarray, starts: np.ndarray, about: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Batched moments about ``about (c, 2)`` of polygons stored flat (see module doc)."""
        _check_batch(verts, starts, about)
        area, first, second = moments_batch(verts, starts, about)
        v = float(self.value)
        return v * area, v * first, v * second


@dataclass(frozen=True, eq=False)
class GaussianMixture:
    r"""φ(q) = Σ_c w_c N(q; μ_c, Σ_c): a weighted sum of bivariate normal densities.

    Parameters
    ----------
    weights : (c,) positive floats
        Mass of each component (∫_{R²} φ = Σ w_c).
    means : (c, 2) floats
    covariances : (c, 2, 2) symmetric positive definite

    Notes
    -----
    **Method.** For component c with Σ = L Lᵀ (Cholesky) whiten ``w = L⁻¹(q - μ)``; a cell
    maps to a convex polygon and φ_c to ``w_c φ₂(w)``, the standard normal. With ``n_e``
    the outward normal of edge e, ``d_e`` its signed distance from the origin and ``τ`` the
    arc parameter (so ``||w||² = d_e² + τ²``), the divergence theorem gives exactly

    * ``∫ w φ₂ = -Σ_e n_e ∫_e φ₂ ds`` and ``∫ w wᵀ φ₂ = M·I - Σ_e (∫_e w φ₂ ds) n_eᵀ``,
      edge integrals in closed form with Φ and φ₁ (evaluated on the precise side of the
      tail);
    * ``M = ∫ φ₂ = Σ_e d_e ∫_e G(r) dτ`` with ``G(r) = (1 - e^{-r²/2}) / (2π r²)``
      (field ``G(r) w`` has divergence φ₂). For a cell at whitened distance ``r₀ >= 1``
      from the mean the constant part sums to the winding number 0 and is dropped,
      leaving ``M = -Σ_e d_e ∫_e e^{-r²/2} / (2π r²) dτ``: no cancellation of O(1) terms,
      so tail cells (mass 1e-100 and below) keep full relative precision.

    **Error bound.** Only the 1-D mass integrals are approximated: composite Gauss-Legendre,
    p = 12 nodes on sub-intervals of whitened length ``δ <= min(1, 8 / (r_max + 3))``. On
    the Bernstein ellipse ϱ = 3 around a sub-interval (it reaches ``<= 0.67 δ`` off the real
    axis; the poles ``τ = ±i d_e`` of the split form stay ``>= r₀ >= 1`` away) the Gaussian
    factor exceeds its minimum on the sub-interval by at most
    ``exp(|τ| δ (a_ϱ + 1)/2 + δ² (b_ϱ² + 1)/8) <= e^{11}`` (``|τ| δ < 8``) and the 1/r²
    factor by at most ~12 (more, ``~r_max²``, for the unsplit form on large cells), so
    Trefethen's bound (ATAP Thm 19.3), ``(64/15) K ϱ^{-2p} / (ϱ² - 1)``, caps the relative
    error per sub-interval at ~1.4e-6 of ``∫|integrand|``. (Short edges, ``ell (r_max + 3)
    <= 0.3`` or ``<= 1``, take one interval with 4 or 6 nodes: same measured accuracy.)
    This a-priori bound is crude:
    measured relative errors are ~1e-13 (tests compare with closed forms on rectangles up
    to 25 sigma out and with adaptive ``dblquad``). Centroid error is below
    ``2 ε diam(V)`` for a relative moment error ε: far below the 1e-4 the engine needs for
    any σ (σ = 0.05 on the unit square: ~1e-12 measured, ~1e-6 guaranteed).

    **Cells tiny against σ** (whitened ``diam · (r_max + 2) <= 0.15``) skip the edge formulas,
    whose O(1) terms would cancel down to the cell's small mass, and use the degree-9 fan
    rule of :class:`CallableDensity` instead: by its Taylor bound with ``|D^r φ₂| <= φ₂
    2^{r/2-1} (r_max + 2)^r`` the relative error there is below ~1e-10.

    A cell whose mass underflows (beyond ~38 whitened units from every mean) reports mass 0.
    """

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    _chol: np.ndarray = field(init=False, repr=False)
    _inv: np.ndarray = field(init=False, repr=False)
    _packed: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        w = np.array(self.weights, dtype=float, ndmin=1)
        mu = np.array(self.means, dtype=float, ndmin=2)
        cov = np.array(self.covariances, dtype=float)
        if cov.ndim == 2:
            cov = cov[None]
        if w.ndim != 1 or len(w) == 0:
            raise ValueError(f"weights must have shape (c,) with c >= 1, got {w.shape}")
        c = len(w)
        if mu.shape != (c, 2):
            raise ValueError(f"means must have shape ({c}, 2), got {mu.shape}")
        if cov.shape != (c, 2, 2):
            raise ValueError(f"covariances must have shape ({c}, 2, 2), got {cov.shape}")
        for name, arr in (("weights", w), ("means", mu), ("covariances", cov)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be finite, got {arr.tolist()}")
        bad = np.flatnonzero(w <= 0)
        if len(bad):
            raise ValueError(f"weights must be > 0, got weights[{bad[0]}] = {w[bad[0]]}")
        chol = np.zeros((c, 2, 2))
        for k in range(c):
            s = cov[k]
            if abs(s[0, 1] - s[1, 0]) > 1e-12 * max(abs(s[0, 0]), abs(s[1, 1]), 1e-300):
                raise ValueError(f"covariances[{k}] must be symmetric, got {s.tolist()}")
            a, b, dd = s[0, 0], 0.5 * (s[0, 1] + s[1, 0]), s[1, 1]
            # det / (a dd) = 1 - r^2 with r the correlation: no overflow for huge entries
            if a <= 0 or dd <= 0 or 1.0 - (b / math.sqrt(a) / math.sqrt(dd)) ** 2 <= 1e-14:
                raise ValueError(f"covariances[{k}] must be positive definite, got {s.tolist()}")
            l00 = math.sqrt(a)
            l10 = b / l00
            chol[k] = ((l00, 0.0), (l10, math.sqrt(dd - l10 * l10)))
        inv = np.linalg.inv(chol)
        for name, arr in (("weights", w), ("means", mu), ("covariances", cov), ("_chol", chol)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        inv.setflags(write=False)
        object.__setattr__(self, "_inv", inv)
        object.__setattr__(self, "_packed", gauss.pack(w, mu, inv, chol))

    @classmethod
    def isotropic(
        cls, means: object, sigmas: object, weights: object | None = None
    ) -> GaussianMixture:
        """Components ``N(μ_c, σ_c² I)``; ``weights`` default to 1 each."""
        mu = np.array(means, dtype=float, ndmin=2)
        sig = np.broadcast_to(np.asarray(sigmas, dtype=float), (len(mu),))
        if not np.all(np.isfinite(sig)) or np.any(sig <= 0):
            raise ValueError(f"sigmas must be finite and > 0, got {np.asarray(sigmas).tolist()}")
        w = np.ones(len(mu)) if weights is None else np.asarray(weights, dtype=float)
        return cls(w, mu, sig[:, None, None] ** 2 * np.eye(2))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GaussianMixture):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, f), getattr(other, f))
            for f in ("weights", "means", "covariances")
        )

    __hash__ = None  # type: ignore[assignment]

    @property
    def cholesky(self) -> np.ndarray:
        """``(m, 2, 2)`` lower Cholesky factors L_c of the covariances (Σ_c = L_c L_cᵀ)."""
        return self._chol

    @property
    def whitening(self) -> np.ndarray:
        """``(m, 2, 2)`` inverses L_c⁻¹: ``L_c⁻¹ (q - μ_c)`` is standard normal."""
        return self._inv

    @property
    def length_scale(self) -> float:
        """Smallest standard deviation over components and directions (√λ_min)."""
        return float(np.sqrt(np.min(np.linalg.eigvalsh(self.covariances))))

    def __call__(self, q: np.ndarray) -> np.ndarray:
        pts = np.asarray(q, dtype=float).reshape(-1, 2)
        out = np.zeros(len(pts))
        for k in range(len(self.weights)):
            out += self._component(k)(pts)
        return out

    def moments(self, poly: np.ndarray) -> tuple[float, np.ndarray, float]:
        return _single(self, poly)

    def _component(self, k: int) -> Callable[[np.ndarray], np.ndarray]:
        inv, mu = self._inv[k], self.means[k]
        norm = self.weights[k] / (TWO_PI * self._chol[k, 0, 0] * self._chol[k, 1, 1])

        def phi(q: np.ndarray) -> np.ndarray:
            z = (q - mu) @ inv.T
            return norm * np.exp(-0.5 * np.einsum("ij,ij->i", z, z))

        return phi

    def cell_moments(
        self, verts: np.ndarray, starts: np.ndarray, about: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Batched moments about ``about (c, 2)`` of polygons stored flat (see module doc).

        Compiled: :func:`desim.kernels.gauss.mixture_moments`, the method above.
        """
        _check_batch(verts, starts, about)
        v = np.ascontiguousarray(verts, dtype=np.float64)
        st = np.ascontiguousarray(starts, dtype=np.int64)
        counts = np.diff(np.append(st, len(v)))
        bary, fw = subdivided_rule(1)
        a = np.ascontiguousarray(about, dtype=np.float64)
        return gauss.mixture_moments(v, st, counts, a, self._packed, bary, fw)

    def mass_first(self, verts: np.ndarray) -> tuple[float, float, float]:
        """``(∫_V φ, ∫_V x φ, ∫_V y φ)`` of one convex CCW cell ``verts (k, 2)`` (float64,
        C-contiguous, unchecked: the engine's sensing tick)."""
        bary, fw = subdivided_rule(1)
        return gauss.mass_first(verts, self._packed, bary, fw)


class CallableDensity:
    """Any vectorized callable ``fn(q (m, 2)) -> (m,) >= 0``, integrated by quadrature.

    Parameters
    ----------
    fn : callable
    length_scale : float or None
        Distance over which φ changes appreciably. Each fan triangle of a cell is split
        into m² similar sub-triangles with ``m = ceil(h / length_scale)`` (h its longest
        edge, capped at 48); ``None`` uses m = 2 (φ assumed smooth on the cell scale).

    Notes
    -----
    Error bound: the rule integrates polynomials of degree <= 9 exactly with positive
    weights, so on a sub-triangle S of diameter δ, ``|E_S(f)| <= 2|S| δ^10 / 10! ·
    max_S |D^10 f|`` (Taylor remainder). For ``f = φ · g`` with g of degree k (k = 1
    for the first moment, 2 for the second) the same holds with 10 replaced by 10 - k.
    If φ's r-th directional derivatives are bounded by ``C_r max φ / ℓ^r`` the relative
    error is at most ``2 C_{10-k} (δ/ℓ)^{10-k} / (10-k)!`` ~ 5e-6·C for δ = ℓ.
    """

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray], length_scale: float | None = None):
        if not callable(fn):
            raise ValueError(f"fn must be callable, got {fn!r}")
        if length_scale is not None and not (
            isinstance(length_scale, int | float)
            and math.isfinite(length_scale)
            and length_scale > 0
        ):
            raise ValueError(f"length_scale must be a finite number > 0, got {length_scale!r}")
        self._fn = fn
        self._ls = None if length_scale is None else float(length_scale)

    @property
    def fn(self) -> Callable[[np.ndarray], np.ndarray]:
        return self._fn

    @property
    def length_scale(self) -> float | None:
        return self._ls

    def __repr__(self) -> str:
        return f"CallableDensity({self._fn!r}, length_scale={self._ls!r})"

    def __call__(self, q: np.ndarray) -> np.ndarray:
        pts = np.asarray(q, dtype=float).reshape(-1, 2)
        val = np.asarray(self._fn(pts), dtype=float)
        if val.shape != (len(pts),):
            raise ValueError(f"density callable returned shape {val.shape}, expected ({len(pts)},)")
        return val

    def moments(self, poly: np.ndarray) -> tuple[float, np.ndarray, float]:
        return _single(self, poly)

    def cell_moments(
        self, verts: np.ndarray, starts: np.ndarray, about: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Batched moments about ``about (c, 2)`` of polygons stored flat (see module doc)."""
        _check_batch(verts, starts, about)
        if len(starts) == 0:
            return np.zeros(0), np.zeros((0, 2)), np.zeros(0)
        if self._ls is None:
            return fan_quadrature(self, verts, starts, about, 2)
        counts = np.diff(np.append(starts, len(verts)))
        apex = np.add.reduceat(verts, starts, axis=0) / counts[:, None]
        a = np.repeat(apex, counts, axis=0)
        b, c = verts, verts[next_index(starts, len(verts))]
        h = np.sqrt(
            np.max(
                np.stack([((b - a) ** 2).sum(1), ((c - a) ** 2).sum(1), ((c - b) ** 2).sum(1)]),
                axis=0,
            )
        )
        msub = np.clip(np.ceil(h / (TRI_RHO * self._ls)), 1, TRI_MAX_SUB).astype(np.int64)
        return fan_quadrature(self, verts, starts, about, msub)


def as_density(obj: object = None) -> Density:
    """Coerce to a :class:`Density`: None -> Uniform(), a positive number -> Uniform(value),
    a Density -> itself, any other callable -> CallableDensity(obj)."""
    if obj is None:
        return Uniform()
    if isinstance(obj, bool):
        raise ValueError(f"density must be None, a number, a Density or a callable, got {obj!r}")
    if isinstance(obj, int | float):
        return Uniform(float(obj))
    if isinstance(obj, Density):
        return obj
    if callable(obj):
        return CallableDensity(obj)
    raise ValueError(f"density must be None, a number, a Density or a callable, got {obj!r}")
