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
from desim.sizes import SMALL_FLEET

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
            pts = res[0]
            pts.flags.writeable = False
            self._adopt(i, pts, res[1], True, False, to_waypoint, gx, gy)
            return res
        path = as_flow_path(res, self._tol)
        self._adopt(i, path.points, path.length, False, path.stalled, to_waypoint, gx, gy)
        return path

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
    """The tick on numpy arrays and the checked functions of :mod:`desim.geometry`."""

    def plan(self, i: int, horizon: float = math.inf) -> FlowPath | FlowResult:
        w = self.w
        P, known = w.measure(i)
        centroid = self.centroid_of(i, P, known)
        r = w.sc.fleet.radius
        goal = project_goal(centroid, w.obst_c, w.obst_r + r) if len(w.obst_r) else centroid
        w.goal[i] = goal
        wp = w.waypoint[i]
        target = goal if wp is None else wp
        w.target[i] = target
        centres, radii = self.obstacles_for(i, P, known)
        c, rho = np.asarray(centres, float).reshape(-1, 2), np.asarray(radii, float)
        sx, sy, tx, ty = P[i].tolist() + target.tolist()
        gx, gy = goal.tolist()
        return self._flow(i, (sx, sy, tx, ty, c, rho), horizon, wp is not None, gx, gy)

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
