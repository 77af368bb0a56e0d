"""The simulated world of one run: fleet state, knowledge, sensing, and fault schedule.

A :class:`World` owns the SimPy environment, the true state of every vehicle, the random
streams and the recorder.  It offers the *operations* the per-vehicle SimPy processes of
:mod:`desim.agents` carry out (sense and replan, sample the detector, move the fleet,
apply a fault); it starts no process itself.  Geometry, navigation and the detector are
pure functions/objects called from here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import simpy

from desim.detector import DetectorSample
from desim.flow import FlowPath
from desim.geometry import Tessellation, tessellate_valid
from desim.knowledge import Knowledge
from desim.motion import FleetMotion
from desim.navigation import rest_distance
from desim.planning import Planner, make_planner
from desim.recording import Recorder
from desim.region import as_region, separate_coincident
from desim.rng import Streams
from desim.scenario import Scenario
from desim.selfmotion import commanded_displacement, make_detector
from desim.vehicles import Plans

if TYPE_CHECKING:
    from desim.channel import Channel
    from desim.radio import ProtocolDriver
    from protocol.invariants import Monitor

__all__ = ["World", "initial_positions"]


def _halfplanes(region: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals (m, 2) and offsets (m,) of a CCW convex polygon."""
    edges = np.roll(region, -1, axis=0) - region
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    return normals, np.einsum("ij,ij->i", normals, region)


def initial_positions(scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
    """Initial positions (n, 2): the given ones, or seeded rejection sampling.

    Random placement keeps ``fleet.margin`` from the boundary, clear of static obstacles,
    and vehicles four body radii apart (less in dense fleets, never under three).
    """
    fleet = scenario.fleet
    if fleet.placement == "given":
        return np.asarray(fleet.positions, dtype=float).copy()
    region = scenario.region.array()
    normals, offsets = _halfplanes(region)
    lo, hi = region.min(axis=0), region.max(axis=0)
    n = fleet.size
    nxt = np.roll(region, -1, axis=0)
    area = 0.5 * abs(float((region[:, 0] * nxt[:, 1] - nxt[:, 0] * region[:, 1]).sum()))
    # Four body radii apart, relaxed for dense fleets, but never closer than contact.
    sep = max(3 * fleet.radius, min(max(4 * fleet.radius, 0.01), 0.5 * np.sqrt(area / n)))
    centres = np.array([o.center for o in scenario.obstacles], float).reshape(-1, 2)
    radii = np.array([o.radius for o in scenario.obstacles], float)
    pts: list[np.ndarray] = []
    # Kept points by grid cell (side a little over sep): every point closer than sep to
    # a candidate lies in its 3 x 3 cells, so each try looks at a few points, not all.
    side = 1.01 * sep
    grid: dict[tuple[int, int], list[int]] = {}
    tries = 0
    while len(pts) < n:
        tries += 1
        if tries > 200 * n + 1000:
            raise ValueError(
                f"fleet.count={n}: could not place that many vehicles in the region "
                f"with margin {fleet.margin} and separation {sep}"
            )
        q = rng.uniform(lo, hi)
        if np.any(normals @ q - offsets > -fleet.margin):
            continue
        if len(radii) and np.any(np.hypot(*(centres - q).T) <= radii + fleet.radius + 1e-9):
            continue
        gx, gy = int((q[0] - lo[0]) // side), int((q[1] - lo[1]) // side)
        near = [k for a in (gx - 1, gx, gx + 1) for b in (gy - 1, gy, gy + 1)
                for k in grid.get((a, b), ())]  # fmt: skip
        if near and np.min(np.hypot(*(np.asarray([pts[k] for k in near]) - q).T)) < sep:
            continue
        grid.setdefault((gx, gy), []).append(len(pts))
        pts.append(q)
    return np.asarray(pts)


class World:
    """True state and operations of one run (see module docstring)."""

    def __init__(
        self, scenario: Scenario, streams: Streams, run_id: int = 0, network: bool = False
    ) -> None:
        self.sc = scenario
        self.env = simpy.Environment()
        self.streams = streams
        self.run_id = run_id
        self.n = n = scenario.fleet.size
        self.region = scenario.region.array()
        self.normals, self.offsets = _halfplanes(self.region)
        self.density = scenario.density.build()
        self._reg = as_region(self.region)  # validated once: the tessellation trusts it
        self.obst_c = np.array([o.center for o in scenario.obstacles], float).reshape(-1, 2)
        self.obst_r = np.array([o.radius for o in scenario.obstacles], float)
        init = streams.get("initial")
        pos = initial_positions(scenario, init)
        headings = init.uniform(-np.pi, np.pi, size=n)  # drawn always: stable streams
        heading = (
            np.asarray(scenario.fleet.headings, float)
            if scenario.fleet.headings is not None
            else headings
        )
        self.goal = pos.copy()  # coverage goal p*_i (centroid, projected)
        self.target = pos.copy()  # what the planner heads for (goal or waypoint)
        self.alive = np.ones(n, dtype=bool)  # False during a total failure
        self.nav_ok = np.ones(n, dtype=bool)  # False during a navigation/stuck fault
        self.fault_kind: list[str | None] = [None] * n
        self.waypoint: list[np.ndarray | None] = [None] * n
        self.stalled = np.zeros(n, dtype=bool)  # planner found a trap (p~* != p*)
        self.path_length = np.zeros(n)
        q, nxt = self.region, np.roll(self.region, -1, axis=0)
        area = 0.5 * abs(float((q[:, 0] * nxt[:, 1] - nxt[:, 0] * q[:, 1]).sum()))
        self.plans = Plans(n, rest=rest_distance(scenario.navigation, area, n))
        # Motion is stepped on demand (desim.motion), whenever the world is looked at.
        self.motion = FleetMotion(scenario, pos, heading, self.plans, self.normals, self.offsets)
        self._tess: tuple[tuple[int, bytes], Tessellation] | None = None
        rec = scenario.recording
        self.rec = Recorder(
            run_id=run_id, record_timeseries=rec.timeseries, record_detector=rec.detector
        )
        self.detectors = [make_detector(scenario.detector) for _ in range(n)]
        self.detector_samples: list[DetectorSample | None] = [None] * n
        self.protocol_state: list[str] = ["-"] * n
        self.knowledge = Knowledge(scenario, streams, pos, self.normals, self.offsets)
        # Callbacks (vehicle, kind) for local events: "fault_detected",
        # "recovery_detected" (detector) and "waypoint_reached" (planner).  The radio
        # subscribes when the help protocol runs; the world itself knows no protocol.
        self.listeners: list = []
        self.waypoint_reported = np.zeros(n, dtype=bool)
        self.waypoints_set = 0  # how often the protocol redirected a vehicle
        self._waypoint_events: list[simpy.Event | None] = [None] * n  # waypoint_event
        self.channel: Channel | None = None  # when the run uses the network
        self.monitor: Monitor | None = None  # protocol invariant monitor (attach_radio)
        self.drivers: list[ProtocolDriver] = []  # one per vehicle (attach_radio)
        if network:
            from desim.channel import Channel

            self.channel = Channel(
                self.env,
                scenario.network,
                streams.get("network"),
                n,
                positions=lambda: self.pos,
                alive=lambda v: bool(self.alive[v]),
                run_id=run_id,
            )
        # The sensing tick's backend, chosen once (desim.planning: floats for small fleets)
        self.planner: Planner = make_planner(self)
        self.plans.extend = self.planner.complete_plan

    def attach_radio(self, drivers: list[ProtocolDriver], monitor: Monitor | None) -> None:
        """The radio's per-vehicle protocol drivers and the run's invariant monitor.

        Called once by :func:`desim.radio.start_radio`, before the run starts; the world
        only reads them (waypoint reports, violation events).
        """
        if self.channel is None:
            raise RuntimeError(f"run {self.run_id}: a radio needs the world's channel")
        if self.drivers:
            raise RuntimeError(f"run {self.run_id}: the radio is attached already")
        self.drivers, self.monitor = drivers, monitor

    def hear(self, i: int, src: int, x: float, y: float) -> None:
        """Vehicle ``i`` received ``src``'s position beacon now (knowledge ``beacons``)."""
        self.knowledge.hear(i, src, x, y, self.env.now)

    # ------------------------------------------------------------------- motion
    @property
    def pos(self) -> np.ndarray:
        """True positions (n, 2) at ``env.now``: every motion step due by now applied."""
        if self.motion.t_next <= self.env.now:
            self.sync()
        return self.motion.pos

    @property
    def heading(self) -> np.ndarray:
        """True headings (n,) at ``env.now`` (unicycle; initial draw otherwise)."""
        if self.motion.t_next <= self.env.now:
            self.sync()
        return self.motion.heading

    @property
    def version(self) -> int:
        """Bumped whenever the fleet moved; keys the shared tessellation and plan reuse."""
        return self.motion.version

    def sync(self) -> None:
        """Step the fleet to ``env.now`` (:mod:`desim.motion`); every event calls it first."""
        self.motion.sync(self.env.now, self.alive & self.nav_ok)

    # ----------------------------------------------------------------- knowledge
    def measure(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Positions (n, 2) as vehicle ``i`` knows them, and the mask (n,) of known peers
        (:class:`desim.knowledge.Knowledge`)."""
        return self.knowledge.measure(i, self.pos, self.alive, self.env.now)

    def measure_lists(self, i: int) -> tuple[list, list, bool]:
        """:meth:`measure` as Python lists (small fleets), and whether P is the truth."""
        return self.knowledge.measure_lists(i, self.pos, self.alive, self.env.now)

    def measure_small(self, i: int) -> tuple[np.ndarray, np.ndarray, bool]:
        """:meth:`measure_lists` as arrays (:meth:`desim.knowledge.Knowledge.measure_small`)."""
        return self.knowledge.measure_small(i, self.pos, self.alive, self.env.now)

    def tessellation(self) -> Tessellation:
        """Cells, centroids and costs of the true positions of live vehicles (cached)."""
        self.sync()
        # Keyed by the live set too: a vehicle that dies while nothing moves (a settled
        # fleet) must lose its cell at once, not when something next moves.
        key = (self.version, self.alive.tobytes())
        if self._tess is None or self._tess[0] != key:
            active = np.flatnonzero(self.alive)
            # Vehicles that did not know of each other may meet (beacon knowledge):
            # their cell is split between them rather than refused.
            P = separate_coincident(self.pos, self.region, active)
            self._tess = (key, tessellate_valid(P, self._reg, self.density, active))
        return self._tess[1]

    # ------------------------------------------------------------------ sensing
    def sense(self, i: int, full: bool = True) -> FlowPath:
        """Sensing tick of vehicle i: measure, goal, replan (:mod:`desim.planning`)."""
        return self.planner.sense(i, full)

    def tick(self, i: int, full: bool = True) -> FlowPath | None:
        """:meth:`sense` without building a FlowPath for a cut plan (None then)."""
        return self.planner.tick(i, full)

    def use_planner(self, planner: Planner) -> None:
        """Plan with ``planner`` from now on (the backend is chosen once, at creation)."""
        self.planner = planner
        self.plans.extend = planner.complete_plan

    def detector_sample(self, i: int, path: FlowPath, P_i: np.ndarray) -> DetectorSample:
        """One detector sample (seed V.B) from the latest plan of vehicle i.

        Both tests' inputs are recorded whichever runs (the measured position and the
        displacement the plan commands over one period at v_max, desim.selfmotion), so
        a passive run can be replayed offline with either detector.
        """
        cfg = self.sc.detector
        if cfg.distance == "path":
            distance = path.length_to_goal  # S_i, plus the straight rest when trapped
        else:
            distance = float(np.hypot(*(self.target[i] - P_i)))
        pos = (float(P_i[0]), float(P_i[1]))
        cmd = commanded_displacement(
            path.points, self.sc.fleet.max_speed * cfg.period, self.plans.rest
        )
        s = self.detectors[i].update(self.env.now, distance, pos, cmd)
        self.detector_samples[i] = s
        self.rec.detector_sample(
            self.env.now, i, distance, s.k, s.p_value, s.faulty, pos, cmd, bool(path.stalled)
        )
        if s.changed is not None:
            self.rec.event(
                self.env.now,
                i,
                s.changed,
                detail=f"p={s.p_value:.4g},distance={distance:.4f},stalled={bool(path.stalled)}",
            )
            self.notify(i, s.changed)
        return s

    def notify(self, i: int, kind: str) -> None:
        """Tell the listeners of a local event of vehicle i (``World.listeners``)."""
        for fn in self.listeners:
            fn(i, kind)

    # ---------------------------------------------------------------- waypoints
    def set_waypoint(self, i: int, point) -> None:
        """Send vehicle i to a protocol waypoint p* instead of its centroid (seed IV,
        the helper's MovingToWaypoint); the radio carries out ``SetWaypoint`` here.

        Faults armed with ``trigger = "waypoint"`` (a helper failing while it moves)
        begin now: :meth:`waypoint_event` is succeeded.
        """
        self.waypoint[i] = np.asarray(point, float)
        self.waypoint_reported[i] = False
        self.waypoints_set += 1
        # The sign test's window holds distances to the *old* goal (a helper at rest
        # near it: no decreases); against the far waypoint that reads as "stuck far
        # from the goal" and the helper would declare itself failed at once (seen
        # in paper-fig5).  A new goal starts a new window.
        self.detectors[i].reset()
        ev = self._waypoint_events[i]
        if ev is not None:
            self._waypoint_events[i] = None
            ev.succeed()

    def clear_waypoint(self, i: int) -> None:
        """Vehicle i heads for its centroid again (``ClearWaypoint``); a new goal
        starts a new detector window, as in :meth:`set_waypoint`."""
        self.waypoint[i] = None
        self.detectors[i].reset()

    def waypoint_event(self, i: int) -> simpy.Event:
        """A SimPy event succeeded at vehicle i's next :meth:`set_waypoint` (shared by
        every process waiting for it; no randomness, so runs stay reproducible)."""
        ev = self._waypoint_events[i]
        if ev is None:
            ev = self._waypoint_events[i] = self.env.event()
        return ev

    # ------------------------------------------------------------------- faults
    def apply_fault(self, i: int, kind: str, start: bool) -> None:
        """Inject (start=True) or clear a fault of vehicle i (seed VI.A, docs/reading.md 3.6)."""
        self.sync()  # steps due so far ran with the old fault state
        if kind == "total":
            self.alive[i] = not start
        else:
            self.nav_ok[i] = not start
        self.fault_kind[i] = kind if start else None
        self.rec.event(self.env.now, i, "fault_injected" if start else "fault_cleared", detail=kind)

    # ---------------------------------------------------------------- recording
    def record_sample(self) -> None:
        """One timeseries row per vehicle: pose, goal, cost share, total cost, state."""
        tess = self.tessellation()
        t = float(self.env.now)
        total = float(tess.total_cost)
        rid = self.run_id
        # One conversion per array, not two property reads and a float() per value: the
        # sampler visits every vehicle (10^4 of them at the largest fleets).
        pos, heading, goal = self.pos.tolist(), self.heading.tolist(), self.goal.tolist()
        cost = np.where(self.alive, tess.cost, np.nan).tolist()
        rows = [
            (rid, t, i, *pos[i], heading[i], *goal[i], cost[i], total, self.state_label(i))
            for i in range(self.n)
        ]
        self.rec.sample(rows)

    def record_violation(self, v) -> None:  # v: protocol.invariants.Violation
        """An invariant violation as an event (docs/reading.md 5: kind ``violation``)."""
        self.rec.event(
            v.t, v.vehicle, "violation", trigger=v.property, episode=v.episode, detail=v.detail
        )

    def state_label(self, i: int) -> str:
        if not self.alive[i]:
            return "dead"
        return self.protocol_state[i]
