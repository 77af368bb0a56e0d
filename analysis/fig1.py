"""Seed Figure 1 as a fixed-point problem: can 1(a) be a resting configuration?

With vehicle 0 held at p_0 (it cannot move, seed Section I) the healthy vehicles follow
Lloyd descent, whose discrete form is the map F(P) = (C_{V_1}, ..., C_{V_n}) of their
cell centroids (seed II.C, eq. 3: each vehicle heads for its centroid).  A resting
configuration of the others is a *constrained centroidal* configuration, a fixed point
P = F(P); it attracts nearby runs when the spectral radius of the Jacobian dF there is
below 1 (the descent converges to it), and repels them along an eigenvector with
|λ| > 1 (a saddle: the slightest asymmetry leaves it).  :func:`fixed_points` finds the
fixed points by root finding from many starts, :func:`spectral_radius` classifies them
(central differences), :func:`lloyd` iterates the map.  docs/reading.md 3.7 has the
numbers for the seed's Figure 1 (uniform φ on the unit square, p_0 = (0.5, 0.4)).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import root

from desim.geometry import tessellate

__all__ = ["centroid_map", "fixed_points", "lloyd", "spectral_radius", "total_cost"]


def _points(held: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.vstack([np.asarray(held, float).reshape(-1, 2), np.asarray(x, float).reshape(-1, 2)])


def centroid_map(x: np.ndarray, held, density=None) -> np.ndarray:
    """F: the free vehicles' positions (flat, 2m) to their cell centroids (flat)."""
    P = _points(held, x)
    return tessellate(P, density=density).centroid[len(P) - len(x) // 2 :].ravel()


def total_cost(x: np.ndarray, held, density=None) -> float:
    """J(P) of eq. (2) with the held vehicles included."""
    return float(tessellate(_points(held, x), density=density).total_cost)


def lloyd(x: np.ndarray, held, steps: int = 200, density=None) -> np.ndarray:
    """``steps`` iterations of F from ``x``."""
    x = np.asarray(x, float).ravel()
    for _ in range(steps):
        x = centroid_map(x, held, density)
    return x


def jacobian(x: np.ndarray, held, h: float = 1e-6, density=None) -> np.ndarray:
    """dF at x by central differences (2m x 2m)."""
    x = np.asarray(x, float).ravel()
    cols = [
        (centroid_map(x + h * e, held, density) - centroid_map(x - h * e, held, density)) / (2 * h)
        for e in np.eye(len(x))
    ]
    return np.column_stack(cols)


def spectral_radius(x: np.ndarray, held, density=None) -> float:
    """max |λ| of dF at x: below 1 an attracting fixed point, above 1 a saddle."""
    return float(np.abs(np.linalg.eigvals(jacobian(x, held, density=density))).max())


def fixed_points(
    held, m: int, starts: int = 100, seed: int = 0, density=None, min_gap: float = 0.02
) -> list[np.ndarray]:
    """Distinct fixed points of F for m free vehicles in the unit square, found by
    root finding (scipy hybr) from ``starts`` uniform random starts; each returned
    with its vehicles sorted by x then y, residual below 1e-9."""
    rng = np.random.default_rng(seed)
    held = np.asarray(held, float).reshape(-1, 2)

    def residual(x: np.ndarray) -> np.ndarray:
        x = np.clip(x, 1e-6, 1 - 1e-6)
        P = _points(held, x)
        gaps = np.hypot(*(P[:, None, :] - P[None, :, :]).transpose(2, 0, 1))
        if (gaps + np.eye(len(P)) < 1e-9).any():
            return np.ones_like(x)  # coincident generators: no cell, no fixed point
        return centroid_map(x, held, density) - x

    found: list[np.ndarray] = []
    for _ in range(starts):
        x0 = rng.uniform(0.03, 0.97, 2 * m)
        P0 = _points(held, x0)
        d0 = np.hypot(*(P0[:, None, :] - P0[None, :, :]).transpose(2, 0, 1)) + np.eye(len(P0))
        if d0.min() < min_gap:
            continue
        r = root(residual, x0, method="hybr")
        if not r.success or np.abs(residual(r.x)).max() > 1e-9:
            continue
        x = r.x.reshape(m, 2)
        x = x[np.lexsort((x[:, 1], x[:, 0]))].ravel()
        if not any(np.abs(x - f).max() < 1e-5 for f in found):
            found.append(x)
    return found
