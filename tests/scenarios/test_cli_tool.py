"""The ``desim`` command line as a finished tool: start-up, version, help, listings, JSON.

What users of scientific command lines expect (README "Using it"): ``--help`` starts in
well under a second (nothing heavy imported to print it), ``desim --version`` and
``python -m desim``, help text for every option, a subcommand's own usage on its errors,
the built-in sweeps listed and any scenario printed resolved, and ``--json`` summaries
that are one JSON object on stdout.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from scenarios.cli import COMMANDS

ROOT = Path(__file__).resolve().parents[2]
#: Modules that cost a tenth of a second or more each to import: `--help` needs none.
HEAVY = ("numpy", "pandas", "scipy", "matplotlib", "simpy", "shapely", "pydantic", "pyarrow",
         "numba", "networkx", "protocol", "desim.engine", "scenarios.loader")  # fmt: skip


def _run(argv: list[str], **env: str) -> subprocess.CompletedProcess[str]:
    """``argv`` in a fresh interpreter importing this checkout (cwd too: ``-m`` and ``-c``
    put it first on sys.path)."""
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", **env}
    return subprocess.run(
        [sys.executable, *argv], capture_output=True, text=True, env=env, cwd=ROOT, check=False
    )


def _python(code: str) -> subprocess.CompletedProcess[str]:
    return _run(["-c", code])


# --------------------------------------------------------------------------- start-up

_IMPORTED_AFTER = """
import runpy, sys
sys.argv = [{prog!r}, *{argv!r}]
try:
    runpy.run_module({module!r}, run_name="__main__", alter_sys=True)
except SystemExit as exc:
    code = exc.code
print("\\n".join(sorted(sys.modules)), file=sys.stderr)
"""


@pytest.mark.parametrize("module", ["scenarios.cli", "desim"])
@pytest.mark.parametrize("argv", [["--help"], ["run", "--help"], ["check", "--help"]])
def test_help_imports_nothing_heavy(module: str, argv: list[str]) -> None:
    # Start-up time is what the import of numpy, pandas, scipy.stats... costs (1.3 s of
    # CPU when the package imported them eagerly); measured by benchmarks/cli_startup.py,
    # checked here by what is imported, which does not depend on the machine's load.
    proc = _python(_IMPORTED_AFTER.format(prog="desim", argv=argv, module=module))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage: desim")
    loaded = set(proc.stderr.split())
    heavy = sorted(m for m in loaded if m.split(".")[0] in HEAVY or m in HEAVY)
    assert heavy == []


def test_the_package_names_still_import_on_first_use() -> None:
    # desim and scenarios load their public names lazily; they are the same objects.
    import desim
    import scenarios
    from desim.engine import RunResult, simulate
    from desim.scenario import Scenario
    from scenarios.loader import ScenarioError, builtin_names, load
    from scenarios.runner import run_sweep

    assert (desim.simulate, desim.RunResult, desim.Scenario) == (simulate, RunResult, Scenario)
    assert (scenarios.load, scenarios.builtin_names, scenarios.ScenarioError) == (
        load,
        builtin_names,
        ScenarioError,
    )
    assert scenarios.run_sweep is run_sweep
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = desim.nope  # type: ignore[attr-defined]
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = scenarios.nope  # type: ignore[attr-defined]


def test_importing_desim_does_not_load_the_command_line() -> None:
    # The layers point one way (protocol <- desim <- analysis, scenarios on top):
    # desim/__main__.py imports scenarios.cli only when run as a program.
    proc = _python("import sys, desim, desim.__main__; print(sorted(sys.modules))")
    assert proc.returncode == 0, proc.stderr
    assert "scenarios" not in proc.stdout


# --------------------------------------------------------------------------- version


def test_version_names_the_release_and_the_code_version(capsys) -> None:
    from importlib import metadata

    from desim.dataset import code_version
    from scenarios.cli import main

    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    release = metadata.version("desim")
    assert capsys.readouterr().out == f"desim {release} (code {code_version()})\n"


@pytest.mark.parametrize("module", ["desim", "scenarios.cli"])
def test_python_m_desim_is_the_desim_command(module: str) -> None:
    version = _run(["-m", module, "--version"])
    assert version.returncode == 0 and version.stdout.startswith("desim ")
    assert "(code " in version.stdout and version.stderr == ""
    bad = _run(["-m", module, "teleport"])
    assert bad.returncode == 2 and "invalid choice: 'teleport'" in bad.stderr
    assert bad.stderr.startswith("usage: desim")


# --------------------------------------------------------------------------- help

#: What help text must not show a user: markup (reST/Markdown quoting, emphasis), issue or
#: ticket numbers, the repository's internal files.
INTERNAL = re.compile(r"`|\*\*|#\d|\bissue\b|\bdocs/|\.py\b|\.md\b|seed \w+\.\w", re.IGNORECASE)


def _commands() -> dict[str, argparse.ArgumentParser]:
    from scenarios.cli import _parser

    top = _parser()
    (sub,) = [a for a in top._actions if isinstance(a, argparse._SubParsersAction)]
    return {"": top, **sub.choices}


def test_every_option_of_every_subcommand_has_help_text() -> None:
    assert tuple(_commands())[1:] == COMMANDS
    missing = []
    for name, parser in _commands().items():
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                continue
            if not action.help or action.help == argparse.SUPPRESS:
                missing.append(f"{name} {action.option_strings or action.dest}")
            elif INTERNAL.search(action.help):
                missing.append(f"{name} {action.option_strings or action.dest}: {action.help}")
    assert missing == []


@pytest.mark.parametrize("command", ["", *COMMANDS])
def test_help_shows_no_markup_nor_internal_references(command: str, capsys) -> None:
    from scenarios.cli import main

    with pytest.raises(SystemExit) as info:
        main([command, "--help"] if command else ["--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: desim {command}".rstrip())
    assert INTERNAL.findall(text) == []
    parser = _commands()[command]
    assert parser.description and INTERNAL.findall(parser.description) == []


@pytest.mark.parametrize(
    ("argv", "usage", "needle"),
    [
        (["run", "paper-fig1", "--frobnicate"], "run", "unrecognized arguments: --frobnicate"),
        (["check", "--frob", "2"], "check", "unrecognized arguments: --frob 2"),
        (["scenarios", "extra"], "scenarios", "unrecognized arguments: extra"),
        (["sweep", "smoke", "--bogus"], "sweep", "unrecognized arguments: --bogus"),
        (["replay", "d", "0", "--plott"], "replay", "unrecognized arguments: --plott"),
        (["protocol-diagram", "--variant"], "protocol-diagram", "argument --variant"),
        (["--frob", "run", "x"], "", "unrecognized arguments: --frob"),
    ],
)
def test_a_bad_flag_prints_its_subcommands_usage(
    argv: list[str], usage: str, needle: str, capsys
) -> None:
    from scenarios.cli import main

    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert out == "" and lines[0].startswith(f"usage: desim {usage} ".replace("  ", " "))
    prog = f"desim {usage}".rstrip()
    assert lines[-1].startswith(f"{prog}: error: ") and needle in lines[-1]
    assert [x for x in lines if "error:" in x] == [lines[-1]]


# --------------------------------------------------------------------------- listings


def test_sweeps_lists_every_builtin_sweep_with_its_runs_and_description(capsys) -> None:
    from scenarios.cli import main
    from scenarios.sweep import builtin_sweep_names, load_spec

    assert main(["sweeps"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == builtin_sweep_names()
    for line in lines:
        name, planned, word, base, *rest = line.split()
        spec, _ = load_spec(name)
        assert (int(planned), word, base) == (spec.planned, "runs", spec.base)
        assert " ".join(rest) == " ".join(spec.description.split())


def _shown(capsys, argv: list[str], tmp_path: Path, name: str) -> Path:
    from scenarios.cli import main

    assert main(argv) == 0
    out, err = capsys.readouterr()
    assert err == "" and out.startswith("# ")
    path = tmp_path / f"{name}.toml"
    path.write_text(out)
    return path


def test_scenarios_show_prints_every_builtin_resolved_and_it_loads_back_equal(
    tmp_path: Path, capsys
) -> None:
    import tomllib

    from scenarios import builtin_names, load

    for name in builtin_names():
        path = _shown(capsys, ["scenarios", "--show", name], tmp_path, name)
        assert load(path) == load(name), name
        table = tomllib.loads(path.read_text())
        # Every field is there (defaults filled in), unless it has no value at all.
        assert {k for k, v in load(name).model_dump().items() if v is not None} == set(table)


def test_scenarios_show_applies_set_and_reads_a_file(tmp_path: Path, capsys) -> None:
    from scenarios import load

    argv = ["scenarios", "--show", "paper-fig5", "--set", "network.loss=0.25"]
    first = _shown(capsys, argv, tmp_path, "first")
    assert load(first) == load("paper-fig5", ["network.loss=0.25"])
    again = _shown(capsys, ["scenarios", "--show", str(first)], tmp_path, "again")
    assert load(again) == load(first)


def test_sweeps_show_prints_every_builtin_resolved_and_it_loads_back_equal(
    tmp_path: Path, capsys
) -> None:
    from scenarios.sweep import builtin_sweep_names, load_spec

    for name in builtin_sweep_names():
        path = _shown(capsys, ["sweeps", "--show", name], tmp_path, name)
        assert load_spec(path)[0] == load_spec(name)[0], name


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["scenarios", "--show", "nope"], "scenario 'nope': not a built-in name"),
        (["scenarios", "--show", "paper-fig5", "--set", "fleet.nope=1"], "fleet.nope"),
        (["scenarios", "--set", "network.loss=0.1"], "--set 'network.loss=0.1': applies to"),
        (["sweeps", "--show", "nope"], "sweep 'nope': not a built-in name"),
    ],
)
def test_a_bad_listing_value_is_one_line(argv: list[str], needle: str, capsys) -> None:
    from scenarios.cli import main

    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and needle in err
    assert err.startswith(f"desim {argv[0]}: error: ")


# --------------------------------------------------------------------------- --json

SHORT = ["--set", "timing.duration=2"]


def _strict(text: str) -> dict:
    """One JSON object and nothing else; NaN or Infinity (not JSON) refused."""

    def refuse(name: str) -> None:
        raise ValueError(f"not JSON: {name}")

    summary = json.loads(text, parse_constant=refuse)
    assert isinstance(summary, dict)
    return summary


def _json_only(capsys) -> dict:
    return _strict(capsys.readouterr().out)


def test_run_json_is_the_runs_row_and_where_it_went(tmp_path: Path, capsys) -> None:
    import pandas as pd

    from scenarios.cli import main

    out = tmp_path / "one"
    argv = ["run", "paper-fig5", *SHORT, "--seed", "3", "--out", str(out), "--plot"]
    assert main([*argv, "--json"]) == 0
    summary = _json_only(capsys)
    assert (summary["scenario"], summary["seed"], summary["out"]) == ("paper-fig5", 3, str(out))
    assert summary["vehicles"] == 3 and summary["duration_s"] == 2.0
    assert summary["figure"] == str(out / "paper-fig5.png") and summary["animation"] is None
    row = pd.read_parquet(out / "runs").iloc[0]
    outcome = summary["outcome"]
    for key in ("final_cost", "initial_cost", "event_digest", "n_events", "faults_injected"):
        assert outcome[key] == row[key], key
    # A fault never detected in 2 s: its latency is NaN in the table, null in JSON.
    assert outcome["detection_latencies"] == [None]
    assert "network.loss" not in outcome  # parameters are in scenario.json
    assert set(summary["goal_distance"]) == {"0", "1", "2"}


def test_run_json_prints_nothing_else_on_stdout_of_a_real_process(tmp_path: Path) -> None:
    out = tmp_path / "one"
    argv = ["run", "paper-fig1", *SHORT, "--out", str(out), "--json", "--plot"]
    proc = _run(["-m", "desim", *argv], MPLBACKEND="Agg")
    assert proc.returncode == 0, proc.stderr
    assert _strict(proc.stdout)["scenario"] == "paper-fig1"


def test_sweep_json_counts_runs_and_lists_errors_with_their_replay(tmp_path: Path, capsys):
    from scenarios.cli import main

    from .conftest import FAILING_MARGIN, PLANTED
    from .helpers import TINY, write_spec

    spec = write_spec(
        tmp_path,
        {"name": "tiny", "base": "random", "set": TINY, "seed": 3, "replications": 1,
         "baseline": False, "chunk_size": 1,
         "factors": {"fleet.margin": [FAILING_MARGIN, 0.05, 0.06]}},
    )  # fmt: skip
    out = tmp_path / "ds"
    argv = ["sweep", str(spec), "--out", str(out), "--workers", "0", "--no-progress", "--json"]
    assert main([*argv, "--limit", "2"]) == 1
    summary = _json_only(capsys)
    assert (summary["planned"], summary["complete"], summary["remaining"]) == (3, 2, 1)
    assert summary["ok"] + summary["error"] + summary["violation"] == 2
    assert summary["exit_status"] == 1 and summary["error"] == 1
    (err,) = summary["errors"]
    assert PLANTED in err["error"] and err["replay"] == f"desim replay {out} {err['run_id']}"
    assert summary["resume"] == f"desim sweep {spec} --out {out} --resume"
    assert main(argv) == 1
    again = _json_only(capsys)
    assert (again["complete"], again["remaining"], again["resume"]) == (3, 0, None)


def test_replay_json_reports_the_digests(tmp_path: Path, capsys) -> None:
    from scenarios.cli import main

    out = tmp_path / "one"
    assert main(["run", "paper-fig1", *SHORT, "--out", str(out), "--no-baseline"]) == 0
    capsys.readouterr()
    assert main(["replay", str(out), "0", "--json"]) == 0
    summary = _json_only(capsys)
    assert summary["reproduced"] is True and summary["exit_status"] == 0
    assert summary["stored_digest"] == summary["replayed_digest"] is not None
    assert summary["divergence"] is None and summary["run_id"] == 0


def test_every_summary_command_has_json() -> None:
    commands = _commands()
    for name in ("run", "sweep", "check", "replay"):
        assert "--json" in commands[name]._option_string_actions, name


# --------------------------------------------------------------------------- run's --out


def _files(out: Path) -> list[str]:
    return sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())


def test_a_run_replaces_the_previous_run_of_its_scenario_whole(tmp_path: Path, capsys):
    import pandas as pd

    from desim.dataset import verify
    from scenarios.cli import main

    out = tmp_path / "one"
    first = ["run", "paper-fig1", *SHORT, "--seed", "1", "--out", str(out), "--plot"]
    assert main([*first, "--animate"]) == 0
    (out / "report.html").write_text("<!doctype html> the first run's report")
    (out / "replay-run-0.png").write_bytes(b"the first run's replay")
    assert main(["run", "paper-fig1", *SHORT, "--seed", "2", "--out", str(out)]) == 0
    capsys.readouterr()
    # Nothing of the first run is left: no figure, animation, report or replay beside the
    # second run's tables, and the directory verifies as one run.
    alone = tmp_path / "alone"
    assert main(["run", "paper-fig1", *SHORT, "--seed", "2", "--out", str(alone)]) == 0
    assert _files(out) == _files(alone)
    assert "paper-fig1.png" not in _files(out) and "report.html" not in _files(out)
    assert pd.read_parquet(out / "runs")["seed"].tolist() == [2]
    assert verify(out) is not None


def test_a_run_cut_short_while_replacing_is_replaced_by_the_next(tmp_path: Path, capsys):
    from desim.dataset import verify
    from scenarios.cli import main

    out = tmp_path / "one"
    argv = ["run", "paper-fig1", *SHORT, "--out", str(out), "--no-baseline"]
    assert main(argv) == 0
    # What a crash between removing the old files and writing the new ones leaves: the
    # old run.json, part of a shard, and a writer's temporary.
    for name in ("scenario.json", "manifest/run-000000.json", "events/run-000000.parquet"):
        (out / name).unlink()
    (out / "events" / ".tmp-run-000000.parquet.12345").write_bytes(b"partial")
    assert main(argv) == 0
    capsys.readouterr()
    assert ".tmp" not in " ".join(_files(out)) and verify(out) is not None


@pytest.mark.parametrize(
    ("plant", "needle"),
    [
        ({"notes.txt": "mine"}, "holds 'notes.txt', which desim run did not write"),
        ({"runs/extra.parquet": "x"}, "holds 'runs/extra.parquet', which desim run did not"),
        ({"paper-fig5.png": "x"}, "holds 'paper-fig5.png', which desim run did not write"),
        ({"figures/a.png": "x"}, "holds 'figures', which desim run did not write"),
        ({"runs/.tmp-mine": "x"}, "holds 'runs/.tmp-mine', which desim run did not write"),
    ],
)
def test_a_run_refuses_to_delete_a_file_it_did_not_write(
    tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch, plant: dict, needle: str
) -> None:
    import desim.engine
    from scenarios.cli import main

    out = tmp_path / "one"
    argv = ["run", "paper-fig1", *SHORT, "--out", str(out), "--no-baseline"]
    assert main(argv) == 0
    for name, text in plant.items():
        (out / name).parent.mkdir(exist_ok=True)
        (out / name).write_text(text)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    capsys.readouterr()

    def not_run(*args, **kwargs):
        raise AssertionError("simulated although --out is refused")

    monkeypatch.setattr(desim.engine, "simulate", not_run)
    assert main(argv) == 2
    out_text, err = capsys.readouterr()
    assert out_text == "" and err.count("\n") == 1 and needle in err and str(out) in err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_a_run_refuses_a_directory_holding_another_scenarios_run(tmp_path: Path, capsys):
    from scenarios.cli import main

    out = tmp_path / "one"
    assert main(["run", "paper-fig1", *SHORT, "--out", str(out), "--no-baseline"]) == 0
    before = _files(out)
    capsys.readouterr()
    assert main(["run", "paper-fig4", *SHORT, "--out", str(out), "--no-baseline"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds a run of 'paper-fig1', not 'paper-fig4'" in err
    assert _files(out) == before


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["replay", "{run}", "5"], ["run_id=0 only, got 5"]),
        (["replay", "{tmp}/nope", "0"], ["nope", "not a dataset"]),
        (["run", "paper-fig1", "--set", "timing.duration=abc"], ["timing.duration", "'abc'"]),
        (["run", "paper-fig1", "--out", "{run}/runs"], ["--out", "runs"]),
        (["sweep", "smoke", "--scheduler", "tcp://h:x", "--out", "{tmp}/s"], ["--scheduler"]),
        (["sweeps", "--show", "{run}/run.json"], ["run.json", "invalid TOML"]),
    ],
)
def test_bad_input_is_one_line_naming_the_flag_and_value_without_markup(
    tmp_path: Path, capsys, argv: list[str], needles: list[str]
) -> None:
    from scenarios.cli import main

    run = tmp_path / "run"
    assert main(["run", "paper-fig1", *SHORT, "--out", str(run), "--no-baseline"]) == 0
    capsys.readouterr()
    before = _files(tmp_path)
    argv = [a.replace("{run}", str(run)).replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and err.startswith(f"desim {argv[0]}: error: ")
    assert all(n in err for n in needles), err
    assert "`" not in err
    assert _files(tmp_path) == before


def test_every_desim_command_the_readme_shows_parses() -> None:
    import shlex

    from scenarios.cli import _parse

    blocks = re.findall(r"```bash\n(.*?)```", (ROOT / "README.md").read_text(), re.DOTALL)
    lines = [ln for b in blocks for ln in b.splitlines() if ln.startswith("desim ")]
    assert len(lines) >= 15
    for line in lines:
        words = shlex.split(line, comments=True)
        words = words[: words.index(">")] if ">" in words else words
        if words[1:] == ["--version"]:
            continue
        args = _parse(words[1:])  # argparse exits 2 on a flag the CLI does not have
        assert args.command == words[1], line
