"""The sweep runner: local processes or Dask, chunked, crash-safe, resumable (docs/reading.md 5).

A sweep's plan (:mod:`scenarios.sweep`) is cut into chunks of contiguous run ids.  A
worker runs one chunk and returns its five tables already encoded as zstd Parquet bytes;
the driver alone writes them, atomically, under the chunk's deterministic name
(``runs/chunk-000012.parquet``, ...), ``runs`` last.  Hence

* a chunk is complete iff its ``runs`` shard exists, and ``--resume`` (or re-running the
  same command) runs exactly the incomplete chunks, overwriting any leftover shards;
* a run that raises becomes a ``status = "error"`` row (exception, traceback and the
  ``desim replay DIR RUN_ID`` command) and the chunk goes on;
* Ctrl-C (or SIGTERM) never interrupts a shard write: workers are terminated, no partial
  file remains, and the message says how to resume;
* each run depends only on (base scenario, its parameters, root seed, run id), so the
  local engine and Dask give the same tables bit for bit (only ``wall_s`` differs).

Engines: ``workers=0`` runs in this process (debugging), ``workers=N`` uses N spawned
processes, ``scheduler="tcp://host:port"`` an existing Dask cluster (its workers must
import this same code), ``dask_local=N`` a loopback ``distributed.LocalCluster``.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from scenarios.dataset import (
    TABLES,
    atomic_write_bytes,
    clean_temporaries,
    encode_table,
    write_json,
    write_shard_bytes,
)
from scenarios.sweep import (
    Plan,
    PlannedRun,
    SweepError,
    SweepSpec,
    build_scenario,
    load_spec,
    make_plan,
)

__all__ = [
    "ChunkOutput",
    "ChunkTask",
    "SweepFailed",
    "SweepInterrupted",
    "SweepReport",
    "run_chunk",
    "run_sweep",
    "sweep",
]

FORMAT = "desim-sweep/1"
_STR = pa.large_string()  # what pandas' "string" dtype becomes, so shards agree
#: `runs` columns the engine and the runner produce, with fixed types: error rows (mostly
#: nulls) and empty lists must not change a shard's schema.
RUN_COLUMNS: dict[str, pa.DataType] = {
    "run_id": pa.int64(),
    "point": pa.int64(),
    "replicate": pa.int64(),
    "seed": pa.int64(),
    "status": _STR,
    "scenario": _STR,
    "n_vehicles": pa.int64(),
    "help": pa.bool_(),
    "initial_cost": pa.float64(),
    "final_cost": pa.float64(),
    "no_help_final_cost": pa.float64(),
    "faults_injected": pa.int64(),
    "detection_latencies": pa.list_(pa.float64()),
    "detection_latency_mean": pa.float64(),
    "detection_latency_max": pa.float64(),
    "detections": pa.int64(),
    "false_alarms": pa.int64(),
    "missed_detections": pa.int64(),
    **{
        f"messages_{fate}": pa.int64()
        for fate in (
            "delivered",
            "dropped_loss",
            "dropped_partition",
            "dropped_range",
            "duplicated",
            "undeliverable",
            "sent",
        )
    },
    "event_digest": _STR,
    "n_events": pa.int64(),
    "wall_s": pa.float64(),
    "error": _STR,
    "traceback": _STR,
    "replay": _STR,
    "swarm": _STR,
}
_TAGS = {"bool": pa.bool_(), "int64": pa.int64(), "float64": pa.float64(), "string": _STR}


class SweepInterrupted(Exception):
    """The sweep was stopped (Ctrl-C / SIGTERM); ``str()`` says how to resume."""


class SweepFailed(RuntimeError):
    """The engine failed (a worker process died, the cluster went away); finished chunks
    are kept and ``str()`` says how to resume."""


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


@dataclass(frozen=True)
class SweepReport:
    """Outcome of one :func:`sweep` call; counts are over the whole dataset."""

    out: Path
    name: str
    source: str
    planned: int
    complete: int
    ran: int
    ok: int
    error: int
    violation: int
    wall_s: float
    errors: tuple[tuple[int, str], ...] = field(default=())

    @property
    def remaining(self) -> int:
        return self.planned - self.complete

    def resume_command(self) -> str:
        # the source already carries its --set overrides, quoted
        src = self.source if " --set " in self.source else shlex.quote(self.source)
        return f"desim sweep {src} --out {shlex.quote(str(self.out))}"


def shard_name(chunk: int) -> str:
    return f"chunk-{chunk:06d}"


# --------------------------------------------------------------------------- worker side


def _worker_init() -> None:
    # The driver owns Ctrl-C: it terminates workers itself, so they must not die on it
    # mid-chunk with a traceback each.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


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
            flat = {k: v for k, v in sc.flat().items() if k not in ("name", "seed")}
            row |= flat | {"scenario": sc.name, "n_vehicles": sc.fleet.size, "help": sc.help}
        tables = None
    row |= {"point": pr.point, "replicate": pr.replicate, "swarm": pr.swarm}
    return row, tables


def _coerce(value: Any, typ: pa.DataType) -> Any:
    if value is None:
        return None
    if typ == _STR and not isinstance(value, str):
        return str(value)
    if typ == pa.int64() and isinstance(value, float):
        return int(value) if value.is_integer() else None
    return value


def _infer(values: list[Any]) -> pa.DataType:
    kinds = {type(v) for v in values if v is not None}
    if kinds <= {bool}:
        return pa.bool_() if kinds else _STR
    if kinds <= {int}:
        return pa.int64()
    if kinds <= {int, float}:
        return pa.float64()
    if kinds <= {list}:
        return pa.list_(pa.float64())
    return _STR


def runs_table(rows: list[dict[str, Any]], columns: tuple[tuple[str, str], ...]) -> pa.Table:
    """The `runs` shard with the fixed schema: known columns, then the plan's parameters.

    Columns unknown to :data:`RUN_COLUMNS` and to the plan (figures a newer engine adds)
    are appended, sorted, with a type inferred from this chunk's values.
    """
    params = {k: _TAGS[t] for k, t in columns if k not in RUN_COLUMNS}
    schema: dict[str, pa.DataType] = dict(RUN_COLUMNS)
    extra = sorted({k for r in rows for k in r} - schema.keys() - params.keys())
    for k in extra:
        schema[k] = _infer([r.get(k) for r in rows])
    schema |= params
    arrays = []
    for name, typ in schema.items():
        values = [_coerce(r.get(name), typ) for r in rows]
        try:
            arrays.append(pa.array(values, type=typ))
        except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError):
            arrays.append(pa.array([None if v is None else str(v) for v in values], type=_STR))
    return pa.Table.from_arrays(arrays, names=list(schema))


def _empty(table: str) -> pd.DataFrame:
    from desim.engine import MESSAGE_COLUMNS
    from desim.recording import DETECTOR_COLUMNS, EVENT_COLUMNS, TIMESERIES_COLUMNS

    cols = {
        "events": EVENT_COLUMNS,
        "timeseries": TIMESERIES_COLUMNS,
        "detector": DETECTOR_COLUMNS,
        "messages": MESSAGE_COLUMNS,
    }[table]
    return pd.DataFrame({c: pd.Series(dtype=t) for c, t in cols.items()})


def run_chunk(task: ChunkTask) -> ChunkOutput:
    """Run one chunk's runs in order and encode its shard (the worker's whole job)."""
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    parts: dict[str, list[pd.DataFrame]] = {t: [] for t in TABLES if t != "runs"}
    for pr in task.runs:
        row, tables = _run_one(task, pr)
        rows.append(row)
        if tables is not None:
            for name, frames in parts.items():
                if len(tables[name]):
                    frames.append(tables[name])
    blobs = {
        name: encode_table(pd.concat(frames, ignore_index=True) if frames else _empty(name))
        for name, frames in parts.items()
    }
    blobs["runs"] = encode_table(runs_table(rows, task.columns))
    errors = tuple((r["run_id"], r["error"]) for r in rows if r["status"] == "error")
    statuses = tuple(str(r["status"]) for r in rows)
    return ChunkOutput(task.chunk, blobs, statuses, errors, time.perf_counter() - t0)


# --------------------------------------------------------------------------- engines

_WINDOW = 2  # chunks in flight per worker: one running, one queued so none idles


def _take(it: Iterator[ChunkTask], n: int) -> list[ChunkTask]:
    return [t for _, t in zip(range(n), it, strict=False)]


class _Inline:
    def __init__(self) -> None:
        self.workers = 1

    def run(self, tasks: list[ChunkTask]) -> Iterator[ChunkOutput]:
        for task in tasks:
            yield run_chunk(task)

    def close(self, terminate: bool = False) -> None:
        pass


class _Local:
    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.closed = False
        self.pool = ProcessPoolExecutor(
            workers, mp_context=mp.get_context("spawn"), initializer=_worker_init
        )

    def run(self, tasks: list[ChunkTask]) -> Iterator[ChunkOutput]:
        # A bounded window of submitted chunks, so finished results (Parquet bytes) are
        # dropped as soon as written instead of accumulating with their futures.
        todo = iter(tasks)
        pending: set[Any] = set()
        while True:
            while len(pending) < _WINDOW * self.workers and (task := next(todo, None)):
                pending.add(self.pool.submit(run_chunk, task))
            if not pending:
                return
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield fut.result()

    def close(self, terminate: bool = False) -> None:
        if self.closed:
            return
        self.closed = True
        if terminate:
            # Python 3.11 has no public way to kill pool workers mid-task.
            procs = list((getattr(self.pool, "_processes", None) or {}).values())
            for proc in procs:
                proc.terminate()
            for proc in procs:
                proc.join(timeout=10)
        self.pool.shutdown(wait=not terminate, cancel_futures=True)


class _Dask:
    def __init__(self, scheduler: str | None, n_local: int | None) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise SweepError("Dask engine needs `pip install 'desim[dask]'`") from None
        self.cluster = None
        if scheduler is not None:
            try:
                self.client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise SweepError(f"--scheduler {scheduler!r}: cannot connect: {exc}") from None
        else:
            import logging

            self.cluster = LocalCluster(
                n_workers=n_local,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            self.client = Client(self.cluster)
        self.workers = max(1, len(self.client.scheduler_info()["workers"]))
        self.window = _WINDOW * self.workers
        self.futures: set = set()

    def run(self, tasks: list[ChunkTask]) -> Iterator[ChunkOutput]:
        from distributed import as_completed as dask_completed

        todo = iter(tasks)
        first = [self.client.submit(run_chunk, t, pure=False) for t in _take(todo, self.window)]
        self.futures = set(first)
        ready = dask_completed(first)
        for fut in ready:
            out = fut.result()
            fut.release()
            self.futures.discard(fut)
            for task in _take(todo, 1):
                nxt = self.client.submit(run_chunk, task, pure=False)
                self.futures.add(nxt)
                ready.add(nxt)
            yield out

    def close(self, terminate: bool = False) -> None:
        with contextlib.suppress(Exception):
            if self.futures:
                self.client.cancel(list(self.futures))
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()


def _engine(workers: int | None, scheduler: str | None, dask_local: int | None, n_tasks: int):
    if scheduler is not None and dask_local is not None:
        raise SweepError("--scheduler and --dask-local are exclusive")
    if workers is not None and (scheduler is not None or dask_local is not None):
        raise SweepError("--workers applies to local processes, not to Dask")
    if dask_local is not None and dask_local < 1:
        raise SweepError(f"--dask-local must be >= 1, got {dask_local}")
    if scheduler is not None or dask_local is not None:
        return _Dask(scheduler, dask_local)
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    if workers < 0:
        raise SweepError(f"--workers must be >= 0, got {workers}")
    return _Inline() if workers == 0 else _Local(max(1, min(workers, n_tasks)))


@contextlib.contextmanager
def _signals_deferred() -> Iterator[None]:
    """Hold SIGINT/SIGTERM during a shard write, then raise KeyboardInterrupt."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    hit: list[int] = []
    old = {s: signal.signal(s, lambda n, f: hit.append(n)) for s in _STOP}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        if hit:
            raise KeyboardInterrupt


_STOP = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


# --------------------------------------------------------------------------- the dataset


def _versions() -> tuple[dict[str, Any], dict[str, str]]:
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = None
    try:
        own = metadata.version("desim")
    except metadata.PackageNotFoundError:
        own = None
    pkgs = {"python": sys.version.split()[0]}
    for name in (
        "numpy",
        "scipy",
        "shapely",
        "networkx",
        "simpy",
        "pandas",
        "pyarrow",
        "pydantic",
        "dask",
        "distributed",
    ):
        with contextlib.suppress(metadata.PackageNotFoundError):
            pkgs[name] = metadata.version(name)
    return {"desim": own, "git": commit}, pkgs


def _identity(plan: Plan) -> dict[str, Any]:
    """The part of ``sweep.json`` a resume must match (JSON-normalized)."""
    ident = {
        "spec": plan.spec.model_dump(mode="json"),
        "base_source": plan.source,
        "root_seed": plan.root_seed,
        "planned": plan.planned,
        "chunk_size": plan.chunk_size,
        "plan_digest": plan.digest(),
    }
    return json.loads(json.dumps(ident, sort_keys=True))


_IDENTITY_ORDER = ("spec", "base_source", "root_seed", "planned", "chunk_size", "plan_digest")


def _first_difference(a: Any, b: Any, where: str = "") -> str | None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            d = _first_difference(a.get(k), b.get(k), f"{where}.{k}" if where else k)
            if d:
                return d
        return None
    if a != b:
        return f"{where or 'value'}: {a!r} in sweep.json, {b!r} now"[:300]
    return None


def _prepare(out: Path, plan: Plan, source: str, resume: bool) -> dict[str, Any] | None:
    """Check ``out`` against the plan; returns its ``sweep.json`` if it holds this sweep."""
    meta_path = out / "sweep.json"
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out {str(out)!r}: exists and is not a directory")
    if meta_path.is_file():
        try:
            stored = json.loads(meta_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise SweepError(f"{meta_path}: unreadable: {exc}") from None
        now = _identity(plan)
        diff = None
        for key in _IDENTITY_ORDER:  # the cause (spec) before its effects (digest)
            diff = diff or _first_difference(stored.get(key), now[key], key)
        if diff is not None:
            raise SweepError(f"{out}: holds a different sweep ({diff}); use another --out")
        return stored
    if resume:
        raise SweepError(f"--resume: {str(out)!r} holds no sweep.json to resume")
    if out.is_dir() and any(out.iterdir()):
        raise SweepError(f"--out {str(out)!r}: not empty and not a sweep dataset")
    return None


def _stored_base(out: Path, stored: dict[str, Any]) -> tuple[dict, tuple[tuple[str, str], ...]]:
    """A resumed sweep runs its stored resolved base, so all chunks share one configuration."""
    from scenarios.loader import ScenarioError, load_dict

    try:
        load_dict(stored["base_scenario"], f"{out}/sweep.json: base_scenario")
    except ScenarioError as exc:
        raise SweepError(f"cannot resume with this code: {exc}") from None
    code, _ = _versions()
    if stored.get("code_version") != code:
        print(
            f"desim sweep: note: {out} was started by code {stored.get('code_version')}, "
            f"resuming with {code}",
            file=sys.stderr,
        )
    return stored["base_scenario"], tuple((k, t) for k, t in stored["param_columns"])


def _write_metadata(out: Path, plan: Plan, source: str) -> None:
    code, pkgs = _versions()
    meta = _identity(plan) | {
        "format": FORMAT,
        "base_scenario": plan.base,
        "name": plan.spec.name,
        "source": source,
        "base_label": plan.base_label,
        "n_chunks": plan.n_chunks,
        "param_columns": [list(c) for c in plan.columns],  # a list: JSON keys get sorted
        "code_version": code,
        "packages": pkgs,
    }
    out.mkdir(parents=True, exist_ok=True)
    # plan first: a sweep.json always has its plan next to it.
    atomic_write_bytes(out / "plan.parquet", encode_table(plan.frame()))
    write_json(out / "sweep.json", meta)


def _complete_chunks(out: Path, plan: Plan) -> set[int]:
    names = {shard_name(c): c for c in range(plan.n_chunks)}
    runs_dir = out / "runs"
    if not runs_dir.is_dir():
        return set()
    return {names[p.stem] for p in runs_dir.glob("chunk-*.parquet") if p.stem in names}


def _drop_incomplete(out: Path, plan: Plan, complete: set[int]) -> None:
    # Shards of a chunk whose `runs` shard is missing were cut short (e.g. SIGKILL between
    # two tables): remove them so no reader sees events of runs the `runs` table lacks.
    for table in TABLES:
        d = out / table
        if d.is_dir():
            for p in d.glob("chunk-*.parquet"):
                c = int(p.stem.split("-")[1]) if p.stem.split("-")[1].isdigit() else -1
                if c not in complete:
                    p.unlink(missing_ok=True)


def _status_counts(out: Path, chunks: set[int]) -> tuple[dict[str, int], list[tuple[int, str]]]:
    counts = {"ok": 0, "error": 0, "violation": 0}
    errors: list[tuple[int, str]] = []
    for c in sorted(chunks):
        path = out / "runs" / f"{shard_name(c)}.parquet"
        df = pq.read_table(path, columns=["run_id", "status", "error"]).to_pandas()
        for status, n in df["status"].value_counts().items():
            counts[str(status)] = counts.get(str(status), 0) + int(n)
        bad = df[df["status"] == "error"]
        errors += [(int(r), str(e)) for r, e in zip(bad["run_id"], bad["error"], strict=True)]
    return counts, errors


# --------------------------------------------------------------------------- the API


def sweep(
    spec_or_path: SweepSpec | str | Path | dict[str, Any],
    out: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    dask_local: int | None = None,
    resume: bool = False,
    limit: int | None = None,
    progress: bool = True,
) -> Path:
    """Run (or complete) a sweep into the dataset directory ``out``; returns ``out``.

    See :func:`run_sweep`, which also returns the counts.  Local workers are spawned
    processes: a script calling this must guard it with ``if __name__ == "__main__":``.
    """
    return run_sweep(spec_or_path, out, workers, scheduler, dask_local, resume, limit, progress).out


def run_sweep(
    spec_or_path: SweepSpec | str | Path | dict[str, Any],
    out: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    dask_local: int | None = None,
    resume: bool = False,
    limit: int | None = None,
    progress: bool = True,
    overrides: list[str] | None = None,
) -> SweepReport:
    """Plan, check ``out``, run the missing chunks and report.

    Parameters
    ----------
    spec_or_path : a :class:`SweepSpec`, a spec table, a built-in sweep name or a path.
    overrides : ``dotted.key=value`` appended to the spec's ``set`` (every run gets them;
        the plan, and so a resume, depends on them).
    workers : local processes (default: the usable cores; 0 runs in this process).
    scheduler, dask_local : run on Dask (an existing scheduler, or N loopback workers).
    resume : require ``out`` to hold this sweep already (it is resumed either way).
    limit : run only the first missing chunks covering at least ``limit`` runs.

    Raises
    ------
    SweepError : bad input (nothing written).  SweepInterrupted : Ctrl-C / SIGTERM.
    """
    t0 = time.perf_counter()
    if isinstance(spec_or_path, SweepSpec):
        spec, where, source = spec_or_path, None, spec_or_path.name
    else:
        spec, where = load_spec(spec_or_path)
        source = str(spec_or_path) if not isinstance(spec_or_path, dict) else spec.name
    if overrides:
        spec = spec.model_copy(update={"set": [*spec.set, *overrides]})
        source = " ".join([shlex.quote(source), *(f"--set {shlex.quote(o)}" for o in overrides)])
    if limit is not None and limit < 1:
        raise SweepError(f"--limit must be >= 1, got {limit}")
    plan = make_plan(spec, where, label=source)
    out = Path(out)
    stored = _prepare(out, plan, source, resume)
    base, columns = plan.base, plan.columns
    if stored is not None:
        base, columns = _stored_base(out, stored)
    complete = _complete_chunks(out, plan) if stored is not None else set()
    todo = [c for c in range(plan.n_chunks) if c not in complete]
    if limit is not None:
        picked, n = [], 0
        for c in todo:
            if n >= limit:
                break
            picked.append(c)
            n += len(plan.chunk_runs(c))
        todo = picked
    engine = _engine(workers, scheduler, dask_local, len(todo)) if todo else _Inline()
    try:
        if stored is None:
            _write_metadata(out, plan, source)
        clean_temporaries(out)
        _drop_incomplete(out, plan, complete)
        counts, errors = _status_counts(out, complete)
        replay_dir = str(out.resolve())
        tasks = [
            ChunkTask(c, base, plan.chunk_runs(c), plan.root_seed, spec.baseline, columns,
                      replay_dir)
            for c in todo
        ]  # fmt: skip
        done = sum(len(plan.chunk_runs(c)) for c in complete)
        ran = _drive(engine, tasks, out, plan, done, counts, errors, progress, source)
    except BaseException:
        engine.close(terminate=True)
        raise
    engine.close()
    complete_now = done + ran
    return SweepReport(
        out=out,
        name=spec.name,
        source=source,
        planned=plan.planned,
        complete=complete_now,
        ran=ran,
        ok=counts.get("ok", 0),
        error=counts.get("error", 0),
        violation=counts.get("violation", 0),
        wall_s=time.perf_counter() - t0,
        errors=tuple(sorted(errors)),
    )


def _drive(
    engine: Any,
    tasks: list[ChunkTask],
    out: Path,
    plan: Plan,
    done: int,
    counts: dict[str, int],
    errors: list[tuple[int, str]],
    progress: bool,
    source: str,
) -> int:
    from tqdm import tqdm

    bar = tqdm(
        total=plan.planned,
        initial=done,
        unit="run",
        desc=plan.spec.name,
        file=sys.stderr,
        disable=not progress or not tasks,
        smoothing=0.1,
        mininterval=0.5,
    )
    ran = 0

    def postfix() -> None:
        keys = ("ok", "error", "violation")  # positional dict: tqdm sorts keyword postfixes
        bar.set_postfix({k: counts.get(k, 0) for k in keys}, refresh=False)

    postfix()

    def where() -> str:
        src = source if " --set " in source else shlex.quote(source)
        cmd = f"desim sweep {src} --out {shlex.quote(str(out))} --resume"
        return f"{done + ran} of {plan.planned} runs complete in {out}; resume with: {cmd}"

    try:
        with _sigterm_as_interrupt():
            outputs = engine.run(tasks)
            while True:
                try:
                    output = next(outputs, None)
                except Exception as exc:  # from a worker or the cluster, not our writes
                    engine.close(terminate=True)
                    name = type(exc).__name__
                    raise SweepFailed(f"engine failed ({name}: {exc}); {where()}") from exc
                if output is None:
                    break
                with _signals_deferred():  # a stop request waits for the whole shard
                    write_shard_bytes(out, shard_name(output.chunk), output.blobs)
                    for status in output.statuses:
                        counts[status] = counts.get(status, 0) + 1
                    errors.extend(output.errors)
                    ran += len(output.statuses)
                    postfix()
                    bar.update(len(output.statuses))
    except KeyboardInterrupt:
        engine.close(terminate=True)
        clean_temporaries(out)
        bar.close()
        raise SweepInterrupted(f"interrupted: {where()}") from None
    finally:
        bar.close()
    return ran
