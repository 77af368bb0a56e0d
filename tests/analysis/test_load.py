"""analysis.load: shards, temporaries, missing tables, filters, column selection."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from analysis.load import Dataset, DatasetError, load, param_columns
from desim.dataset import writer_lock
from desim.tables import DETECTOR_COLUMNS, MESSAGE_COLUMNS
from scenarios.dataset import encode_table, write_shard


def _write(path: Path, table: pa.Table) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def _runs_table(run_ids, loss, count, extra=None) -> pa.Table:
    cols = {
        "run_id": pa.array(run_ids, pa.int64()),
        "seed": pa.array(run_ids, pa.int64()),
        "status": pa.array(["ok"] * len(run_ids)),
        "scenario": pa.array(["s"] * len(run_ids)),
        "final_cost": pa.array([0.1 * (r + 1) for r in run_ids]),
        "network.loss": pa.array(loss, pa.float64()),
        "fleet.count": pa.array(count, pa.null() if count[0] is None else pa.int64()),
        "timing.duration": pa.array([60.0] * len(run_ids)),
        "messages_delivered": pa.array([3] * len(run_ids), pa.int64()),
    }
    cols.update(extra or {})
    return pa.table(cols)


def _events_table(run_ids) -> pa.Table:
    return pa.table(
        {
            "run_id": pa.array(run_ids, pa.int64()),
            "seq": pa.array(range(len(run_ids)), pa.int64()),
            "t": pa.array([1.0] * len(run_ids)),
            "kind": pa.array(["fault_injected"] * len(run_ids)),
        }
    )


def _write_shard(d: Path, shard: str, runs: pa.Table | None, events: pa.Table) -> None:
    blobs = {"events": encode_table(events)}
    if runs is None:  # a shard cut short before its runs table and manifest
        _write(d / "events" / f"{shard}.parquet", events)
        return
    write_shard(d, shard, {**blobs, "runs": encode_table(runs)})


@pytest.fixture
def sweep_dir(tmp_path: Path) -> Iterator[Path]:
    """A dataset caught mid-write (its writer holds the lock): two finished shards with
    different schemas, a third run whose events are on disk but whose `runs` shard and
    manifest are not, writer temporaries, an empty `detector` folder and no `messages`
    folder at all."""
    d = tmp_path / "sweep"
    with writer_lock(d, "test writer"):
        _write_shard(d, "run-000000", _runs_table([0], [0.0], [None]), _events_table([0, 0]))
        extra = {"episodes_started": pa.array([2], pa.int64())}
        _write_shard(d, "run-000001", _runs_table([1], [0.1], [5], extra), _events_table([1, 1]))
        _write_shard(d, "run-000002", None, _events_table([2, 2]))
        (d / "runs" / ".tmp-run-000002.parquet.4242").write_bytes(b"half a parquet file")
        (d / "events" / ".tmp-run-000003.parquet.4242").write_bytes(b"PAR1 garbage")
        (d / "detector").mkdir()
        yield d


def test_sweep_being_written_loads_complete_runs_only(sweep_dir: Path) -> None:
    ds = load(sweep_dir)
    assert isinstance(ds, Dataset)
    assert ds.runs["run_id"].tolist() == [0, 1]
    # Schemas unified: the null-typed `fleet.count` of shard 0 and the extra column.
    assert ds.runs["fleet.count"].isna().tolist() == [True, False]
    assert ds.runs["episodes_started"].isna().tolist() == [True, False]
    # Run 2 has events but no `runs` row or manifest yet: invisible, like the temporaries.
    assert sorted(ds.events["run_id"].unique().tolist()) == [0, 1]
    assert len(ds.events) == 4


def test_an_unlisted_shard_without_a_live_writer_is_named(tmp_path: Path) -> None:
    d = tmp_path / "ds"
    _write_shard(d, "run-000000", _runs_table([0], [0.0], [None]), _events_table([0]))
    assert load(d).runs["run_id"].tolist() == [0]
    _write_shard(d, "run-000001", None, _events_table([1]))  # no writer holds the lock
    with pytest.raises(DatasetError, match=r"events/run-000001\.parquet: not listed"):
        load(d)


def test_missing_and_empty_tables_have_the_engine_schema(sweep_dir: Path) -> None:
    ds = load(sweep_dir)
    assert len(ds.messages) == 0
    assert list(ds.messages.columns) == list(MESSAGE_COLUMNS)
    assert list(ds.detector.columns) == list(DETECTOR_COLUMNS)
    assert not ds.has("messages") and not ds.has("detector") and ds.has("runs")


def test_filters_on_runs_select_the_other_tables(sweep_dir: Path) -> None:
    for flt in ([("network.loss", ">", 0.05)], {"network.loss": 0.1}, {"run_id": [1]}):
        ds = load(sweep_dir, filters=flt)
        assert ds.runs["run_id"].tolist() == [1], flt
        assert set(ds.events["run_id"]) == {1}, flt


def test_column_selection_keeps_run_id(sweep_dir: Path) -> None:
    ds = load(sweep_dir, columns={"runs": ["final_cost"], "events": ["t"]})
    assert list(ds.runs.columns) == ["run_id", "final_cost"]
    assert list(ds.events.columns) == ["run_id", "t"]
    ds2 = load(sweep_dir, columns=["run_id", "t", "final_cost"])
    assert list(ds2.runs.columns) == ["run_id", "final_cost"]
    assert list(ds2.events.columns) == ["run_id", "t"]


def test_eager_tables_and_read(sweep_dir: Path) -> None:
    ds = load(sweep_dir, tables=["runs", "events"])
    assert set(ds._cache) == {"runs", "events"}
    part = ds.read("events", ["seq"], [("seq", "==", 1)])
    assert part["run_id"].tolist() == [0, 1] and part["seq"].tolist() == [1, 1]
    assert "events" in ds._cache and len(ds.events) == 4  # read() leaves the cache alone


def test_bad_arguments_name_the_argument(tmp_path: Path, sweep_dir: Path) -> None:
    with pytest.raises(ValueError, match="path"):
        load(tmp_path / "nope")
    with pytest.raises(ValueError, match="tables"):
        load(sweep_dir, tables=["run"])
    with pytest.raises(ValueError, match="columns"):
        load(sweep_dir, columns={"evnts": ["t"]})
    with pytest.raises(ValueError, match="filters"):
        load(sweep_dir, filters=[("final_cost", "~", 1)])
    with pytest.raises(ValueError, match="table"):
        load(sweep_dir).table("nope")


def test_real_dataset_roundtrip(small_dataset: Path) -> None:
    ds = load(small_dataset)
    assert len(ds.runs) == 4
    assert ds.runs["run_id"].tolist() == [0, 1, 2, 3]
    lat = ds.runs["detection_latencies"].iloc[0]
    assert np.asarray(lat, float).shape == (1,)
    assert set(ds.timeseries["run_id"]) == {0, 1, 2, 3}
    assert (ds.timeseries.groupby("run_id")["t"].is_monotonic_increasing).all()
    assert param_columns(ds.runs) == ["sensing.noise_sigma"]


def test_param_columns_only_varying_parameters() -> None:
    runs = pd.DataFrame(
        {
            "run_id": [0, 1, 2],
            "seed": [5, 6, 7],
            "final_cost": [0.1, 0.2, 0.3],
            "messages_delivered": [1, 2, 3],
            "network.loss": [0.0, 0.0, 0.0],
            "sensing.noise_sigma": [0.0, 0.1, 0.1],
            "fleet.count": [None, None, 4],
            "detector.threshold": [np.nan, np.nan, np.nan],
            "help": [True, False, True],
            "region.vertices": ["[[0, 0]]"] * 3,
        }
    )
    assert param_columns(runs) == ["sensing.noise_sigma", "fleet.count", "help"]
    with pytest.raises(ValueError, match="runs"):
        param_columns([1, 2])  # type: ignore[arg-type]
