"""A vehicle's sensing tick: measure, goal, replan (seed II.C-D), on one of two backends.

Each tick a vehicle measures the others (:mod:`desim.knowledge`), computes the centroid
of its Voronoi cell (projected out of obstacles: its goal p*_i), heads for its goal or
its protocol waypoint, and plans the -∇η flow to it (:func:`desim.flow.flow_core`).
The plan becomes the vehicle's motion (:class:`desim.vehicles.Plans`) and its length
S_i is what the sign-test detector reads.

Two backends compute the same tick, chosen once per run (:func:`make_planner`):

- :class:`FloatPlanner` for small fleets (``n <= desim.sizes.SMALL_FLEET``): cells
  and obstacles on Python floats (:mod:`desim.sensing`), where numpy's per-call
  overhead was most of a tick;
- :class:`ArrayPlanner` otherwise: the checked array functions of :mod:`desim.geometry`.

Their goals, plans and path lengths agree to 1e-9 in whole runs
(``tests/desim/test_sensing.py``).  The planner writes the fleet's state in the
:class:`desim.world.World` it serves (goals, targets, plans, stalls, events).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from desim.flow import FlowPath, as_flow_path, flow_arrays, region_edges
from desim.geometry import voronoi_cell
from desim.kernels.flow import CUT
from desim.motion import plan_horizon
from desim.navigation import project_goal
from desim.region import separate_coincident
from desim.sensing import SmallSensing
from desim.sizes import MEMO_DISCS, SMALL_FLEET
from desim.spatial import INDEXED_FLEET, FleetIndex, reachable_vehicles

if TYPE_CHECKING:
    from desim.world import World

__all__ = ["GOAL_EVENT_DISTANCE", "ArrayPlanner", "FloatPlanner", "Planner", "make_planner"]

#: A goal change is recorded as an event when the goal moved this far since the last one
#: (region units); recording every sensing tick would drown the events table.
GOAL_EVENT_DISTANCE = 0.02

# (sx, sy, tx, ty, centres, radii): the inputs of a vehicle's last plan
FlowArgs = tuple[float, float, float, float, np.ndarray, np.ndarray]
# (points, length, status, steps, gx, gy): a cut plan as the kernel returned it
FlowResult = tuple[np.ndarray, float, int, int, float, float]


class Planner:
    """The sensing tick of :class:`desim.world.World` ``world`` (see module docstring)."""

    def __init__(self, world: World) -> None:
        self.w = world
        n = world.n
        sc = world.sc
        self.edges = region_edges(world.region)
        self.horizon = plan_horizon(sc)
        # exact knowledge (oracle, no noise): an unchanged world gives the same plan
        self.exact = sc.sensing.knowledge == "oracle" and sc.sensing.noise_sigma == 0
        self._plan_key: list[tuple | None] = [None] * n
        self._flow_args: list[FlowArgs | None] = [None] * n
        # the last plan: a FlowPath, or a cut plan as the kernel returned it
        self._last_path: list[FlowPath | FlowResult | None] = [None] * n
        self._last_goal_event = np.full((n, 2), np.nan)
        self._tol = sc.navigation.goal_tolerance

    def tick(self, i: int, full: bool = True) -> FlowPath | None:
        """Sensing tick of vehicle i: measure, compute goal p*_i, replan (seed II.C-D).

        ``full=False`` (a tick without a detector sample) plans only up to
        :attr:`horizon`: the vehicle replans next tick before it can get that far, so it
        moves exactly as on the full plan, and S_i is not needed: None is returned (no
        :class:`FlowPath` is built for the cut plan; :meth:`sense` builds one).

        With exact knowledge (oracle, no noise) and a world unchanged since i's last tick
        (no vehicle moved, same waypoint, same live set) the result is the same as last
        time, so the previous plan is reused: a settled fleet costs almost nothing.
        """
        w = self.w
        w.sync()  # the key below holds the fleet's version
        hz = math.inf if full else self.horizon
        if self.exact:
            wp = w.waypoint[i]
            key = (w.version, w.alive.tobytes(), None if wp is None else wp.tobytes())
            last = self._last_path[i]
            if self._plan_key[i] == key and last is not None:
                if type(last) is FlowPath:
                    return last
                if not full:
                    return None
            self._plan_key[i] = key
        path = self.plan(i, hz)
        self._last_path[i] = path
        return path if type(path) is FlowPath else None

    def sense(self, i: int, full: bool = True) -> FlowPath:
        """:meth:`tick`, with a cut plan as a :class:`FlowPath` too (``partial=True``)."""
        path = self.tick(i, full)
        if path is not None:
            return path
        last = self._last_path[i]
        assert type(last) is tuple
        return as_flow_path(last, self._tol)

    def plan(self, i: int, horizon: float = math.inf) -> FlowPath | FlowResult:
        """One tick of vehicle i without the plan cache (the backend's work): the full
        plan as a FlowPath, a cut plan as the kernel returned it."""
        raise NotImplementedError

    def _flow(self, i: int, args: FlowArgs, horizon: float, to_waypoint: bool,
              gx: float, gy: float) -> FlowPath | FlowResult:  # fmt: skip
        """Plan the flow from ``args`` and make it vehicle i's plan."""
        self._flow_args[i] = args
        res = flow_arrays(*args, self.w.sc.navigation, self.edges, horizon)
        if res[2] == CUT:
            res[0].flags.writeable = False
            out: FlowPath | FlowResult = res
        else:
            out = as_flow_path(res, self._tol)
        self._adopt_plan(i, out, to_waypoint, gx, gy)
        return out

    def _adopt_plan(self, i: int, plan: FlowPath | FlowResult, to_waypoint: bool,
                    gx: float, gy: float) -> None:  # fmt: skip
        """:meth:`_adopt` of what :meth:`_flow` returned (a plan computed now or reused)."""
        if type(plan) is FlowPath:
            self._adopt(i, plan.points, plan.length, False, plan.stalled, to_waypoint, gx, gy)
        else:
            pts, length = plan[0], plan[1]  # type: ignore[index]
            self._adopt(i, pts, length, True, False, to_waypoint, gx, gy)

    def complete_plan(self, i: int) -> np.ndarray:
        """The full plan of which vehicle i's cut plan is the start (``Plans.extend``).

        Needed only when the vehicle outruns the horizon (dead at its ticks, alive in
        between; very noisy measurements): the same flow from the same inputs, so the
        cut points are its first ones and the vehicle goes on exactly as on a full plan.
        """
        w = self.w
        args = self._flow_args[i]
        assert args is not None  # set by the tick whose plan is being extended
        sx, sy = args[0], args[1]
        full = as_flow_path(flow_arrays(*args, w.sc.navigation, self.edges), self._tol)
        last = self._last_path[i]
        if type(last) is tuple and last[0][0].tolist() == [sx, sy]:
            self._last_path[i] = full  # the exact-mode plan cache must not keep the cut
        w.stalled[i] = full.stalled
        w.path_length[i] = full.length
        return full.points

    def _adopt(self, i: int, points: np.ndarray, length: float, partial: bool, stalled: bool,
               to_waypoint: bool, gx: float, gy: float) -> None:  # fmt: skip
        """Make the plan ``points`` vehicle i's and note what it tells (both backends)."""
        w = self.w
        if not partial:  # stalled and S_i are known from full plans only
            w.stalled[i] = stalled
            w.path_length[i] = length
        w.plans.set(i, points, partial=partial)
        if to_waypoint and not w.waypoint_reported[i]:
            # The seed's proposed MovingToWaypoint exit: "near its goal" = within the
            # detector's distance threshold (path length, as the detector measures it; a
            # cut plan is longer than the horizon, itself longer than that threshold).
            if length <= max(w.sc.detector.threshold, self._tol):
                w.waypoint_reported[i] = True
                w.notify(i, "waypoint_reached")
        lx, ly = self._last_goal_event[i].tolist()
        if (
            not (math.isfinite(lx) and math.isfinite(ly))
            or math.hypot(gx - lx, gy - ly) > GOAL_EVENT_DISTANCE
        ):
            self._last_goal_event[i] = (gx, gy)
            w.rec.event(w.env.now, i, "goal_changed", detail=f"{gx:.4f},{gy:.4f}")


class ArrayPlanner(Planner):
    """The tick on numpy arrays and the checked functions of :mod:`desim.geometry`.

    With the true positions as knowledge (oracle, no noise) nothing of size n is built
    per tick: the centroid comes from the shared tessellation and, above
    :data:`~desim.spatial.INDEXED_FLEET` live vehicles, the other vehicles as obstacles
    from a k-d tree of the live fleet, shared as well (:mod:`desim.spatial`), so a tick
    of the whole fleet is O(n log n), not O(n²).
    """

    def __init__(self, world: World) -> None:
        super().__init__(world)
        self.truth = self.exact  # knowledge is the true positions
        self.index = FleetIndex()
        self._memo: list[tuple[tuple, FlowPath | FlowResult] | None] = [None] * (2 * world.n)
        self.memo_hits = 0  # plans reused from unchanged inputs (tests, benchmarks)
        q = world.region
        nx = np.roll(q, -1, axis=0)
        self.area = 0.5 * abs(float((q[:, 0] * nx[:, 1] - nx[:, 0] * q[:, 1]).sum()))
        r = world.sc.fleet.radius
        c, rho = world.obst_c.tolist(), (world.obst_r + r).tolist()
        self.static = [(x, y, p) for (x, y), p in zip(c, rho, strict=True)]

    def plan(self, i: int, horizon: float = math.inf) -> FlowPath | FlowResult:
        w = self.w
        known: np.ndarray | None
        if self.truth and w.alive[i]:
            # What measure() would give: P = the truth, known = the live set (and i).
            P, known = w.pos, None
            centroid = self._shared_centroid(i, P)
        else:
            P, known = w.measure(i)
            centroid = self.centroid_of(i, P, known)
        r = w.sc.fleet.radius
        goal = project_goal(centroid, w.obst_c, w.obst_r + r) if len(w.obst_r) else centroid
        w.goal[i] = goal
        wp = w.waypoint[i]
        target = goal if wp is None else wp
        w.target[i] = target
        sx, sy, tx, ty = P[i].tolist() + target.tolist()
        if known is None:
            c, rho = self.indexed_obstacles(i, (sx, sy), (tx, ty))
        else:
            centres, radii = self.obstacles_for(i, P, known)
            c, rho = np.asarray(centres, float).reshape(-1, 2), np.asarray(radii, float)
        gx, gy = goal.tolist()
        args = (sx, sy, tx, ty, c, rho)
        if len(rho) > MEMO_DISCS:
            return self._flow(i, args, horizon, wp is not None, gx, gy)
        # The flow is a pure function of these: bit for bit the same inputs (a vehicle
        # at rest among resting neighbours) give the same path, so reuse it.  Bytes,
        # not floats, so that -0.0 and 0.0 stay apart.
        key = (P[i].tobytes(), target.tobytes(), c.tobytes(), rho.tobytes(), horizon)
        # One slot per kind of tick: ticks with a detector sample (full plans) and
        # those without (cut at the horizon) alternate, and would evict each other.
        slot = 2 * i + (horizon == math.inf)
        memo = self._memo[slot]
        if memo is not None and memo[0] == key:
            self.memo_hits += 1
            self._flow_args[i] = args
            self._adopt_plan(i, memo[1], wp is not None, gx, gy)
            return memo[1]
        plan = self._flow(i, args, horizon, wp is not None, gx, gy)
        self._memo[slot] = (key, plan)
        return plan

    def _shared_centroid(self, i: int, P: np.ndarray) -> np.ndarray:
        """:meth:`centroid_of` for a live vehicle that knows the truth: its shared cell."""
        c = self.w.tessellation().centroid[i]
        if not np.all(np.isfinite(c)):
            c = P[i]  # an empty cell, as in centroid_of
        return np.array(c, dtype=float)

    def indexed_obstacles(self, i: int, start, goal) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`obstacles_for` with the truth as knowledge, from the shared index.

        The discs the flow can reach (:func:`desim.spatial.reachable_vehicles`) instead of
        every live vehicle: the flow keeps the same ones, so the plan is the same.
        """
        w = self.w
        r = w.sc.fleet.radius
        alive = w.alive
        others = int(np.count_nonzero(alive)) - bool(alive[i])
        ids = None
        if others > INDEXED_FLEET:
            self.index.update((w.version, alive.tobytes()), w.pos, alive)
            ids = reachable_vehicles(self.index, w.pos, i, start, goal, 2 * r, self.static,
                                     w.sc.navigation, self.area, others)  # fmt: skip
        if ids is None:
            known = alive.copy()
            known[i] = True
            return self.obstacles_for(i, w.pos, known)
        centres = np.concatenate([w.pos[ids], w.obst_c])
        radii = np.concatenate([np.full(len(ids), 2 * r), w.obst_r + r])
        return centres, radii

    def centroid_of(self, i: int, P: np.ndarray, known: np.ndarray) -> np.ndarray:
        """Centroid of V_i as vehicle i computes it from its knowledge (seed II.C)."""
        w = self.w
        c = None
        if P is w.pos and np.array_equal(known, w.alive | (np.arange(w.n) == i)):
            if w.alive[i]:
                c = w.tessellation().centroid[i]
        if c is None:
            active = np.flatnonzero(known | (np.arange(w.n) == i))
            cell = voronoi_cell(separate_coincident(P, w.region, active), i, w.region, active)
            mass, first, _ = w.density.moments(cell)
            c = np.asarray(first, float) / mass if mass > 0 else P[i]
        if not np.all(np.isfinite(c)):
            # An empty cell (another vehicle on the very same point, e.g. two helpers sent
            # to one p*): stay put rather than steer to nowhere.
            c = P[i]
        return np.array(c, dtype=float)

    def obstacles_for(
        self, i: int, P: np.ndarray, known: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Obstacle discs for vehicle i's planner: other known vehicles and static discs.

        Radii are *effective* radii (sum of body radii; disc radius plus body radius) so
        the planner works on the vehicle's centre.
        """
        w = self.w
        r = w.sc.fleet.radius
        others = known.copy()
        others[i] = False
        centres = np.concatenate([P[others], w.obst_c])
        radii = np.concatenate([np.full(int(others.sum()), 2 * r), w.obst_r + r])
        return centres, radii


class FloatPlanner(Planner):
    """The same tick on Python floats (same steps, same order, same streams)."""

    def __init__(self, world: World) -> None:
        super().__init__(world)
        sc = world.sc
        # the region was validated by the scenario model
        self.small = SmallSensing(world.region, world.density, sc.fleet.radius, world.obst_c,
                                  world.obst_r + sc.fleet.radius, sc.navigation.d)  # fmt: skip

    def plan(self, i: int, horizon: float = math.inf) -> FlowPath | FlowResult:
        w = self.w
        P, known, truth = w.measure_small(i)
        if truth and w.alive[i]:
            cx, cy = w.tessellation().centroid[i].tolist()  # shared by the fleet
            if not (math.isfinite(cx) and math.isfinite(cy)):
                cx, cy = P[i].tolist()
        else:
            cx, cy = self.small.centroid(P, i, known)
        if len(w.obst_r):
            cx, cy = project_goal((cx, cy), w.obst_c, w.obst_r + w.sc.fleet.radius).tolist()
        w.goal[i] = (cx, cy)
        wp = w.waypoint[i]
        if wp is None:
            tx, ty = cx, cy
        else:
            tx, ty = wp.tolist()
        w.target[i] = (tx, ty)
        c, rho = self.small.obstacle_arrays(P, i, known)
        sx, sy = P[i].tolist()
        return self._flow(i, (sx, sy, tx, ty, c, rho), horizon, wp is not None, cx, cy)


def make_planner(world: World) -> Planner:
    """The backend for this fleet: floats for small fleets, arrays otherwise."""
    return FloatPlanner(world) if world.n <= SMALL_FLEET else ArrayPlanner(world)
