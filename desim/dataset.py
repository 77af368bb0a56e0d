"""The dataset format and its integrity: tables, manifests, the writer's lock, the code version.

A dataset directory ``DIR`` (docs/reading.md 5) holds one folder per table, with shards of
the same names in each::

    DIR/runs/<shard>.parquet  DIR/events/...  DIR/timeseries/...  DIR/detector/...
    DIR/messages/...
    DIR/manifest/<shard>.json     written last: the shard is complete iff it verifies
    DIR/sweep.json + DIR/plan.parquet   (a sweep)   or   DIR/run.json (one run)
    DIR/.desim.lock               the writer's lock (see :func:`writer_lock`)

A shard's manifest lists, per table, the row count, the byte size and the SHA-256 of the
file, the run ids it holds and the code version (:func:`code_version`) that computed it.
:func:`verify` checks a directory against its manifests: a shard missing, truncated,
copied over another or altered, a stray file, a plan that is gone, or a format this code
does not read is a :class:`DatasetError` naming the file.  The tables themselves (columns,
types, sort keys) are :mod:`desim.tables`'s; nothing else in the code knows where a table
lives.

Only one process writes a dataset at a time: :func:`writer_lock` holds an exclusive
``flock`` on ``DIR/.desim.lock`` for the writer's whole life.  The kernel releases it when
the holder dies, however it dies, so a stale lock never needs breaking; a second writer
gets a one-line refusal naming the holder's pid.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from desim.tables import SORT_KEYS, TABLES, columns

__all__ = [
    "FORMATS",
    "LOCK_NAME",
    "MANIFEST_DIR",
    "SORT_KEYS",
    "TABLES",
    "DatasetError",
    "DatasetInUse",
    "Verified",
    "WriteFailed",
    "code_version",
    "columns",
    "manifest_for",
    "verify",
    "writer_active",
    "writer_lock",
]

MANIFEST_DIR = "manifest"
LOCK_NAME = ".desim.lock"
#: The format this code writes and reads, by kind (``sweep.json`` / ``run.json`` "format").
#: Version 2 added the manifests; a version-1 dataset has nothing to verify against.
FORMATS = {"sweep": "desim-sweep/2", "run": "desim-run/2"}
_SHARD = re.compile(r"^(chunk|run)-\d{6}$")


class DatasetError(ValueError):
    """A dataset that cannot be trusted or read; ``str(err)`` is one line naming the file."""


class DatasetInUse(DatasetError):
    """Another live process holds the dataset's writer lock."""


class WriteFailed(OSError):
    """A write the file system refused; ``str(err)`` is one line naming the path."""


# ---------------------------------------------------------------------- code version


@lru_cache(maxsize=1)
def code_version() -> str:
    """SHA-256 (16 hex digits) of this code's Python sources (protocol, desim, scenarios,
    analysis), in path order: two processes agree iff they run the same code, whatever
    their install method or git state."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for pkg in ("protocol", "desim", "scenarios", "analysis"):
        for path in sorted((root / pkg).rglob("*.py")):
            h.update(str(path.relative_to(root)).encode() + b"\0")
            h.update(path.read_bytes() + b"\0")
    return h.hexdigest()[:16]


# -------------------------------------------------------------------------- manifests


def _entry(blob: bytes) -> dict[str, Any]:
    rows = pq.ParquetFile(pa.BufferReader(blob)).metadata.num_rows
    return {"rows": int(rows), "bytes": len(blob), "sha256": hashlib.sha256(blob).hexdigest()}


def manifest_for(shard: str, blobs: dict[str, bytes], code: str) -> dict[str, Any]:
    """The manifest of one shard from its encoded tables (``runs`` among them)."""
    if not _SHARD.match(shard):
        raise ValueError(f"shard must be chunk-NNNNNN or run-NNNNNN, got {shard!r}")
    if "runs" not in blobs:
        raise ValueError(f"shard {shard}: a manifest needs the runs table")
    ids = pq.read_table(pa.BufferReader(blobs["runs"]), columns=["run_id"]).column(0)
    run_ids = sorted(int(x) for x in ids.to_pylist())
    return {
        "shard": shard,
        "code_version": code,
        "run_ids": [run_ids[0], run_ids[-1]] if run_ids else [],
        "n_runs": len(run_ids),
        "tables": {t: _entry(blobs[t]) for t in TABLES if t in blobs},
    }


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class Verified:
    """What :func:`verify` found: the verified shards and every problem (one line each).

    ``files`` maps a table to its verified shard paths; ``bad`` maps a shard to the problem
    that disqualifies it (missing, altered, truncated file); ``stray`` lists files in a
    table folder that no manifest lists (a shard being written, cut short, or not ours).
    """

    files: dict[str, tuple[Path, ...]]
    manifests: dict[str, dict[str, Any]]
    bad: dict[str, str]
    stray: tuple[Path, ...]
    meta: dict[str, Any] | None

    @property
    def shards(self) -> tuple[str, ...]:
        return tuple(sorted(s for s in self.manifests if s not in self.bad))

    def first_problem(self) -> str | None:
        if self.bad:
            shard = sorted(self.bad)[0]
            return self.bad[shard]
        if self.stray:
            return f"{self.stray[0]}: not listed in any manifest (a stray or unfinished shard)"
        return None


def _read_meta(root: Path) -> dict[str, Any] | None:
    for name, kind in (("sweep.json", "sweep"), ("run.json", "run")):
        path = root / name
        if path.is_file():
            try:
                meta = json.loads(path.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise DatasetError(f"{path}: unreadable ({exc})") from None
            found = meta.get("format") if isinstance(meta, dict) else None
            if found != FORMATS[kind]:
                raise DatasetError(
                    f"{path}: format {found!r}, this code reads {FORMATS[kind]!r} "
                    "(written by another desim version: re-run it with this one)"
                )
            return {**meta, "kind": kind}
    return None


def verify(root: Path, *, deep: bool = True) -> Verified:
    """Check ``root`` against its manifests (``deep``: also each file's SHA-256).

    Raises :class:`DatasetError` for what no shard-level repair can fix: an unreadable
    or foreign ``sweep.json`` / ``run.json``, a sweep without ``plan.parquet``, a table
    folder with shards but no manifest at all.  Everything else is reported in the result.
    """
    root = Path(root)
    meta = _read_meta(root)
    manifests: dict[str, dict[str, Any]] = {}
    mdir = root / MANIFEST_DIR
    if mdir.is_dir():
        for path in sorted(mdir.glob("*.json")):
            try:
                m = json.loads(path.read_text())
                manifests[str(m["shard"])] = m
            except (OSError, ValueError, KeyError, TypeError) as exc:
                raise DatasetError(f"{path}: unreadable manifest ({exc})") from None
    bad: dict[str, str] = {}
    files: dict[str, list[Path]] = {t: [] for t in TABLES}
    for shard, m in manifests.items():
        for table, want in m["tables"].items():
            path = root / table / f"{shard}.parquet"
            try:
                size = path.stat().st_size
            except FileNotFoundError:
                bad[shard] = f"{path}: missing (listed in {MANIFEST_DIR}/{shard}.json)"
                break
            if size != want["bytes"]:
                said = want["bytes"]
                bad[shard] = f"{path}: {size} bytes, its manifest says {said} (truncated?)"
                break
            if deep and _sha256(path) != want["sha256"]:
                bad[shard] = f"{path}: content differs from its manifest (altered or copied over)"
                break
        else:
            for table in m["tables"]:
                files[table].append(root / table / f"{shard}.parquet")
    listed = {(t, s) for s, m in manifests.items() for t in m["tables"]}
    stray = []
    for table in TABLES:
        folder = root / table
        if folder.is_dir():
            for path in sorted(folder.iterdir()):
                if path.name.startswith((".", "_")):
                    continue  # a writer's temporary (pyarrow ignores these too)
                if (table, path.stem) not in listed or path.suffix != ".parquet":
                    stray.append(path)
    if stray and not manifests and meta is None and (root / "scenario.json").is_file():
        raise DatasetError(f"{root}: a desim run without {MANIFEST_DIR}/ (an older desim's)")
    if meta is not None and meta["kind"] == "sweep" and not (root / "plan.parquet").is_file():
        raise DatasetError(f"{root / 'plan.parquet'}: missing (desim sweep --resume restores it)")
    return Verified({t: tuple(ps) for t, ps in files.items()}, manifests, bad, tuple(stray), meta)


# ------------------------------------------------------------------------------ lock


@contextlib.contextmanager
def writer_lock(root: Path, command: str = "") -> Iterator[None]:
    """Hold ``root``'s exclusive writer lock (creating ``root``) or raise DatasetInUse."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    path = root / LOCK_NAME
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            raise DatasetInUse(
                f"{root}: in use by {holder}; wait for it to finish or use another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}{f' ({command})' if command else ''}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the flock


def writer_active(root: Path) -> bool:
    """Whether a live process holds ``root``'s writer lock (a sweep still writing)."""
    path = Path(root) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False
