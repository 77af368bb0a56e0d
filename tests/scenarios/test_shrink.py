"""Shrinking violating runs: ddmin, the planted counterexample, the CLI."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scenarios.cli import main
from scenarios.loader import load_dict
from scenarios.regression import scenario_toml, write_regression_test
from scenarios.shrink import (
    ShrinkError,
    Size,
    _ddmin,
    shrink_scenario,
    violates,
)

PROP = "double_assignment_across_episodes"

# Vehicle 0 stuck alone at (0.4, 0.6), the others clustered upper-left: help pays, and the
# paper variant's re-request after a success sends a second helper to the same p* at
# t ~ 2.56 s for every seed (found by the stress sweep, shrunk by hand to this).
BASE = {
    "name": "planted",
    "seed": 0,
    "help": True,
    "fleet": {"positions": [[0.4, 0.6], [0.08, 0.92], [0.13, 0.92], [0.18, 0.92], [0.23, 0.92]]},
    "timing": {"duration": 6.0},
    "detector": {"window": 10, "threshold": 0.005, "period": 0.2},
    "protocol": {"variant": "paper", "response_timeout": 0.14, "reply_timeout": 0.66,
                 "offer_timeout": 0.2, "confirm_timeout": 2.4, "waypoint_timeout": 4.9,
                 "exit_on_waypoint": True, "rerequest_delay": 0.25},
    "faults": [{"vehicle": 0, "kind": "navigation", "start": 0.0}],
    "recording": {"timeseries": False, "detector": False},
}  # fmt: skip

# Irrelevant elements: every one starts after the violation, so none can cause it.
NOISE_FAULTS = [
    {"vehicle": 2, "kind": "stuck", "start": 4.0, "end": 5.0},
    {"vehicle": 3, "kind": "total", "start": 4.5},
    {"vehicle": 4, "kind": "navigation", "start": 5.0, "end": 5.5},
]
NOISE_NET = {
    "partitions": [
        {"start": 4.2, "end": 5.0, "groups": [[0, 1]]},
        {"start": 5.1, "end": 5.9, "groups": [[2], [3, 4]]},
    ],
    "outages": [{"vehicle": 1, "start": 4.4, "end": 5.2}],
}


def planted():
    data = {**BASE, "faults": BASE["faults"] + NOISE_FAULTS, "network": NOISE_NET}
    return load_dict(data, "planted")


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 12).flatmap(lambda n: st.tuples(st.just(n), st.sets(st.integers(0, n - 1)))))
def test_ddmin_finds_exactly_the_needed_elements(case):
    n, needed = case
    items = list(range(n))
    calls = []

    def test(sub):
        calls.append(sub)
        return needed <= set(sub)

    assert sorted(_ddmin(items, test)) == sorted(needed)


@pytest.fixture(scope="module")
def shrunk():
    return shrink_scenario(planted(), PROP, root_seed=0, max_simulations=120, label="planted")


def test_shrinking_drops_the_irrelevant_elements_and_keeps_the_violation(shrunk):
    before, after = shrunk.before, shrunk.after
    assert before.elements == 7
    assert after.elements < before.elements
    assert after.duration < before.duration
    assert after.vehicles <= before.vehicles
    assert violates(shrunk.shrunk, PROP, shrunk.seed_sequence)
    assert shrunk.violations and all(PROP in line for line in shrunk.violations)
    # No element that starts after the first violation can survive.
    t_first = min(float(line.split()[0].removeprefix("t=")) for line in shrunk.violations)
    assert all(f.start < t_first for f in shrunk.shrunk.faults)
    assert all(p.start < t_first for p in shrunk.shrunk.network.partitions)
    assert all(o.start < t_first for o in shrunk.shrunk.network.outages)


def test_shrunk_scenario_toml_round_trips(shrunk, tmp_path):
    path = tmp_path / "shrunk.toml"
    path.write_text(scenario_toml(shrunk.shrunk))
    from scenarios.loader import load

    assert load(str(path)) == shrunk.shrunk


def _import(path: Path):
    spec = importlib.util.spec_from_file_location(f"regression_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_regression_file_is_collected_and_passes(shrunk, tmp_path):
    path = write_regression_test(shrunk, tmp_path / "regressions")
    assert path.name == f"test_{PROP}_planted_run0.py"
    assert (path.parent / "__init__.py").is_file()
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "--collect-only", "-p", "no:cacheprovider",
         str(path)],
        capture_output=True, text=True, cwd=Path(__file__).resolve().parents[2], timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"test_{PROP}_paper" in proc.stdout and "1 test collected" in proc.stdout
    module = _import(path)
    getattr(module, f"test_{PROP}_paper")()  # passes: the shrunk run still violates


def test_regression_file_fails_when_the_violation_is_gone(shrunk, tmp_path):
    # The generated assertion must be able to fail: flipped, the same file fails.
    text = write_regression_test(shrunk, tmp_path).read_text()
    broken = text.replace('assert _violations("paper") > 0', 'assert _violations("paper") == 0')
    assert broken != text
    bad = tmp_path / "test_broken.py"
    bad.write_text(broken)
    with pytest.raises(AssertionError):
        getattr(_import(bad), f"test_{PROP}_paper")()


def test_shrink_rejects_a_scenario_that_does_not_violate():
    clean = load_dict({**BASE, "help": False}, "clean")
    with pytest.raises(ShrinkError, match="does not violate"):
        shrink_scenario(clean, PROP, root_seed=0)
    with pytest.raises(ShrinkError, match="property must be one of"):
        shrink_scenario(planted(), "no_such_property", root_seed=0)


def test_size_counts_elements():
    s = Size.of(planted())
    assert (s.faults, s.partitions, s.outages, s.vehicles) == (4, 2, 1, 5)
    assert "4 faults" in str(s)


def _run_dir(tmp_path, data, name):
    toml = tmp_path / f"{name}.toml"
    toml.write_text(scenario_toml(load_dict(data, name)))
    out = tmp_path / name
    assert main(["run", str(toml), "--out", str(out), "--no-baseline"]) == 0
    return out


def test_cli_shrinks_a_run_directory(tmp_path, capsys):
    data = {**BASE, "faults": BASE["faults"] + NOISE_FAULTS[:1], "network": NOISE_NET}
    out = _run_dir(tmp_path, data, "violating")
    capsys.readouterr()
    rc = main(
        [
            "shrink",
            str(out),
            "0",
            "--out",
            str(tmp_path / "reg"),
            "--max-runs",
            "60",
            "--property",
            PROP,
        ]
    )  # the first violation in time is an orphan (paper)
    text = capsys.readouterr().out
    assert rc == 0
    assert "before: 2 faults, 2 partitions, 1 outages" in text
    assert "after:" in text and PROP in text
    assert list((tmp_path / "reg").glob(f"test_{PROP}_violating_run0.py"))


def test_cli_bad_input_exits_2(tmp_path, capsys):
    assert main(["shrink", str(tmp_path / "missing"), "0"]) == 2
    assert "not a dataset" in capsys.readouterr().err
    clean = _run_dir(tmp_path, {**BASE, "timing": {"duration": 2.0}, "help": False}, "clean")
    capsys.readouterr()
    assert main(["shrink", str(clean), "0"]) == 2
    assert "no invariant violation" in capsys.readouterr().err
    assert main(["shrink", str(clean), "3"]) == 2
    assert "run_id=0 only" in capsys.readouterr().err
