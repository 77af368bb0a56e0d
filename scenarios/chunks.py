"""One chunk of a sweep, as a worker runs it: its task, its runs, its tables as bytes.

A chunk is a contiguous block of a plan's run ids (:mod:`scenarios.sweep`).  A worker
gets a :class:`ChunkTask` (picklable, no file system access), simulates each run (a
run that raises becomes a ``status = "error"`` row with its traceback and the replay
command) and returns a :class:`ChunkOutput`: the five tables encoded as zstd Parquet
bytes with the fixed ``runs`` schema (:data:`RUN_COLUMNS`), which the driver alone
writes (:mod:`scenarios.runner`).  The execution engines are in :mod:`scenarios.engines`.
"""

from __future__ import annotations

import os
import shlex
import signal
import threading
import time
import traceback
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from desim.dataset import code_version
from desim.tables import TABLES, empty, runs_table
from scenarios.dataset import encode_table
from scenarios.plan import PlannedRun
from scenarios.sweep import build_scenario

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "ChunkOutput",
    "ChunkTask",
    "run_chunk",
    "runs_table",
    "shard_name",
    "worker_init",
]

_ORPHAN_POLL_S = 0.5  # how soon an orphaned worker notices


@dataclass(frozen=True)
class ChunkTask:
    """Everything a worker needs to run one chunk (picklable, no file system access)."""

    chunk: int
    base: dict[str, Any]
    runs: tuple[PlannedRun, ...]
    root_seed: int
    baseline: bool
    columns: tuple[tuple[str, str], ...]
    replay_dir: str

    @property
    def shard(self) -> str:
        return shard_name(self.chunk)


@dataclass(frozen=True)
class ChunkOutput:
    """A chunk's tables as Parquet bytes, its run statuses and its compute time."""

    chunk: int
    blobs: dict[str, bytes]
    statuses: tuple[str, ...]
    errors: tuple[tuple[int, str], ...]
    compute_s: float
    code: str = ""  # desim.dataset.code_version() of the worker that computed it


def shard_name(chunk: int) -> str:
    return f"chunk-{chunk:06d}"


def worker_init(driver: int | None = None) -> None:
    """Set up a pool worker: Ctrl-C left to the driver, and exit once the driver is gone.

    ``driver`` is the driver's pid, passed at spawn time: a worker still starting up when
    its driver dies must not mistake its new parent for the driver.
    """
    # The driver owns Ctrl-C: it terminates workers itself, so they must not die on it
    # mid-chunk with a traceback each.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A driver killed outright (SIGKILL, OOM) cannot terminate its workers: each one
    # watches its parent and exits as soon as it is gone (re-parented), instead of
    # blocking on a dead pipe for minutes.
    parent = os.getppid() if driver is None else driver
    if os.getppid() != parent:
        os._exit(70)

    def watch() -> None:
        while True:
            time.sleep(_ORPHAN_POLL_S)
            if os.getppid() != parent:
                os._exit(70)

    threading.Thread(target=watch, name="desim-orphan-watch", daemon=True).start()


def _run_one(task: ChunkTask, pr: PlannedRun) -> tuple[dict[str, Any], dict | None]:
    from desim.engine import simulate
    from desim.rng import run_seed_sequence

    t0 = time.perf_counter()
    sc = None
    try:
        sc = build_scenario(task.base, pr.params, f"run {pr.run_id}")
        seq = run_seed_sequence(task.root_seed, pr.run_id)
        res = simulate(
            sc, task.root_seed, run_id=pr.run_id, seed_sequence=seq, baseline=task.baseline
        )
        row = dict(res.run)
        tables = {"events": res.events, "timeseries": res.timeseries,
                  "detector": res.detector, "messages": res.messages}  # fmt: skip
    except Exception as exc:
        row = {
            "run_id": pr.run_id,
            "seed": task.root_seed,
            "status": "error",
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(),
            "replay": f"desim replay {shlex.quote(task.replay_dir)} {pr.run_id}",
            "wall_s": time.perf_counter() - t0,
        }
        if sc is not None:
            flat = {k: v for k, v in sc.flat().items() if k not in ("name", "seed", "description")}
            row |= flat | {"scenario": sc.name, "n_vehicles": sc.fleet.size, "help": sc.help}
        tables = None
    row |= {"point": pr.point, "replicate": pr.replicate, "swarm": pr.swarm}
    return row, tables


def run_chunk(task: ChunkTask) -> ChunkOutput:
    """Run one chunk's runs in order and encode its shard (the worker's whole job)."""
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    import pandas as pd  # lazily: a sweep worker starts without pandas

    parts: dict[str, list[pd.DataFrame]] = {t: [] for t in TABLES if t != "runs"}
    for pr in task.runs:
        row, tables = _run_one(task, pr)
        rows.append(row)
        if tables is not None:
            for name, frames in parts.items():
                if len(tables[name]):
                    frames.append(tables[name])
    blobs = {
        name: encode_table(pd.concat(frames, ignore_index=True) if frames else empty(name))
        for name, frames in parts.items()
    }
    blobs["runs"] = encode_table(runs_table(rows, task.columns))
    errors = tuple((r["run_id"], r["error"]) for r in rows if r["status"] == "error")
    statuses = tuple(str(r["status"]) for r in rows)
    return ChunkOutput(
        task.chunk, blobs, statuses, errors, time.perf_counter() - t0, code_version()
    )
