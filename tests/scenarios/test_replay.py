"""Replay: stored runs reproduce bit for bit; tampering is caught and
the first divergence printed; `desim run` directories replay too; bad input exits 2."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest

from desim.dataset import DatasetError
from desim.recording import event_lines
from scenarios.cli import main
from scenarios.replay import ReplayError, replay
from scenarios.runner import run_sweep
from tests.resealing import reseal

from .conftest import PLANTED

TINY = ["fleet.count=3", "timing.duration=3.0"]
SPEC = {
    "name": "replayable",
    "base": "random",
    "set": TINY,
    "seed": 5,
    "replications": 4,
    "baseline": False,
    "chunk_size": 3,
    "recording": {"interval": 1.0},
    # fleet.margin = 0.061 plants a failure (conftest.py): runs 4..7 raise at run time.
    "factors": {"fleet.margin": [0.05, 0.061]},
    "swarm": {"features": ["faults", "noise"], "p": 0.7},
}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("replay") / "ds"
    report = run_sweep(SPEC, out, workers=0, progress=False)
    assert (report.ok, report.error) == (4, 4)
    return out


@pytest.fixture
def copy(dataset: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "ds"
    shutil.copytree(dataset, dst)
    return dst


def _shard(out: Path, table: str, run_id: int) -> Path:
    return out / table / f"chunk-{run_id // SPEC['chunk_size']:06d}.parquet"


def test_stored_runs_reproduce(dataset: Path, capsys: pytest.CaptureFixture[str]) -> None:
    runs = pd.read_parquet(dataset / "runs").set_index("run_id")
    for run_id in (0, 3):
        report = replay(dataset, run_id)
        assert report.ok and report.divergence is None
        assert report.replayed_digest == runs.loc[run_id, "event_digest"]
        assert report.n_events == runs.loc[run_id, "n_events"] > 0
    assert main(["replay", str(dataset), "2"]) == 0
    assert "reproduced" in capsys.readouterr().out


def test_an_error_run_reproduces_its_error(dataset: Path) -> None:
    report = replay(dataset, 5)
    assert report.ok and report.error is not None
    assert report.error.startswith(f"ValueError: {PLANTED}")
    assert "reproduced the recorded error" in report.summary()


def test_a_tampered_event_is_the_first_divergence(
    copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_id = 1
    path = _shard(copy, "events", run_id)
    ev = pd.read_parquet(path)
    rows = ev.index[ev["run_id"] == run_id]
    k = 4
    original = event_lines(ev.loc[rows].sort_values("seq"))
    ev.loc[rows[k], "t"] += 1e-12  # a change no summary figure would show
    ev.to_parquet(path, index=False)
    tampered = event_lines(ev.loc[rows].sort_values("seq"))
    # The shard no longer matches its manifest: refused before anything is re-run.
    assert main(["replay", str(copy), str(run_id)]) == 1
    assert f"{path}: " in capsys.readouterr().err
    # Manifests rewritten to match (an alteration that kept them consistent): the replay
    # itself finds the first differing event.
    reseal(copy)
    assert main(["replay", str(copy), str(run_id)]) == 1
    out = capsys.readouterr().out
    assert f"first differing event #{k}:" in out
    assert f"stored:   {tampered[k]}" in out and f"replayed: {original[k]}" in out
    assert main(["replay", str(copy), "0"]) == 0  # the same shard's other runs still agree


def test_a_dropped_event_and_a_tampered_digest_diverge(copy: Path) -> None:
    path = _shard(copy, "events", 2)
    ev = pd.read_parquet(path)
    last = ev[ev["run_id"] == 2]["seq"].max()
    ev[~((ev["run_id"] == 2) & (ev["seq"] == last))].to_parquet(path, index=False)
    with pytest.raises(DatasetError, match="manifest"):
        replay(copy, 2)
    report = replay(reseal(copy), 2)
    assert not report.ok and "exists only in the replayed run" in report.divergence
    runs_path = _shard(copy, "runs", 0)
    runs = pd.read_parquet(runs_path)
    runs.loc[runs["run_id"] == 0, "event_digest"] = "0" * 64
    runs.to_parquet(runs_path, index=False)
    report = replay(reseal(copy), 0)
    assert not report.ok
    assert "digest differs" in report.divergence and "0" * 64 in report.divergence


def test_a_changed_plan_or_root_seed_diverges(copy: Path) -> None:
    meta = json.loads((copy / "sweep.json").read_text())
    meta["root_seed"] += 1
    (copy / "sweep.json").write_text(json.dumps(meta))
    report = replay(copy, 0)
    assert not report.ok and report.divergence


def test_desim_run_directory_replays(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "one"
    args = ["run", "random", "--set", TINY[0], "--set", TINY[1], "--out", str(out)]
    assert main([*args, "--seed", "8", "--no-baseline"]) == 0
    capsys.readouterr()
    assert main(["replay", str(out), "0"]) == 0
    assert "reproduced" in capsys.readouterr().out
    assert main(["replay", str(out), "1"]) == 2
    sc = json.loads((out / "scenario.json").read_text())
    sc["seed"] = 9
    (out / "scenario.json").write_text(json.dumps(sc))
    assert main(["replay", str(out), "0"]) == 1


def test_bad_input_exits_2(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["replay", str(tmp_path), "0"]) == 2
    assert "not a dataset" in capsys.readouterr().err
    assert main(["replay", str(dataset), "99"]) == 2
    assert "run_id=99 not in the plan" in capsys.readouterr().err
    partial = tmp_path / "partial"
    run_sweep(SPEC, partial, workers=0, limit=1, progress=False)  # chunk 0 only
    with pytest.raises(ReplayError, match="has not run yet"):
        replay(partial, 7)


def test_plot_writes_a_figure(dataset: Path, tmp_path: Path) -> None:
    target = tmp_path / "ds"
    shutil.copytree(dataset, target)
    assert main(["replay", str(target), "0", "--plot"]) == 0
    png = target / "replay-run-0.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("column", ["final_cost", "initial_cost"])
def test_costs_one_percent_off_with_the_events_intact_diverge(copy: Path, column: str) -> None:
    # What a worker running a modified engine produced: the same events, other costs.
    runs_path = _shard(copy, "runs", 1)
    runs = pd.read_parquet(runs_path)
    stored = float(runs.loc[runs["run_id"] == 1, column].iloc[0])
    runs.loc[runs["run_id"] == 1, column] = stored * 1.01
    runs.to_parquet(runs_path, index=False)
    report = replay(reseal(copy), 1)
    assert not report.ok and column in report.divergence, report.divergence
    assert replay(copy, 0).ok  # the other runs of the shard still reproduce
