"""scenarios.dataset: atomic, idempotent Parquet and JSON writing (docs/architecture.md 4).

A file appears whole or not at all (written to a ``.tmp-`` name, then renamed), a
shard's `runs` table is written after the others and its manifest last (a shard is
complete iff its manifest verifies), writing a shard again overwrites it, and frames or
their encoded bytes (``desim run`` and sweeps) give the same files.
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
from desim.dataset import MANIFEST_DIR, WriteFailed, verify
from scenarios.dataset import (
    TABLES,
    atomic_write_bytes,
    clean_temporaries,
    encode_table,
    write_json,
    write_shard,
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
    # One definition (desim.dataset) for the writer and the reader.
    assert TABLES is READER_TABLES
    assert TABLES[0] == "runs" and len(set(TABLES)) == len(TABLES)


# --------------------------------------------------------------------------- atomic files


def test_atomic_write_makes_parents_overwrites_and_leaves_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "a" / "b" / "file.bin"
    atomic_write_bytes(path, b"first")
    atomic_write_bytes(path, b"second, longer")
    assert path.read_bytes() == b"second, longer"
    assert _files(tmp_path) == ["a/b/file.bin"]


def test_a_failed_write_keeps_the_old_file_names_the_path_and_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "file.bin"
    atomic_write_bytes(path, b"old")
    monkeypatch.setattr(os, "replace", _ReplaceRecorder(fail_at=0))
    with pytest.raises(WriteFailed, match=f"cannot write {path}") as err:
        atomic_write_bytes(path, b"new")
    monkeypatch.undo()
    assert "\n" not in str(err.value)
    assert path.read_bytes() == b"old"  # never half a file
    assert _files(tmp_path) == ["file.bin"]  # and the temporary is gone


def test_clean_temporaries_removes_only_temporaries(tmp_path: Path) -> None:
    assert clean_temporaries(tmp_path / "missing") == 0
    keep = [
        "runs/chunk-000000.parquet",
        "sweep.json",
        "events/tmp-not-hidden.parquet",
        "events/deep/.tmp-x.99",
        ".tmp-my-notes.txt",
        "mine/.tmp-chunk-000001.parquet.12",
    ]
    drop = [
        "runs/.tmp-chunk-000001.parquet.12",
        ".tmp-sweep.json.3",
        "manifest/.tmp-chunk-000002.json.7",
    ]  # only the names this writer gives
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
def test_the_manifest_is_written_last_and_a_crash_before_it_leaves_no_complete_shard(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, writer: str
) -> None:
    frames = _frames()
    blobs = {t: encode_table(f) for t, f in frames.items()}

    def write(out: Path) -> None:
        write_shard(out, "chunk-000000", frames if writer == "frames" else blobs)

    rec = _ReplaceRecorder()
    monkeypatch.setattr(os, "replace", rec)
    write(tmp_path / "ok")
    assert [p.parent.name for p in rec.targets][-2:] == ["runs", MANIFEST_DIR]
    assert sorted(p.parent.name for p in rec.targets) == sorted([*TABLES, MANIFEST_DIR])
    assert verify(tmp_path / "ok").shards == ("chunk-000000",)
    for k in range(len(TABLES) + 1):  # stop after k renames: the chunk is not complete
        out = tmp_path / f"crash{k}"
        monkeypatch.setattr(os, "replace", _ReplaceRecorder(fail_at=k))
        with pytest.raises(OSError, match="disk full"):
            write(out)
        monkeypatch.undo()
        assert verify(out).shards == ()
        assert clean_temporaries(out) == 0  # the writer removed its own temporary
        assert len(_files(out)) == k


def test_only_the_given_tables_are_written_and_runs_is_required(tmp_path: Path) -> None:
    frames = _frames()
    write_shard(tmp_path / "a", "run-000000", {"runs": frames["runs"], "events": frames["events"]})
    assert _files(tmp_path / "a") == [
        "events/run-000000.parquet", "manifest/run-000000.json", "runs/run-000000.parquet"
    ]  # fmt: skip
    with pytest.raises(ValueError, match="needs the runs table"):
        write_shard(tmp_path / "b", "run-000000", {"events": frames["events"]})


def test_frames_and_their_bytes_give_the_same_files(tmp_path: Path) -> None:
    frames = _frames(5)
    write_shard(tmp_path / "a", "chunk-000000", frames)
    write_shard(tmp_path / "b", "chunk-000000", {t: encode_table(f) for t, f in frames.items()})
    for table, df in frames.items():
        a = tmp_path / "a" / table / "chunk-000000.parquet"
        b = tmp_path / "b" / table / "chunk-000000.parquet"
        assert a.read_bytes() == b.read_bytes()
        pd.testing.assert_frame_equal(pd.read_parquet(a), df)


def test_writing_a_shard_again_overwrites_it(tmp_path: Path) -> None:
    write_shard(tmp_path, "chunk-000000", _frames(3))
    write_shard(tmp_path, "chunk-000001", {t: encode_table(f) for t, f in _frames(2).items()})
    write_shard(tmp_path, "chunk-000000", _frames(4, offset=10))
    write_shard(
        tmp_path, "chunk-000001", {t: encode_table(f) for t, f in _frames(2, offset=20).items()}
    )
    assert len(_files(tmp_path)) == 2 * (len(TABLES) + 1)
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
