"""analysis.best_costs: which vehicles failed, never worse than the protocol, run order."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from analysis.best_costs import run_best_costs, run_problem
from desim import simulate
from scenarios import builtin_names, load


def _row(faults: str, n: int = 3) -> pd.Series:
    return pd.Series(
        {
            "run_id": 7, "n_vehicles": n, "timing.duration": 10.0, "fleet.radius": 0.02,
            "region.vertices": "[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]",
            "density.kind": "uniform", "obstacles": "[]", "faults": faults,
        }
    )  # fmt: skip


def _last_sample(states=("-", "-", "-")) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "run_id": 7, "t": [9.5] * 3, "vehicle": [0, 1, 2], "x": [0.2, 0.5, 0.8],
            "y": [0.5, 0.5, 0.5], "state": list(states),
        }
    )  # fmt: skip


def test_run_problem_reads_which_vehicles_failed() -> None:
    faults = json.dumps(  # as the runs table stores it: JSON text
        [
            {"vehicle": 0, "kind": "stuck", "start": 0.0, "end": None},
            {"vehicle": 1, "kind": "navigation", "start": 1.0, "end": 3.0},
            {"vehicle": 2, "kind": "total", "start": 2.0, "end": None},
        ]
    )
    prob = run_problem(_row(faults), _last_sample())
    assert prob.fixed.tolist() == [0] and prob.free.tolist() == [1] and prob.dead.tolist() == [2]
    events = pd.DataFrame(
        {
            "seq": [0, 1, 2], "t": [0.0, 1.0, 3.0], "vehicle": [1, 1, 2],
            "kind": ["fault_injected", "fault_cleared", "fault_injected"],
            "detail": ["navigation", "navigation", "stuck"],
        }
    )  # fmt: skip
    prob = run_problem(_row(faults), _last_sample(("-", "-", "dead")), events)
    # Events win over the schedule; a `dead` state marks a total failure.
    assert prob.fixed.tolist() == [] and prob.free.tolist() == [0, 1]
    assert prob.dead.tolist() == [2]


def _simulated(name: str):
    sc = load(name)
    r = simulate(sc)
    t = r.tables()
    return t["runs"], t["timeseries"], t["events"]


@pytest.mark.parametrize("name", [n for n in ("paper-fig1", "paper-fig5") if n in builtin_names()])
def test_never_worse_than_the_protocol_on_paper_scenarios(name: str) -> None:
    runs, ts, ev = _simulated(name)
    best = run_best_costs(runs, ts, ev, starts=4)
    assert best["note"].isna().all()
    final = float(runs["final_cost"].iloc[0])
    assert best["best_cost"].iloc[0] <= final * (1 + 1e-9)
    assert best["n_fixed"].iloc[0] >= 1  # the stuck vehicle


def test_run_best_costs_is_order_independent_and_reports_missing_data() -> None:
    row = _row('[{"vehicle": 0, "kind": "stuck", "start": 0.0, "end": null}]')
    runs = pd.DataFrame([row, row.copy().set_axis(row.index)])
    runs.loc[1, "run_id"] = 8
    ts = pd.concat([_last_sample(), _last_sample().assign(run_id=8, x=[0.2, 0.4, 0.9])])
    runs.loc[:, "run_id"] = [7, 8]
    a = run_best_costs(runs, ts, seed=3, starts=3)
    b = run_best_costs(runs.iloc[::-1], ts.iloc[::-1], seed=3, starts=3)
    pd.testing.assert_frame_equal(a, b)
    # Same fixed vehicle, region and fleet: one problem, one answer.
    assert a["best_cost"].iloc[0] == pytest.approx(a["best_cost"].iloc[1], rel=1e-9)
    no_ts = run_best_costs(runs, ts[ts["run_id"] == 7])
    assert no_ts.set_index("run_id").loc[8, "note"] == "no timeseries"
    assert np.isnan(no_ts.set_index("run_id").loc[8, "best_cost"])
