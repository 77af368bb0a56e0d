"""Coverage geometry benchmark: exact tessellation vs the 200x200 grid users often write.

Run ``python benchmarks/geometry.py [--quick]``. One process; every figure is a median of
repeated calls measured in this run, and every ratio compares two timings from this run.

* ``tessellate`` (cells + masses + centroids + costs, eq. 1-2) for n in {3, 10, 100, 1000,
  10000}, uniform and Gaussian-mixture φ, against the grid baseline: 200x200 cell centres,
  nearest agent by ``scipy.spatial.cKDTree``, weighted sums with ``np.bincount``.
* accuracy of the grid baseline against desim (exact for uniform φ; ~1e-13 relative for
  the Gaussian, see desim.density), and desim's own quadrature error for the Gaussian
  (difference to a run with 4x finer Gauss-Legendre sub-intervals and 20 nodes).
* ``voronoi_cell`` (one agent's own cell, every sensing tick) for n = 3 and n = 1000.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from desim.density import GaussianMixture, Uniform
from desim.geometry import tessellate, voronoi_cell
from desim.region import UNIT_SQUARE
from tests.desim import kernels_reference as quad  # the numpy kernel, its rule patchable

GAUSS = GaussianMixture.isotropic([[0.3, 0.35], [0.7, 0.65]], [0.05, 0.1], weights=[1.0, 1.0])


def median_time(fn, reps: int) -> float:
    fn()  # warm-up (imports, caches)
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def grid_baseline(P: np.ndarray, density, m: int = 200):
    """What many users write: sample Q on an m x m grid, assign to the nearest agent."""
    xs = (np.arange(m) + 0.5) / m
    q = np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2)
    _, lab = cKDTree(P).query(q)
    w = density(q) / (m * m)
    n = len(P)
    mass = np.bincount(lab, w, minlength=n)
    cx = np.bincount(lab, w * q[:, 0], minlength=n)
    cy = np.bincount(lab, w * q[:, 1], minlength=n)
    d2 = ((q - P[lab]) ** 2).sum(1)
    cost = np.bincount(lab, w * d2, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        centroid = np.column_stack([cx, cy]) / mass[:, None]
    return mass, centroid, cost


def refined(P: np.ndarray) -> np.ndarray:
    """Centroids by desim's Gaussian method with 4x finer sub-intervals and 20 nodes (an
    error estimate): the numpy reference kernel, whose rule is module state."""
    cells = [c for c in tessellate(P, UNIT_SQUARE, GAUSS).cells]
    counts = np.array([len(c) for c in cells])
    verts, starts = np.concatenate(cells), np.cumsum(counts) - counts
    saved = quad.GL_RHO, quad.GL_X, quad.GL_W
    try:
        quad.GL_RHO = saved[0] / 4
        quad.GL_X, quad.GL_W = np.polynomial.legendre.leggauss(20)
        mass, first, _ = quad.gaussian_cell_moments(GAUSS, verts, starts, np.zeros((len(P), 2)))
    finally:
        quad.GL_RHO, quad.GL_X, quad.GL_W = saved
    return first / mass[:, None]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    args = ap.parse_args()
    scale = 0.2 if args.quick else 1.0
    rng = np.random.default_rng(20240601)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; medians per call")
    print()
    hdr = (
        f"{'n':>6} {'density':>8} {'desim ms':>10} {'grid ms':>9} {'speedup':>8} "
        f"{'grid cent. err max':>18} {'grid cost rel err':>17} {'desim quad err':>14}"
    )
    print("tessellate: cells + centroids + cost on the unit square (grid = 200x200 + cKDTree)")
    print(hdr)
    for n in (3, 10, 100, 1000, 10000):
        P = rng.random((n, 2))
        reps = max(3, int(scale * {3: 2000, 10: 500, 100: 200, 1000: 30, 10000: 7}[n]))
        for name, density in (("uniform", Uniform()), ("gauss", GAUSS)):
            t_ours = median_time(lambda P=P, d=density: tessellate(P, UNIT_SQUARE, d), reps)
            greps = max(3, min(reps, int(scale * 40)))
            t_grid = median_time(lambda P=P, d=density: grid_baseline(P, d), greps)
            t = tessellate(P, UNIT_SQUARE, density)
            _, cen, cost = grid_baseline(P, density)
            ok = t.mass > 1e-6 * t.mass.max()  # cells the grid resolves at all
            with np.errstate(invalid="ignore"):
                cen_err = np.nanmax(np.linalg.norm(cen[ok] - t.centroid[ok], axis=1))
            cost_err = abs(cost.sum() - t.total_cost) / t.total_cost
            if name == "gauss" and n <= 1000:
                err = np.nanmax(np.linalg.norm(refined(P) - t.centroid, axis=1))
                quad_s = f"{err:14.1e}"
            else:
                quad_s = f"{'exact':>14}" if name == "uniform" else f"{'-':>14}"
            print(
                f"{n:>6} {name:>8} {t_ours * 1e3:10.3f} {t_grid * 1e3:9.3f} "
                f"{t_grid / t_ours:7.1f}x {cen_err:18.1e} {cost_err:17.1e} {quad_s}"
            )
    print()
    print("voronoi_cell: one agent's cell (uniform geometry), median per call")
    for n in (3, 1000):
        P = rng.random((n, 2))
        reps = max(50, int(scale * (20000 if n == 3 else 2000)))
        t_one = median_time(lambda P=P: voronoi_cell(P, 0), reps)
        t_all = median_time(lambda P=P: tessellate(P), max(5, reps // 20))
        print(
            f"{n:>6} agents: {t_one * 1e6:9.1f} us   (full tessellate {t_all * 1e6:9.1f} us, "
            f"ratio {t_all / t_one:5.1f}x)"
        )


if __name__ == "__main__":
    main()
