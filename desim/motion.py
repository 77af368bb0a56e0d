"""Fleet motion stepped on demand: the fixed-step integrator without a SimPy process.

The seed's vehicles follow their plans with a low-level controller (Section VI); the
engine integrates that with a fixed step ``timing.motion_step`` (module vehicles).  A
SimPy process ticking every step would cost 100 events a simulated second for nothing
but arithmetic, because nothing can happen between events: the dynamics are decoupled
once the plans are fixed, and plans, faults and the live set change only at events.  So
the world steps the fleet when something looks at it (:meth:`FleetMotion.sync`): steps
at the same float times ``t_k = t_(k-1) + dt`` as such a process, and extra observers
leave a run bit-identical (``tests/desim/test_motion.py``).  One rule differs from a
SimPy process, at exact float ties only: a step due at the very time of an event comes
first (SimPy ran whichever was scheduled first, so a fault at t = 0.05, a sum of 0.01s,
used to precede the step), and a step due exactly at the run's end is applied (SimPy's
``run(until)`` stopped before it).

Pure: numpy and the vehicle models, no SimPy.
"""

from __future__ import annotations

import numpy as np

from desim.scenario import Scenario
from desim.vehicles import Plans, advance_single_integrator, clamp_to_region, step_unicycle

__all__ = ["FleetMotion", "plan_horizon"]


class FleetMotion:
    """True poses of the fleet, their plans, and the next step's time.

    pos (n, 2) and heading (n,) are updated in place; ``version`` counts the syncs that
    moved a vehicle (it keys the world's shared tessellation and plan reuse).
    """

    def __init__(
        self, sc: Scenario, pos: np.ndarray, heading: np.ndarray, plans: Plans,
        normals: np.ndarray, offsets: np.ndarray,
    ) -> None:  # fmt: skip
        self.fleet = sc.fleet
        self.pos, self.heading, self.plans = pos, heading, plans
        self.normals, self.offsets = normals, offsets
        self.dt = sc.timing.motion_step
        self.t_next = 0.0 + self.dt  # a SimPy loop's first timeout fires at now + dt
        self.version = 0

    def sync(self, now: float, moving: np.ndarray) -> None:
        """Apply every step due at times ``<= now``; ``moving`` (n,) may move at all."""
        t = self.t_next
        if t > now:
            return
        dt = self.dt
        steps = 0
        while t <= now:  # the same float sums a SimPy timeout loop would make
            steps += 1
            t += dt
        self.t_next = t
        fleet = self.fleet
        if fleet.model == "single_integrator":
            # Plans join points of the convex region: no clamping needed.
            moved = advance_single_integrator(
                self.pos, self.plans, moving, fleet.max_speed, dt, steps
            )
        else:
            moved = False
            for _ in range(steps):
                if not step_unicycle(
                    self.pos, self.heading, self.plans, moving, fleet.max_speed,
                    fleet.max_turn_rate, fleet.lookahead, dt,
                ):  # fmt: skip
                    break
                moved = True
                # The unicycle body may cut a corner outside Q.
                clamp_to_region(self.pos, self.normals, self.offsets)
        if moved:
            self.version += 1


def plan_horizon(sc: Scenario) -> float:
    """How far (Euclidean, from the start) a plan between detector samples must reach.

    Until its next tick, one sensing period later, a vehicle moves at most
    ``v_max * period``; a unicycle's controlled point is ``lookahead`` ahead and passes a
    vertex within ``2 lookahead``.  Twice that, plus the waypoint-reached distance (so
    "the plan is that short" reads the same on a cut plan) and one flow step.
    """
    fleet, nav = sc.fleet, sc.navigation
    reach = 2.0 * fleet.max_speed * sc.timing.sensing_period
    if fleet.model != "single_integrator":
        reach += 4.0 * fleet.lookahead
    return reach + max(sc.detector.threshold, nav.goal_tolerance) + nav.step
