"""Writing datasets: atomic, idempotent, one writer for sweeps and single runs.

The format (tables, manifests, lock, code version) is :mod:`desim.dataset`'s.  A shard's
tables are written each to a hidden temporary in its table's folder, flushed, then
``os.replace``-d onto their deterministic final names, ``runs`` last, and its manifest
after them all: a shard is complete iff its manifest verifies, a crashed writer leaves
only temporaries that the next writer removes (its own names only), and writing the same
shard again overwrites instead of duplicating.  ``desim run`` writes a one-run dataset
through the same :func:`write_shard`, so readers see one format.

A failed write (disk full, read-only file system, file-size limit, permission) raises
:class:`WriteFailed`: one line naming the path; what was written before stays valid and a
resume carries on from it.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pyarrow as pa
import pyarrow.parquet as pq

from desim.dataset import MANIFEST_DIR, TABLES, WriteFailed, code_version, manifest_for

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "TABLES",
    "WriteFailed",
    "atomic_write_bytes",
    "clean_temporaries",
    "encode_table",
    "is_own_temporary",
    "write_json",
    "write_shard",
]

_TMP_PREFIX = ".tmp-"
# The temporaries this module names (``.tmp-<final name>.<pid>``), per folder kind: only
# these are ever removed, so a user's own ``.tmp-*`` files are left alone.
_OWN_TMP = {
    "top": re.compile(r"^\.tmp-(sweep\.json|run\.json|scenario\.json|plan\.parquet)\.\d+$"),
    "table": re.compile(r"^\.tmp-(chunk|run)-\d{6}\.parquet\.\d+$"),
    "manifest": re.compile(r"^\.tmp-(chunk|run)-\d{6}\.json\.\d+$"),
}


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and an atomic rename."""
    tmp = path.parent / f"{_TMP_PREFIX}{path.name}.{os.getpid()}"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        with_tmp = tmp.exists()
        if with_tmp:
            try:
                tmp.unlink()
            except OSError:
                pass
        raise WriteFailed(exc.errno, f"cannot write {path}: {exc.strerror or exc}") from None


def write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(
        path, (json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n").encode()
    )


def encode_table(table: pd.DataFrame | pa.Table) -> bytes:
    """One table of one shard as zstd-compressed Parquet bytes.

    Sweep workers encode where they ran (compression then runs in parallel, and a remote
    Dask worker needs no shared file system); the driver only writes the bytes.
    """
    import pandas as pd  # lazily: a sweep worker starts without pandas

    if isinstance(table, pd.DataFrame):
        table = pa.Table.from_pandas(table, preserve_index=False)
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


def write_shard(
    out: Path,
    shard: str,
    tables: Mapping[str, pd.DataFrame | pa.Table | bytes],
    code: str | None = None,
) -> dict[str, Any]:
    """Write one shard's tables (frames, Arrow tables or bytes), ``runs`` last, then its manifest.

    ``code``: the code version that computed the tables (a sweep passes its worker's;
    default this process's).  Returns the manifest.
    """
    blobs = {t: v if isinstance(v, bytes) else encode_table(v) for t, v in tables.items()}
    manifest = manifest_for(shard, blobs, code or code_version())
    for table in [t for t in TABLES if t != "runs" and t in blobs] + ["runs"]:
        atomic_write_bytes(out / table / f"{shard}.parquet", blobs[table])
    write_json(out / MANIFEST_DIR / f"{shard}.json", manifest)
    return manifest


def is_own_temporary(out: Path, path: Path) -> bool:
    """Whether ``path`` (in ``out`` or one of its table or manifest folders) is a temporary
    this module names, the only kind :func:`clean_temporaries` removes."""
    folder = path.parent.name if path.parent != out else None
    kind = "top" if folder is None else "manifest" if folder == MANIFEST_DIR else "table"
    if folder is not None and (path.parent.parent != out or folder not in (*TABLES, MANIFEST_DIR)):
        return False
    return bool(_OWN_TMP[kind].match(path.name))


def clean_temporaries(out: Path) -> int:
    """Remove the temporaries a crashed writer of this module left; returns how many."""
    removed = 0
    folders = [(out, "top"), (out / MANIFEST_DIR, "manifest")]
    folders += [(out / t, "table") for t in TABLES]
    for folder, kind in folders:
        if not folder.is_dir():
            continue
        for p in folder.iterdir():
            if _OWN_TMP[kind].match(p.name):
                p.unlink(missing_ok=True)
                removed += 1
    return removed
