"""analysis.metrics on hand-made `runs` tables whose answers are worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from analysis.metrics import (
    cost_metrics,
    detection_metrics,
    flatten_latencies,
    network_metrics,
    protocol_metrics,
    run_costs,
    violation_metrics,
)

NAN = math.nan


@pytest.fixture
def runs() -> pd.DataFrame:
    """Four ok runs in two `network.loss` groups and one errored run (ignored)."""
    return pd.DataFrame(
        {
            "run_id": [0, 1, 2, 3, 4],
            "seed": [0, 1, 0, 1, 2],
            "status": ["ok", "ok", "ok", "violation", "error"],
            "network.loss": [0.0, 0.0, 0.1, 0.1, 0.1],
            "n_vehicles": [3, 3, 3, 3, 3],
            # 3 vehicles x 1200 s = 1 vehicle-hour per run
            "timing.duration": [1200.0] * 5,
            "faults_injected": [2, 1, 2, 1, 9],
            "detection_latencies": [
                np.array([1.0, 3.0]),
                np.array([2.0]),
                np.array([NAN, 4.0]),
                np.array([NAN]),
                np.array([100.0] * 9),
            ],
            "missed_detections": [0, 0, 1, 1, 9],
            "false_alarms": [1, 0, 2, 3, 50],
            "initial_cost": [2.0, 2.0, 2.0, 2.0, NAN],
            "final_cost": [0.9, 1.0, 1.2, 1.0, NAN],
            "no_help_final_cost": [1.0, 1.0, 1.0, 1.0, NAN],
            "messages_delivered": [8, 2, 5, 5, 0],
            "messages_dropped_loss": [0, 0, 3, 2, 0],
        }
    )


def test_detection_quantiles_rates_and_intervals(runs: pd.DataFrame) -> None:
    d = detection_metrics(runs, ["network.loss"], rng=np.random.default_rng(1)).set_index(
        "network.loss"
    )
    a, b = d.loc[0.0], d.loc[0.1]
    assert a["runs"] == 2 and b["runs"] == 2  # the errored run is left out
    # loss 0: latencies {1, 3, 2}: median 2, p90 = 2 + 0.8 * (3 - 2) (linear interpolation)
    assert a["latency_median"] == pytest.approx(2.0)
    assert a["latency_p90"] == pytest.approx(2.8)
    assert a["detected"] == 3 and a["never_detected"] == 0 and a["faults"] == 3
    assert 1.0 <= a["latency_median_lo"] <= 2.0 <= a["latency_median_hi"] <= 3.0
    # loss 0.1: one finite latency (4 s), two never detected, two missed
    assert b["latency_median"] == 4.0 and b["latency_median_lo"] == b["latency_median_hi"] == 4.0
    assert b["detected"] == 1 and b["never_detected"] == 2 and b["missed_detections"] == 2
    assert b["detected_fraction"] == pytest.approx(1 / 3)
    # false alarms per vehicle-hour: 1 / 2 and 5 / 2
    assert a["vehicle_hours"] == pytest.approx(2.0)
    assert a["false_alarm_rate"] == pytest.approx(0.5)
    assert b["false_alarm_rate"] == pytest.approx(2.5)
    assert a["false_alarm_rate_lo"] < 0.5 < a["false_alarm_rate_hi"]


def test_exact_interval_edge_cases() -> None:
    """Known closed forms: Poisson upper limit for 0 events is -ln(0.025) per unit
    exposure; Clopper-Pearson lower limit for k = n = 3 is 0.025 ** (1 / 3)."""
    runs = pd.DataFrame(
        {
            "run_id": [0, 1, 2], "n_vehicles": [1, 1, 1], "timing.duration": [3600.0] * 3,
            "false_alarms": [0, 0, 0], "faults_injected": [1, 1, 1],
            "detection_latencies": [[1.0], [1.0], [1.0]], "missed_detections": [0, 0, 0],
        }
    )  # fmt: skip
    d = detection_metrics(runs).iloc[0]
    assert d["false_alarm_rate"] == 0.0 and d["false_alarm_rate_lo"] == 0.0
    assert d["false_alarm_rate_hi"] == pytest.approx(-math.log(0.025) / 3.0, rel=1e-9)
    assert d["detected_fraction"] == 1.0 and d["detected_fraction_hi"] == 1.0
    assert d["detected_fraction_lo"] == pytest.approx(0.025 ** (1 / 3), rel=1e-9)


def test_flatten_latencies_keeps_never_detected() -> None:
    out = flatten_latencies(pd.Series([np.array([1.0, NAN]), [2.0], None, np.array([])]))
    assert out.shape == (3,) and np.isnan(out[1]) and out[2] == 2.0


def test_costs_against_no_help_and_best(runs: pd.DataFrame) -> None:
    best = pd.DataFrame({"run_id": [0, 1, 2, 3], "best_cost": [0.8, 1.0, 1.0, 0.5]})
    per = run_costs(runs, best, ["network.loss"]).set_index("run_id")
    assert 4 not in per.index
    assert per.loc[0, "cost_vs_no_help"] == pytest.approx(-0.1)
    assert per.loc[2, "cost_vs_no_help"] == pytest.approx(0.2)
    assert per.loc[0, "regret"] == pytest.approx(0.125)
    assert per.loc[3, "regret"] == pytest.approx(1.0)
    c = cost_metrics(runs, "network.loss", best=best).set_index("network.loss")
    assert c.loc[0.0, "cost_vs_no_help_mean"] == pytest.approx(-0.05)
    assert c.loc[0.0, "improved_fraction"] == 0.5 and c.loc[0.0, "worsened_fraction"] == 0.0
    assert c.loc[0.1, "worsened_fraction"] == 0.5
    assert c.loc[0.1, "regret_mean"] == pytest.approx(0.6)
    assert c.loc[0.1, "regret_max"] == pytest.approx(1.0)
    assert c.loc[0.0, "final_cost_median"] == pytest.approx(0.95)
    assert "regret_mean" not in cost_metrics(runs).columns  # no best given


def test_protocol_metrics_and_missing_columns(runs: pd.DataFrame) -> None:
    p = protocol_metrics(runs)
    assert p.attrs["missing"] == [
        "episodes_started", "episodes_succeeded", "episodes_declined", "episodes_timed_out",
        "helpers_elected", "time_to_resolution_mean", "messages_per_episode",
    ]  # fmt: skip
    assert p["runs"].tolist() == [4]
    r = runs.assign(
        episodes_started=[2, 0, 1, 1, 5], episodes_succeeded=[1, 0, 1, 0, 5],
        time_to_resolution_mean=[3.0, NAN, 6.0, NAN, 1.0],
    )  # fmt: skip
    p = protocol_metrics(r, ["network.loss"]).set_index("network.loss")
    assert p.loc[0.0, "success_rate"] == 0.5 and p.loc[0.1, "success_rate"] == 0.5
    assert p.loc[0.0, "episodes_per_run"] == 1.0
    # mean time to resolution weighted by started episodes: (3 * 2 + 6 * 1) / 3
    assert protocol_metrics(r).iloc[0]["time_to_resolution_mean"] == pytest.approx(4.0)
    r2 = r.assign(episodes_no_candidate=[1, 0, 0, 1, 9], max_helpers_per_episode=[1, 0, 2, 1, 5])
    p2 = protocol_metrics(r2).iloc[0]
    assert p2["episodes_no_candidate"] == 2 and p2["max_helpers_per_episode"] == 2
    assert "episodes_timed_out" in p.attrs["missing"]


def test_violations_per_property(runs: pd.DataFrame) -> None:
    assert violation_metrics(runs).attrs["missing"] == ["violations_*"]
    r = runs.assign(violations_single_helper=[0, 2, 0, 1, 7], violations_no_deadlock=[0] * 5)
    v = violation_metrics(r, ["network.loss"])
    row = v[(v["network.loss"] == 0.0) & (v["property"] == "single_helper")].iloc[0]
    assert row["violations"] == 2 and row["runs_violating"] == 1 and row["fraction"] == 0.5
    assert v[v["property"] == "no_deadlock"]["violations"].sum() == 0
    assert protocol_metrics(r).iloc[0]["violations"] == 3


def test_network_from_counters_and_from_messages(runs: pd.DataFrame) -> None:
    n = network_metrics(runs, ["network.loss"])
    got = n.set_index(["network.loss", "fate"])["messages"]
    assert got[(0.1, "dropped_loss")] == 5 and got[(0.1, "delivered")] == 10
    frac = n.groupby("network.loss")["fraction"].sum()
    assert np.allclose(frac.to_numpy(), 1.0)
    msgs = pd.DataFrame(
        {
            "run_id": [0, 0, 2, 2, 4],
            "kind": ["Request", "Offer", "Request", "Request", "Request"],
            "fate": ["delivered", "dropped_loss", "delivered", "in_flight", "delivered"],
        }
    )
    m = network_metrics(runs, messages=msgs, by_kind=True)
    req = m[m["kind"] == "Request"].set_index("fate")["messages"]
    assert req["delivered"] == 2 and req["in_flight"] == 1  # run 4 errored: not counted
    assert m[m["kind"] == "Offer"].set_index("fate").loc["dropped_loss", "fraction"] == 1.0


def test_by_must_name_columns(runs: pd.DataFrame) -> None:
    for fn in (detection_metrics, cost_metrics, protocol_metrics, network_metrics):
        with pytest.raises(ValueError, match="by"):
            fn(runs, ["network.los"])
    with pytest.raises(ValueError, match="runs"):
        detection_metrics({"run_id": [0]})  # type: ignore[arg-type]
