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

import math
from typing import Any

import numpy as np

from desim.sizes import INDEXED_DISCS, INDEXED_FLEET, MANY_OBSTACLES

__all__ = ["INDEXED_DISCS", "INDEXED_FLEET", "FleetIndex", "reachable_vehicles"]

# Relative slack on the query radii: the tree measures distances its own way, so a disc
# on the edge of a radius must not be lost to rounding (more discs only cost time).
_SLACK = 1e-9


class FleetIndex:
    """Live vehicles' positions in a k-d tree (see module docstring).

    ``key`` identifies the fleet state (the world's motion version and live set); the
    tree is rebuilt only when it changes, so one tick of the whole fleet builds it once.
    Queries answer tree rows (ascending rows are ascending vehicle ids); ``ids`` maps a
    row to its vehicle, ``pts`` holds its position as Python floats.
    """

    def __init__(self) -> None:
        self.key: object = None
        self.tree: Any = None  # a scipy cKDTree once built
        self.ids = np.zeros(0, dtype=np.int64)  # global id of each tree row
        self.pts: list[list[float]] = []

    def update(self, key: object, pos: np.ndarray, alive: np.ndarray) -> None:
        if key == self.key:
            return
        self.ids = np.flatnonzero(alive)
        live = pos[self.ids]
        from scipy.spatial import cKDTree  # only large fleets need it: a worker starts faster

        self.tree = cKDTree(live) if len(self.ids) else None
        self.pts = live.tolist()
        self.key = key

    def ball(self, x: float, y: float, r: float) -> list[int]:
        """Ascending tree rows of the live vehicles within ``r`` of (x, y)."""
        if self.tree is None:
            return []
        return self.tree.query_ball_point((x, y), r, return_sorted=True)

    def nearest(self, x: float, y: float, k: int) -> list[int]:
        """Tree rows of the ``k`` live vehicles nearest to (x, y) (at most all)."""
        if self.tree is None:
            return []
        _, idx = self.tree.query((x, y), k=min(k, len(self.ids)))
        return np.atleast_1d(idx).tolist()


def _eta_radius(sx, sy, gx, gy, obs, k, d) -> float | None:
    """Radius around the goal that the -∇η flow from the start cannot leave.

    The bound of ``desim.flow._reachable`` from the discs ``obs`` = (x, y, ρ) that
    include every zone met at the start, on floats and a little wider (rounding differs
    from the filter's numpy form; a wider radius only passes more discs).  None where
    that filter keeps everything: a start in collision, or η^k at the start near 1.
    """
    d4 = d**4
    lam = (1.0 + d4) / d4
    tol = 1e-9 * (abs(sx) + abs(sy) + d + 1.0)  # collision within rounding: no bound
    beta = 1.0
    for x, y, rho in obs:
        r = math.hypot(x - sx, y - sy) - rho
        if r < d + tol:
            if r <= tol:
                return None
            s2 = (r * r - d * d) ** 2
            beta *= 1.0 - lam * s2 / (s2 + 1.0)
    beta = max(0.0, beta * (1.0 - 1e-9))  # a smaller β gives a wider bound
    gk = ((sx - gx) ** 2 + (sy - gy) ** 2) ** k
    ek = gk / (gk + beta) if gk + beta > 0 else 1.0
    if not ek < 1.0 - 1e-9:
        return None
    return (ek / (1.0 - ek)) ** (1.0 / (2.0 * k)) * (1.0 + _SLACK)


def reachable_vehicles(
    index: FleetIndex,
    pos: np.ndarray,
    i: int,
    start,
    goal,
    body: float,
    static,
    nav,
    area: float = math.inf,
    live: int = 0,
) -> np.ndarray | None:
    """Sorted ids of the vehicles (not ``i``) to pass vehicle ``i``'s plan as obstacles.

    ``pos`` are the positions the index was built from, ``body`` the vehicles'
    effective radius (two body radii), ``static`` the static discs as (x, y, effective
    radius) tuples, ``nav`` the NavigationConfig.  A superset of the discs the flow
    filter keeps from the whole live fleet, with more than
    :data:`~desim.navigation.MANY_OBSTACLES` discs in all with the static ones (so the
    flow filters them as it would the whole fleet); None where the caller must pass the
    whole fleet, or should: when the query disc would hold more than
    :data:`INDEXED_DISCS` and a sixteenth of the ``live`` vehicles spread over ``area``
    (that of Q), the index and its float loop cost more than the flow filter's numpy
    pass over the whole fleet (dense fleets: a thousand vehicles in the unit square).
    """
    sx, sy = start
    gx, gy = goal
    d, margin = nav.d, 4.0 * nav.step
    # Every zone met at the start lies within |start - goal| + d + body of the goal, and
    # the bound is rarely wider than 4 |start - goal| + d / 4 (in settling random fleets
    # of the seed's d and k it was 3.3 |start - goal| at the median): one query usually
    # covers both.
    dg = math.hypot(sx - gx, sy - gy)
    extra = margin + d + body
    guess = (4.0 * dg + 0.25 * d + extra) * (1.0 + _SLACK)
    if math.pi * guess * guess * live > max(INDEXED_DISCS, live / 16) * area:
        return None
    rows = index.ball(gx, gy, guess)
    ids = index.ids
    pts = index.pts
    obs = [(pts[k][0], pts[k][1], body) for k in rows if ids[k] != i]
    radius = _eta_radius(sx, sy, gx, gy, obs + static, nav.k, d)
    if radius is None:
        return None
    if (radius + extra) * (1.0 + _SLACK) > guess:
        rows = index.ball(gx, gy, (radius + extra) * (1.0 + _SLACK))
    if len(rows) + len(static) <= MANY_OBSTACLES + 1:
        # Too few for the flow to filter: it would take them all, so take a few more.
        rows = sorted(set(rows).union(index.nearest(sx, sy, MANY_OBSTACLES + 2)))
    out = ids[rows] if rows else ids[:0]
    return out[out != i]
