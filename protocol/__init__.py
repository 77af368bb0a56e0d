"""The help protocol of the seed (Section IV, Figure 2) as pure data and a pure step.

Nothing here imports SimPy or geometry: eq. (5) cost terms arrive inside events,
decisions leave as actions.  The same :func:`step` is driven by the simulator's
agents and by the exhaustive :func:`explore`.

- :mod:`protocol.messages`: messages, driver events, machine actions.
- :mod:`protocol.fsm`: the ``paper``, ``hardened`` and ``robust`` transition tables.
- :mod:`protocol.machine`: machine state, :func:`step` and :func:`fault_point`.
- :mod:`protocol.properties`: the safety properties, one registry for both checkers.
- :mod:`protocol.invariants`: a run-time :class:`Monitor` for any driver.
- :mod:`protocol.checker`: exhaustive exploration of all interleavings, :func:`replay`.
- :mod:`protocol.counterexample`: its reports and traces.
- :mod:`protocol.rtt`: round-trip estimates for adaptive timeouts.
- :mod:`protocol.diagram`: Figure 2 drawn from the tables (mermaid / dot).
"""

from typing import TYPE_CHECKING, Any

from protocol.config import ProtocolConfig
from protocol.fsm import HARDENED, PAPER, ROBUST, VARIANTS, Variant
from protocol.invariants import Monitor, Violation
from protocol.machine import (
    MachineState,
    ProtocolError,
    Transition,
    fault_point,
    initial_state,
    step,
)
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
from protocol.properties import CHECKED, MONITORED, PROPERTIES, Property

if TYPE_CHECKING:
    from protocol.checker import explore, replay
    from protocol.counterexample import CheckReport, Counterexample, TraceStep
    from protocol.diagram import render

# The exhaustive checker, its reports and the diagrams import networkx (a tenth of a
# second): loaded on first use, so the simulator's workers, which only step the
# machine, do not pay for them.
_LAZY = {
    "explore": "protocol.checker",
    "replay": "protocol.checker",
    "CheckReport": "protocol.counterexample",
    "Counterexample": "protocol.counterexample",
    "TraceStep": "protocol.counterexample",
    "render": "protocol.diagram",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'protocol' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


__all__ = [
    "CHECKED",
    "HARDENED",
    "MONITORED",
    "PAPER",
    "PROPERTIES",
    "ROBUST",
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
    "Property",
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
    "TraceStep",
    "Transition",
    "Variant",
    "Violation",
    "WaypointReached",
    "event_kind",
    "explore",
    "fault_point",
    "initial_state",
    "render",
    "replay",
    "step",
]
