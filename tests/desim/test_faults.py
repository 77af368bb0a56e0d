"""The fault schedule as data (seed VI.A, docs/reading.md 3.6): time- and waypoint-triggered
faults (:class:`desim.scenario.FaultConfig`), and the world's waypoint operations."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from desim import simulate
from desim.scenario import FaultConfig
from desim.world import World
from scenarios import ScenarioError, load

#: fig5-corridor: vehicle 0 fails at t = 0 in the middle, asks for help, and one of the
#: two others (1, 2) is elected and heads for p*; here both may fail once they move.
_HELPERS_FAIL = (
    "faults=[{vehicle = 0, kind = 'navigation', start = 0.0},"
    " {vehicle = 1, kind = 'stuck', start = START, end = END, trigger = 'waypoint'},"
    " {vehicle = 2, kind = 'stuck', start = START, end = END, trigger = 'waypoint'}]"
)


def _faults(start: float, end: float) -> str:
    return _HELPERS_FAIL.replace("START", repr(start)).replace("END", repr(end))


def _spy_waypoints(monkeypatch: pytest.MonkeyPatch) -> list[tuple[float, int]]:
    """(time, vehicle) of every World.set_waypoint call."""
    calls: list[tuple[float, int]] = []
    original = World.set_waypoint

    def spy(self, i, point):  # type: ignore[no-untyped-def]
        calls.append((float(self.env.now), int(i)))
        original(self, i, point)

    monkeypatch.setattr(World, "set_waypoint", spy)
    return calls


def _fault_events(events: pd.DataFrame, vehicle: int) -> list[tuple[str, float]]:
    ev = events[events["kind"].isin(["fault_injected", "fault_cleared"])]
    ev = ev[ev["vehicle"] == vehicle]
    return list(zip(ev["kind"], ev["t"].astype(float), strict=True))


@pytest.mark.parametrize("variant", ["paper", "hardened"])
def test_waypoint_fault_begins_when_the_helper_gets_its_waypoint(
    variant: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = _spy_waypoints(monkeypatch)
    sc = load("fig5-corridor", [f"protocol.variant={variant}", _faults(0.0, 5.0)])
    res = simulate(sc, baseline=False)
    helpers = sorted({v for _, v in calls})
    assert helpers, "no helper was elected: the test needs one"
    for v in helpers:
        first = min(t for t, w in calls if w == v)
        faults = _fault_events(res.events, v)
        # Begins at the waypoint, lasts end - start = 5 s, recorded as a time fault is.
        assert faults == [("fault_injected", first), ("fault_cleared", first + 5.0)]
        mine = res.events[res.events["vehicle"] == v]
        assert float(mine[mine["to_state"] == "MovingToWaypoint"]["t"].min()) == first
        assert list(mine[mine["kind"] == "fault_injected"]["detail"]) == ["stuck"]
    # A stuck helper does not reach p*: its own detector declares it failed.
    detected = res.events[res.events["kind"] == "fault_detected"]
    assert set(helpers) & set(detected["vehicle"])


def test_waypoint_fault_armed_later_waits_for_the_next_waypoint_or_begins_at_once(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls = _spy_waypoints(monkeypatch)
    free = simulate(load("fig5-corridor", [_faults(1e6 - 1, 1e6)]), baseline=False)
    assert calls, "no helper was elected in the fault-free-helpers run"
    t0, v = calls[0]
    assert not _fault_events(free.events, v)  # armed after the run: never began
    # Armed while v already heads for its waypoint (half a second after it got it, well
    # inside the 10 s MovingToWaypoint wait): begins at the arming time itself.
    calls.clear()
    armed = t0 + 0.5
    res = simulate(load("fig5-corridor", [_faults(armed, armed + 2.0)]), baseline=False)
    assert calls[0] == (t0, v)  # the same run up to the fault
    assert _fault_events(res.events, v) == [
        ("fault_injected", armed),
        ("fault_cleared", armed + 2.0),
    ]
    # Armed just before the waypoint: begins at the waypoint, not at the arming time.
    calls.clear()
    res = simulate(load("fig5-corridor", [_faults(t0 - 0.5, t0 + 1.0)]), baseline=False)
    assert calls[0] == (t0, v)
    assert _fault_events(res.events, v)[0] == ("fault_injected", t0)
    assert _fault_events(res.events, v)[1] == ("fault_cleared", t0 + 1.5)


def test_waypoint_fault_without_any_waypoint_never_begins_and_changes_nothing() -> None:
    base = ["help=false"]
    plain = simulate(load("fig5-corridor", base), baseline=False)
    armed = simulate(load("fig5-corridor", [*base, _faults(0.0, 5.0)]), baseline=False)
    assert not _fault_events(armed.events, 1) and not _fault_events(armed.events, 2)
    assert armed.run["event_digest"] == plain.run["event_digest"]
    permanent = _faults(0.0, 5.0).replace(", end = 5.0", "")
    armed = simulate(load("fig5-corridor", [*base, permanent]), baseline=False)
    assert armed.run["event_digest"] == plain.run["event_digest"]


def test_permanent_total_waypoint_fault_kills_the_helper_for_good(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls = _spy_waypoints(monkeypatch)
    faults = (
        "faults=[{vehicle = 0, kind = 'navigation', start = 0.0},"
        " {vehicle = 1, kind = 'total', start = 0.0, trigger = 'waypoint'},"
        " {vehicle = 2, kind = 'total', start = 0.0, trigger = 'waypoint'}]"
    )
    res = simulate(load("fig5-corridor", [faults]), baseline=False)
    for v in sorted({v for _, v in calls}):
        first = min(t for t, w in calls if w == v)
        assert _fault_events(res.events, v) == [("fault_injected", first)]
    assert res.run["error"] is None


def test_time_faults_serialize_as_before_and_waypoint_ones_name_their_trigger() -> None:
    timed = FaultConfig(vehicle=0, kind="stuck", start=1.0, end=2.0)
    assert timed.trigger == "time"
    dumped = timed.model_dump(mode="json")
    assert dumped == {"vehicle": 0, "kind": "stuck", "start": 1.0, "end": 2.0}
    sc = load("fig5-corridor", [_faults(0.0, 5.0)])
    flat = sc.flat()["faults"]
    assert json.loads(flat) == [  # JSON text (any Parquet reader parses it)
        {"vehicle": 0, "kind": "navigation", "start": 0.0, "end": None},
        {"vehicle": 1, "kind": "stuck", "start": 0.0, "end": 5.0, "trigger": "waypoint"},
        {"vehicle": 2, "kind": "stuck", "start": 0.0, "end": 5.0, "trigger": "waypoint"},
    ]  # fmt: skip
    # The dump round-trips (sweep.json stores the resolved base this way).
    again = type(sc).model_validate(sc.model_dump(mode="json"))
    assert again == sc and again.faults[1].trigger == "waypoint"
    assert again.faults[1].duration == 5.0 and again.faults[0].duration is None


@pytest.mark.parametrize(
    ("override", "words"),
    [
        ("faults.0.trigger='detector'", ["faults.0.trigger", "'detector'"]),
        ("faults.0.trigger=1", ["faults.0.trigger", "1"]),
        (
            "faults=[{vehicle = 0, kind = 'stuck', start = 2.0, end = 1.0, trigger = 'waypoint'}]",
            ["faults.0", "end=1.0", "start=2.0"],
        ),
    ],
)
def test_bad_triggers_are_one_line_errors_naming_the_field(override: str, words: list[str]) -> None:
    with pytest.raises(ScenarioError) as err:
        load("fig5-corridor", [override])
    text = str(err.value)
    assert "\n" not in text
    for w in words:
        assert w in text, text
