"""One vehicle's sensing tick on plain Python floats, for small fleets (seed II.C-D).

Every sensing tick vehicle i computes its own Voronoi cell V_i (eq. 1) from the
positions it measured, the cell's centroid (the goal p*_i, eq. 3) and the obstacle
discs its navigation function avoids.  With a handful of vehicles numpy's per-call
overhead is most of that cost: measured at 3 vehicles, ``geometry.voronoi_cell`` plus
``density.moments`` take 44 µs a tick, of which the clipping and the shoelace sums
proper take about 6.  The engine therefore calls these kernels on lists.  They are the
very algorithms of the validated public functions (the compiled cell and shoelace
moments of :mod:`desim.kernels.poly`, with the same candidate order, and the kernel of
:meth:`desim.density.GaussianMixture.mass_first` for a Gaussian mixture), minus the
checks the world makes once (a valid region, positions clamped into it);
``tests/desim/test_sensing.py`` holds them equal.

Pure: no SimPy, no state besides the precomputed region and obstacles.
"""

from __future__ import annotations

import math

import numpy as np

from desim.density import GaussianMixture, Uniform
from desim.kernels.flow import fleet_obstacles
from desim.kernels.poly import own_cell, own_centroid_uniform
from desim.region import as_region, separate_coincident
from desim.sizes import SMALL_FLEET

__all__ = ["SMALL_FLEET", "SmallSensing"]


class SmallSensing:
    """Cell centroids and planner obstacles of one world, on Python lists.

    Parameters
    ----------
    region : (m, 2) convex region Q (validated here, once).
    density : the world's φ; :class:`~desim.density.Uniform` takes the closed form,
        any other density its own ``moments`` on the cell.
    body_radius : vehicle radius r (another vehicle is a disc of radius 2r).
    obst_c, obst_r : (o, 2), (o,) static obstacle discs (radius r already added).
    d : navigation zone width (``NavigationConfig.d``), for the obstacle tuples.
    """

    def __init__(self, region, density, body_radius, obst_c, obst_r, d) -> None:
        reg = as_region(region)
        self._region = reg.verts
        self._verts, self._labels = reg.verts, reg.labels
        self._tol = reg.tol
        self._tol2 = reg.tol * reg.tol
        self._density = density
        self._uniform = type(density) is Uniform
        self._gauss = density if type(density) is GaussianMixture else None
        self._rv = 2.0 * float(body_radius)
        self._zone_v = (self._rv + d) ** 2
        self._sc = np.ascontiguousarray(np.asarray(obst_c, float).reshape(-1, 2))
        self._sr = np.ascontiguousarray(np.asarray(obst_r, float).reshape(-1))
        self._static = [
            (x, y, p, (p + d) ** 2)
            for (x, y), p in zip(np.asarray(obst_c, float).reshape(-1, 2).tolist(),
                                 np.asarray(obst_r, float).tolist(), strict=True)
        ]  # fmt: skip

    def _centroid_apart(
        self, P: list | np.ndarray, i: int, known: list | np.ndarray
    ) -> tuple[float, float]:
        # Rare (a peer measured on this very point): the slow path, once per such tick.
        idx = [j for j in range(len(P)) if known[j] or j == i]
        moved = separate_coincident(np.asarray(P, dtype=float), self._region, idx).tolist()
        return self.centroid(moved, i, known)

    def centroid(
        self, P: list | np.ndarray, i: int, known: list | np.ndarray
    ) -> tuple[float, float]:
        """Centroid of V_i among the known generators; ``P[i]`` itself for an empty cell.

        ``P`` is n ``[x, y]`` (a list or an (n, 2) float array), ``known`` n bools
        (``known[i]`` true).
        Coincident known generators share their cell
        (:func:`desim.region.separate_coincident`).
        """
        Pa = np.asarray(P, dtype=float)
        ka = np.asarray(known, dtype=bool)
        if self._uniform:  # the whole centroid in one compiled call
            cx, cy, clash = own_centroid_uniform(Pa, ka, i, self._verts, self._labels,
                                                 self._tol, self._tol2)  # fmt: skip
            return self._centroid_apart(P, i, known) if clash >= 0 else (cx, cy)
        px, py = Pa[i].tolist()
        verts, _, clash = own_cell(Pa, ka, i, self._verts, self._labels, self._tol, self._tol2)
        if clash >= 0:
            return self._centroid_apart(P, i, known)
        if len(verts) < 3:
            return px, py
        if self._gauss is not None:
            mass, fx, fy = self._gauss.mass_first(verts)
        else:
            mass, first, _ = self._density.moments(verts)
            fx, fy = float(first[0]), float(first[1])
        if not mass > 0.0:
            return px, py
        cx, cy = fx / mass, fy / mass
        if not (math.isfinite(cx) and math.isfinite(cy)):
            return px, py
        return cx, cy

    def obstacles(self, P: list, i: int, known: list) -> tuple[list, list, list]:
        """Obstacle discs of vehicle i's planner: known peers first, then static discs.

        Returns ``(centres, radii, tuples)`` as lists; ``tuples`` holds the
        ``(cx, cy, ρ, (ρ + d)²)`` the navigation kernels use.
        """
        rv, zv = self._rv, self._zone_v
        tuples = [(x, y, rv, zv) for j, (x, y) in enumerate(P) if known[j] and j != i]
        tuples.extend(self._static)
        return [(t[0], t[1]) for t in tuples], [t[2] for t in tuples], tuples

    def obstacle_arrays(
        self, P: np.ndarray, i: int, known: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`obstacles` as the arrays ``(centres (o, 2), radii (o,))`` the compiled
        flow takes, from ``P (n, 2)`` and ``known (n,)`` arrays."""
        return fleet_obstacles(P, known, i, self._rv, self._sc, self._sr)
