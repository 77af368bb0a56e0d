"""Outcome figures of one run from hand-built event streams (desim.outcomes)."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from desim.outcomes import detection_outcomes, protocol_outcomes
from desim.recording import Recorder
from desim.tables import MESSAGE_COLUMNS

WINDOW = 2.0  # detector look-back (N + 1) * period


def _events(build) -> pd.DataFrame:
    rec = Recorder(run_id=0)
    build(rec)
    return rec.frames()["events"]


def _messages(episodes: list[int | None]) -> pd.DataFrame:
    rows = {c: pd.Series(dtype=t) for c, t in MESSAGE_COLUMNS.items()}
    df = pd.DataFrame(rows)
    if episodes:
        df = pd.DataFrame(
            {
                "run_id": 0,
                "message_id": range(len(episodes)),
                "copy": 0,
                "episode": pd.array(episodes, dtype="Int64"),
                "kind": "Request",
                "src": 0,
                "dst": 1,
                "t_send": 0.0,
                "t_deliver": pd.array([None] * len(episodes), dtype="Float64"),
                "fate": "delivered",
            }
        ).astype(MESSAGE_COLUMNS)
    return df


def test_latency_false_alarm_and_trap_are_told_apart() -> None:
    def build(rec: Recorder) -> None:
        rec.event(1.0, 0, "fault_injected", detail="navigation")
        rec.event(3.5, 0, "fault_detected", detail="p=0.001,distance=0.3,stalled=False")
        rec.event(10.0, 1, "fault_detected", detail="p=0.001,distance=0.3,stalled=False")
        rec.event(12.0, 2, "fault_detected", detail="p=0.001,distance=0.3,stalled=True")
        rec.event(20.0, 0, "fault_cleared", detail="navigation")
        rec.event(21.5, 0, "fault_detected", detail="p=0.001,distance=0.3,stalled=False")
        rec.event(25.0, 0, "fault_detected", detail="p=0.001,distance=0.3,stalled=False")

    out = detection_outcomes(_events(build), WINDOW, 60.0)
    assert out["faults_injected"] == 1
    assert out["detection_latencies"] == [2.5]
    assert out["detections"] == 5
    # t=10 (vehicle 1, never blocked) and t=25 (vehicle 0, > one window after the
    # clear) are false; t=12 is a planner trap; t=21.5 is within the window.
    assert out["false_alarms"] == 2
    assert out["missed_detections"] == 0


def test_a_long_fault_never_detected_is_missed_a_short_or_late_one_is_not() -> None:
    def build(rec: Recorder) -> None:
        rec.event(1.0, 0, "fault_injected", detail="stuck")  # never cleared: missed
        rec.event(5.0, 1, "fault_injected", detail="navigation")
        rec.event(6.0, 1, "fault_cleared", detail="navigation")  # shorter than a window
        rec.event(59.0, 2, "fault_injected", detail="stuck")  # too late to be seen
        rec.event(3.0, 2, "fault_injected", detail="total")  # not a blockage

    out = detection_outcomes(_events(build), WINDOW, 60.0)
    assert out["faults_injected"] == 3
    assert all(math.isnan(x) for x in out["detection_latencies"])
    assert out["missed_detections"] == 1
    assert math.isnan(out["detection_latency_mean"])


def _tr(rec: Recorder, t: float, v: int, role: str, a: str, b: str, trig: str, ep: int) -> None:
    rec.event(t, v, "transition", role=role, from_state=a, to_state=b, trigger=trig, episode=ep)


def test_episode_outcomes_succeeded_declined_timed_out_no_candidate() -> None:
    def build(rec: Recorder) -> None:
        # Episode 1: two helpers head for it (a double assignment), resolved at t=4.
        _tr(rec, 1.0, 0, "requester", "SendingRequest", "WaitingResponse", "auto", 1)
        _tr(rec, 2.0, 1, "helper", "AcceptingOffer", "MovingToWaypoint", "auto", 1)
        _tr(rec, 2.5, 2, "helper", "AcceptingOffer", "MovingToWaypoint", "auto", 1)
        _tr(rec, 3.0, 2, "helper", "MovingToWaypoint", "MovingToWaypoint", "Offer", 1)
        _tr(rec, 4.0, 0, "requester", "WaitingReply", "Waiting", "Accept", 1)
        # Episode 2: declined.  Episode 3: reply timer.  Episode 4: nobody answered.
        _tr(rec, 5.0, 0, "requester", "SendingRequest", "WaitingResponse", "auto", 2)
        _tr(rec, 6.0, 0, "requester", "WaitingReply", "AcceptingRequests", "Decline", 2)
        _tr(rec, 7.0, 0, "requester", "SendingRequest", "WaitingResponse", "auto", 3)
        _tr(rec, 9.0, 0, "requester", "WaitingReply", "Waiting", "timeout:reply", 3)
        _tr(rec, 10.0, 0, "requester", "SendingRequest", "WaitingResponse", "auto", 4)

    out = protocol_outcomes(_events(build), _messages([1, 1, 2, None, 3]))
    assert out["episodes_started"] == 4
    assert (out["episodes_succeeded"], out["episodes_declined"]) == (1, 1)
    assert (out["episodes_timed_out"], out["episodes_no_candidate"]) == (1, 1)
    assert out["helpers_elected"] == 2 and out["max_helpers_per_episode"] == 2
    assert out["time_to_resolution_mean"] == pytest.approx((3.0 + 1.0 + 2.0) / 3)
    assert out["messages_per_episode"] == pytest.approx(4 / 4)


def test_no_episode_gives_zeros_and_nans() -> None:
    out = protocol_outcomes(_events(lambda rec: None), _messages([]))
    assert out["episodes_started"] == 0 and out["helpers_elected"] == 0
    assert math.isnan(out["time_to_resolution_mean"])
    assert math.isnan(out["messages_per_episode"])


def test_a_fault_stacked_on_a_detected_one_is_known_at_once_not_missed() -> None:
    """Seen in the 10,000-run swarm: most "missed" faults were injected on a vehicle its
    detector had already declared faulty, which cannot be detected a second time."""

    def build(rec: Recorder) -> None:
        rec.event(0.0, 0, "fault_injected", detail="navigation")
        rec.event(4.0, 0, "fault_detected", detail="p=0.001,distance=0.3,stalled=False")
        rec.event(10.0, 0, "fault_injected", detail="stuck")  # stacked, never cleared

    def samples(rec: Recorder, faulty_after: float) -> pd.DataFrame:
        for k in range(60):
            t = 0.2 * k
            rec.detector_sample(t, 0, 0.3, 3, 0.5, t >= faulty_after)
        return rec.frames()["detector"]

    events = _events(build)
    flagged = samples(Recorder(run_id=0), faulty_after=4.0)
    out = detection_outcomes(events, WINDOW, 60.0, detector=flagged)
    assert out["detection_latencies"] == [4.0, 0.0]
    assert out["missed_detections"] == 0
    # Had the detector been reset (say by a waypoint) in between, it would be a miss.
    reset = samples(Recorder(run_id=0), faulty_after=99.0)
    out = detection_outcomes(events, WINDOW, 60.0, detector=reset)
    assert out["detection_latencies"][0] == 4.0 and math.isnan(out["detection_latencies"][1])
    assert out["missed_detections"] == 1


def test_a_vehicle_whose_goal_came_to_it_within_the_window_was_not_missed() -> None:
    """Seen in the swarm: stopped 0.12 from its goal, the others' moves brought the
    goal within the threshold (0.05) before the window filled: the detector is silent
    by design, which is no miss; a vehicle still far after one window is one."""

    def build(rec: Recorder) -> None:
        rec.event(1.0, 0, "fault_injected", detail="navigation")

    def samples(final: float) -> pd.DataFrame:
        rec = Recorder(run_id=0)
        for k in range(100):
            t = 0.2 * k
            rec.detector_sample(t, 0, max(final, 0.12 - 0.03 * t), 0, 1e-6, False)
        return rec.frames()["detector"]

    events = _events(build)
    came = detection_outcomes(events, WINDOW, 60.0, detector=samples(0.046), threshold=0.05)
    assert came["missed_detections"] == 0
    far = detection_outcomes(events, WINDOW, 60.0, detector=samples(0.08), threshold=0.05)
    assert far["missed_detections"] == 1
