"""Each vehicle's radio process: beacons in, and the help protocol's driver.

One SimPy process per vehicle reads its inbox with "a message or the next timer,
whichever first" (:func:`desim.channel.receive`, which cancels the pending get so a
timeout never swallows the next message).  It

* updates the vehicle's knowledge from position :class:`Beacon` s (docs/reading.md 3.6);
* feeds the pure help FSM (:mod:`protocol`) its events: protocol messages (with the
  locally computed eq. (5) term attached), timer expiries, and the local events the
  detector and the planner post into the same inbox (fault / recovery detected,
  waypoint reached); and carries out the actions the FSM returns (send, broadcast,
  start / cancel timer, set / clear waypoint).

The FSM decides; this module only translates.  Cost terms follow the seed's locality
(Section III, eq. (5) with ``local`` scope): a helper i computes J_ji (line 2) from
{i, j} ∪ N_i, the requester j computes J_ij (line 1) from {i, j} ∪ N_j, each from its own
measured positions.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Generator
from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

import numpy as np
import simpy

from desim.channel import Envelope, receive
from desim.geometry import neighbours
from desim.movecost import move_cost_line1, move_cost_line2
from desim.region import separate_coincident
from protocol import machine as _machine
from protocol import messages as proto
from protocol.fsm import VARIANTS
from protocol.invariants import Monitor
from protocol.rtt import RttEstimator

if TYPE_CHECKING:
    from desim.world import World

__all__ = ["Beacon", "LocalEvent", "ProtocolDriver", "beacon_process", "start_radio"]


@dataclass(frozen=True)
class Beacon:
    """Position beacon broadcast every beacon period (knowledge mode ``beacons``)."""

    src: int
    x: float
    y: float


@dataclass(frozen=True)
class LocalEvent:
    """An endogenous event posted into the vehicle's own inbox (not sent on the channel)."""

    event: proto.Event


class ProtocolDriver:
    """Feeds one vehicle's FSM and carries out its actions (no decisions here)."""

    def __init__(self, world: World, i: int, enabled: bool) -> None:
        self.world = world
        self.i = i
        self.enabled = enabled
        self.config = world.sc.protocol
        self.variant = VARIANTS[self.config.variant]
        self.state = _machine.initial_state(i, self.config)
        self.timers: dict[str, tuple[float, int]] = {}  # name -> (deadline, token)
        world.protocol_state[i] = self.state.role_state if enabled else "-"
        # Adaptive timeouts (protocol.rtt): send times of the messages whose answer
        # gives a round-trip sample, keyed by what the answer names.
        cfg = self.config
        self.rtt = RttEstimator(cfg.rto_min, cfg.rto_max) if cfg.adaptive else None
        self._asked: dict[tuple, float] = {}
        self._windows: dict[int, float] = {}  # requester -> window of its last Request

    # -------------------------------------------------------------- timers
    def next_timeout(self) -> float | None:
        if not self.timers:
            return None
        return max(0.0, min(d for d, _ in self.timers.values()) - self.world.env.now)

    def fire_due(self) -> None:
        now = self.world.env.now
        due = sorted((d, name) for name, (d, _) in self.timers.items() if d <= now + 1e-12)
        for _, name in due:
            if name in self.timers:  # an earlier firing may have cancelled it
                _, token = self.timers.pop(name)
                self.feed(proto.TimerFired(name, token))

    # -------------------------------------------------------------- events
    def feed(self, event: proto.Event) -> None:
        if not self.enabled:
            return
        w, i = self.world, self.i
        self.state, actions, transitions = _machine.step(self.state, event, self.config)
        if self.rtt is not None:
            actions = tuple(self._adapt(a) for a in actions)
        for tr in transitions:
            w.rec.event(
                w.env.now,
                i,
                "transition",
                role=tr.role,
                from_state=tr.from_state,
                to_state=tr.to_state,
                trigger=tr.trigger,
                episode=tr.episode,
                peer=getattr(tr, "peer", None),
            )
        w.protocol_state[i] = self.state.role_state
        for action in actions:
            self.carry_out(action)
        if w.monitor is not None:
            for v in w.monitor.observe(w.env.now, i, event, transitions, actions, self.state):
                w.record_violation(v)

    def fault_event(self) -> proto.FaultDetected:
        """``FaultDetected`` naming the point the variant asks for (``fault_point``)."""
        w, i = self.world, self.i
        goal = (float(w.goal[i, 0]), float(w.goal[i, 1]))
        wp = w.waypoint[i]
        way = None if wp is None else (float(wp[0]), float(wp[1]))
        return proto.FaultDetected(_machine.fault_point(self.variant, goal, way))

    # -------------------------------------------------------------- adaptive timeouts
    def _adapt(self, action: proto.Action) -> proto.Action:
        """A StartTimer of a negotiation timer gets the measured round-trip timeout."""
        rtt, cfg, s = self.rtt, self.config, self.state
        assert rtt is not None  # called only with adaptive timeouts
        if not isinstance(action, proto.StartTimer):
            if isinstance(action, proto.Send):
                m = action.message
                if isinstance(m, proto.Request):
                    # the collection window this Request opens (the "response" timer)
                    m = dataclasses.replace(m, window=rtt.rto(None, cfg.response_timeout))
                    action = proto.Send(m)
                self._note_sent(m)
            return action
        name = action.name
        if name == "response":
            delay = rtt.rto(None, cfg.response_timeout)
        elif name == "reply":
            delay = rtt.rto(s.offered_to, cfg.reply_timeout)
        elif name == "confirm":
            delay = rtt.rto(s.peer, cfg.confirm_timeout)
        elif name == "offer":
            # The requester's collection window, which its Request names, then the
            # Offer's way back: a helper that gives up sooner declines Offers that
            # were on their way (the window grows with the requester's round trips).
            window = self._windows.get(s.peer) if s.peer is not None else None
            if window is None:
                window = rtt.rto(None, cfg.response_timeout)
            delay = window + rtt.rto(s.peer, window)
        else:
            return action
        return proto.StartTimer(name, delay, action.token)

    def _note_sent(self, m: object) -> None:
        now = self.world.env.now
        if isinstance(m, proto.Request):
            self._asked[("Request", m.episode)] = now
        elif isinstance(m, proto.Offer | proto.Accept):
            key = (type(m).__name__, m.dst, m.episode)
            # Karn's rule: an answer to a message sent twice gives no sample
            self._asked[key] = math.nan if key in self._asked else now

    def _sample(self, m: object) -> None:
        now = self.world.env.now
        if isinstance(m, proto.Response):
            t0 = self._asked.get(("Request", m.episode))
            seen = ("Response", m.src, m.episode)
            if t0 is None or seen in self._asked:
                return
            self._asked[seen] = now  # one sample per responder and episode
        elif isinstance(m, proto.Accept):
            t0 = self._asked.pop(("Offer", m.src, m.episode), None)
        elif isinstance(m, proto.Decline):
            t0 = self._asked.pop(("Offer", m.src, m.episode), None)
            if t0 is None:
                t0 = self._asked.pop(("Accept", m.src, m.episode), None)
        elif isinstance(m, proto.Confirm):
            t0 = self._asked.pop(("Accept", m.src, m.episode), None)
        else:
            return
        if t0 is not None and not math.isnan(t0) and self.rtt is not None:
            self.rtt.add(m.src, now - t0)

    def on_message(self, env: Envelope) -> None:
        msg = cast(proto.Message, env.payload)
        if self.rtt is not None:
            self._sample(msg)
            if isinstance(msg, proto.Request) and msg.window is not None:
                self._windows[msg.src] = msg.window
        cost = None
        if isinstance(msg, proto.Request) and msg.src != self.i:
            cost = self.helper_term(msg.src, np.asarray(msg.p_star, float))
        elif isinstance(msg, proto.Response):
            cost = self.requester_term(msg.src, np.asarray(self.state_p_star(), float))
        self.feed(proto.Received(msg, cost))

    def state_p_star(self) -> tuple[float, float]:
        p = getattr(self.state, "p_star", None)
        if p is None:
            x, y = self.world.goal[self.i]
            return (float(x), float(y))
        return p

    # -------------------------------------------------------------- eq. (5)
    def _local_set(self, peer: int) -> tuple[np.ndarray, list[int]]:
        """This vehicle's measured positions and its eq. (5) set {self, peer} ∪ N_self."""
        w, me = self.world, self.i
        P, known = w.measure(me)
        known = known.copy()
        known[peer] = True  # the peer is known from its message even if unheard
        active = np.flatnonzero(known)
        # Known positions may coincide (vehicles that never heard each other met; noisy
        # measurements clamped onto one vertex): they share the cell, as in the planner.
        P = separate_coincident(P, w.region, active)
        nb = neighbours(P, w.region, active)[me]
        return P, sorted({me, peer, *nb})

    def helper_term(self, j: int, p_star: np.ndarray) -> float:
        """J_ji (eq. 5, line 2), computed by helper i = self from {i, j} ∪ N_i."""
        P, K = self._local_set(j)
        w = self.world
        return float(move_cost_line2(P, w.region, w.density, self.i, p_star, known=K))

    def requester_term(self, helper: int, p_star: np.ndarray) -> float:
        """J_ij (eq. 5, line 1), computed by requester j = self from {i, j} ∪ N_j."""
        P, K = self._local_set(helper)
        w = self.world
        return float(move_cost_line1(P, w.region, w.density, helper, p_star, known=K))

    # -------------------------------------------------------------- actions
    def carry_out(self, action: proto.Action) -> None:
        w, i = self.world, self.i
        ch = w.channel
        assert ch is not None  # a radio runs only with the world's channel
        if isinstance(action, proto.Send):
            msg = action.message
            if isinstance(msg, proto.Request):
                ch.broadcast(i, msg)
            else:
                ch.send(i, msg.dst, msg)
        elif isinstance(action, proto.StartTimer):
            self.timers[action.name] = (w.env.now + action.delay, action.token)
        elif isinstance(action, proto.CancelTimer):
            self.timers.pop(action.name, None)
        elif isinstance(action, proto.SetWaypoint):
            w.set_waypoint(i, action.point)  # also restarts the detector's window
        elif isinstance(action, proto.ClearWaypoint):
            w.clear_waypoint(i)
        elif isinstance(action, proto.Note):
            pass  # a remark for monitors and logs; no effect on the world
        else:
            raise TypeError(f"vehicle {i}: protocol action {action!r} is not understood")


def radio_process(
    env: simpy.Environment, world: World, i: int, driver: ProtocolDriver
) -> Generator[simpy.Event, object, None]:
    """Vehicle i's inbox loop (see module docstring)."""
    assert world.channel is not None
    inbox = world.channel.inboxes[i]
    while True:
        item = yield from receive(env, inbox, driver.next_timeout())
        if item is None:
            driver.fire_due()
            continue
        payload = item.payload if isinstance(item, Envelope) else item
        if isinstance(payload, LocalEvent):
            driver.feed(payload.event)
        elif isinstance(payload, Beacon):
            world.hear(i, payload.src, payload.x, payload.y)
        elif world.alive[i]:
            driver.on_message(item)
        elif world.monitor is not None and isinstance(payload, proto.MESSAGE_TYPES):
            # delivered to a vehicle that died meanwhile: it is never handled
            for v in world.monitor.gone(env.now, i, payload):
                world.record_violation(v)
        driver.fire_due()


class _MonitorTap:
    """Tells the invariant monitor which protocol messages the channel has in flight."""

    def __init__(self, world: World, monitor: Monitor) -> None:
        self.world, self.monitor = world, monitor

    def in_flight(self, dst: int, payload: object) -> None:
        if isinstance(payload, proto.MESSAGE_TYPES):
            self.monitor.in_flight(dst, payload)

    def gone(self, dst: int, payload: object) -> None:
        if isinstance(payload, proto.MESSAGE_TYPES):
            w = self.world
            for v in self.monitor.gone(w.env.now, dst, payload):
                w.record_violation(v)


def beacon_process(
    env: simpy.Environment, world: World, i: int, phase: float
) -> Generator[simpy.Event, object, None]:
    """Broadcast vehicle i's position every beacon period (knowledge mode ``beacons``)."""
    period = world.sc.sensing.beacon_period
    if phase > 0:
        yield env.timeout(phase)
    while True:
        if world.alive[i] and world.channel is not None:
            world.channel.broadcast(i, Beacon(i, float(world.pos[i, 0]), float(world.pos[i, 1])))
        yield env.timeout(period)


def start_radio(
    env: simpy.Environment, world: World, phases: np.ndarray, help_enabled: bool
) -> None:
    """Start each vehicle's radio (and beacon loop in ``beacons`` mode), in id order."""
    drivers = [ProtocolDriver(world, i, help_enabled) for i in range(world.n)]
    monitor: Monitor | None = None
    channel = world.channel
    if channel is None:
        raise RuntimeError(f"run {world.run_id}: the radio needs the world's channel")
    if help_enabled:
        monitor = Monitor(world.sc.protocol, margin=world.sc.timing.sensing_period)
    world.attach_radio(drivers, monitor)
    if monitor is not None:
        channel.observe(_MonitorTap(world, monitor))

    def on_local(vehicle: int, kind: str) -> None:
        ev: proto.Event
        if kind == "fault_detected":
            ev = drivers[vehicle].fault_event()
        elif kind == "recovery_detected":
            ev = proto.RecoveryDetected()
        else:
            ev = proto.WaypointReached()
        channel.inboxes[vehicle].put(LocalEvent(ev))

    if help_enabled:
        world.listeners.append(on_local)
    for i in range(world.n):
        env.process(radio_process(env, world, i, drivers[i]))
        if world.sc.sensing.knowledge == "beacons":
            env.process(beacon_process(env, world, i, float(phases[i])))
