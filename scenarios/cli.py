"""The ``desim`` command line (docs/reading.md 5b).

Exit status: 0 success; 1 a check found violations or a replay diverged; 2 bad input
(a one-line message on stderr naming the field and the value; nothing written); 3 an
exhaustive check stopped by ``--max-states`` before it saw every state (incomplete).

One file: the argument parser and a thin body per subcommand (the work is in the modules
they call).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["main"]

EXIT_OK, EXIT_FOUND, EXIT_BAD_INPUT = 0, 1, 2


class BadInput(Exception):
    """Raised by a command for bad input; printed as one line, exit status 2."""


#: protocol.fsm.VARIANTS by name, spelt out: importing protocol would slow every command
#: down (tests/scenarios/test_cli.py keeps the two equal).
VARIANT_NAMES = ("paper", "hardened", "robust")
#: The subcommands in the order --help lists them (the tests walk each one's options).
COMMANDS = ("run", "scenarios", "sweeps", "sweep", "replay", "shrink", "report", "protocol-diagram",
            "check")  # fmt: skip


def _scenario(args: argparse.Namespace):
    from scenarios.loader import ScenarioError, load

    try:
        return load(args.scenario, args.set or [], seed=args.seed)
    except ScenarioError as exc:
        raise BadInput(str(exc)) from None


def cmd_run(args: argparse.Namespace) -> int:
    import numpy as np

    from desim.dataset import FORMATS, DatasetInUse, writer_lock
    from desim.engine import simulate
    from scenarios.dataset import clean_temporaries, write_json, write_shard

    scenario = _scenario(args)
    _check_name(scenario.name)
    out = Path(args.out) if args.out else Path("out") / scenario.name
    _previous_run(out, scenario.name)  # refuse before simulating
    result = simulate(scenario, baseline=not args.no_baseline)
    figure = animation = None
    try:
        with writer_lock(out, f"desim run {scenario.name}"):
            clean_temporaries(out)  # our own names only; no other writer is alive
            # Again, now that no other writer can change it: an earlier run's files go,
            # all but its run.json, which the new one replaces last, so a directory cut
            # short here is still recognized (and replaced) as this scenario's run.
            for path in _previous_run(out, scenario.name):
                if path.name != "run.json" or path.parent != out:
                    path.unlink()
                    if path.parent != out and not any(path.parent.iterdir()):
                        path.parent.rmdir()  # a table this run may not write
            write_shard(out, "run-000000", result.shard())
            write_json(out / "scenario.json", scenario.model_dump(mode="json"))
            write_json(out / "run.json", {"format": FORMATS["run"], "name": scenario.name})
            # The figures too, while no other writer can replace the tables they show.
            if args.plot:
                from analysis.plots import plot_run

                figure = out / f"{scenario.name}.png"
                plot_run(scenario, result.tables(), figure,
                         title=f"scenario {scenario.name}, seed {scenario.seed}")  # fmt: skip
            if args.animate:
                from analysis.animate import animate_run

                animation = out / f"{scenario.name}.gif"
                animate_run(scenario, result.tables(), animation)
    except DatasetInUse as exc:
        raise BadInput(str(exc)) from None
    run = result.run
    ts = result.timeseries
    goal_distance: dict[int, float] = {}
    if len(ts):
        last = ts[ts["t"] == ts["t"].max()]
        dist = np.hypot(last["goal_x"] - last["x"], last["goal_y"] - last["y"])
        goal_distance = {int(v): float(d) for v, d in zip(last["vehicle"], dist, strict=True)}
    if args.json:
        parameters = scenario.flat()
        _print_json({
            "scenario": scenario.name, "seed": run["seed"], "out": str(out),
            "vehicles": int(result.final_positions.shape[0]),
            "duration_s": scenario.timing.duration,
            "outcome": {k: v for k, v in run.items() if k not in parameters},
            "goal_distance": {str(v): d for v, d in goal_distance.items()},
            "figure": None if figure is None else str(figure),
            "animation": None if animation is None else str(animation),
        })  # fmt: skip
        return EXIT_OK
    print(
        f"scenario {scenario.name}: {result.final_positions.shape[0]} vehicles, "
        f"{scenario.timing.duration:g} s simulated in {run['wall_s']:.2f} s wall"
    )
    print(
        f"cost: initial {run['initial_cost']:.6f}  final {run['final_cost']:.6f}"
        + (
            f"  no-help baseline {run['no_help_final_cost']:.6f}"
            if np.isfinite(run.get("no_help_final_cost", np.nan)) and run["help"]
            else ""
        )
    )
    if goal_distance:
        print(
            "goal distance per vehicle: "
            + "  ".join(f"{v}:{d:.4f}" for v, d in goal_distance.items())
        )
    if run.get("faults_injected"):
        lat = ", ".join(
            "never" if not np.isfinite(x) else f"{x:.2f} s" for x in run["detection_latencies"]
        )
        print(
            f"faults injected {run['faults_injected']}: detection latency {lat}; "
            f"false alarms {run['false_alarms']}"
        )
    if "episodes_started" in run:
        print(
            f"help episodes: started {run['episodes_started']}, "
            f"succeeded {run['episodes_succeeded']}"
        )
    print(f"tables written to {out}/")
    if figure is not None:
        print(f"figure written to {figure}")
    if animation is not None:
        print(f"animation written to {animation}")
    return EXIT_OK


def cmd_scenarios(args: argparse.Namespace) -> int:
    from scenarios import toml
    from scenarios.loader import builtin_names, load

    if args.show is not None:
        scenario = _scenario(argparse.Namespace(scenario=args.show, set=args.set, seed=None))
        print(
            f"# {args.show}: the scenario as desim runs it, every field with its default "
            "filled in\n# (a field marked unset has no value). desim run FILE reads it back.\n"
        )
        print(toml.dumps(scenario.model_dump(mode="json"), unset=True), end="")
        return EXIT_OK
    if args.set:
        raise BadInput(f"--set {args.set[0]!r}: applies to --show NAME only")
    for name in builtin_names():
        sc = load(name)
        print(f"{name:14s} {sc.fleet.size:4d} vehicles  {sc.description}")
    return EXIT_OK


def cmd_sweeps(args: argparse.Namespace) -> int:
    from scenarios import toml
    from scenarios.loader import ScenarioError
    from scenarios.sweep import builtin_sweep_names, load_spec

    if args.show is not None:
        try:
            spec, _ = load_spec(args.show)
        except ScenarioError as exc:
            raise BadInput(str(exc)) from None
        print(
            f"# {args.show}: the sweep spec as desim reads it, every field with its default "
            "filled in\n# (a field marked unset has no value). desim sweep FILE reads it "
            "back.\n"
        )
        print(toml.dumps(spec.model_dump(mode="json"), unset=True), end="")
        return EXIT_OK
    for name in builtin_sweep_names():
        spec, _ = load_spec(name)
        print(f"{name:16s} {spec.planned:6d} runs  {spec.base:14s} {spec.description}")
    return EXIT_OK


def _check_name(name: str) -> None:
    # The name becomes a directory (out/<name>) and file names: a path would escape them.
    if "/" in name or "\\" in name or ".." in name or name.startswith(".") or "\0" in name:
        raise BadInput(f"name={name!r}: may not contain '/', '\\', '..' or start with '.'")


def _previous_run(out: Path, name: str) -> list[Path]:
    """The files of an earlier ``desim run`` of scenario ``name`` in ``out``, which a new
    run replaces whole (none for a missing or empty directory).

    A run's files are its dataset (run.json, scenario.json, one shard per table and its
    manifest), its figure and animation (NAME.png, NAME.gif), and what other commands
    write beside them by default (``desim report``'s report.html, ``desim replay
    --plot``'s replay-run-0.png): left beside new tables they would describe the old
    run. Anything else is refused (BadInput), so nothing desim did not write is deleted:
    a file that is not one of these, a sweep, a run of another scenario.
    """
    import json

    from desim.dataset import LOCK_NAME, MANIFEST_DIR, TABLES
    from scenarios.dataset import is_own_temporary

    label = f"--out {str(out)!r}"
    if out.exists() and not out.is_dir():
        raise BadInput(f"{label}: exists and is not a directory")
    if not out.is_dir():
        return []
    if (out / "sweep.json").exists():
        raise BadInput(f"{label}: holds a sweep; desim run writes one-run datasets")
    entries = sorted(p for p in out.iterdir() if p.name != LOCK_NAME)
    if not entries:
        return []
    if not (out / "run.json").is_file():
        raise BadInput(f"{label}: not empty and not a desim run dataset")
    try:
        stored = json.loads((out / "run.json").read_text())["name"]
    except (OSError, ValueError, KeyError, TypeError):
        raise BadInput(f"{label}: its run.json is unreadable; use another --out") from None
    if stored != name:
        raise BadInput(
            f"{label}: holds a run of {stored!r}, not {name!r}; use another --out or remove it"
        )
    top = {"run.json", "scenario.json", f"{name}.png", f"{name}.gif", "report.html",
           "replay-run-0.png"}  # fmt: skip
    inner = {MANIFEST_DIR: "run-000000.json", **{t: "run-000000.parquet" for t in TABLES}}
    files: list[Path] = []
    for path in entries:
        found = [path]
        if path.is_dir() and path.name in inner:
            found = sorted(path.iterdir())
            ours = [p.name == inner[path.name] or is_own_temporary(out, p) for p in found]
        else:
            ours = [path.is_file() and (path.name in top or is_own_temporary(out, path))]
        for p, own in zip(found, ours, strict=True):
            if not own:
                raise BadInput(
                    f"{label}: holds {str(p.relative_to(out))!r}, which desim run did not "
                    "write; move it or use another --out"
                )
        files += found
    return files


def cmd_sweep(args: argparse.Namespace) -> int:
    from scenarios.loader import ScenarioError
    from scenarios.runner import SweepFailed, SweepInterrupted, run_sweep
    from scenarios.sweep import load_spec

    try:
        spec, _ = load_spec(args.spec)
        out = Path(args.out) if args.out else Path("out") / spec.name
        report = run_sweep(
            args.spec,
            out,
            workers=args.workers,
            scheduler=args.scheduler,
            dask_local=args.dask_local,
            resume=args.resume,
            limit=args.limit,
            progress=not args.no_progress,
            overrides=args.set or None,
        )
    except ScenarioError as exc:
        raise BadInput(str(exc)) from None
    except SweepInterrupted as exc:
        print(f"desim sweep: {exc}", file=sys.stderr)
        return 130
    except SweepFailed as exc:
        print(f"desim sweep: {exc}", file=sys.stderr)
        return EXIT_FOUND
    rate = report.ran / report.wall_s if report.wall_s > 0 else 0.0
    status = EXIT_FOUND if (report.error or report.violation) else EXIT_OK
    if args.json:
        _print_json({
            "sweep": report.name, "out": str(out), "planned": report.planned,
            "complete": report.complete, "ran": report.ran, "remaining": report.remaining,
            "ok": report.ok, "error": report.error, "violation": report.violation,
            "wall_s": round(report.wall_s, 3), "runs_per_s": round(rate, 3),
            "errors": [
                {"run_id": r, "error": e, "replay": _replay_command(out, r)}
                for r, e in report.errors
            ],
            "resume": f"{report.resume_command()} --resume" if report.remaining else None,
            "exit_status": status,
        })  # fmt: skip
        return status
    print(
        f"sweep {report.name}: {report.complete} of {report.planned} runs complete "
        f"({report.ran} run now, {rate:.1f} runs/s): ok {report.ok}, error {report.error}, "
        f"violation {report.violation}"
    )
    for run_id, error in report.errors[:3]:
        again = _replay_command(out, run_id)
        print(f"  run {run_id} error: {error}  (replay: {again})")
    if report.remaining:
        print(f"{report.remaining} runs remain; resume with: {report.resume_command()} --resume")
    print(f"dataset written to {out}/")
    return status


def _replay_command(out: Path, run_id: int) -> str:
    return shlex.join(["desim", "replay", str(out), str(run_id)])


def cmd_replay(args: argparse.Namespace) -> int:
    from scenarios.loader import ScenarioError
    from scenarios.replay import replay

    try:
        report = replay(args.dir, args.run_id, plot=args.plot)
    except ScenarioError as exc:
        raise BadInput(str(exc)) from None
    figure = None
    if args.plot and report.result is not None:
        figure = Path(args.dir) / f"replay-run-{args.run_id}.png"
    status = EXIT_OK if report.ok else EXIT_FOUND
    if args.json:
        _print_json({
            "dir": args.dir, "run_id": report.run_id, "reproduced": report.ok,
            "stored_digest": report.stored_digest, "replayed_digest": report.replayed_digest,
            "n_events": report.n_events, "divergence": report.divergence,
            "error": report.error, "figure": None if figure is None else str(figure),
            "exit_status": status,
        })  # fmt: skip
        return status
    print(report.summary())
    if figure is not None:
        print(f"figure written to {figure}")
    return status


def cmd_shrink(args: argparse.Namespace) -> int:
    from scenarios.loader import ScenarioError
    from scenarios.regression import scenario_toml, write_regression_test
    from scenarios.shrink import shrink

    try:
        result = shrink(args.dir, args.run_id, prop=args.property, max_simulations=args.max_runs)
    except ScenarioError as exc:
        raise BadInput(str(exc)) from None
    print(f"run {args.run_id} violates {result.property} ({result.shrunk.protocol.variant})")
    print(f"before: {result.before}")
    print(f"after:  {result.after}  ({result.simulations} candidate runs)")
    print("violations:\n" + "\n".join(f"  {x}" for x in result.violations))
    print("shrunk scenario (TOML):\n" + scenario_toml(result.shrunk))
    path = write_regression_test(result, args.out)
    print(f"regression test written to {path}")
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    from analysis.report import write_report

    src = Path(args.dir)
    if not (src / "runs").is_dir():
        raise BadInput(f"DIR {str(src)!r}: not a dataset (no runs/ directory)")
    out = Path(args.out) if args.out else src / "report.html"
    # A bar on a terminal only, as `desim check` does: a log file gets no carriage returns.
    path = write_report(src, out, progress=not args.no_progress and sys.stderr.isatty())
    print(f"report written to {path}")
    return EXIT_OK


def cmd_protocol_diagram(args: argparse.Namespace) -> int:
    from protocol.diagram import render

    print(render(args.variant, args.format))
    return EXIT_OK


def _print_json(summary: dict[str, Any]) -> None:
    """A ``--json`` summary: one object on stdout, NaN and infinities as null (strict
    JSON has neither), numpy scalars as plain numbers."""
    import json
    import math

    def plain(x: Any) -> Any:
        if isinstance(x, dict):
            return {str(k): plain(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [plain(v) for v in x]
        if hasattr(x, "item") and callable(x.item):  # a numpy scalar
            x = x.item()
        if isinstance(x, float) and not math.isfinite(x):
            return None
        return x

    print(json.dumps(plain(summary), indent=2, allow_nan=False, default=str))


def _budget(text: str) -> int | tuple[int, ...]:
    """``2`` (every requester) or ``2,1`` (one per requester): non-negative integers."""
    try:
        values = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected an integer or a comma list of integers, got {text!r}"
        ) from None
    if any(v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected non-negative integers, got {text!r}")
    return values[0] if len(values) == 1 else values


def cmd_check(args: argparse.Namespace) -> int:
    import time

    from protocol.checker import explore
    from protocol.config import ProtocolConfig
    from protocol.counterexample import regression_test

    model = {
        "requesters": args.requesters,
        "helpers": args.helpers,
        "faults": args.faults,
        "recoveries": args.recoveries,
        "helper_faults": args.helper_faults,
        "helper_recoveries": args.helper_recoveries,
        "max_episodes": args.episodes,
        "fleet_episodes": args.fleet_episodes,
        "max_polls": args.polls,
        "points": args.points,
        "drift": not args.no_drift,
    }
    config = ProtocolConfig(variant=args.variant, exit_on_waypoint=args.exit_on_waypoint)
    tty = sys.stderr.isatty()
    t0 = time.perf_counter()

    def progress(states: int, transitions: int, seconds: float) -> None:
        if tty:
            rate = states / max(seconds, 1e-9)
            print(f"\r{states:,} states, {transitions:,} transitions, {rate:,.0f} states/s",
                  end="", file=sys.stderr, flush=True)  # fmt: skip

    try:
        report = explore(
            args.variant,
            loss=args.loss,
            duplication=args.duplication,
            max_duplicates=args.max_duplicates,
            max_states=args.max_states,
            config=config,
            symmetry=not args.no_symmetry,
            progress=progress,
            **model,
        )
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    if tty:
        print(f"\r{' ' * 70}\r", end="", file=sys.stderr)
    seconds = round(time.perf_counter() - t0, 3)
    written: list[Path] = []
    if args.regression and report.violations:
        out = Path(args.regression)
        out.mkdir(parents=True, exist_ok=True)
        # The command as this call was given it (main's argv, not sys.argv: called from
        # Python the two differ), so the generated test names what reproduces it.
        command = shlex.join(["desim", "check", *args.command_args])
        replay_model = {k: v for k, v in model.items() if k != "max_polls"}
        replay_model["max_polls"] = report.options["max_polls"]
        for cx in report.violations:
            if cx.property == "deadlock":
                continue
            path = out / f"test_check_{report.variant}_{cx.property}.py"
            text = regression_test(report, cx, command, replay_model)
            tmp = path.with_suffix(".py.tmp")
            tmp.write_text(text)
            tmp.replace(path)
            written.append(path)
    if args.json:
        # One JSON object and nothing else on stdout: the test files are listed inside it.
        _print_json({
            "variant": report.variant, "options": dict(report.options),
            "states": report.states, "transitions": report.transitions,
            "complete": report.complete, "seconds": seconds, "exit_status": report.exit_code,
            "counts": dict(report.counts),
            "violations": [{"property": v.property, "detail": v.detail, "trace": list(v.trace)}
                           for v in report.violations],
            "regression_tests": [str(p) for p in written],
        })  # fmt: skip
    else:
        print(report.summary())
        for path in written:
            print(f"regression test written to {path}")
    return report.exit_code


def version_text() -> str:
    """``desim 0.1.0 (code 0123456789abcdef)``: the installed distribution's version and
    the hash of the sources actually imported (``desim.dataset.code_version``, the one a
    dataset's manifests record), which also tells apart two checkouts of one release."""
    from importlib import metadata

    from desim.dataset import code_version

    try:
        release = metadata.version("desim")
    except metadata.PackageNotFoundError:
        release = "(not installed)"
    return f"desim {release} (code {code_version()})"


class _VersionAction(argparse.Action):
    # argparse's own "version" action wants the text when the parser is built; computing
    # it (a hash of the sources, pyarrow imported) is left until --version is asked for.
    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: object) -> None:
        super().__init__(
            option_strings,
            dest,
            nargs=0,
            default=argparse.SUPPRESS,
            help="print the version and the code version, then exit",
        )

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: object,
        option_string: str | None = None,
    ) -> None:
        print(version_text())
        parser.exit()


_DESCRIPTION = (
    "desim: a discrete-event simulator for fault-tolerant Voronoi coverage control. "
    "Run a scenario, sweep thousands of runs into a Parquet dataset, replay or shrink a "
    "run, report on a dataset, and check the help protocol exhaustively."
)
_EPILOG = (
    "Exit status: 0 success; 1 a run errored or violated a property, a replay diverged "
    "or a dataset is damaged; 2 bad input (one line naming the flag or field and the "
    "value; nothing written); 3 an exhaustive check stopped before it saw every state; "
    "130 interrupted. Run 'desim COMMAND --help' for a command's options."
)


_JSON_HELP = "print the summary as one JSON object on stdout, and nothing else there"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="desim", description=_DESCRIPTION, epilog=_EPILOG)
    p.add_argument("--version", action=_VersionAction)
    sub = p.add_subparsers(dest="command", required=True)

    def command(name: str, summary: str, description: str) -> argparse.ArgumentParser:
        c = sub.add_parser(name, help=summary, description=description)
        # main() reports an unrecognized argument with this subcommand's usage.
        c.set_defaults(subparser=c)
        return c

    r = command(
        "run",
        "simulate one scenario and write its tables",
        "Simulate one scenario (and, with help on, the same run without help for "
        "comparison), print a summary and write a one-run dataset: its Parquet tables, "
        "run.json and scenario.json, and with --plot / --animate a figure and an "
        "animation. A directory holding an earlier run of the same scenario is replaced "
        "whole (tables, figures, report); any other non-empty directory is refused.",
    )
    r.add_argument(
        "scenario", help="a built-in scenario name (see 'desim scenarios') or a TOML file"
    )
    r.add_argument("--out", metavar="DIR", help="output directory (default out/NAME)")
    r.add_argument("--seed", type=_nonneg_int, help="run seed, instead of the scenario's")
    r.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a scenario field, e.g. --set network.loss=0.1 (repeatable)",
    )
    r.add_argument("--plot", action="store_true", help="also write a PNG figure of the run")
    r.add_argument("--animate", action="store_true", help="also write a GIF animation of the run")
    r.add_argument(
        "--no-baseline",
        action="store_true",
        help="skip the comparison run without help (same seed)",
    )
    r.add_argument("--json", action="store_true", help=_JSON_HELP)
    r.set_defaults(fn=cmd_run)

    s = command(
        "scenarios",
        "list the built-in scenarios, or print one resolved",
        "List the built-in scenarios, one a line: name, fleet size, description. With "
        "--show, print one scenario as TOML with every field, defaults filled in: a "
        "starting point for a scenario file of your own.",
    )
    s.add_argument(
        "--show",
        metavar="NAME",
        help="print this scenario (a built-in name or a TOML file) resolved, as TOML",
    )
    s.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="with --show: override a field first, as desim run does (repeatable)",
    )
    s.set_defaults(fn=cmd_scenarios)

    ws = command(
        "sweeps",
        "list the built-in sweeps, or print one resolved",
        "List the built-in sweep specs, one a line: name, planned runs, base scenario, "
        "description. With --show, print one spec as TOML with every field, defaults "
        "filled in.",
    )
    ws.add_argument(
        "--show",
        metavar="NAME",
        help="print this sweep spec (a built-in name or a TOML file) resolved, as TOML",
    )
    ws.set_defaults(fn=cmd_sweeps)

    w = command(
        "sweep",
        "run a Monte Carlo sweep into a Parquet dataset",
        "Run every planned run of a sweep spec into a dataset directory, in chunks that "
        "are each written atomically: a killed sweep resumes where it stopped. Exit 1 "
        "if any run errored or violated a property.",
    )
    w.add_argument("spec", help="a built-in sweep name (see 'desim sweeps') or a sweep TOML file")
    w.add_argument("--out", metavar="DIR", help="dataset directory (default out/NAME)")
    engine = w.add_mutually_exclusive_group()
    engine.add_argument(
        "--workers",
        type=_nonneg_int,
        metavar="N",
        help="local worker processes (default: one per core; 0: run in this process)",
    )
    engine.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run on a Dask cluster: its scheduler's address, e.g. tcp://host:8786",
    )
    engine.add_argument(
        "--dask-local",
        type=_pos_int,
        metavar="N",
        help="run on a Dask cluster of N worker processes started on this machine",
    )
    w.add_argument(
        "--resume", action="store_true", help="complete an existing dataset of the same sweep"
    )
    w.add_argument(
        "--limit",
        type=_pos_int,
        metavar="K",
        help="run only the next chunks covering at least K runs, then stop",
    )
    w.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    w.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a field of every run, after the spec's own overrides (repeatable; "
        "a resume needs the same ones)",
    )
    w.add_argument("--json", action="store_true", help=_JSON_HELP)
    w.set_defaults(fn=cmd_sweep)

    rp = command(
        "replay",
        "re-run one stored run and check its event digest",
        "Re-run one run of a dataset from its stored scenario and seed, and compare its "
        "event digest and costs with the stored ones. Exit 1 if they differ.",
    )
    rp.add_argument("dir", help="a dataset directory (a sweep or a 'desim run' output)")
    rp.add_argument("run_id", type=_nonneg_int, help="the run's id (the run_id column)")
    rp.add_argument("--plot", action="store_true", help="also write a PNG figure of the replay")
    rp.add_argument("--json", action="store_true", help=_JSON_HELP)
    rp.set_defaults(fn=cmd_replay)

    sh = command(
        "shrink",
        "shrink a violating run and write a regression test",
        "Shrink a run that violates a protocol property to a smaller scenario that "
        "still violates it (fewer vehicles, faults and features, a shorter run), print "
        "it as TOML and write it as a pytest regression test.",
    )
    sh.add_argument("dir", help="a dataset directory (a sweep or a 'desim run' output)")
    sh.add_argument("run_id", type=_nonneg_int, help="the violating run's id (the run_id column)")
    sh.add_argument("--property", help="the violated property to keep (default: the run's first)")
    sh.add_argument(
        "--out",
        metavar="DIR",
        default="tests/regressions",
        help="directory of the test file (default tests/regressions)",
    )
    sh.add_argument(
        "--max-runs",
        type=_pos_int,
        default=400,
        metavar="N",
        help="most candidate scenarios to simulate (default 400)",
    )
    sh.set_defaults(fn=cmd_shrink)

    rep = command(
        "report",
        "write a self-contained HTML report of a dataset",
        "Write one self-contained HTML file (figures inlined) summarizing a dataset.",
    )
    rep.add_argument("dir", help="a dataset directory (a sweep or a 'desim run' output)")
    rep.add_argument("--out", metavar="FILE", help="HTML file to write (default DIR/report.html)")
    rep.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    rep.set_defaults(fn=cmd_report)

    d = command(
        "protocol-diagram",
        "print the help protocol's state machines, drawn from their tables",
        "Print the help protocol's state machines (requester and helper) as a diagram, "
        "generated from the same transition table the simulator runs.",
    )
    d.add_argument(
        "--variant",
        choices=VARIANT_NAMES,
        default="paper",
        help="protocol variant to draw (default paper)",
    )
    d.add_argument(
        "--format",
        choices=["mermaid", "dot"],
        default="mermaid",
        help="diagram language: mermaid (renders on GitHub) or dot (Graphviz); default mermaid",
    )
    d.set_defaults(fn=cmd_protocol_diagram)

    c = command(
        "check",
        "exhaustively explore the help protocol's interleavings",
        "Explore every interleaving of the help protocol's state machines: any delivery "
        "order, timers firing at any time, both outcomes of each cost comparison. Exit "
        "0 nothing violated, 1 a property violated, 3 stopped by --max-states before "
        "every state was seen (incomplete), 2 bad input.",
    )
    c.add_argument(
        "--variant",
        choices=VARIANT_NAMES,
        default="paper",
        help="protocol variant (default paper)",
    )
    c.add_argument(
        "--requesters",
        type=_pos_int,
        default=1,
        metavar="R",
        help="vehicles that may fail and ask for help, ids 0..R-1 (default 1)",
    )
    c.add_argument(
        "--helpers", type=_pos_int, default=2, metavar="H", help="healthy vehicles (default 2)"
    )
    c.add_argument(
        "--faults",
        type=_budget,
        default=1,
        metavar="N[,N...]",
        help="failures each requester may detect, or one number per requester (default 1)",
    )
    c.add_argument(
        "--recoveries",
        type=_budget,
        default=0,
        metavar="N[,N...]",
        help="recoveries each requester may detect, or one number per requester (default 0)",
    )
    c.add_argument(
        "--helper-faults",
        type=_nonneg_int,
        default=0,
        metavar="N",
        help="failures each helper may detect, in any state (default 0)",
    )
    c.add_argument(
        "--helper-recoveries",
        type=_nonneg_int,
        default=0,
        metavar="N",
        help="recoveries each helper may detect (default 0)",
    )
    c.add_argument(
        "--episodes",
        type=_budget,
        default=None,
        metavar="N[,N...]",
        help="help episodes each vehicle may open, re-requests included, or one number per "
        "requester (default 2 with one requester, 1 with more)",
    )
    c.add_argument(
        "--fleet-episodes",
        type=_pos_int,
        default=None,
        metavar="N",
        help="episodes all vehicles together may open (default: no bound)",
    )
    c.add_argument(
        "--polls",
        type=_nonneg_int,
        default=None,
        metavar="N",
        help="Confirms a held requester of the robust variant may re-send "
        "(default 1 with --loss, else 0)",
    )
    c.add_argument(
        "--points",
        choices=["driver", "distinct", "shared"],
        default="driver",
        help="the point each request names: driver, as the simulator does (default); "
        "distinct, each vehicle its own; shared, one point for requesters 0 and 1",
    )
    c.add_argument("--loss", action="store_true", help="the network may drop any message")
    c.add_argument(
        "--duplication",
        action="store_true",
        help="the network may duplicate messages (at most --max-duplicates in all)",
    )
    c.add_argument(
        "--max-duplicates",
        type=_nonneg_int,
        default=1,
        metavar="N",
        help="duplicates in all with --duplication (default 1)",
    )
    c.add_argument(
        "--no-drift",
        action="store_true",
        help="a helper's cost never changes between its Response and the Offer",
    )
    c.add_argument(
        "--exit-on-waypoint",
        action="store_true",
        help="helpers leave MovingToWaypoint once near their waypoint (the seed's proposal, "
        "VI.A.2) instead of after the fixed waiting period its simulations used",
    )
    c.add_argument(
        "--no-symmetry",
        action="store_true",
        help="store every state, not one per set of states that differ only by "
        "interchangeable vehicles (slower; the same verdict)",
    )
    c.add_argument(
        "--max-states",
        type=_pos_int,
        default=20_000_000,
        metavar="N",
        help="stop after N states; the result is then incomplete, exit 3 (default 20000000)",
    )
    c.add_argument(
        "--regression",
        metavar="DIR",
        help="write each violation's shortest trace as a replaying pytest file in DIR",
    )
    c.add_argument("--json", action="store_true", help=_JSON_HELP)
    c.set_defaults(fn=cmd_check)
    return p


def _nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return v


def _pos_int(text: str) -> int:
    v = _nonneg_int(text)
    if v == 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = _parser()
    args, extra = parser.parse_known_args(argv)
    if extra:
        # argparse hands what a subcommand does not know back to the top-level parser,
        # whose usage says nothing of the subcommand's options: the subcommand reports
        # it, unless it came before the subcommand's name (then it is a top-level flag).
        first = next((i for i, a in enumerate(argv) if not a.startswith("-")), len(argv))
        owner = args.subparser if argv.index(extra[0]) > first else parser
        owner.error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    given = list(sys.argv[1:] if argv is None else argv)
    args = _parse(given)
    # What followed the subcommand's name (the command a generated test names).
    args.command_args = given[given.index(args.command) + 1 :]
    try:
        return int(args.fn(args))
    except BadInput as exc:
        print(f"desim {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as exc:
        # Imported here: `desim --help` must not pay for the engine's imports.
        from desim.dataset import DatasetError, WriteFailed

        # A dataset failing its manifests (not to be trusted), or a write the file system
        # refused (disk full, read-only, file too large, permission): one line, exit 1.
        if isinstance(exc, DatasetError | WriteFailed):
            print(f"desim {args.command}: error: {exc}", file=sys.stderr)
            return EXIT_FOUND
        raise
    except KeyboardInterrupt:
        print("desim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
