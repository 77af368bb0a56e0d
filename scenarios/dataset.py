"""Parquet dataset writing, atomic and idempotent (docs/reading.md 5).

Layout of a dataset directory ``DIR``::

    DIR/runs/<shard>.parquet        one row per run
    DIR/events/<shard>.parquet      ...and the other tables, same shard names
    DIR/timeseries/ DIR/detector/ DIR/messages/

A shard is written to a hidden temporary name in the same directory, flushed, then
``os.replace``-d onto its deterministic final name.  A reader (pyarrow ignores files
starting with ``.`` or ``_``) therefore never sees half a file, a crashed writer leaves
only a temporary that the next writer removes, and writing the same shard again
overwrites instead of duplicating.  A single ``desim run`` is a one-run dataset, so the
analysis loaders read both alike.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = [
    "TABLES",
    "atomic_write_bytes",
    "clean_temporaries",
    "encode_table",
    "write_json",
    "write_shard",
    "write_shard_bytes",
]

TABLES = ("runs", "events", "timeseries", "detector", "messages")
_TMP_PREFIX = ".tmp-"


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and an atomic rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f"{_TMP_PREFIX}{path.name}.{os.getpid()}"
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(
        path, (json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n").encode()
    )


def _to_table(df: pd.DataFrame) -> pa.Table:
    return pa.Table.from_pandas(df, preserve_index=False)


def write_shard(out: Path, shard: str, frames: dict[str, pd.DataFrame]) -> None:
    """Write each table's frame of one shard atomically (runs last: it marks completion).

    The `runs` shard is written after the others so that a run listed in `runs` always
    has its events, timeseries and messages on disk (resume trusts `runs`).
    """
    order = [t for t in TABLES if t != "runs" and t in frames] + ["runs"]
    for table in order:
        df = frames.get(table)
        if df is None:
            continue
        final = out / table / f"{shard}.parquet"
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = final.parent / f"{_TMP_PREFIX}{final.name}.{os.getpid()}"
        pq.write_table(_to_table(df), tmp, compression="zstd")
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, final)


def encode_table(table: pd.DataFrame | pa.Table) -> bytes:
    """One table of one shard as zstd-compressed Parquet bytes.

    Sweep workers encode where they ran (compression then runs in parallel, and a remote
    Dask worker needs no shared file system); the driver only writes the bytes.
    """
    if isinstance(table, pd.DataFrame):
        table = _to_table(table)
    # Measured on the Figure 5 sweep: byte-stream-split floats compress ~20% better
    # (times, on a regular grid, stay dictionary-encoded), and min/max statistics of the
    # ~100 `runs` columns cost a third of a small shard; `run_id` keeps them for filters.
    floats = [f.name for f in table.schema if pa.types.is_floating(f.type) and f.name != "t"]
    others = [f.name for f in table.schema if f.name not in floats]
    sink = pa.BufferOutputStream()
    pq.write_table(
        table,
        sink,
        compression="zstd",
        use_dictionary=others,
        use_byte_stream_split=floats or False,
        write_statistics=[c for c in ("run_id",) if c in table.schema.names],
    )
    return sink.getvalue().to_pybytes()


def write_shard_bytes(out: Path, shard: str, blobs: dict[str, bytes]) -> None:
    """Write encoded tables of one shard atomically, `runs` last (see :func:`write_shard`)."""
    for table in [t for t in TABLES if t != "runs" and t in blobs] + ["runs"]:
        if table in blobs:
            atomic_write_bytes(out / table / f"{shard}.parquet", blobs[table])


def clean_temporaries(out: Path) -> int:
    """Remove temporaries left by a crashed writer; returns how many were removed."""
    removed = 0
    if not out.exists():
        return 0
    for p in out.rglob(f"{_TMP_PREFIX}*"):
        p.unlink(missing_ok=True)
        removed += 1
    return removed
