"""scenarios.dataset: atomic, idempotent Parquet and JSON writing (docs/architecture.md 4).

A file appears whole or not at all (written to a ``.tmp-`` name, then renamed), a
shard's `runs` table is written last (a chunk is complete iff its `runs` shard exists),
writing a shard again overwrites it, and the two encodings (``write_shard`` for
``desim run``, ``encode_table`` + ``write_shard_bytes`` for sweeps) hold the same frames.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from analysis import load
from analysis.load import TABLES as READER_TABLES
from scenarios.dataset import (
    TABLES,
    atomic_write_bytes,
    clean_temporaries,
    encode_table,
    write_json,
    write_shard,
    write_shard_bytes,
)


def _frames(n: int = 3, offset: int = 0) -> dict[str, pd.DataFrame]:
    """A frame per table with the columns readers key on, and a float column."""
    ids = pd.Series(range(offset, offset + n), dtype="int64")
    frames = {t: pd.DataFrame({"run_id": ids, "x": ids * 0.5 + 0.25}) for t in TABLES}
    frames["runs"]["status"] = pd.Series(["ok"] * n, dtype="string")
    frames["events"]["seq"] = pd.Series(range(n), dtype="int64")
    frames["events"]["t"] = ids * 0.1
    return frames


def _files(out: Path) -> list[str]:
    return sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())


class _ReplaceRecorder:
    """Wraps ``os.replace``: records each final name, fails on the ``fail_at``-th call."""

    def __init__(self, fail_at: int | None = None) -> None:
        self.targets: list[Path] = []
        self.fail_at = fail_at
        self.real = os.replace

    def __call__(self, src, dst) -> None:
        if self.fail_at is not None and len(self.targets) == self.fail_at:
            raise OSError("disk full")  # a crash between two renames
        self.targets.append(Path(dst))
        self.real(src, dst)


def test_the_table_list_is_the_readers() -> None:
    # Defined twice (analysis never imports scenarios): the two must not drift apart.
    assert TABLES == READER_TABLES
    assert TABLES[0] == "runs" and len(set(TABLES)) == len(TABLES)


# --------------------------------------------------------------------------- atomic files


def test_atomic_write_makes_parents_overwrites_and_leaves_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "a" / "b" / "file.bin"
    atomic_write_bytes(path, b"first")
    atomic_write_bytes(path, b"second, longer")
    assert path.read_bytes() == b"second, longer"
    assert _files(tmp_path) == ["a/b/file.bin"]


def test_a_failed_write_keeps_the_old_file_and_only_leaves_a_temporary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "file.bin"
    atomic_write_bytes(path, b"old")
    monkeypatch.setattr(os, "replace", _ReplaceRecorder(fail_at=0))
    with pytest.raises(OSError, match="disk full"):
        atomic_write_bytes(path, b"new")
    monkeypatch.undo()
    assert path.read_bytes() == b"old"  # never half a file
    (tmp,) = [p for p in tmp_path.iterdir() if p != path]
    assert tmp.name.startswith(".tmp-file.bin.")  # hidden from pyarrow readers
    assert clean_temporaries(tmp_path) == 1
    assert _files(tmp_path) == ["file.bin"]


def test_clean_temporaries_removes_only_temporaries(tmp_path: Path) -> None:
    assert clean_temporaries(tmp_path / "missing") == 0
    keep = ["runs/chunk-000000.parquet", "sweep.json", "events/tmp-not-hidden.parquet"]
    drop = ["runs/.tmp-chunk-000001.parquet.12", "events/deep/.tmp-x.99", ".tmp-sweep.json.3"]
    for name in keep + drop:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"x")
    assert clean_temporaries(tmp_path) == len(drop)
    assert _files(tmp_path) == sorted(keep)
    assert clean_temporaries(tmp_path) == 0


_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(), inner, max_size=3),
    max_leaves=12,
)


@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.dictionaries(st.text(), _json, max_size=5))
def test_write_json_round_trips_with_bytes_independent_of_key_order(
    tmp_path: Path, obj: dict
) -> None:
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    write_json(a, obj)
    write_json(b, dict(reversed(list(obj.items()))))
    assert json.loads(a.read_text()) == obj
    assert a.read_bytes() == b.read_bytes() and a.read_bytes().endswith(b"\n")


def test_write_json_writes_paths_and_other_objects_as_text(tmp_path: Path) -> None:
    write_json(tmp_path / "m.json", {"out": tmp_path / "ds", "n": np.int64(3)})
    back = json.loads((tmp_path / "m.json").read_text())
    assert back == {"out": str(tmp_path / "ds"), "n": "3"}


# --------------------------------------------------------------------------- shards


@pytest.mark.parametrize("writer", ["frames", "bytes"])
def test_runs_is_written_last_and_a_crash_before_it_leaves_no_runs_shard(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, writer: str
) -> None:
    frames = _frames()

    def write(out: Path) -> None:
        if writer == "frames":
            write_shard(out, "chunk-000000", frames)
        else:
            write_shard_bytes(out, "chunk-000000", {t: encode_table(f) for t, f in frames.items()})

    rec = _ReplaceRecorder()
    monkeypatch.setattr(os, "replace", rec)
    write(tmp_path / "ok")
    assert [p.parent.name for p in rec.targets][-1] == "runs"
    assert sorted(p.parent.name for p in rec.targets) == sorted(TABLES)
    for k in range(len(TABLES)):  # stop after k renames: the chunk is not complete
        out = tmp_path / f"crash{k}"
        monkeypatch.setattr(os, "replace", _ReplaceRecorder(fail_at=k))
        with pytest.raises(OSError, match="disk full"):
            write(out)
        assert not (out / "runs" / "chunk-000000.parquet").exists()
        monkeypatch.undo()
        assert clean_temporaries(out) == 1 and len(_files(out)) == k


def test_only_the_given_tables_are_written(tmp_path: Path) -> None:
    frames = _frames()
    write_shard(tmp_path / "a", "run-000000", {"events": frames["events"]})
    write_shard_bytes(tmp_path / "b", "run-000000", {"events": encode_table(frames["events"])})
    for d in ("a", "b"):
        assert _files(tmp_path / d) == ["events/run-000000.parquet"]


def test_the_two_encodings_hold_the_same_frames(tmp_path: Path) -> None:
    frames = _frames(5)
    write_shard(tmp_path / "a", "chunk-000000", frames)
    write_shard_bytes(
        tmp_path / "b", "chunk-000000", {t: encode_table(f) for t, f in frames.items()}
    )
    for table, df in frames.items():
        a = pd.read_parquet(tmp_path / "a" / table / "chunk-000000.parquet")
        b = pd.read_parquet(tmp_path / "b" / table / "chunk-000000.parquet")
        pd.testing.assert_frame_equal(a, df)
        pd.testing.assert_frame_equal(b, df)


def test_writing_a_shard_again_overwrites_it(tmp_path: Path) -> None:
    write_shard(tmp_path, "chunk-000000", _frames(3))
    write_shard_bytes(tmp_path, "chunk-000001", {t: encode_table(f) for t, f in _frames(2).items()})
    write_shard(tmp_path, "chunk-000000", _frames(4, offset=10))
    write_shard_bytes(
        tmp_path, "chunk-000001", {t: encode_table(f) for t, f in _frames(2, offset=20).items()}
    )
    assert len(_files(tmp_path)) == 2 * len(TABLES)
    ds = load(tmp_path)  # the analysis reader sees the second writes only, each run once
    assert ds.runs["run_id"].tolist() == [10, 11, 12, 13, 20, 21]
    assert ds.events["run_id"].tolist() == [10, 11, 12, 13, 20, 21]


_frame = st.integers(0, 20).flatmap(
    lambda n: st.fixed_dictionaries(
        {
            "run_id": st.lists(st.integers(-(2**40), 2**40), min_size=n, max_size=n),
            "t": st.lists(st.floats(0, 100, allow_nan=False), min_size=n, max_size=n),
            "value": st.lists(st.floats(allow_nan=True), min_size=n, max_size=n),
            "kind": st.lists(st.sampled_from(["a", None]), min_size=n, max_size=n),
            "flag": st.lists(st.booleans(), min_size=n, max_size=n),
        }
    )
)


@settings(max_examples=40, deadline=None)
@given(_frame)
def test_encode_table_round_trips_frames_and_arrow_tables(cols: dict) -> None:
    df = pd.DataFrame(
        {
            "run_id": pd.Series(cols["run_id"], dtype="int64"),
            "t": pd.Series(cols["t"], dtype="float64"),
            "value": pd.Series(cols["value"], dtype="float64"),
            "kind": pd.Series(cols["kind"], dtype="string"),
            "flag": pd.Series(cols["flag"], dtype="bool"),
        }
    )
    blob = encode_table(df)
    assert blob == encode_table(df)  # deterministic bytes
    back = pq.read_table(io.BytesIO(blob)).to_pandas()
    pd.testing.assert_frame_equal(back, df)
    table = pa.Table.from_pandas(df, preserve_index=False)
    assert pq.read_table(io.BytesIO(encode_table(table))).equals(table)


def test_encode_table_compresses_keeps_run_id_statistics_only_and_splits_floats() -> None:
    df = pd.DataFrame(
        {
            "run_id": pd.Series([3, 1, 2], dtype="int64"),
            "t": [0.0, 0.5, 1.0],
            "cost": [0.25, 0.125, 0.5],
            "kind": pd.Series(["a", "b", "a"], dtype="string"),
        }
    )
    meta = pq.ParquetFile(io.BytesIO(encode_table(df))).metadata.row_group(0)
    cols = {meta.column(i).path_in_schema: meta.column(i) for i in range(meta.num_columns)}
    assert {c.compression for c in cols.values()} == {"ZSTD"}
    # `run_id` statistics let a reader skip shards by run id; no other column pays for them.
    stats = cols["run_id"].statistics
    assert stats is not None and (stats.min, stats.max) == (1, 3)
    assert all(not c.is_stats_set for name, c in cols.items() if name != "run_id")
    # Floats other than the time grid are byte-stream split (docs/architecture.md 4).
    assert "BYTE_STREAM_SPLIT" in cols["cost"].encodings
    assert "BYTE_STREAM_SPLIT" not in cols["t"].encodings
    assert "BYTE_STREAM_SPLIT" not in cols["kind"].encodings


def test_an_empty_frame_encodes_with_its_schema() -> None:
    df = pd.DataFrame({"run_id": pd.Series([], dtype="int64"), "t": pd.Series([], dtype=float)})
    back = pq.read_table(io.BytesIO(encode_table(df)))
    assert back.num_rows == 0 and back.schema.names == ["run_id", "t"]
    assert back.schema.field("t").type == pa.float64()
