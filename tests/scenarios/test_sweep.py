"""Sweeps end to end: engines agree, crash safety (SIGKILL, Ctrl-C), bad specs.
Every sweep uses a tiny scenario (3 random vehicles, 3 s) to stay fast.  Plans:
tests/scenarios/test_plan.py.

Resume and refusal of a different sweep: tests/scenarios/test_runner.py; error rows:
tests/scenarios/test_chunks.py; engines one by one: tests/scenarios/test_engines.py."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from desim import simulate
from desim.rng import run_seed_sequence
from scenarios.cli import main
from scenarios.dataset import TABLES
from scenarios.runner import run_sweep
from scenarios.sweep import SweepError, build_scenario, load_spec

from .helpers import SPEC, leftovers, read_table, write_spec


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("local") / "ds"
    report = run_sweep(SPEC, out, workers=2, progress=False)
    assert (report.planned, report.complete, report.ok) == (200, 200, 200)
    return out


# --------------------------------------------------------------------------- engines


def test_stored_runs_are_the_engine_runs_with_run_seed_sequences(local_sweep: Path) -> None:
    runs = read_table(local_sweep, "runs")
    plan = pd.read_parquet(local_sweep / "plan.parquet")
    meta = json.loads((local_sweep / "sweep.json").read_text())
    assert meta["planned"] == 200 and meta["root_seed"] == 42 and meta["format"]
    assert list(runs["run_id"]) == list(range(200))
    for r in (0, 77, 199):
        sc = build_scenario(meta["base_scenario"], plan.loc[r, "params"], "t")
        res = simulate(sc, 42, run_id=r, seed_sequence=run_seed_sequence(42, r), baseline=False)
        assert res.run["event_digest"] == runs.loc[r, "event_digest"]
    assert runs["event_digest"].nunique() == 200
    assert set(runs["network.loss"]) == {0.0, 0.1}


def test_dask_cluster_gives_identical_tables(local_sweep: Path, tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        report = run_sweep(SPEC, tmp_path / "dask", scheduler=cluster.scheduler_address,
                           progress=False)  # fmt: skip
    assert report.complete == 200
    for name in TABLES:
        a, b = read_table(local_sweep, name), read_table(tmp_path / "dask", name)
        if name == "runs":
            assert not a["wall_s"].equals(b["wall_s"])  # really two executions
            a, b = a.drop(columns="wall_s"), b.drop(columns="wall_s")
        pd.testing.assert_frame_equal(a, b)
    assert (local_sweep / "plan.parquet").read_bytes() == (
        tmp_path / "dask" / "plan.parquet"
    ).read_bytes()


# --------------------------------------------------------------------------- crash safety


def test_sigkill_then_resume_completes_each_run_once(local_sweep: Path, tmp_path: Path) -> None:
    spec = write_spec(tmp_path, {**SPEC, "chunk_size": 4})  # 50 chunks
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "scenarios.cli", "sweep", str(spec), "--out", str(out)]
    proc = subprocess.Popen(
        [*cmd, "--workers", "2", "--no-progress"],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 60
    try:
        while len(list((out / "runs").glob("chunk-*.parquet"))) < 3:
            assert proc.poll() is None, "sweep ended before it could be killed"
            assert time.monotonic() < deadline
            time.sleep(0.01)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers, as a crash would
        proc.wait()
    done = {p.stem for p in (out / "runs").glob("*.parquet")}
    assert 3 <= len(done) < 50
    # Also plant what a kill inside a shard write leaves: a temporary, and a chunk whose
    # other tables were written but not its `runs` shard.
    (out / "events" / ".tmp-chunk-000049.parquet.123").write_bytes(b"partial")
    victim = sorted(done)[0]
    (out / "runs" / f"{victim}.parquet").unlink()
    assert (out / "events" / f"{victim}.parquet").exists()

    assert main(["sweep", str(spec), "--out", str(out), "--workers", "2", "--resume",
                 "--no-progress"]) == 0  # fmt: skip
    assert leftovers(out) == []
    runs = read_table(out, "runs")
    assert list(runs["run_id"]) == list(range(200))  # every planned run exactly once
    for name in TABLES:
        a, b = read_table(out, name), read_table(local_sweep, name)
        if name == "runs":
            a, b = a.drop(columns="wall_s"), b.drop(columns="wall_s")
        pd.testing.assert_frame_equal(a, b)  # == an uninterrupted sweep (other chunking)
    ev = read_table(out, "events")
    assert not ev.duplicated(["run_id", "seq"]).any()


def _processes_with(marker: str) -> list[int]:
    pids = []
    for env in Path("/proc").glob("[0-9]*/environ"):
        try:
            if marker.encode() in env.read_bytes():
                pids.append(int(env.parent.name))
        except OSError:
            pass
    return pids


@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs /proc")
def test_ctrl_c_stops_cleanly_and_says_how_to_resume(tmp_path: Path) -> None:
    # 800 runs (~8 s of work at 10 ms a run): it must still be running when stopped.
    spec = write_spec(tmp_path, {**SPEC, "replications": 400, "chunk_size": 4})
    out = tmp_path / "ds"
    marker = f"DESIM_TEST_MARKER={os.getpid()}-{time.monotonic_ns()}"
    env = dict(os.environ, DESIM_TEST_MARKER=marker.split("=", 1)[1])
    proc = subprocess.Popen(
        [sys.executable, "-m", "scenarios.cli", "sweep", str(spec), "--out", str(out),
         "--workers", "2", "--no-progress"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while len(list((out / "runs").glob("chunk-*.parquet"))) < 2:
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert "interrupted:" in err and f"--out {out} --resume" in err and "Traceback" not in err
    time.sleep(0.5)
    assert _processes_with(marker) == []  # workers terminated, none left behind
    assert leftovers(out) == []
    chunks = {p.stem for p in (out / "runs").glob("*.parquet")}
    assert 2 <= len(chunks) < 200
    for name in TABLES:  # no shard of a chunk whose runs shard is missing
        assert {p.stem for p in (out / name).glob("*.parquet")} <= chunks
    runs = read_table(out, "runs")
    assert len(runs) == 4 * len(chunks) and runs["run_id"].is_unique


@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs /proc")
def test_ctrl_c_terminates_busy_workers_instead_of_waiting(tmp_path: Path) -> None:
    # One chunk of 2,000 runs (~20 s of work at 10 ms a run; the engine got 3x faster
    # and 400 runs began to finish before the signal): stopping must not wait for it.
    spec = write_spec(tmp_path, {**SPEC, "replications": 1000, "chunk_size": 2000})
    out = tmp_path / "ds"
    marker = f"DESIM_TEST_MARKER={os.getpid()}-{time.monotonic_ns()}"
    env = dict(os.environ, DESIM_TEST_MARKER=marker.split("=", 1)[1])
    proc = subprocess.Popen(
        [sys.executable, "-m", "scenarios.cli", "sweep", str(spec), "--out", str(out),
         "--workers", "1", "--no-progress"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while len(_processes_with(marker)) < 2:  # the driver and its worker
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(1.5)  # the worker imports, then is busy with the chunk
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "0 of 2000 runs complete" in err
    assert time.monotonic() - t0 < 5.0  # vs ~20 s for the chunk to finish
    assert _processes_with(marker) == []
    assert not list(out.rglob("chunk-*.parquet")) and leftovers(out) == []


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("patch", "needle"),
    [
        ({"replications": 0}, "replications"),
        ({"seed": -1}, "seed"),
        ({"colour": "red"}, "colour"),
        ({"base": "no-such-scenario"}, "no-such-scenario"),
        ({"factors": {"network.loss": [0.0, 1.5]}}, "network.loss"),
        ({"factors": {"network.lossy": [0.1]}}, "lossy"),
        ({"factors": {"network.loss": {"dist": "uniform", "low": 0.2, "high": 0.1}}}, "low=0.2"),
        ({"factors": {"detector.alpha": {"dist": "log-uniform", "low": 0, "high": 1}}}, "low"),
        ({"factors": {"network.loss": {"dist": "normal", "mean": 0}}}, "normal"),
        ({"factors": {"network.loss": []}}, "network.loss"),
        ({"factors": {"network.loss": [0.1]}, "swarm": {"features": ["loss"]}}, "network.loss"),
        ({"swarm": {"features": ["earthquake"]}}, "earthquake"),
        ({"swarm": {"loss": [0.3, 0.1]}}, "loss"),
        ({"set": ["timing.duration=-1"]}, "timing.duration"),
    ],
)
def test_bad_specs_exit_2_with_one_line_and_write_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], patch: dict, needle: str
) -> None:
    spec = write_spec(tmp_path, {**SPEC, "replications": 2} | patch)
    out = tmp_path / "ds"
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("desim sweep: error:")
    assert needle in err
    assert not out.exists()


def test_missing_seed_and_invalid_toml_are_bad_input(tmp_path: Path) -> None:
    no_seed = {k: v for k, v in SPEC.items() if k != "seed"}
    with pytest.raises(SweepError, match="seed"):
        load_spec(no_seed)
    path = tmp_path / "bad.toml"
    path.write_text("base = 'random'\nseed = [\n")
    with pytest.raises(SweepError, match="invalid TOML"):
        load_spec(path)


# ------------------------------------------------------- validation before any work


@pytest.mark.parametrize(
    ("patch", "needle"),
    [
        # int64 `seed` columns: before, planned, then failed writing plan.parquet
        ({"seed": 2**63}, "seed 9223372036854775808 exceeds MAX_SEED = 2**63 - 1"),
        ({"baseline": "yes"}, "baseline"),  # lax mode took it for true
        ({"replications": "3"}, "replications"),
        ({"recording": {"timeseries": "no"}}, "recording.timeseries"),
        ({"factors": {"network.loss": {"dist": "uniform", "low": "0", "high": 0.1}}}, "low"),
    ],
)
def test_bad_seeds_and_coerced_values_exit_2_and_write_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], patch: dict, needle: str
) -> None:
    spec = write_spec(tmp_path, {**SPEC, "replications": 2} | patch)
    out = tmp_path / "ds"
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err
    assert not out.exists()


def test_the_number_of_planned_runs_is_bounded_before_anything_is_drawn() -> None:
    from scenarios.sweep import MAX_PLANNED_RUNS

    t0 = time.monotonic()
    with pytest.raises(SweepError) as err:  # before: accepted, then minutes of planning
        load_spec({**SPEC, "replications": 10_000_000})
    assert "\n" not in str(err.value) and "replications" in str(err.value)
    grid = {"network.loss": [0.0, 0.1], "detector.alpha": [0.01 * k for k in range(1, 11)]}
    with pytest.raises(SweepError, match=r"20 grid points x replications=5001 = 100020 runs "
                                         r"exceed MAX_PLANNED_RUNS = 100000"):  # fmt: skip
        load_spec({**SPEC, "factors": grid, "replications": 5001})
    assert time.monotonic() - t0 < 1.0
    spec, _ = load_spec({**SPEC, "factors": grid, "replications": MAX_PLANNED_RUNS // 20})
    assert spec.planned == MAX_PLANNED_RUNS
