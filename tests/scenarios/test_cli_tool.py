"""The ``desim`` command line as a finished tool: start-up, version, help, listings, JSON.

What users of scientific command lines expect (README "Using it"): ``--help`` starts in
well under a second (nothing heavy imported to print it), ``desim --version`` and
``python -m desim``, help text for every option, a subcommand's own usage on its errors,
the built-in sweeps listed and any scenario printed resolved, and ``--json`` summaries
that are one JSON object on stdout.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
#: Modules that cost a tenth of a second or more each to import: `--help` needs none.
HEAVY = ("numpy", "pandas", "scipy", "matplotlib", "simpy", "shapely", "pydantic", "pyarrow",
         "numba", "networkx", "protocol", "desim.engine", "scenarios.loader")  # fmt: skip


def _python(code: str, *args: str) -> subprocess.CompletedProcess[str]:
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    return subprocess.run(
        [sys.executable, *args, "-c", code], capture_output=True, text=True, env=env, check=False
    )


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
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    run = [sys.executable, "-m", module]
    version = subprocess.run([*run, "--version"], capture_output=True, text=True, env=env)
    assert version.returncode == 0 and version.stdout.startswith("desim ")
    assert "(code " in version.stdout and version.stderr == ""
    bad = subprocess.run([*run, "teleport"], capture_output=True, text=True, env=env)
    assert bad.returncode == 2 and "invalid choice: 'teleport'" in bad.stderr
    assert bad.stderr.startswith("usage: desim")
