"""Where a sweep's chunks run: in this process, in local processes, or on Dask.

Every engine has the same small interface: ``workers`` (how many chunks run at once),
``run(tasks)`` yielding each :class:`scenarios.chunks.ChunkOutput` as it finishes (any
order), and ``close(terminate=False)``.  :func:`make_engine` picks one from the CLI's
flags.  A bounded window of chunks is in flight per worker, so finished results are
written and dropped as they come instead of accumulating.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Protocol

from scenarios.chunks import ChunkOutput, ChunkTask, run_chunk, worker_init
from scenarios.sweep import SweepError

__all__ = [
    "DaskEngine",
    "Engine",
    "InlineEngine",
    "LocalEngine",
    "check_scheduler_address",
    "make_engine",
]


class Engine(Protocol):
    workers: int

    def run(self, tasks: list[ChunkTask]) -> Iterator[ChunkOutput]: ...

    def close(self, terminate: bool = False) -> None: ...


_WINDOW = 2  # chunks in flight per worker: one running, one queued so none idles


def _take(it: Iterator[ChunkTask], n: int) -> list[ChunkTask]:
    return [t for _, t in zip(range(n), it, strict=False)]


class InlineEngine:
    def __init__(self) -> None:
        self.workers = 1

    def run(self, tasks: list[ChunkTask]) -> Iterator[ChunkOutput]:
        for task in tasks:
            yield run_chunk(task)

    def close(self, terminate: bool = False) -> None:
        pass


class LocalEngine:
    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.closed = False
        self.pool = ProcessPoolExecutor(
            workers,
            mp_context=mp.get_context("spawn"),
            initializer=worker_init,
            initargs=(os.getpid(),),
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


class DaskEngine:
    def __init__(self, scheduler: str | None, n_local: int | None) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise SweepError("the Dask engine needs: pip install 'desim[dask]'") from None
        self.cluster = None
        if scheduler is not None:
            check_scheduler_address(scheduler)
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


def check_scheduler_address(address: str) -> None:
    """A malformed ``--scheduler`` address is bad input, refused before connecting.

    ``distributed.Client`` raises a bare ValueError for one (no port, an unknown scheme),
    and a half-built client then prints a traceback when it is collected.
    """
    from distributed.comm.addressing import get_address_host_port

    try:
        _, port = get_address_host_port(address)
    except ValueError as exc:
        raise SweepError(
            f"--scheduler {address!r}: not a scheduler address ({exc}); "
            "expected e.g. tcp://host:8786"
        ) from None
    if not 0 < port < 65536:
        raise SweepError(f"--scheduler {address!r}: port {port} is not in 1..65535")


def make_engine(
    workers: int | None, scheduler: str | None, dask_local: int | None, n_tasks: int
) -> Engine:
    """The engine for the CLI's ``--workers`` / ``--scheduler`` / ``--dask-local``."""
    if scheduler is not None and dask_local is not None:
        raise SweepError("--scheduler and --dask-local are exclusive")
    if workers is not None and (scheduler is not None or dask_local is not None):
        raise SweepError("--workers applies to local processes, not to Dask")
    if dask_local is not None and dask_local < 1:
        raise SweepError(f"--dask-local must be >= 1, got {dask_local}")
    if scheduler is not None or dask_local is not None:
        return DaskEngine(scheduler, dask_local)
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    if workers < 0:
        raise SweepError(f"--workers must be >= 0, got {workers}")
    return InlineEngine() if workers == 0 else LocalEngine(max(1, min(workers, n_tasks)))
