"""Swarm mode's many-concurrent-failures options (:class:`scenarios.sweep.SwarmSpec`):
``fault_fraction``, ``flap`` and ``helping``, and the built-in plans they must not move."""

from __future__ import annotations

import itertools
import json
from collections import defaultdict

import numpy as np
import pytest

from scenarios.plan import make_plan
from scenarios.swarm import _FAULT_FRACTION_STREAM, _swarm_rng
from scenarios.sweep import SweepError, load_spec

from .helpers import SPEC as TINY_SPEC

#: ``make_plan(load_spec(name)).digest()`` of built-in sweeps, measured before the
#: options existed: options left off must draw nothing and change no plan.
PINNED = {
    "corridor-swarm": "5a212803c8e86615de5c77d226694731dc534dbfa3f634283e5fa4393a53707c",
    # Re-pinned when paper-fig5 dropped re-requests and fig5-swarm set them back
    # (protocol.rerequest_delay=2.0): the base's source table changed, every run's
    # parameters did not.
    "fig5-swarm": "9d568e63fb86d45ae6a2a4470939856a7b3de62aef68574bd650ecf21dcab0ce",
    "stress-small": "eeb77da0cfc4f7a01cb9a7fcf30f56ee523a690d67cef4d27b2a3b5d62e55680",
}

DURATION = 20.0
SPEC = {
    "name": "many-faults",
    "base": "random",
    "set": ["timing.duration=20.0", "help=true"],
    "seed": 3,
    "replications": 300,
    "baseline": False,
    "factors": {"fleet.count": {"dist": "choice", "values": [1, 2, 5, 12, 30]}},
    "swarm": {"features": ["faults"], "p": 1.0},
}


def _plan(**swarm: object):
    spec = {**SPEC, "swarm": {**SPEC["swarm"], **swarm}}
    return make_plan(load_spec(spec)[0])


def _faults(plan) -> list[tuple[int, list[dict]]]:
    """(fleet size, drawn faults) of every run."""
    out = []
    for r in plan.runs:
        p = json.loads(r.params)
        out.append((p["fleet.count"], p["faults"]))
    return out


def _by_vehicle(faults: list[dict]) -> dict[int, list[dict]]:
    per: dict[int, list[dict]] = defaultdict(list)
    for f in faults:
        per[f["vehicle"]].append(f)
    return per


@pytest.mark.parametrize("name", sorted(PINNED))
def test_builtin_sweep_plans_are_unchanged(name: str) -> None:
    spec, where = load_spec(name)
    assert spec.swarm is not None
    assert (spec.swarm.fault_fraction, spec.swarm.flap, spec.swarm.helping) == (None, 0, 0)
    assert make_plan(spec, where).digest() == PINNED[name]


def test_options_off_draw_exactly_as_before() -> None:
    default = _plan()
    explicit = _plan(fault_fraction=None, flap=0.0, helping=0.0)
    assert explicit.digest() == default.digest()
    for _, faults in _faults(default):
        assert 1 <= len(faults) <= 2  # max_faults draws, vehicles may repeat
        assert all(set(f) <= {"vehicle", "kind", "start", "end"} for f in faults)


def test_fault_fraction_fails_distinct_vehicles_in_the_right_count() -> None:
    lo, hi = 0.1, 0.3
    plan = _plan(fault_fraction=[lo, hi])
    seen = set()
    for r, (n, faults) in zip(plan.runs, _faults(plan), strict=True):
        vehicles = [f["vehicle"] for f in faults]
        assert len(set(vehicles)) == len(vehicles)  # distinct
        assert all(0 <= v < n for v in vehicles)
        u = _swarm_rng(SPEC["seed"], r.run_id, *_FAULT_FRACTION_STREAM).uniform(lo, hi)
        assert len(vehicles) == max(1, round(u * n))
        assert max(1, round(lo * n)) <= len(vehicles) <= max(1, round(hi * n))
        seen.add((n, len(vehicles)))
    assert {(1, 1), (2, 1), (5, 1), (30, 3), (30, 9)} <= seen
    everyone = _plan(fault_fraction=[1.0, 1.0])
    for n, faults in _faults(everyone):
        assert sorted(f["vehicle"] for f in faults) == list(range(n))


def test_flapping_windows_alternate_inside_the_run_without_overlap() -> None:
    plan = _plan(fault_fraction=[0.2, 0.5], flap=1.0, permanent=0.3)
    counts, permanent = [], 0
    for _, faults in _faults(plan):
        for windows in _by_vehicle(faults).values():
            counts.append(len(windows))
            assert len({w["kind"] for w in windows}) == 1
            ends = [w.get("end") for w in windows]
            assert all(e is not None for e in ends[:-1])  # only the last may be permanent
            permanent += ends[-1] is None
            for a, b in itertools.pairwise(windows):
                assert a["start"] < a["end"] < b["start"]  # fail, recover, fail
            for w in windows:
                end = w.get("end", w["start"] + 1e-9)
                assert 0 <= w["start"] < end < DURATION
                if "end" in w:
                    assert 0.04 * DURATION <= w["end"] - w["start"] <= 0.12 * DURATION
    assert set(counts) == {2, 3}
    assert 0.2 < permanent / len(counts) < 0.4


def test_flap_probability_and_the_other_draws_stay_put() -> None:
    still = _faults(_plan(fault_fraction=[0.2, 0.5]))
    half = _faults(_plan(fault_fraction=[0.2, 0.5], flap=0.5))
    flapped = total = 0
    for (_, a), (_, b) in zip(still, half, strict=True):
        pa, pb = _by_vehicle(a), _by_vehicle(b)
        assert list(pa) == list(pb)  # same vehicles, same order
        for v, (one,) in pa.items():
            total += 1
            if len(pb[v]) == 1:
                assert pb[v] == [one]  # a fault that does not flap is drawn as before
            else:
                flapped += 1
                assert {w["kind"] for w in pb[v]} == {one["kind"]}
    assert 0.4 < flapped / total < 0.6


def test_helping_marks_the_last_window_waypoint_triggered() -> None:
    plain = _faults(_plan(fault_fraction=[0.2, 0.5], flap=0.5))
    moving = _faults(_plan(fault_fraction=[0.2, 0.5], flap=0.5, helping=1.0))
    for (_, a), (_, b) in zip(plain, moving, strict=True):
        for windows in _by_vehicle(b).values():
            assert [w.get("trigger") for w in windows] == [None] * (len(windows) - 1) + ["waypoint"]
        # Only the trigger was added: every other draw is the same.
        assert [{k: x for k, x in f.items() if k != "trigger"} for f in b] == a
    some = _faults(_plan(fault_fraction=[0.2, 0.5], helping=0.3))
    marked = [f.get("trigger") == "waypoint" for _, faults in some for f in faults]
    assert 0.2 < np.mean(marked) < 0.4


def test_planned_runs_with_every_option_validate_and_run() -> None:
    from desim import simulate
    from desim.rng import run_seed_sequence
    from scenarios.sweep import build_scenario

    spec = {**SPEC, "replications": 4, "factors": {"fleet.count": [6]}}
    spec["swarm"] = {"features": ["faults"], "p": 1.0, "fault_fraction": [0.3, 0.5]}
    spec["swarm"] |= {"flap": 1.0, "helping": 1.0, "fault_kinds": ["navigation", "total"]}
    plan = make_plan(load_spec(spec)[0])
    for r in plan.runs:
        sc = build_scenario(plan.base, r.params, "run")
        assert any(f.trigger == "waypoint" for f in sc.faults)
        assert '"trigger": "waypoint"' in sc.flat()["faults"]
        res = simulate(sc, seed_sequence=run_seed_sequence(3, r.run_id), baseline=False)
        assert res.run["error"] is None
        kinds = set(res.events["kind"])
        assert "fault_injected" in kinds


def test_flap_length_sets_the_windows_and_gaps() -> None:
    plan = _plan(fault_fraction=[0.2, 0.5], flap=1.0, permanent=0.0, flap_length=[0.15, 0.2])
    for _, faults in _faults(plan):
        for windows in _by_vehicle(faults).values():
            assert windows[0]["start"] == 0.0  # 1 - 5 * 0.2: no room before the first
            for a, b in itertools.pairwise(windows):
                assert 0.15 * DURATION <= b["start"] - a["end"] <= 0.2 * DURATION
            for w in windows:
                assert 0.15 * DURATION <= w["end"] - w["start"] <= 0.2 * DURATION
                assert w["end"] < DURATION


def test_always_switches_a_feature_on_without_moving_other_draws() -> None:
    spec = {**SPEC, "swarm": {"features": ["faults", "loss", "outage"], "p": 0.5}}
    sometimes = make_plan(load_spec(spec)[0])
    spec["swarm"] = {**spec["swarm"], "always": ["faults"]}
    always = make_plan(load_spec(spec)[0])
    added = 0
    for a, b in zip(sometimes.runs, always.runs, strict=True):
        pa, pb = json.loads(a.params), json.loads(b.params)
        assert "faults" in pb and "faults" in b.swarm.split(",")
        if "faults" in pa:
            assert pa == pb and a.swarm == b.swarm
        else:
            added += 1
            assert {k: v for k, v in pb.items() if k != "faults"} == pa
    assert 0.3 < added / len(always.runs) < 0.7


def test_fleet_stress_draws_a_fraction_of_a_large_fleet_and_runs() -> None:
    from desim import simulate
    from desim.rng import run_seed_sequence
    from scenarios.sweep import build_scenario, read_spec

    data, _, where = read_spec("fleet-stress")
    spec, _ = load_spec({**data, "replications": 40})  # the sweep's first 40 runs
    assert spec.swarm is not None and spec.swarm.always == ["faults"]
    assert "protocol.variant" not in spec.factors  # left to the base (and overrides)
    plan = make_plan(spec, where)
    sizes, triggered = set(), 0
    for r in plan.runs:
        p = json.loads(r.params)
        n, vehicles = p["fleet.count"], {f["vehicle"] for f in p["faults"]}
        sizes.add(n)
        assert max(1, round(0.1 * n)) <= len(vehicles) <= max(1, round(0.3 * n))
        triggered += sum(f.get("trigger") == "waypoint" for f in p["faults"])
    assert min(sizes) >= 10 and max(sizes) <= 40 and len(sizes) > 10
    assert triggered > 0
    for r in plan.runs[:2]:
        sc = build_scenario(plan.base, r.params, "fleet-stress")
        res = simulate(sc, seed_sequence=run_seed_sequence(spec.seed, r.run_id), baseline=False)
        assert res.run["error"] is None and res.run["faults_injected"] > 0


@pytest.mark.parametrize(
    ("swarm", "needle"),
    [
        ({"fault_fraction": [0.5, 0.2]}, "fault_fraction=(0.5, 0.2)"),
        ({"fault_fraction": [0.0, 0.2]}, "fault_fraction=(0.0, 0.2)"),
        ({"fault_fraction": [0.1, 1.5]}, "fault_fraction=(0.1, 1.5)"),
        ({"flap": 1.5}, "swarm.flap"),
        ({"helping": -0.1}, "swarm.helping"),
        ({"helping": "often"}, "swarm.helping"),
        ({"flap_length": [0.1, 0.3]}, "flap_length=(0.1, 0.3)"),
        ({"flap_length": [0.0, 0.1]}, "flap_length=(0.0, 0.1)"),
        ({"always": ["noise"]}, "'noise', not in features"),
        # no coercion: a string or a bool is not a number, a string not a bool
        ({"keep_base_faults": "yes"}, "swarm.keep_base_faults: Input should be a valid boolean"),
        ({"keep_base_faults": 1}, "swarm.keep_base_faults: Input should be a valid boolean"),
        ({"p": "0.5"}, "swarm.p: Input should be a valid number (got '0.5')"),
        ({"p": True}, "swarm.p: Input should be a valid number (got True)"),
        ({"max_faults": 2.0}, "swarm.max_faults: Input should be a valid integer (got 2.0)"),
        ({"loss": [False, 0.1]}, "swarm.loss.0: Input should be a valid number (got False)"),
    ],
)
def test_bad_options_are_one_line_errors_naming_the_field(swarm: dict, needle: str) -> None:
    with pytest.raises(SweepError) as err:
        load_spec({**SPEC, "swarm": {**SPEC["swarm"], **swarm}})
    text = str(err.value)
    assert "\n" not in text and needle in text, text


def test_swarm_draws_features_from_each_runs_stream() -> None:
    spec = {**TINY_SPEC, "factors": {}, "replications": 200}
    spec["swarm"] = {"p": 0.5, "max_faults": 3}
    plan = make_plan(load_spec(spec)[0])
    on = [set(filter(None, r.swarm.split(","))) for r in plan.runs]
    assert len({frozenset(s) for s in on}) > 20  # many combinations
    share = np.mean([len(s) for s in on]) / 7
    assert 0.4 < share < 0.6
    for run, feats in zip(plan.runs, on, strict=True):
        p = json.loads(run.params)
        assert ("faults" in p) == ("faults" in feats)
        for f in p.get("faults", []):
            assert 0 <= f["vehicle"] < 3 and 0 <= f["start"] <= 1.5
            assert 1 <= len(p["faults"]) <= 3
        if "partition" in feats:
            (part,) = p["network.partitions"]
            assert 0 < len(part["groups"][0]) < 3
    off = make_plan(load_spec({**spec, "swarm": {"p": 0.0}})[0])
    assert all(r.swarm == "" and r.params == "{}" for r in off.runs)
    full = make_plan(load_spec({**spec, "swarm": {"p": 1.0}})[0])
    assert all(len(r.swarm.split(",")) == 7 for r in full.runs)
