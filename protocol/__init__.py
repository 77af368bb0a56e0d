"""The help protocol of the seed (Section IV, Figure 2) as pure data and a pure step.

Nothing here imports SimPy or geometry: eq. (5) cost terms arrive inside events,
decisions leave as actions.  The same :func:`step` is driven by the simulator's
agents and by the exhaustive :func:`explore`.

- :mod:`protocol.messages`: messages, driver events, machine actions.
- :mod:`protocol.fsm`: the ``paper`` and ``hardened`` transition tables.
- :mod:`protocol.machine`: machine state and :func:`step`.
- :mod:`protocol.invariants`: a run-time :class:`Monitor` for any driver.
- :mod:`protocol.checker`: exhaustive exploration of all interleavings.
- :mod:`protocol.diagram`: Figure 2 drawn from the tables (mermaid / dot).
"""

from protocol.checker import CheckReport, Counterexample, explore
from protocol.config import ProtocolConfig
from protocol.diagram import render
from protocol.fsm import HARDENED, PAPER, VARIANTS, Variant
from protocol.invariants import Monitor, Violation
from protocol.machine import MachineState, ProtocolError, Transition, initial_state, step
from protocol.messages import (
    Accept,
    Action,
    CancelTimer,
    ClearWaypoint,
    Confirm,
    Decline,
    Event,
    FaultDetected,
    Message,
    Note,
    Offer,
    Received,
    RecoveryDetected,
    Request,
    Response,
    Send,
    SetWaypoint,
    StartTimer,
    TimerFired,
    WaypointReached,
    event_kind,
)

__all__ = [
    "HARDENED",
    "PAPER",
    "VARIANTS",
    "Accept",
    "Action",
    "CancelTimer",
    "CheckReport",
    "ClearWaypoint",
    "Confirm",
    "Counterexample",
    "Decline",
    "Event",
    "FaultDetected",
    "MachineState",
    "Message",
    "Monitor",
    "Note",
    "Offer",
    "ProtocolConfig",
    "ProtocolError",
    "Received",
    "RecoveryDetected",
    "Request",
    "Response",
    "Send",
    "SetWaypoint",
    "StartTimer",
    "TimerFired",
    "Transition",
    "Variant",
    "Violation",
    "WaypointReached",
    "event_kind",
    "explore",
    "initial_state",
    "render",
    "step",
]
