"""scenarios.cli: the ``desim`` command line through its entry point ``main``.

Exit status (scenarios/cli.py): 0 success, 1 a run errored / violated or a check found a
violation, 2 bad input (argparse's usage and one error line for a bad flag, exactly one
line for a bad value, nothing written), 3 an incomplete check, 130 interrupted.
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pandas as pd
import pytest

import desim.engine
from desim import simulate
from protocol.checker import explore
from protocol.diagram import render
from protocol.fsm import VARIANTS
from scenarios import builtin_names, load
from scenarios.cli import VARIANT_NAMES, main
from scenarios.dataset import TABLES
from scenarios.loader import load_dict

from .helpers import SPEC, TINY, write_spec

SUBCOMMANDS = {"run", "scenarios", "sweeps", "sweep", "replay", "shrink", "report",
               "protocol-diagram", "check"}  # fmt: skip
SHORT = ["--set", "timing.duration=2"]


def _exit(argv: list[str]) -> int:
    """``main``'s status, whether it returns it or argparse exits with it."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


def test_the_console_script_is_main() -> None:
    (script,) = metadata.entry_points(group="console_scripts", name="desim")
    assert script.value == "scenarios.cli:main"
    assert script.load() is main


def test_the_cli_offers_exactly_the_protocol_variants():
    # The CLI's variant names are the
    # protocol's, spelt out there for a fast start-up.
    assert VARIANT_NAMES == tuple(VARIANTS)


# --------------------------------------------------------------------------- help


def test_help_lists_the_subcommands_and_each_subcommands_help_works(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert _exit(["--help"]) == 0
    usage = capsys.readouterr().out
    listed = re.search(r"\{([a-z,-]+)\}", usage)
    assert listed is not None and set(listed.group(1).split(",")) == SUBCOMMANDS
    for sub in sorted(SUBCOMMANDS):
        assert _exit([sub, "--help"]) == 0, sub
        out, err = capsys.readouterr()
        assert out.startswith(f"usage: desim {sub}") and "-h, --help" in out, sub
        assert err == ""


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["run", "paper-fig1", "--seed", "-3"], "argument --seed"),
        (["run", "paper-fig1", "--seed", "three"], "argument --seed"),
        (["run", "paper-fig1", "--frobnicate"], "unrecognized arguments: --frobnicate"),
        (["run"], "required: scenario"),
        (["sweep", "smoke", "--workers", "-1"], "argument --workers"),
        (["sweep", "smoke", "--limit", "0"], "argument --limit: expected a positive integer"),
        (["sweep", "smoke", "--dask-local", "0"], "argument --dask-local"),
        (["sweep", "smoke", "--workers", "1", "--dask-local", "1"], "not allowed with"),
        (["replay", "some/dir", "first"], "argument run_id"),
        (["shrink", "some/dir", "0", "--max-runs", "0"], "argument --max-runs"),
        (["check", "--variant", "perfect"], "argument --variant: invalid choice: 'perfect'"),
        (["check", "--faults", "1,-1"], "expected non-negative integers, got '1,-1'"),
        (["check", "--faults", "one"], "argument --faults"),
        (["protocol-diagram", "--format", "svg"], "argument --format: invalid choice"),
        (["teleport"], "invalid choice: 'teleport'"),
        ([], "required: command"),
    ],
)
def test_a_bad_flag_exits_2_with_usage_and_one_error_line(
    capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    assert _exit(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.rstrip("\n").splitlines()
    assert lines[0].startswith("usage: desim")
    errors = [line for line in lines if "error:" in line]
    assert errors == [lines[-1]] and lines[-1].startswith("desim")
    assert needle in lines[-1]


def test_cli_bad_flag_exits_2() -> None:
    # A bad flag, through a real process.
    proc = subprocess.run(
        [sys.executable, "-m", "scenarios.cli", "run", "paper-fig1", "--seed", "-3"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "--seed" in proc.stderr


def test_cli_bad_input_exits_2_and_writes_nothing(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    code = main(["run", "paper-fig1", "--out", str(out), "--set", "timing.motion_step=-1"])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "timing.motion_step" in err
    assert not out.exists()
    code = main(["run", str(tmp_path / "missing.toml"), "--out", str(out)])
    assert code == 2 and not out.exists()


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["run", "no-such-scenario"], "'no-such-scenario': not a built-in name"),
        (["run", "paper-fig1", "--set", "nokey"], "--set 'nokey'"),
        (["run", "paper-fig1", "--set", "fleet.nope=2"], "fleet.nope"),
        (["sweep", "no-such-sweep"], "'no-such-sweep': not a built-in name"),
        (["report", "{tmp}"], "not a dataset (no runs/ directory)"),
        (["check", "--points", "shared"], "points='shared' needs requesters >= 2"),
        (["check", "--faults", "1,1,1"], "faults must be an int >= 0 or one per requester"),
    ],
)
def test_a_bad_value_exits_2_with_exactly_one_line_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    before = sorted(tmp_path.rglob("*"))
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and err.startswith(f"desim {argv[0]}: error: ")
    assert needle in err
    assert sorted(tmp_path.rglob("*")) == before


def test_run_refuses_an_out_that_is_a_file(tmp_path: Path, capsys) -> None:
    target = tmp_path / "taken"
    target.write_text("mine")
    assert main(["run", "paper-fig1", *SHORT, "--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exists and is not a directory" in err
    assert target.read_text() == "mine"


def test_a_malformed_scheduler_address_is_bad_input(tmp_path: Path, capsys) -> None:
    out = tmp_path / "ds"
    assert _exit(["sweep", "smoke", "--scheduler", "bogus", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--scheduler" in err
    assert not out.exists()


# --------------------------------------------------------------------------- run


def test_run_writes_the_tables_of_the_scenario_the_python_api_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "one"
    argv = ["run", "paper-fig1", *SHORT, "--seed", "5", "--out", str(out)]
    assert main(argv) == 0
    stdout = capsys.readouterr().out
    assert stdout.splitlines()[-1] == f"tables written to {out}/"
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    want = ["scenario.json", "run.json", ".desim.lock", "manifest/run-000000.json"]
    assert files == sorted([*want, *(f"{t}/run-000000.parquet" for t in TABLES)])
    # scenario.json is the scenario as loaded, --set and --seed applied.
    scenario = load("paper-fig1", ["timing.duration=2"], seed=5)
    assert load_dict(json.loads((out / "scenario.json").read_text())) == scenario
    runs = pd.read_parquet(out / "runs")
    assert len(runs) == 1 and runs.loc[0, "seed"] == 5
    expected = simulate(scenario)
    assert runs.loc[0, "event_digest"] == expected.run["event_digest"]
    events = pd.read_parquet(out / "events").sort_values("seq").reset_index(drop=True)
    assert len(events) == len(expected.events) == runs.loc[0, "n_events"]
    # The same command again overwrites the shards: still one run, same digest.
    assert main(argv) == 0
    again = pd.read_parquet(out / "runs")
    assert again["event_digest"].tolist() == runs["event_digest"].tolist()


def test_run_writes_under_out_by_default(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["run", "paper-fig1", *SHORT, "--no-baseline"]) == 0
    assert (tmp_path / "out" / "paper-fig1" / "runs" / "run-000000.parquet").is_file()


def test_run_plot_and_animate_write_a_png_and_a_gif(tmp_path: Path, capsys) -> None:
    out = tmp_path / "one"
    assert main(["run", "paper-fig1", *SHORT, "--out", str(out), "--plot", "--animate"]) == 0
    stdout = capsys.readouterr().out
    png, gif = out / "paper-fig1.png", out / "paper-fig1.gif"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert gif.read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    assert f"figure written to {png}" in stdout and f"animation written to {gif}" in stdout


def test_an_interrupted_command_exits_130_and_writes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(desim.engine, "simulate", interrupted)
    out = tmp_path / "one"
    assert main(["run", "paper-fig1", *SHORT, "--out", str(out)]) == 130
    assert capsys.readouterr().err == "desim: interrupted\n"
    assert not out.exists()


# --------------------------------------------------------------------------- the others


def test_scenarios_lists_every_builtin_with_its_fleet_size(capsys) -> None:
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == builtin_names()
    for line in lines:
        name, size, word = line.split()[:3]
        assert word == "vehicles" and int(size) == load(name).fleet.size


@pytest.mark.parametrize("fmt", ["mermaid", "dot"])
@pytest.mark.parametrize("variant", VARIANT_NAMES)
def test_protocol_diagram_prints_the_rendered_table(variant: str, fmt: str, capsys) -> None:
    assert main(["protocol-diagram", "--variant", variant, "--format", fmt]) == 0
    assert capsys.readouterr().out == render(variant, fmt) + "\n"


@pytest.mark.parametrize(
    ("argv", "options"),
    [
        (["--variant", "robust", "--helpers", "1"], {"variant": "robust", "helpers": 1}),
        (["--variant", "paper", "--helpers", "1"], {"variant": "paper", "helpers": 1}),
        (["--variant", "paper", "--max-states", "5"], {"variant": "paper", "max_states": 5}),
    ],
)
def test_check_exits_with_the_reports_status_and_prints_its_json(
    argv: list[str], options: dict, capsys
) -> None:
    report = explore(**options)
    assert main(["check", *argv, "--json"]) == report.exit_code
    summary = json.loads(capsys.readouterr().out)
    assert summary["variant"] == report.variant
    assert (summary["states"], summary["complete"]) == (report.states, report.complete)
    assert [v["property"] for v in summary["violations"]] == [v.property for v in report.violations]


def test_check_regression_writes_a_test_per_violated_property(tmp_path: Path, capsys) -> None:
    reg = tmp_path / "reg"
    argv = ["check", "--variant", "paper", "--helpers", "1", "--regression", str(reg)]
    assert main(argv) == 1
    stdout = capsys.readouterr().out
    found = {v.property for v in explore("paper", helpers=1).violations} - {"deadlock"}
    expected = {reg / f"test_check_paper_{p}.py" for p in found}
    assert expected and set(reg.iterdir()) == expected
    for path in expected:
        assert f"regression test written to {path}" in stdout
        compile(path.read_text(), str(path), "exec")


def test_check_json_stays_json_with_regression(tmp_path: Path, capsys) -> None:
    argv = ["check", "--variant", "paper", "--helpers", "1", "--json"]
    assert main([*argv, "--regression", str(tmp_path / "reg")]) == 1
    summary = json.loads(capsys.readouterr().out)
    assert summary["variant"] == "paper" and summary["exit_status"] == 1
    written = sorted(str(p) for p in (tmp_path / "reg").iterdir())
    assert written and sorted(summary["regression_tests"]) == written


def test_check_regression_records_the_command_it_was_given(tmp_path: Path, capsys) -> None:
    reg = tmp_path / "reg"
    args = ["--variant", "paper", "--helpers", "1", "--regression", str(reg)]
    assert main(["check", *args]) == 1
    capsys.readouterr()
    for path in reg.iterdir():
        assert f"``desim check {shlex.join(args)}``" in path.read_text()


def test_report_writes_the_html_next_to_the_dataset_by_default(tmp_path: Path, capsys) -> None:
    out = tmp_path / "one"
    assert main(["run", "paper-fig1", *SHORT, "--out", str(out), "--no-baseline"]) == 0
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    assert capsys.readouterr().out == f"report written to {out / 'report.html'}\n"
    assert (out / "report.html").read_text().lstrip().lower().startswith("<!doctype html")


def test_a_limited_sweep_prints_the_command_that_completes_it(tmp_path: Path, capsys) -> None:
    spec = write_spec(tmp_path, {**SPEC, "replications": 3, "chunk_size": 2})  # 6 runs
    out = tmp_path / "ds"
    argv = ["sweep", str(spec), "--out", str(out), "--workers", "0", "--no-progress"]
    assert main([*argv, "--limit", "1", "--set", TINY[0]]) == 0
    stdout = capsys.readouterr().out
    assert "sweep tiny: 2 of 6 runs complete" in stdout
    hint = re.search(r"^4 runs remain; resume with: (.*)$", stdout, re.MULTILINE)
    assert hint is not None
    resume = shlex.split(hint.group(1))
    assert resume[:2] == ["desim", "sweep"] and resume[-1] == "--resume"
    assert main([*resume[1:], "--workers", "0", "--no-progress"]) == 0
    stdout = capsys.readouterr().out
    assert "sweep tiny: 6 of 6 runs complete (4 run now" in stdout and "remain" not in stdout
    assert stdout.splitlines()[-1] == f"dataset written to {out}/"


def test_the_replay_hint_of_an_error_run_survives_the_shell(tmp_path: Path, capsys) -> None:
    spec = write_spec(
        tmp_path,
        {"base": "random", "set": TINY, "seed": 3, "replications": 1, "baseline": False,
         "factors": {"fleet.margin": [0.061]}},
    )  # fmt: skip
    out = tmp_path / "my data"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "0", "--no-progress"]) == 1
    hint = re.search(r"\(replay: (.*)\)$", capsys.readouterr().out, re.MULTILINE)
    assert hint is not None
    assert shlex.split(hint.group(1)) == ["desim", "replay", str(out), "0"]
