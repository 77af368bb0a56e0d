"""Datasets that can be trusted (desim.dataset, scenarios.runner): one writer at a time,
manifests that catch every damaged shard, repairs by resume, refused foreign code, no
orphan workers, and one-line resource errors that leave a resumable directory."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest

import scenarios.dataset as writer
import scenarios.runner as runner
from analysis import load
from desim.dataset import MANIFEST_DIR, DatasetError, verify
from scenarios.chunks import ChunkOutput
from scenarios.cli import main
from scenarios.engines import InlineEngine
from scenarios.runner import SweepFailed, run_sweep
from scenarios.sweep import SweepError

from .helpers import TINY

SPEC = {
    "name": "integrity",
    "base": "random",
    "set": TINY,
    "seed": 3,
    "replications": 3,
    "chunk_size": 2,
    "baseline": False,
    "recording": {"interval": 1.0},
    "factors": {"network.loss": [0.0, 0.2]},
}  # 6 runs in 3 chunks


def _runs(out: Path) -> pd.DataFrame:
    return load(out).runs.drop(columns=["wall_s"])


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("pristine") / "ds"
    report = run_sweep(SPEC, out, workers=0, progress=False)
    assert report.complete == 6 and len(verify(out).shards) == 3
    return out


@pytest.fixture
def copy(pristine: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "ds"
    shutil.copytree(pristine, dst)
    (dst / ".desim.lock").unlink(missing_ok=True)
    return dst


# ------------------------------------------------------------------------ one writer


def test_a_second_writer_is_refused_while_the_first_is_between_two_renames(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "ds"
    paused, go = threading.Event(), threading.Event()
    real = os.replace

    def replace(src, dst):  # the first writer stops after the events shard of chunk 1
        real(src, dst)
        if Path(dst).parent.name == "events" and Path(dst).stem == "chunk-000001":
            paused.set()
            assert go.wait(30)

    monkeypatch.setattr(writer.os, "replace", replace)
    first: list[object] = []
    thread = threading.Thread(
        target=lambda: first.append(run_sweep(SPEC, out, workers=0, progress=False))
    )
    thread.start()
    assert paused.wait(60)
    before = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    with pytest.raises(SweepError, match=rf"{out}: in use by pid {os.getpid()}"):
        run_sweep(SPEC, out, workers=0, progress=False, resume=True)
    with pytest.raises(SweepError, match="in use by pid"):
        run_sweep(SPEC, out, workers=0, progress=False)  # the plain command too
    after = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    assert after == before  # the refused writer touched nothing
    go.set()
    thread.join(60)
    assert first and first[0].complete == 6  # type: ignore[attr-defined]
    assert len(verify(out).shards) == 3 and len(_runs(out)) == 6


def test_desim_run_refuses_a_held_directory_and_a_sweep_directory(
    pristine: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from desim.dataset import writer_lock

    argv = ["run", "random", "--set", TINY[0], "--set", TINY[1], "--no-baseline"]
    held = tmp_path / "held"
    with writer_lock(held, "someone else"):
        assert main([*argv, "--out", str(held)]) == 2
    assert "in use by pid" in capsys.readouterr().err
    assert main([*argv, "--out", str(pristine)]) == 2
    assert "holds a sweep" in capsys.readouterr().err
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / ".tmp-notes.txt").write_text("my notes")
    assert main([*argv, "--out", str(mine)]) == 2  # not empty, not a run dataset
    assert (mine / ".tmp-notes.txt").read_text() == "my notes"


def test_the_lock_of_a_killed_writer_is_taken_over(tmp_path: Path, pristine: Path) -> None:
    out = tmp_path / "ds"
    code = (
        "import sys, time; from desim.dataset import writer_lock\n"
        f"with writer_lock({str(out)!r}, 'desim sweep doomed'):\n"
        "    print('held', flush=True); time.sleep(60)"
    )
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with pytest.raises(SweepError, match=rf"in use by pid {holder.pid} \(desim sweep doomed\)"):
            run_sweep(SPEC, out, workers=0, progress=False)
    finally:
        holder.kill()
        holder.wait(10)
    assert f"pid {holder.pid}" in (out / ".desim.lock").read_text()  # the stale lock stays
    report = run_sweep(SPEC, out, workers=0, progress=False)  # taken over: no refusal
    assert report.complete == 6
    pd.testing.assert_frame_equal(_runs(out), _runs(pristine))


@pytest.mark.parametrize("name", ["../../escape", "a/b", ".hidden", "x\\y"])
def test_a_name_with_a_path_in_it_is_refused_and_nothing_is_written(
    name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SweepError, match="name="):
        run_sweep({**SPEC, "name": name}, tmp_path / "ds", workers=0, progress=False)
    assert main(["run", "random", "--set", f"name={name}", "--set", TINY[1]]) == 2
    assert sorted(p.name for p in tmp_path.rglob("*")) == []


# ---------------------------------------------------------------- damaged datasets


def _delete(d: Path) -> Path:
    p = d / "events" / "chunk-000001.parquet"
    p.unlink()
    return p


def _truncate(d: Path) -> Path:
    p = d / "runs" / "chunk-000002.parquet"
    p.write_bytes(p.read_bytes()[:-100])
    return p


def _copy_over(d: Path) -> Path:
    p = d / "runs" / "chunk-000001.parquet"
    shutil.copy(d / "runs" / "chunk-000000.parquet", p)
    return p


def _alter(d: Path) -> Path:
    p = d / "runs" / "chunk-000000.parquet"
    df = pq.read_table(p).to_pandas()
    df.loc[0, "final_cost"] *= 1.01
    df.to_parquet(p, index=False)
    return p


def _extra(d: Path) -> Path:
    p = d / "events" / "chunk-000000 (copy).parquet"
    shutil.copy(d / "events" / "chunk-000000.parquet", p)
    return p


@pytest.mark.parametrize("damage", [_delete, _truncate, _copy_over, _alter, _extra])
def test_each_damage_is_named_by_load_report_and_replay(
    damage, copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = damage(copy)
    with pytest.raises(DatasetError, match=str(path).replace("(", r"\(").replace(")", r"\)")):
        load(copy)
    assert main(["report", str(copy), "--out", str(copy.parent / "r.html")]) == 1
    err = capsys.readouterr().err
    assert str(path) in err and len(err.strip().splitlines()) == 1
    assert not (copy.parent / "r.html").exists()
    chunk = int(path.stem.split("-")[1].split()[0])
    if damage is not _extra:
        assert main(["replay", str(copy), str(2 * chunk)]) == 1
        assert str(path) in capsys.readouterr().err


@pytest.mark.parametrize("damage", [_delete, _truncate, _copy_over, _alter])
def test_resume_reruns_exactly_the_damaged_chunk(
    damage, copy: Path, pristine: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = damage(copy)
    report = run_sweep(SPEC, copy, workers=0, progress=False, resume=True)
    assert report.ran == 2 and report.complete == 6  # one chunk of two runs
    assert "repairing" in capsys.readouterr().err
    pd.testing.assert_frame_equal(_runs(copy), _runs(pristine))
    if path.parent.name != "runs":  # (a runs shard holds wall_s, which differs)
        assert path.read_bytes() == (pristine / path.relative_to(copy)).read_bytes()


def test_resume_refuses_a_file_that_is_not_its_own(copy: Path) -> None:
    path = _extra(copy)
    with pytest.raises(SweepError, match="not a shard of this sweep"):
        run_sweep(SPEC, copy, workers=0, progress=False, resume=True)
    assert path.exists()  # not ours to delete


def test_a_deleted_plan_is_named_and_restored(copy: Path, pristine: Path) -> None:
    (copy / "plan.parquet").unlink()
    with pytest.raises(DatasetError, match=r"plan\.parquet: missing"):
        load(copy)
    report = run_sweep(SPEC, copy, workers=0, progress=False, resume=True)
    assert report.ran == 0
    assert (copy / "plan.parquet").read_bytes() == (pristine / "plan.parquet").read_bytes()


def test_a_dataset_of_another_format_version_is_refused(copy: Path) -> None:
    meta = json.loads((copy / "sweep.json").read_text())
    meta["format"] = "desim-sweep/1"
    (copy / "sweep.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="format 'desim-sweep/1'"):
        load(copy)


def test_nested_parameters_are_json_text(tmp_path: Path) -> None:
    faults = [[{"vehicle": 0, "kind": "stuck", "start": 0.5}], []]
    spec = {**SPEC, "replications": 1, "factors": {"faults": faults}}
    out = tmp_path / "ds"
    run_sweep(spec, out, workers=0, progress=False)
    stored = pq.read_table(out / "runs").to_pandas().sort_values("run_id")["faults"]
    assert [json.loads(x) for x in stored] == [
        [{"end": None, "kind": "stuck", "start": 0.5, "vehicle": 0}] if f else [] for f in faults
    ]


# ----------------------------------------------------------------------- foreign code


def test_a_worker_running_other_code_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    class Foreign(InlineEngine):
        def run(self, tasks):
            for out in super().run(tasks):
                yield ChunkOutput(**{**out.__dict__, "code": "0" * 16})

    monkeypatch.setattr(runner, "make_engine", lambda *a, **k: Foreign())
    out = tmp_path / "ds"
    with pytest.raises(SweepFailed, match="a worker ran code 0000000000000000"):
        run_sweep(SPEC, out, workers=1, progress=False)
    assert not (out / MANIFEST_DIR).exists() or not any((out / MANIFEST_DIR).iterdir())
    assert not (out / "runs").exists() or not any((out / "runs").iterdir())


# ---------------------------------------------------------------------------- orphans


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _running(pid: int) -> bool:
    try:
        return "zombie" not in Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        kids = _children(todo.pop())
        out += kids
        todo += kids
    return out


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to find the workers")
@pytest.mark.parametrize(
    "engine",
    ["workers=2", pytest.param("dask_local=2", marks=pytest.mark.slow)],
    ids=["processes", "dask-local"],
)
def test_workers_exit_when_the_driver_is_killed(engine: str, tmp_path: Path) -> None:
    spec = {**SPEC, "replications": 2000, "chunk_size": 50, "set": [TINY[0], "timing.duration=20"]}
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec))
    code = (
        "import json, sys; from scenarios.runner import run_sweep; "
        f"run_sweep(json.load(open({str(path)!r})), {str(tmp_path / 'ds')!r}, {engine}, "
        "progress=False)"
    )
    driver = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.monotonic() + 120
        workers: list[int] = []
        # The workers exist once a chunk has been written (both busy by then).
        while time.monotonic() < deadline and not list((tmp_path / "ds" / "manifest").glob("*")):
            time.sleep(0.2)
        workers = _descendants(driver.pid)
        assert len(workers) >= 2 and driver.poll() is None, "the workers never started"
        driver.kill()
        driver.wait(10)
        deadline = time.monotonic() + 10
        alive = workers
        while alive and time.monotonic() < deadline:
            time.sleep(0.2)
            alive = [w for w in alive if _running(w)]
        assert not alive, f"workers {alive} outlived their driver"
    finally:
        driver.kill()


# --------------------------------------------------------------------- resource errors


@pytest.mark.parametrize(
    ("code", "at"), [(errno.ENOSPC, 4), (errno.EROFS, 0), (errno.EFBIG, 2), (errno.EACCES, 7)]
)
def test_a_refused_write_is_one_line_and_the_directory_resumes(
    code: int, at: int, tmp_path: Path, pristine: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "ds"
    real = os.replace
    calls = [0]

    def replace(src, dst):
        calls[0] += 1
        if calls[0] > at:
            raise OSError(code, os.strerror(code))
        real(src, dst)

    monkeypatch.setattr(writer.os, "replace", replace)
    with pytest.raises(SweepFailed) as err:
        run_sweep(SPEC, out, workers=0, progress=False)
    text = str(err.value)
    assert "\n" not in text and os.strerror(code) in text and str(out) in text
    monkeypatch.undo()
    leftovers = [p for p in out.rglob(".tmp-*")]
    assert leftovers == []
    run_sweep(SPEC, out, workers=0, progress=False, resume=True)
    pd.testing.assert_frame_equal(_runs(out), _runs(pristine))


def test_duckdb_and_polars_read_every_table_and_the_nested_parameters(tmp_path: Path) -> None:
    duckdb = pytest.importorskip("duckdb")
    pl = pytest.importorskip("polars")
    faults = [[{"vehicle": 0, "kind": "stuck", "start": 0.5}], []]
    spec = {**SPEC, "replications": 1, "factors": {"faults": faults}}
    out = tmp_path / "ds"
    run_sweep(spec, out, workers=0, progress=False)
    ds = load(out)
    for table in ("runs", "events", "timeseries", "detector", "messages"):
        glob = str(out / table / "*.parquet")
        n_duck = duckdb.sql(f"select count(*) from read_parquet('{glob}', union_by_name=true)")
        n_polars = pl.scan_parquet(glob).select(pl.len()).collect().item()
        assert n_duck.fetchall()[0][0] == n_polars == len(ds.table(table)), table
    rows = duckdb.sql(
        f"select run_id, json_extract_string(faults, '$[0].kind') as kind "
        f"from '{out / 'runs' / '*.parquet'}' order by run_id"
    ).fetchall()
    assert rows == [(0, "stuck"), (1, None)]
    decoded = (
        pl.read_parquet(str(out / "runs" / "*.parquet"))
        .sort("run_id")
        .select(
            pl.col("faults").str.json_decode(
                pl.List(pl.Struct({"vehicle": pl.Int64, "kind": pl.String}))
            )
        )
    )
    assert decoded["faults"].list.len().to_list() == [1, 0]


@pytest.mark.parametrize(
    "left",
    [
        [".desim.lock"],
        [".desim.lock", ".tmp-plan.parquet.4242"],
        [".desim.lock", "plan.parquet"],
        [".desim.lock", "plan.parquet!"],
    ],
    ids=["lock", "temporary", "plan", "garbage-plan"],
)
def test_a_sweep_killed_before_its_first_write_resumes(
    left: list[str], tmp_path: Path, pristine: Path
) -> None:
    # What a SIGKILL between taking the lock and writing sweep.json leaves behind.
    out = tmp_path / "ds"
    out.mkdir()
    for name in left:  # "!": a file cut short
        src = pristine / name if (pristine / name).is_file() else None
        (out / name.rstrip("!")).write_bytes(src.read_bytes() if src else b"partial")
    report = run_sweep(SPEC, out, workers=0, progress=False, resume=True)
    assert report.complete == 6 and not list(out.glob(".tmp-*"))
    pd.testing.assert_frame_equal(_runs(out), _runs(pristine))
