"""desim.recording: the recorder's tables and the event digest that replay relies on."""

from __future__ import annotations

import math

import numpy as np

from desim.recording import Recorder, event_digest, event_lines
from desim.tables import EVENT_COLUMNS


def _recorder() -> Recorder:
    rec = Recorder(run_id=7, record_timeseries=False)
    rec.event(0.5, 1, "fault_injected", detail="stuck")
    rec.event(1.25, 0, "transition", role="helper", from_state="A", to_state="B",
              trigger="Request", episode=3)  # fmt: skip
    rec.detector_sample(1.0, 1, 0.3, 4, None, True)
    rec.sample([(7, 1.0, 0, 0.1, 0.2)])  # timeseries off: dropped
    return rec


def test_the_recorder_numbers_events_and_honours_its_switches():
    frames = _recorder().frames()
    ev = frames["events"]
    assert list(ev.columns) == list(EVENT_COLUMNS)
    assert ev["seq"].tolist() == [0, 1] and (ev["run_id"] == 7).all()
    assert ev["episode"].isna().tolist() == [True, False]
    assert len(frames["timeseries"]) == 0
    det = frames["detector"]
    assert len(det) == 1 and math.isnan(det["p_value"].iloc[0]) and bool(det["faulty"].iloc[0])


def test_the_digest_is_exact_and_covers_every_field_and_the_final_positions():
    ev = _recorder().frames()["events"]
    pos = np.array([[0.1, 0.2], [0.3, 0.4]])
    d = event_digest(ev, pos)
    assert d == event_digest(ev.copy(), pos.copy()) and len(d) == 64
    lines = event_lines(ev)
    assert lines[0].startswith("0|" + (0.5).hex() + "|1|fault_injected|")
    t = ev.copy()
    t.loc[1, "t"] = 1.25 + 1e-15  # one ulp-scale change in one time
    assert event_digest(t, pos) != d
    t = ev.copy()
    t.loc[1, "trigger"] = "Offer"
    assert event_digest(t, pos) != d
    assert event_digest(ev, pos + np.array([[0.0, 1e-16], [0.0, 0.0]])) != d
    assert event_digest(ev.iloc[:1], pos) != d  # a dropped event
