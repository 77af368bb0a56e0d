"""Scenario loading and validation: one-line errors naming field and value (exit 2 of
the CLI on them: tests/scenarios/test_cli.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from scenarios.loader import ScenarioError, apply_overrides, builtin_names, load, parse_value

BASE = """
name = "t"
[fleet]
positions = [[0.2, 0.2], [0.8, 0.3]]
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_builtins_load_and_include_the_paper_figures() -> None:
    names = builtin_names()
    for required in ("paper-fig1", "paper-fig4", "random"):
        assert required in names
    for name in names:
        sc = load(name)
        assert sc.name == name
        assert sc.fleet.size >= 1


@pytest.mark.parametrize(
    ("extra", "field", "value"),
    [
        ("[timing]\nsensing_period = -0.1\n", "timing.sensing_period", "-0.1"),
        ("[fleet2]\nx = 1\n", "fleet2", ""),
        ("[timing]\nduration = 'long'\n", "timing.duration", "'long'"),
        ("[network]\nloss = 1.5\n", "network.loss", "1.5"),
        ("[[faults]]\nvehicle = 7\nkind = 'navigation'\nstart = 1.0\n", "vehicle=7", ""),
        ("[[faults]]\nvehicle = 0\nkind = 'melted'\nstart = 1.0\n", "faults.0.kind", "melted"),
        ("[[obstacles]]\ncenter = [0.2, 0.2]\nradius = 0.05\n", "obstacles[0]", ""),
    ],
)
def test_bad_fields_give_one_line_naming_field_and_value(
    tmp_path: Path, extra: str, field: str, value: str
) -> None:
    path = _write(tmp_path, BASE + extra)
    with pytest.raises(ScenarioError) as info:
        load(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert field in msg
    assert value in msg


def test_vehicle_outside_region(tmp_path: Path) -> None:
    path = _write(tmp_path, 'name = "t"\n[fleet]\npositions = [[0.2, 0.2], [1.3, 0.3]]\n')
    with pytest.raises(ScenarioError, match=r"fleet.positions.*1"):
        load(path)


def test_overrides_change_fields_and_list_items() -> None:
    sc = load(
        "paper-fig4", ["timing.duration=5", "faults.1.end=19.5", "fleet.model='single_integrator'"]
    )
    assert sc.timing.duration == 5
    assert sc.faults[1].end == 19.5
    assert sc.fleet.model == "single_integrator"
    assert parse_value("[1, 2]") == [1, 2]
    assert parse_value("hello") == "hello"


@pytest.mark.parametrize("bad", ["nokey", "faults.9.start=1", "timing.duration=-1", "fleet.nope=2"])
def test_bad_overrides_are_scenario_errors(bad: str) -> None:
    with pytest.raises(ScenarioError):
        load("paper-fig1", [bad])


def test_apply_overrides_creates_tables() -> None:
    d: dict = {"a": {"x": 0}}
    assert apply_overrides(d, ["a.b.c=1"], "x") == {"a": {"x": 0, "b": {"c": 1}}}
    assert d == {"a": {"x": 0}}  # the input is not changed (only the path is copied)


@pytest.mark.parametrize(
    ("overrides", "words"),
    [
        # before: each validated, then failed or ran unbounded inside desim.simulate
        (["network.outages=[{vehicle = 7, start = 0.0, end = 1.0}]"],
         ["network.outages[0].vehicle=7 is not a vehicle of a fleet of 3"]),
        (["navigation.d=1e300"], ["navigation.d=1e+300 is outside"]),
        (["timing.duration=1e9"], ["timing.duration=1000000000.0", "MAX_EVENTS"]),
        (["help='yes'"], ["help", "'yes'"]),
        (["obstacles=[{center = [0.9, 0.9], radius = 0.2}]"], ["obstacles[0]", "outside"]),
        (["seed=9223372036854775808"], ["seed", "MAX_SEED"]),
    ],
)  # fmt: skip
def test_a_scenario_that_cannot_run_is_one_line_naming_the_source(
    overrides: list[str], words: list[str]
) -> None:
    with pytest.raises(ScenarioError) as info:
        load("paper-fig1", overrides)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("paper-fig1: "), msg
    for w in words:
        assert w in msg, msg
