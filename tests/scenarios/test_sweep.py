"""Sweeps: plan determinism, engines agree, crash safety and resume, error runs,
bad specs.  Every sweep uses a tiny scenario (3 random vehicles, 3 s) to stay fast."""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from desim import simulate
from desim.rng import run_seed_sequence
from scenarios.cli import main
from scenarios.dataset import TABLES, encode_table
from scenarios.runner import run_sweep
from scenarios.sweep import (
    LogUniformFactor,
    SweepError,
    UniformFactor,
    build_scenario,
    load_spec,
    make_plan,
)

TINY = ["fleet.count=3", "timing.duration=3.0"]
SPEC = {
    "name": "tiny",
    "base": "random",
    "set": TINY,
    "seed": 42,
    "replications": 100,
    "baseline": False,
    "recording": {"interval": 1.0},
    "factors": {
        "network.loss": [0.0, 0.1],
        "detector.deadband": {"dist": "uniform", "low": 0.0, "high": 0.002},
    },
    "swarm": {"features": ["faults", "noise"], "p": 0.5},
}


def _toml(spec: dict) -> str:
    """A minimal TOML writer for the spec tables used here (quoted dotted keys)."""

    def value(v: object) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f'"{k}" = {value(x)}' for k, x in v.items()) + " }"
        return repr(v)

    head = [f'"{k}" = {value(v)}' for k, v in spec.items() if not isinstance(v, dict)]
    tables = [
        f"[{k}]\n" + "\n".join(f'"{kk}" = {value(vv)}' for kk, vv in v.items())
        for k, v in spec.items()
        if isinstance(v, dict)
    ]
    return "\n".join(head) + "\n" + "\n".join(tables) + "\n"


def _write_spec(tmp: Path, spec: dict, name: str = "spec.toml") -> Path:
    path = tmp / name
    path.write_text(_toml(spec))
    return path


def _table(out: Path, name: str) -> pd.DataFrame:
    df = pd.read_parquet(out / name)
    keys = ["run_id"] + [k for k in ("seq", "message_id", "copy", "t", "vehicle") if k in df]
    return df.sort_values(keys).reset_index(drop=True)


def _leftovers(out: Path) -> list[Path]:
    return [p for p in out.rglob("*") if p.name.startswith((".tmp", "_"))]


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("local") / "ds"
    report = run_sweep(SPEC, out, workers=2, progress=False)
    assert (report.planned, report.complete, report.ok) == (200, 200, 200)
    return out


# --------------------------------------------------------------------------- plans


def test_same_spec_gives_identical_plan_bytes() -> None:
    a, b = make_plan(load_spec(SPEC)[0]), make_plan(load_spec(SPEC)[0])
    assert encode_table(a.frame()) == encode_table(b.frame())
    assert a.digest() == b.digest()
    c = make_plan(load_spec({**SPEC, "seed": 43})[0])
    assert c.digest() != a.digest()
    assert not a.frame()["params"].equals(c.frame()["params"])


def test_grid_times_replications_counts_and_order() -> None:
    spec, _ = load_spec(
        {
            "base": "random",
            "set": TINY,
            "seed": 1,
            "replications": 4,
            "factors": {"network.loss": [0.0, 0.1, 0.2], "fleet.max_speed": [0.05, 0.1]},
        }
    )
    plan = make_plan(spec)
    df = plan.frame()
    assert len(df) == 3 * 2 * 4
    params = [json.loads(p) for p in df["params"]]
    combos = list(itertools.product([0.0, 0.1, 0.2], [0.05, 0.1]))
    for row, p in zip(df.itertuples(), params, strict=True):
        # Grid factors cross in the order written; run_id = point * replications + replicate.
        assert row.run_id == row.point * 4 + row.replicate
        assert (p["network.loss"], p["fleet.max_speed"]) == combos[row.point]
    counts = pd.Series([(p["network.loss"], p["fleet.max_speed"]) for p in params]).value_counts()
    assert set(counts) == {4}
    assert sorted(df["chunk"].unique()) == list(range(plan.n_chunks))
    assert (np.diff(df["chunk"]) >= 0).all()  # contiguous run ids per chunk


def test_random_factors_reproducible_bounded_and_independent() -> None:
    base = {"base": "random", "set": TINY, "seed": 9, "replications": 300}
    f_a = {"dist": "log-uniform", "low": 0.001, "high": 0.1}
    f_b = {"dist": "choice", "values": ["paper", "hardened"], "weights": [3, 1]}
    one = make_plan(load_spec({**base, "factors": {"detector.deadband": f_a}})[0])
    two = make_plan(
        load_spec({**base, "factors": {"detector.deadband": f_a, "protocol.variant": f_b}})[0]
    )
    a1 = np.array([json.loads(r.params)["detector.deadband"] for r in one.runs])
    a2 = np.array([json.loads(r.params)["detector.deadband"] for r in two.runs])
    # Each factor has its own stream: adding a factor does not move another's draws.
    assert np.array_equal(a1, a2)
    assert np.all((a1 >= 0.001) & (a1 < 0.1))
    # Log-uniform: the median is near the geometric mean (0.01), not the midpoint (0.05).
    assert 0.006 < np.median(a1) < 0.016
    variants = pd.Series([json.loads(r.params)["protocol.variant"] for r in two.runs])
    assert set(variants) == {"paper", "hardened"}
    assert 0.65 < (variants == "paper").mean() < 0.85  # weights 3:1
    again = make_plan(load_spec({**base, "factors": {"detector.deadband": f_a}})[0])
    assert [r.params for r in again.runs] == [r.params for r in one.runs]


@settings(max_examples=50, deadline=None)
@given(
    seed=st.integers(0, 2**63),
    low=st.floats(-5, 5, allow_nan=False),
    width=st.floats(1e-3, 5, allow_nan=False),
)
def test_uniform_and_log_uniform_draws_within_bounds(seed: int, low: float, width: float) -> None:
    u = UniformFactor(dist="uniform", low=low, high=low + width)
    g = LogUniformFactor(dist="log-uniform", low=width, high=2 * width + 1)
    for dist in (u, g):
        draws = [dist.draw(np.random.default_rng([seed, k])) for k in range(5)]
        assert all(dist.low <= d <= dist.high for d in draws)
        assert draws == [dist.draw(np.random.default_rng([seed, k])) for k in range(5)]


def test_swarm_draws_features_from_each_runs_stream() -> None:
    spec = {**SPEC, "factors": {}, "replications": 200}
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


# --------------------------------------------------------------------------- engines


def test_stored_runs_are_the_engine_runs_with_run_seed_sequences(local_sweep: Path) -> None:
    runs = _table(local_sweep, "runs")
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
        a, b = _table(local_sweep, name), _table(tmp_path / "dask", name)
        if name == "runs":
            assert not a["wall_s"].equals(b["wall_s"])  # really two executions
            a, b = a.drop(columns="wall_s"), b.drop(columns="wall_s")
        pd.testing.assert_frame_equal(a, b)
    assert (local_sweep / "plan.parquet").read_bytes() == (
        tmp_path / "dask" / "plan.parquet"
    ).read_bytes()


# --------------------------------------------------------------------------- crash safety


def test_sigkill_then_resume_completes_each_run_once(local_sweep: Path, tmp_path: Path) -> None:
    spec = _write_spec(tmp_path, {**SPEC, "chunk_size": 4})  # 50 chunks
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
    assert _leftovers(out) == []
    runs = _table(out, "runs")
    assert list(runs["run_id"]) == list(range(200))  # every planned run exactly once
    for name in TABLES:
        a, b = _table(out, name), _table(local_sweep, name)
        if name == "runs":
            a, b = a.drop(columns="wall_s"), b.drop(columns="wall_s")
        pd.testing.assert_frame_equal(a, b)  # == an uninterrupted sweep (other chunking)
    ev = _table(out, "events")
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
    spec = _write_spec(tmp_path, {**SPEC, "replications": 400, "chunk_size": 4})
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
    assert _leftovers(out) == []
    chunks = {p.stem for p in (out / "runs").glob("*.parquet")}
    assert 2 <= len(chunks) < 200
    for name in TABLES:  # no shard of a chunk whose runs shard is missing
        assert {p.stem for p in (out / name).glob("*.parquet")} <= chunks
    runs = _table(out, "runs")
    assert len(runs) == 4 * len(chunks) and runs["run_id"].is_unique


@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs /proc")
def test_ctrl_c_terminates_busy_workers_instead_of_waiting(tmp_path: Path) -> None:
    # One chunk of 2,000 runs (~20 s of work at 10 ms a run; the engine got 3x faster
    # and 400 runs began to finish before the signal): stopping must not wait for it.
    spec = _write_spec(tmp_path, {**SPEC, "replications": 1000, "chunk_size": 2000})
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
    assert not list(out.rglob("chunk-*.parquet")) and _leftovers(out) == []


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
    rows_before = _table(out, "runs")
    second = run_sweep(spec, out, workers=0, progress=False)  # same command, no --resume
    assert (second.ran, second.complete) == (5, 20)
    runs = _table(out, "runs")
    assert list(runs["run_id"]) == list(range(20))
    kept = runs[runs["run_id"] < 15].drop(columns="wall_s").reset_index(drop=True)
    pd.testing.assert_frame_equal(kept, rows_before.drop(columns="wall_s"))
    assert run_sweep(spec, out, workers=0, resume=True, progress=False).ran == 0


def test_an_engine_failure_keeps_finished_chunks_and_resumes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import scenarios.runner as runner
    from scenarios.chunks import run_chunk
    from scenarios.engines import InlineEngine

    class DiesAfterOneChunk(InlineEngine):
        def run(self, tasks):  # like a worker process killed by the OOM killer
            yield run_chunk(tasks[0])
            raise BrokenPipeError("worker died")

    spec = {**SPEC, "replications": 5, "chunk_size": 3}  # 10 runs, 4 chunks
    out = tmp_path / "ds"
    monkeypatch.setattr(runner, "make_engine", lambda *a: DiesAfterOneChunk())
    with pytest.raises(runner.SweepFailed, match=r"worker died.*3 of 10 runs.*--resume"):
        run_sweep(spec, out, progress=False)
    assert [p.name for p in (out / "runs").iterdir()] == ["chunk-000000.parquet"]
    monkeypatch.undo()
    assert run_sweep(spec, out, workers=0, progress=False).ran == 7


# --------------------------------------------------------------------------- error runs


def test_a_raising_run_is_recorded_and_the_sweep_goes_on(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # fleet.margin = 0.6 passes validation (any margin >= 0) but random placement cannot
    # fit 3 vehicles 0.6 from every side of the unit square: simulate raises at run time.
    spec = _write_spec(
        tmp_path,
        {"base": "random", "set": TINY, "seed": 3, "replications": 3, "baseline": False,
         "factors": {"fleet.margin": [0.05, 0.6, 0.1]}},
    )  # fmt: skip
    out = tmp_path / "ds"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "0", "--no-progress"]) == 1
    stdout = capsys.readouterr().out
    runs = _table(out, "runs")
    assert list(runs["status"]) == ["ok"] * 3 + ["error"] * 3 + ["ok"] * 3
    bad = runs[runs["status"] == "error"]
    assert bad["error"].str.startswith("ValueError: fleet.count=3: could not place").all()
    assert bad["traceback"].str.contains("initial_positions").all()
    assert bad["traceback"].str.contains("Traceback").all()
    assert list(bad["replay"]) == [f"desim replay {out.resolve()} {r}" for r in (3, 4, 5)]
    assert (bad["fleet.margin"] == 0.6).all() and bad["event_digest"].isna().all()
    assert runs.loc[runs["status"] == "ok", "traceback"].isna().all()
    assert "error 3" in stdout and "desim replay" in stdout
    assert set(_table(out, "events")["run_id"]) == {0, 1, 2, 6, 7, 8}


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
    spec = _write_spec(tmp_path, {**SPEC, "replications": 2} | patch)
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


def test_resume_checks_the_spec_matches(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    small = {**SPEC, "replications": 2}
    out = tmp_path / "ds"
    run_sweep(small, out, workers=0, progress=False)
    before = (out / "sweep.json").read_bytes()
    other = _write_spec(tmp_path, {**small, "seed": 7})
    assert main(["sweep", str(other), "--out", str(out), "--resume", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "different sweep" in err and "seed" in err and err.count("\n") == 1
    assert (out / "sweep.json").read_bytes() == before
    stranger = tmp_path / "stranger"
    stranger.mkdir()
    (stranger / "notes.txt").write_text("mine")
    spec = _write_spec(tmp_path, small)
    assert main(["sweep", str(spec), "--out", str(stranger), "--no-progress"]) == 2
    assert sorted(p.name for p in stranger.iterdir()) == ["notes.txt"]
    assert main(["sweep", str(spec), "--out", str(tmp_path / "new"), "--resume"]) == 2
    assert not (tmp_path / "new").exists()
