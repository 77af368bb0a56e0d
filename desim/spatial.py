"""A spatial index of the live fleet, and the planner's obstacles taken from it.

The array planner (:class:`desim.planning.ArrayPlanner`) hands each plan the other
vehicles as obstacle discs.  Building that list from the whole fleet costs O(n) per
vehicle and tick, O(n²) per tick; and :func:`desim.flow.flow_core` then keeps only the
discs the flow can reach (its ``_reachable`` filter: the zones met at the start and those
near the goal, within the radius that η at the start bounds the path to, seed Section
V.B).  :func:`reachable_vehicles` asks one k-d tree, built once per fleet state and
shared by every vehicle, for a superset of exactly those discs, in fleet order, so the
flow filter keeps the very discs it would keep from the whole fleet and the plan is the
same to the bit (``tests/desim/test_spatial.py``).  Where η at the start gives no bound
(a start in collision, or η^k within 1e-9 of 1) it returns None: the caller passes the
whole fleet, as before.

Pure: numpy and scipy, no SimPy.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from desim.navigation import MANY_OBSTACLES

__all__ = ["FleetIndex", "reachable_vehicles"]

# Relative slack on the query radii: the tree measures distances its own way, so a disc
# on the edge of a radius must not be lost to rounding (more discs only cost time).
_SLACK = 1e-9


class FleetIndex:
    """Live vehicles' positions in a k-d tree (see module docstring).

    ``key`` identifies the fleet state (the world's motion version and live set); the
    tree is rebuilt only when it changes, so one tick of the whole fleet builds it once.
    """

    def __init__(self) -> None:
        self.key: object = None
        self.tree: cKDTree | None = None
        self.ids = np.zeros(0, dtype=np.int64)  # global id of each tree point

    def update(self, key: object, pos: np.ndarray, alive: np.ndarray) -> None:
        if key == self.key:
            return
        self.ids = np.flatnonzero(alive)
        self.tree = cKDTree(pos[self.ids]) if len(self.ids) else None
        self.key = key

    def ball(self, x: float, y: float, r: float) -> np.ndarray:
        """Global ids of live vehicles within ``r`` of (x, y) (unsorted)."""
        if self.tree is None:
            return self.ids[:0]
        return self.ids[self.tree.query_ball_point((x, y), r)]

    def nearest(self, x: float, y: float, k: int) -> np.ndarray:
        """Global ids of the ``k`` live vehicles nearest to (x, y) (at most all)."""
        if self.tree is None:
            return self.ids[:0]
        k = min(k, len(self.ids))
        _, idx = self.tree.query((x, y), k=k)
        return self.ids[np.atleast_1d(idx)]


def _eta_radius(sx, sy, gx, gy, c, rho, k, d) -> float | None:
    """Radius around the goal that the -∇η flow from the start cannot leave.

    The arithmetic of ``desim.flow._reachable`` on the discs ``c, rho`` that include
    every zone met at the start; None where that filter keeps everything.
    """
    r = np.hypot(c[:, 0] - sx, c[:, 1] - sy) - rho
    zone = r < d
    beta = 1.0
    if zone.any():
        s2 = (r[zone] ** 2 - d * d) ** 2
        beta = float(np.prod(1.0 - (1.0 + d**4) / d**4 * s2 / (s2 + 1.0)))
    gk = ((sx - gx) ** 2 + (sy - gy) ** 2) ** k
    ek = gk / (gk + beta) if gk + beta > 0 else 1.0
    # A margin on the filter's own test: on its edge the whole fleet is passed instead.
    if not ek < 1.0 - 1e-9 or (r <= 0).any():
        return None
    return float((ek / (1.0 - ek)) ** (1.0 / (2.0 * k)))


def reachable_vehicles(
    index: FleetIndex, pos: np.ndarray, i: int, start, goal, body: float, static_c, static_r, nav
) -> np.ndarray | None:
    """Sorted ids of the vehicles (not ``i``) to pass vehicle ``i``'s plan as obstacles.

    ``pos`` are the positions the index was built from, ``body`` the vehicles'
    effective radius (two body radii), ``static_c, static_r`` the static discs with their
    effective radii, ``nav`` the NavigationConfig.  A
    superset of the discs the flow filter keeps from the whole live fleet, with more
    than :data:`~desim.navigation.MANY_OBSTACLES` discs in all (so the flow filters them
    as it would the whole fleet); None where the caller must pass the whole fleet.
    """
    sx, sy = start
    gx, gy = goal
    d = nav.d
    near = index.ball(sx, sy, (d + body) * (1.0 + _SLACK))
    near = np.sort(near[near != i])
    c = np.concatenate([pos[near], static_c])
    rho = np.concatenate([np.full(len(near), body), static_r])
    radius = _eta_radius(sx, sy, gx, gy, c, rho, nav.k, d)
    if radius is None:
        return None
    reach = (radius + 4.0 * nav.step + d + body) * (1.0 + _SLACK)
    ids = np.union1d(near, index.ball(gx, gy, reach))
    if len(ids) + len(static_r) - np.count_nonzero(ids == i) <= MANY_OBSTACLES:
        # Too few for the flow to filter: it would take them all, so take a few more.
        ids = np.union1d(ids, index.nearest(sx, sy, MANY_OBSTACLES + 2))
    return ids[ids != i]
