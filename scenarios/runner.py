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

Engines (:mod:`scenarios.engines`): ``workers=0`` runs in this process (debugging),
``workers=N`` uses N spawned processes, ``scheduler="tcp://host:port"`` an existing Dask
cluster (its workers must import this same code), ``dask_local=N`` a loopback
``distributed.LocalCluster``.  What a worker does with one chunk: :mod:`scenarios.chunks`.

One concept (resume and drive a dataset); the checks that make a resume safe are kept
next to the writes they guard.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from importlib import metadata
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from desim.dataset import (
    FORMATS,
    LOCK_NAME,
    MANIFEST_DIR,
    TABLES,
    DatasetError,
    code_version,
    verify,
    writer_lock,
)
from scenarios.chunks import ChunkOutput, ChunkTask, shard_name
from scenarios.dataset import (
    WriteFailed,
    atomic_write_bytes,
    clean_temporaries,
    encode_table,
    write_json,
    write_shard,
)
from scenarios.engines import Engine, InlineEngine, check_scheduler_address, make_engine
from scenarios.plan import Plan, make_plan
from scenarios.sweep import SweepError, SweepSpec, load_spec

__all__ = ["SweepFailed", "SweepInterrupted", "SweepReport", "run_sweep"]

FORMAT = FORMATS["sweep"]


class SweepInterrupted(Exception):
    """The sweep was stopped (Ctrl-C / SIGTERM); ``str()`` says how to resume."""


class SweepFailed(RuntimeError):
    """The engine failed (a worker process died, the cluster went away); finished chunks
    are kept and ``str()`` says how to resume."""


@dataclass(frozen=True)
class SweepReport:
    """Outcome of one :func:`run_sweep` call; counts are over the whole dataset."""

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
    return {"desim": own, "git": commit, "source": code_version()}, pkgs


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


def _prepare(
    out: Path, plan: Plan, source: str, resume: bool, existed: bool = True
) -> dict[str, Any] | None:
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
    # A directory holding only what a start cut short leaves (the lock, this writer's
    # temporaries, a plan without its sweep.json) is a sweep that never began: start it.
    ours = {LOCK_NAME, "plan.parquet"}
    foreign = [p for p in out.iterdir() if p.name not in ours] if out.is_dir() else []
    if foreign:
        raise SweepError(f"--out {str(out)!r}: not empty and not a sweep dataset")
    if resume and not existed:
        raise SweepError(f"--resume: {str(out)!r} holds no sweep.json to resume")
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
    """Chunks whose manifest verifies (every shard present, sizes and SHA-256 as listed).

    A chunk whose manifest does not verify (a shard deleted, truncated, altered or copied
    over) is named on stderr and run again; a file in a table folder that is neither a
    verified shard nor a planned chunk's leftover is refused: it is not ours to delete.
    """
    names = {shard_name(c): c for c in range(plan.n_chunks)}
    try:
        found = verify(out)
    except DatasetError as exc:
        raise SweepError(str(exc)) from None
    for shard, why in sorted(found.bad.items()):
        print(f"desim sweep: repairing: {why}; {shard} runs again", file=sys.stderr)
    for path in found.stray:
        if path.stem not in names or path.suffix != ".parquet":
            raise SweepError(f"{path}: not a shard of this sweep; move it out of {out}")
    for shard in found.manifests:
        if shard not in names:
            raise SweepError(f"{out / MANIFEST_DIR / shard}.json: not a chunk of this sweep")
    return {names[s] for s in found.shards}


def _drop_incomplete(out: Path, plan: Plan, complete: set[int]) -> None:
    # Shards of chunks not verified complete (cut short by a kill between two tables, or
    # failing their manifest): removed, manifest first, so no reader sees a partial chunk.
    for c in range(plan.n_chunks):
        if c in complete:
            continue
        shard = shard_name(c)
        (out / MANIFEST_DIR / f"{shard}.json").unlink(missing_ok=True)
        for table in TABLES:
            (out / table / f"{shard}.parquet").unlink(missing_ok=True)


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
    limit : run only the first missing chunks covering at least ``limit`` runs (about
        ``limit``: a new, automatically sized sweep gets chunks small enough to spread
        them over every worker, see :func:`_auto_sized`).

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
    if scheduler is not None:  # a typo in the address is refused before anything is written
        check_scheduler_address(scheduler)
    plan = make_plan(spec, where, label=source)
    out = Path(out)
    _check_name(spec.name)
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out {str(out)!r}: exists and is not a directory")
    existed = out.is_dir()
    had_lock = (out / LOCK_NAME).exists()
    if spec.chunk_size is None:
        plan = _auto_sized(plan, out, limit, _worker_count(workers, dask_local))
    try:
        with writer_lock(out, f"desim sweep {source}"):
            return _run_locked(
                plan, spec, out, source, resume, limit, workers, scheduler, dask_local,
                progress, t0, existed,
            )  # fmt: skip
    except DatasetError as exc:
        raise SweepError(str(exc)) from None
    except SweepError:
        if not existed:  # refused before writing anything: leave no trace
            _remove_if_only_lock(out)
        elif not had_lock and not (out / "sweep.json").exists():
            (out / LOCK_NAME).unlink(missing_ok=True)  # a directory that is not ours
        raise


def _worker_count(workers: int | None, dask_local: int | None) -> int:
    """How many workers a sweep will have, as far as the driver can tell before starting
    them (a remote scheduler's are unknown: this machine's cores stand in)."""
    if dask_local is not None:
        return max(1, dask_local)
    if workers is not None:
        return max(1, workers)
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1


def _auto_sized(plan: Plan, out: Path, limit: int | None, n_workers: int) -> Plan:
    """The plan with the chunk size an automatically sized sweep uses in ``out``.

    The chunk size only cuts the plan into units of work, but a directory's chunks must
    keep one size for resume to find them: a sweep already in ``out`` keeps its own.  A
    new one started with ``--limit K`` gets chunks small enough that the K runs spread
    over every worker (two chunks each), so it runs about K runs, not one large chunk.
    """
    stored = _stored_chunk_size(out)
    if stored is not None:
        size = stored
    elif limit is not None:
        size = min(plan.chunk_size, max(1, math.ceil(limit / (2 * n_workers))))
    else:
        return plan
    return replace(plan, chunk_size=size)


def _stored_chunk_size(out: Path) -> int | None:
    try:
        size = json.loads((out / "sweep.json").read_text()).get("chunk_size")
    except (OSError, ValueError, AttributeError):
        return None  # no sweep, or one _prepare will name as unreadable
    return size if type(size) is int and size >= 1 else None


def _write_or_fail(write: Callable[[], None]) -> None:
    try:
        write()
    except WriteFailed as exc:
        raise SweepFailed(f"{exc}; the directory stays resumable") from None


def _check_name(name: str) -> None:
    # The name labels files and directories (out/<name>): a path in it would escape them.
    if "/" in name or "\\" in name or ".." in name or name.startswith(".") or "\0" in name:
        raise SweepError(f"name={name!r}: may not contain '/', '\\', '..' or start with '.'")


def _remove_if_only_lock(out: Path) -> None:
    try:
        if [p.name for p in out.iterdir()] == [LOCK_NAME]:
            (out / LOCK_NAME).unlink()
            out.rmdir()
    except OSError:
        pass


def _run_locked(
    plan: Plan,
    spec: SweepSpec,
    out: Path,
    source: str,
    resume: bool,
    limit: int | None,
    workers: int | None,
    scheduler: str | None,
    dask_local: int | None,
    progress: bool,
    t0: float,
    existed: bool,
) -> SweepReport:
    """:func:`run_sweep` once ``out``'s writer lock is held."""
    clean_temporaries(out)  # only this module's own names, and no writer but us is alive
    stored = _prepare(out, plan, source, resume, existed)
    base, columns = plan.base, plan.columns
    if stored is not None:
        base, columns = _stored_base(out, stored)
        if not (out / "plan.parquet").is_file():  # sweep.json matched: the plan is this one
            print(f"desim sweep: repairing: {out / 'plan.parquet'} restored", file=sys.stderr)
            _write_or_fail(
                lambda: atomic_write_bytes(out / "plan.parquet", encode_table(plan.frame()))
            )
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
        if n > 2 * limit:  # whole chunks are the unit of work and of resume
            print(
                f"desim sweep: --limit {limit}: running {n} runs, whole chunks of "
                f"{plan.chunk_size} (this directory's chunk size)",
                file=sys.stderr,
            )
    if stored is None:
        _write_or_fail(lambda: _write_metadata(out, plan, source))
    _drop_incomplete(out, plan, complete)
    engine = make_engine(workers, scheduler, dask_local, len(todo)) if todo else InlineEngine()
    try:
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


def _check_code(output: ChunkOutput, where: Callable[[], str]) -> None:
    # A worker importing other code (a stale install on a Dask node, an edited checkout)
    # computes other numbers under the same plan: its chunk must not enter the dataset.
    if output.code != code_version():
        raise SweepFailed(
            f"a worker ran code {output.code}, this driver is {code_version()}: its chunk "
            f"{output.chunk} is refused, nothing of it written; install the same desim on "
            f"every worker; {where()}"
        )


def _drive(
    engine: Engine,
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
                _check_code(output, where)
                with _signals_deferred():  # a stop request waits for the whole shard
                    try:
                        write_shard(out, shard_name(output.chunk), output.blobs, output.code)
                    except WriteFailed as exc:
                        engine.close(terminate=True)
                        raise SweepFailed(f"{exc}; {where()}") from None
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
