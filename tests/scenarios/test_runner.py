"""scenarios.runner.run_sweep: resume, completion, refusal (docs/architecture.md 3).

A chunk is complete iff its `runs` shard exists, so a sweep stopped anywhere and resumed
(as many times as needed) ends with the tables of one uninterrupted sweep; a finished
sweep resumes as complete without touching a file; a different sweep is never written
into an existing dataset.  Every sweep here runs in this process (``workers=0``).
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
from pathlib import Path

import pandas as pd
import pytest

import scenarios.runner as runner
from scenarios.chunks import run_chunk
from scenarios.cli import main
from scenarios.dataset import TABLES
from scenarios.engines import InlineEngine
from scenarios.runner import SweepFailed, SweepInterrupted, SweepReport, run_sweep
from scenarios.sweep import SweepError

from .helpers import SPEC, read_table, write_spec

# 8 runs in 4 chunks of 2; fleet.margin = 0.061 plants a failure (conftest.py), so runs
# 2, 3, 6 and 7 (chunks 1 and 3) are error rows: a resume must count them too.
MIXED = {**SPEC, "replications": 2, "chunk_size": 2,
         "factors": {"network.loss": [0.0, 0.1], "fleet.margin": [0.05, 0.061]}}  # fmt: skip
OVERRIDE = "fleet.max_speed=0.05"


def _counts(r: SweepReport) -> tuple:
    return (r.planned, r.complete, r.remaining, r.ok, r.error, r.violation, r.errors)


def _files(out: Path) -> dict[str, tuple[bytes, int]]:
    """Every file's bytes and mtime, but the writer's lock (each writer stamps its pid)."""
    return {
        str(p.relative_to(out)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(out.rglob("*"))
        if p.is_file() and p.name != ".desim.lock"
    }


def assert_same_dataset(a: Path, b: Path) -> None:
    """The tables, plan and identity of two sweep datasets agree: all but `wall_s`, and
    the replay commands, which name each dataset's own directory."""
    for name in TABLES:
        x, y = read_table(a, name), read_table(b, name)
        if name == "runs":
            for df, where in ((x, a), (y, b)):
                bad = df[df["status"] == "error"]
                assert not bad.empty
                expected = [f"desim replay {shlex.quote(str(where.resolve()))} {r}"
                            for r in bad["run_id"]]  # fmt: skip
                assert bad["replay"].tolist() == expected
            x, y = (df.drop(columns=["wall_s", "replay"]) for df in (x, y))
        pd.testing.assert_frame_equal(x, y)
    assert (a / "plan.parquet").read_bytes() == (b / "plan.parquet").read_bytes()
    meta_a, meta_b = (json.loads((d / "sweep.json").read_text()) for d in (a, b))
    for key in ("spec", "root_seed", "planned", "chunk_size", "plan_digest", "base_scenario"):
        assert meta_a[key] == meta_b[key], key


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SweepReport]:
    out = tmp_path_factory.mktemp("whole") / "ds"
    report = run_sweep(MIXED, out, workers=0, progress=False)
    assert (report.planned, report.ran, report.ok, report.error) == (8, 8, 4, 4)
    return out, report


# --------------------------------------------------------------------------- resume


def test_a_sweep_resumed_in_pieces_equals_one_uninterrupted_sweep(
    uninterrupted: tuple[Path, SweepReport], tmp_path: Path
) -> None:
    whole, full = uninterrupted
    out = tmp_path / "ds"
    first = run_sweep(MIXED, out, workers=0, limit=3, progress=False)  # chunks 0, 1
    second = run_sweep(MIXED, out, workers=0, limit=1, progress=False)  # chunk 2
    last = run_sweep(MIXED, out, workers=0, resume=True, progress=False)
    assert [first.ran, second.ran, last.ran] == [4, 2, 2]
    assert [first.complete, second.complete] == [4, 6] and first.remaining == 4
    # The counts of a resumed sweep cover the whole dataset, earlier calls' runs included.
    assert _counts(last) == _counts(full)
    assert_same_dataset(out, whole)


def test_a_finished_sweep_resumes_as_complete_and_touches_nothing(
    uninterrupted: tuple[Path, SweepReport], tmp_path: Path
) -> None:
    whole, full = uninterrupted
    out = tmp_path / "ds"
    shutil.copytree(whole, out)
    before = _files(out)
    for resume in (True, False):  # `--resume`, or the same command again
        again = run_sweep(MIXED, out, workers=0, resume=resume, progress=False)
        assert again.ran == 0 and again.remaining == 0
        assert _counts(again) == _counts(full)
    assert _files(out) == before


def test_limit_then_rerun_completes_exactly_the_missing_runs(tmp_path: Path) -> None:
    spec = {**SPEC, "replications": 10, "chunk_size": 5}  # 20 runs, 4 chunks
    out = tmp_path / "ds"
    first = run_sweep(spec, out, workers=0, limit=7, progress=False)
    assert (first.ran, first.complete, first.remaining) == (10, 10, 10)
    # What a crash between two tables of chunk 3 would leave: not run by the next limited
    # call, so it must be removed rather than left for readers to see.
    orphan = out / "events" / "chunk-000003.parquet"
    shutil.copy(out / "events" / "chunk-000000.parquet", orphan)
    assert run_sweep(spec, out, workers=0, limit=1, progress=False).complete == 15
    assert not orphan.exists()
    rows_before = read_table(out, "runs")
    second = run_sweep(spec, out, workers=0, progress=False)  # same command, no --resume
    assert (second.ran, second.complete) == (5, 20)
    runs = read_table(out, "runs")
    assert list(runs["run_id"]) == list(range(20))
    kept = runs[runs["run_id"] < 15].drop(columns="wall_s").reset_index(drop=True)
    pd.testing.assert_frame_equal(kept, rows_before.drop(columns="wall_s"))
    assert run_sweep(spec, out, workers=0, resume=True, progress=False).ran == 0


class _StopsAfterOneChunk(InlineEngine):
    """Yields the first chunk, then fails the way ``exc`` says (a worker killed by the
    OOM killer, Ctrl-C)."""

    def __init__(self, exc: BaseException) -> None:
        super().__init__()
        self.exc = exc

    def run(self, tasks):
        yield run_chunk(tasks[0])
        raise self.exc


def test_an_engine_failure_keeps_finished_chunks_and_resumes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    spec = {**SPEC, "replications": 5, "chunk_size": 3}  # 10 runs, 4 chunks
    out = tmp_path / "ds"
    engine = _StopsAfterOneChunk(BrokenPipeError("worker died"))
    monkeypatch.setattr(runner, "make_engine", lambda *a: engine)
    with pytest.raises(SweepFailed, match=r"worker died.*3 of 10 runs.*--resume"):
        run_sweep(spec, out, progress=False)
    assert [p.name for p in (out / "runs").iterdir()] == ["chunk-000000.parquet"]
    monkeypatch.undo()
    assert run_sweep(spec, out, workers=0, progress=False).ran == 7


def _reference(tmp_path: Path, spec_path: Path) -> Path:
    ref = tmp_path / "reference"
    run_sweep(spec_path, ref, workers=0, progress=False, overrides=[OVERRIDE])
    return ref


def test_the_resume_command_of_a_limited_sweep_completes_it(tmp_path: Path) -> None:
    # A spec path and an --out with spaces and a quote, and a --set override: the
    # printed command must survive the shell.
    where = tmp_path / "it's here"
    where.mkdir()
    spec_path = write_spec(where, MIXED, "my spec.toml")
    out = where / "the data"
    report = run_sweep(spec_path, out, workers=0, limit=1, progress=False, overrides=[OVERRIDE])
    assert report.remaining == 6
    argv = shlex.split(report.resume_command())
    assert argv == ["desim", "sweep", str(spec_path), "--set", OVERRIDE, "--out", str(out)]
    assert main([*argv[1:], "--resume", "--workers", "0", "--no-progress"]) == 1  # error runs
    assert_same_dataset(out, _reference(tmp_path, spec_path))


def test_an_interrupted_sweep_says_how_to_resume_and_that_command_completes_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    spec_path = write_spec(tmp_path, MIXED, "spec file.toml")
    out = tmp_path / "out dir"
    monkeypatch.setattr(runner, "make_engine", lambda *a: _StopsAfterOneChunk(KeyboardInterrupt()))
    with pytest.raises(SweepInterrupted) as info:
        run_sweep(spec_path, out, progress=False, overrides=[OVERRIDE])
    monkeypatch.undo()
    message = str(info.value)
    assert message.startswith("interrupted: 2 of 8 runs complete") and "\n" not in message
    assert [p.name for p in (out / "runs").iterdir()] == ["chunk-000000.parquet"]
    command = re.search(r"resume with: (.*)$", message)
    assert command is not None
    argv = shlex.split(command.group(1))
    assert argv[:2] == ["desim", "sweep"] and argv[-1] == "--resume"
    assert main([*argv[1:], "--workers", "0", "--no-progress"]) == 1  # error runs
    assert_same_dataset(out, _reference(tmp_path, spec_path))


# --------------------------------------------------------------------------- refusals


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"replications": 5}, "spec.replications"),
        ({"chunk_size": 4}, "spec.chunk_size"),
        ({"baseline": True}, "spec.baseline"),
        ({"set": [*MIXED["set"], OVERRIDE]}, "spec.set"),
        ({"factors": {**MIXED["factors"], "network.loss": [0.0, 0.2]}}, "spec.factors"),
        ({"base": "paper-fig1", "set": []}, "spec.base"),
    ],
)
def test_a_different_sweep_on_an_existing_out_is_refused_and_nothing_changes(
    uninterrupted: tuple[Path, SweepReport], tmp_path: Path, change: dict, needle: str
) -> None:
    out = tmp_path / "ds"
    shutil.copytree(uninterrupted[0], out)
    before = _files(out)
    for resume in (True, False):
        with pytest.raises(SweepError) as info:
            run_sweep({**MIXED, **change}, out, workers=0, resume=resume, progress=False)
        message = str(info.value)
        assert "holds a different sweep" in message and needle in message
        assert "\n" not in message
    assert _files(out) == before


def test_an_override_is_part_of_the_sweep(
    uninterrupted: tuple[Path, SweepReport], tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    shutil.copytree(uninterrupted[0], out)
    with pytest.raises(SweepError, match=r"different sweep \(spec\.set"):
        run_sweep(MIXED, out, workers=0, resume=True, progress=False, overrides=[OVERRIDE])


def test_resume_checks_the_spec_matches(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    small = {**SPEC, "replications": 2}
    out = tmp_path / "ds"
    run_sweep(small, out, workers=0, progress=False)
    before = (out / "sweep.json").read_bytes()
    other = write_spec(tmp_path, {**small, "seed": 7})
    assert main(["sweep", str(other), "--out", str(out), "--resume", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "different sweep" in err and "seed" in err and err.count("\n") == 1
    assert (out / "sweep.json").read_bytes() == before
    stranger = tmp_path / "stranger"
    stranger.mkdir()
    (stranger / "notes.txt").write_text("mine")
    spec = write_spec(tmp_path, small)
    assert main(["sweep", str(spec), "--out", str(stranger), "--no-progress"]) == 2
    assert sorted(p.name for p in stranger.iterdir()) == ["notes.txt"]
    assert main(["sweep", str(spec), "--out", str(tmp_path / "new"), "--resume"]) == 2
    assert not (tmp_path / "new").exists()


def test_an_out_that_is_a_file_or_a_bad_limit_is_refused(tmp_path: Path) -> None:
    target = tmp_path / "file"
    target.write_text("mine")
    with pytest.raises(SweepError, match="not a directory"):
        run_sweep(MIXED, target, workers=0, progress=False)
    assert target.read_text() == "mine"
    with pytest.raises(SweepError, match="--limit must be >= 1, got 0"):
        run_sweep(MIXED, tmp_path / "ds", workers=0, limit=0, progress=False)
    assert not (tmp_path / "ds").exists()


# A cheap sweep whose automatic chunks hold many runs (the cost model: 0.1 s of
# simulated time a run), so a limit smaller than a chunk shows whether it is honoured.
CHEAP = {**SPEC, "set": [*SPEC["set"], "timing.duration=0.1"], "replications": 400}


def _cheap_plan() -> tuple[int, int]:
    """(planned runs, automatic chunk size) of :data:`CHEAP`."""
    from scenarios.plan import make_plan
    from scenarios.sweep import load_spec

    plan = make_plan(load_spec(CHEAP)[0])
    return plan.planned, plan.chunk_size


def test_a_limit_on_a_new_sweep_runs_about_that_many_runs_on_every_worker(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert _cheap_plan()[1] >= 20  # else this test shows nothing
    one = run_sweep(CHEAP, tmp_path / "one", workers=0, limit=1, progress=False)
    assert (one.ran, one.complete) == (1, 1)
    sizes: list[int] = []
    real = runner.make_engine

    def engine(workers, scheduler, dask_local, n_tasks):  # what 2 local workers would get
        sizes.append(n_tasks)
        return InlineEngine()

    monkeypatch.setattr(runner, "make_engine", engine)
    ten = run_sweep(CHEAP, tmp_path / "ten", workers=2, limit=10, progress=False)
    assert 10 <= ten.ran <= 12 and sizes == [4]  # chunks of 3: two for each worker
    assert json.loads((tmp_path / "ten" / "sweep.json").read_text())["chunk_size"] == 3
    monkeypatch.setattr(runner, "make_engine", real)


def test_a_sweep_started_with_a_limit_keeps_its_chunk_size_to_the_end(tmp_path: Path) -> None:
    out, small = tmp_path / "ds", {**CHEAP, "replications": 40}  # 80 runs
    run_sweep(small, out, workers=0, limit=5, progress=False)
    rest = run_sweep(small, out, workers=0, progress=False)  # no limit: the same chunks
    assert (rest.complete, rest.remaining, rest.ran) == (80, 0, 74)  # 6 ran first
    assert json.loads((out / "sweep.json").read_text())["chunk_size"] == 3
    again = run_sweep(small, out, workers=0, progress=False, resume=True)
    assert again.ran == 0 and again.complete == 80


def test_a_limit_below_an_existing_chunk_size_says_it_runs_whole_chunks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "ds"
    size = _cheap_plan()[1]
    first = run_sweep(CHEAP, out, workers=0, limit=2 * size, progress=False)  # 2 chunks
    assert first.ran == 2 * size
    capsys.readouterr()
    second = run_sweep(CHEAP, out, workers=0, limit=1, progress=False)
    assert second.ran == size and second.complete == 3 * size
    err = capsys.readouterr().err
    assert f"--limit 1: running {size} runs, whole chunks of {size}" in err
