"""Outcome figures of one run for its `runs` row (docs/reading.md 5): detection and messages.

Ground truth for the detector (seed Section V): an injected ``navigation`` or ``stuck``
fault is a real blockage from its start to its end; so is a planner trap (the flow
stalls at p~* != p*, seed V.B), which the world flags as ``stalled`` in the detection
event.  A ``fault_detected`` event is *true* if a real blockage of that vehicle was in
force at some time during the detector window preceding it, otherwise it is a *false
alarm*.  The latency of an injected fault is the time from its injection to the first
detection of that vehicle at or after it (while the fault lasts, plus one window), or 0
if the detector had already declared the vehicle faulty when it began (a fault stacked
on an earlier one cannot be detected again); a fault is *missed* if there is neither,
it lasted longer than one window, and the vehicle was still farther than the detector's
threshold from its goal one window after the fault began, the detector's first chance
(a vehicle stopped at its goal is not blocked, by design; nor is one whose goal came to
it as the others moved).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from desim.network import FINAL_FATES

if TYPE_CHECKING:
    from desim.world import World

__all__ = [
    "REACHED",
    "blockages",
    "detection_outcomes",
    "monitor_outcomes",
    "protocol_outcomes",
    "run_outcomes",
]

#: Situations the invariant monitor counts (which cases did a sweep exercise?),
#: as `runs` columns ``reached_<name>``; a fixed list keeps every shard's schema equal.
REACHED = (
    "DeclinePending",
    "timeout:response",
    "timeout:reply",
    "timeout:offer",
    "timeout:confirm",
    "timeout:waypoint",
    "timeout:rerequest",
    "late_accept",
    "duplicates",
    "closed_episode_messages",
    "stale_timer",
)


def _col(frame: pd.DataFrame, name: str) -> list:
    """A column as a plain list, missing values as None (rows are few: plain Python
    loops over them beat pandas masks, whose per-call overhead made this module 16% of
    a 3-vehicle run)."""
    s = frame[name]
    if s.dtype == "string" or s.dtype == object:
        return [None if x is pd.NA or x is None else x for x in s.tolist()]
    if isinstance(s.dtype, pd.api.extensions.ExtensionDtype) and s.hasnans:
        return [None if x is pd.NA else int(x) for x in s.tolist()]
    return s.tolist()


@dataclass(frozen=True)
class Blockage:
    """One real blockage (module docstring): its vehicle and interval, the detection
    latency (NaN if undetected) and whether it counts as missed."""

    vehicle: int
    start: float
    end: float
    latency: float
    missed: bool


def blockages(
    events: pd.DataFrame,
    window: float,
    duration: float,
    detector: pd.DataFrame | None = None,
    threshold: float = 0.0,
) -> tuple[list[Blockage], list[tuple[float, int, object]]]:
    """Each real blockage with its latency and whether it was missed, and the detections.

    The per-fault half of :func:`detection_outcomes` (same arguments, same definitions,
    module docstring): a :class:`Blockage` per injected blocking fault, and the
    ``(t, vehicle, detail)`` of every ``fault_detected`` event.
    """
    rows = list(zip(_col(events, "kind"), _col(events, "t"), _col(events, "vehicle"),
                    _col(events, "detail"), strict=True))  # fmt: skip
    kinds = ("navigation", "stuck")
    inj = [(v, t) for k, t, v, d in rows if k == "fault_injected" and d in kinds]
    clr = [(v, t) for k, t, v, d in rows if k == "fault_cleared" and d in kinds]
    det = [(t, v, d) for k, t, v, d in rows if k == "fault_detected"]
    out: list[Blockage] = []
    for vehicle, start in inj:
        end = min((t for v, t in clr if v == vehicle and t >= start), default=math.inf)
        vehicle, start, end = int(vehicle), float(start), float(end)
        first = min((t for t, v, _ in det if v == vehicle and start <= t <= end + window),
                    default=None)  # fmt: skip
        missed = False
        if _flagged_at(detector, vehicle, start):
            latency = 0.0  # already declared faulty (an earlier, stacked fault)
        elif first is not None:
            latency = float(first) - start
        else:
            latency = math.nan
            if end - start > window and start + window < duration:
                # Judged when the window since the fault is full, the detector's first
                # chance: meanwhile the others may have moved the goal to the vehicle.
                missed = _far_from_goal(detector, vehicle, start + window, threshold)
        out.append(Blockage(vehicle, start, end, latency, missed))
    return out, det


def detection_outcomes(
    events: pd.DataFrame,
    window: float,
    duration: float,
    detector: pd.DataFrame | None = None,
    threshold: float = 0.0,
) -> dict[str, object]:
    """Latencies, false alarms and misses from a run's events (see module docstring).

    ``window`` is the detector's look-back, (N + 1) * period seconds.  ``detector`` (the
    run's detector samples) tells how far from its goal a vehicle was one window after a
    fault began, and whether it was already declared faulty when it began (its last
    sample: a reset by the protocol shows only at the next sample).  Without it (a run
    recorded with ``recording.detector = false``) every undetected long fault counts as
    missed, stacked or not.
    """
    blocks, det = blockages(events, window, duration, detector, threshold)
    latencies = [b.latency for b in blocks]
    missed = sum(b.missed for b in blocks)
    false_alarms = 0
    for t, v, detail in det:
        real = any(b.vehicle == v and b.start <= t and b.end >= t - window for b in blocks)
        trapped = isinstance(detail, str) and "stalled=True" in detail
        if not (real or trapped):
            false_alarms += 1
    finite = [x for x in latencies if not math.isnan(x)]
    return {
        "faults_injected": len(blocks),
        "detection_latencies": latencies,
        "detection_latency_mean": float(np.mean(finite)) if finite else math.nan,
        "detection_latency_max": float(np.max(finite)) if finite else math.nan,
        "detections": len(det),
        "false_alarms": false_alarms,
        "missed_detections": missed,
    }


def _flagged_at(detector: pd.DataFrame | None, vehicle: int, t: float) -> bool:
    """Whether the vehicle's detector had declared it faulty at time t (its last sample)."""
    if detector is None or not len(detector):
        return False
    d = detector[(detector["vehicle"] == vehicle) & (detector["t"] <= t)]
    return bool(len(d) and d["faulty"].iloc[-1])


def _far_from_goal(detector: pd.DataFrame | None, vehicle: int, t: float, threshold: float) -> bool:
    """Whether the vehicle's first detector sample at or after t exceeds the threshold."""
    if detector is None or not len(detector):
        return True
    d = detector[(detector["vehicle"] == vehicle) & (detector["t"] >= t)]
    return bool(len(d) == 0 or d["distance"].iloc[0] > threshold)


def protocol_outcomes(events: pd.DataFrame, messages: pd.DataFrame) -> dict[str, object]:
    """Help-episode figures from the recorded FSM transitions (seed Section IV).

    An episode is opened by a requester's ``SendingRequest`` transition.  It *succeeded*
    if at least one helper entered ``MovingToWaypoint`` for it; otherwise it was
    *declined* if the requester received a Decline, *timed out* if its reply timer
    fired, and otherwise had *no candidate* (every response early-rejected, or none).
    ``max_helpers_per_episode`` above 1 means two vehicles headed for one p*.
    """
    cols = ("kind", "t", "vehicle", "role", "from_state", "to_state", "trigger", "episode")
    tr = [r for r in zip(*(_col(events, c) for c in cols), strict=True) if r[0] == "transition"]
    req = [r for r in tr if r[3] == "requester"]
    episodes: list[int] = []
    for r in req:
        if r[4] == "SendingRequest" and r[7] is not None and int(r[7]) not in episodes:
            episodes.append(int(r[7]))
    helpers: dict[int, set[int]] = {}
    for r in tr:
        if r[5] == "MovingToWaypoint" and r[4] != "MovingToWaypoint" and r[7] is not None:
            helpers.setdefault(int(r[7]), set()).add(int(r[2]))
    succeeded = declined = timed_out = no_candidate = 0
    resolution: list[float] = []
    for e in episodes:
        mine = [r for r in req if r[7] is not None and int(r[7]) == e]
        t0 = min(float(r[1]) for r in mine)
        ends = [float(r[1]) for r in mine if r[5] in ("Waiting", "AcceptingRequests")]
        if ends:
            resolution.append(min(ends) - t0)
        if helpers.get(e):
            succeeded += 1
        elif any(r[6] == "Decline" for r in mine):
            declined += 1
        elif any(r[6] == "timeout:reply" for r in mine):
            timed_out += 1
        else:
            no_candidate += 1
    with_ep = int(messages["episode"].notna().sum()) if len(messages) else 0
    sizes = [len(v) for v in helpers.values()]
    return {
        "episodes_started": len(episodes),
        "episodes_succeeded": succeeded,
        "episodes_declined": declined,
        "episodes_timed_out": timed_out,
        "episodes_no_candidate": no_candidate,
        "helpers_elected": sum(sizes),
        "max_helpers_per_episode": max(sizes, default=0),
        "time_to_resolution_mean": float(np.mean(resolution)) if resolution else math.nan,
        "messages_per_episode": float(with_ep / len(episodes)) if episodes else math.nan,
    }


def monitor_outcomes(monitor) -> dict[str, int]:  # monitor: protocol.invariants.Monitor | None
    """``violations_<property>`` and ``reached_<situation>`` counters of one run."""
    from protocol.invariants import MONITORED

    counters = dict(monitor.counters) if monitor is not None else {}
    out = {f"violations_{p}": int(counters.get(f"violation:{p}", 0)) for p in MONITORED}
    for name in REACHED:
        out["reached_" + name.replace(":", "_")] = int(counters.get(name, 0))
    return out


def run_outcomes(
    world: World,
    events: pd.DataFrame,
    messages: pd.DataFrame,
    detector: pd.DataFrame | None = None,
) -> dict[str, object]:
    """Every derived figure of the `runs` row that is not identity or cost."""
    cfg = world.sc.detector
    out = detection_outcomes(
        events,
        (cfg.window + 1) * cfg.period,
        world.sc.timing.duration,
        detector=detector,
        threshold=cfg.threshold,
    )
    fates = Counter(_col(messages, "fate")) if len(messages) else Counter()
    for fate in FINAL_FATES:
        out[f"messages_{fate}"] = int(fates.get(fate, 0))
    out["messages_in_flight"] = int(fates.get("in_flight", 0))
    # Records count duplicate copies too; "sent" counts what the vehicles sent.
    out["messages_sent"] = int((messages["copy"] == 0).sum()) if len(messages) else 0
    out.update(protocol_outcomes(events, messages))
    return out
