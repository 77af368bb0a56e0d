"""scenarios.engines: one interface, three places to run chunks (docs/architecture.md 3).

The same chunks give the same tables whether they run in this process, in spawned
processes or on a Dask cluster (only ``wall_s`` may differ); each finished chunk is
yielded once, in any order; a worker's exception comes out of ``run``; the flags that
choose an engine are checked with one-line errors.
"""

from __future__ import annotations

import io
import os
import time
from collections.abc import Iterator

import pandas as pd
import pyarrow.parquet as pq
import pytest

from scenarios.chunks import ChunkOutput, ChunkTask
from scenarios.dataset import TABLES
from scenarios.engines import DaskEngine, InlineEngine, LocalEngine, make_engine
from scenarios.plan import make_plan
from scenarios.sweep import SweepError, load_spec

from .helpers import SPEC, TINY

# 10 runs in 5 chunks of 2; beacons so that every table has rows.
SMALL = {**SPEC, "set": [*TINY, "sensing.knowledge='beacons'"], "replications": 5,
         "chunk_size": 2}  # fmt: skip


def _tasks(spec: dict) -> list[ChunkTask]:
    plan = make_plan(load_spec(spec)[0])
    return [
        ChunkTask(c, plan.base, plan.chunk_runs(c), plan.root_seed, plan.spec.baseline,
                  plan.columns, "/data/sweep")
        for c in range(plan.n_chunks)
    ]  # fmt: skip


def _frame(out: ChunkOutput, table: str) -> pd.DataFrame:
    df = pq.read_table(io.BytesIO(out.blobs[table])).to_pandas()
    return df.drop(columns="wall_s") if table == "runs" else df


@pytest.fixture(scope="module")
def tasks() -> list[ChunkTask]:
    return _tasks(SMALL)


@pytest.fixture(scope="module")
def engines() -> Iterator[dict[str, object]]:
    """One engine of each kind, as the CLI's flags make them (started once: spawning
    processes and a Dask cluster is the slow part).  The five chunks exceed the window of
    chunks in flight (two per worker), so refilling it is exercised too."""
    made = {
        "inline": make_engine(0, None, None, 5),
        "local": make_engine(2, None, None, 5),
        "dask": make_engine(None, None, 1, 5),
    }
    yield made
    for engine in made.values():
        engine.close()


@pytest.fixture(scope="module")
def inline_outputs(engines: dict, tasks: list[ChunkTask]) -> dict[int, ChunkOutput]:
    return {o.chunk: o for o in engines["inline"].run(tasks)}


def test_make_engine_picks_the_engine_the_flags_name(engines: dict) -> None:
    assert isinstance(engines["inline"], InlineEngine) and engines["inline"].workers == 1
    assert isinstance(engines["local"], LocalEngine) and engines["local"].workers == 2
    assert isinstance(engines["dask"], DaskEngine) and engines["dask"].workers == 1


@pytest.mark.parametrize(("asked", "n_tasks", "expected"), [(8, 3, 3), (2, 5, 2), (4, 0, 1)])
def test_local_workers_are_capped_by_the_chunks_to_run(asked: int, n_tasks: int, expected: int):
    engine = make_engine(asked, None, None, n_tasks)  # the pool spawns on first submit
    try:
        assert isinstance(engine, LocalEngine) and engine.workers == expected
    finally:
        engine.close()


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="needs sched_getaffinity")
def test_the_default_is_one_local_process_per_usable_core() -> None:
    engines = [make_engine(None, None, None, n) for n in (1, 10_000)]
    try:
        assert all(isinstance(e, LocalEngine) for e in engines)
        assert [e.workers for e in engines] == [1, len(os.sched_getaffinity(0))]
    finally:
        for e in engines:
            e.close()


def test_inline_runs_each_chunk_once_in_order_and_lazily(tasks: list[ChunkTask]) -> None:
    it = InlineEngine().run(tasks)
    first = next(it)  # nothing runs before it is asked for: the driver writes as it goes
    assert first.chunk == tasks[0].chunk
    assert [first.chunk, *(o.chunk for o in it)] == [t.chunk for t in tasks]


@pytest.mark.parametrize("name", ["local", "dask"])
def test_the_same_chunks_give_the_same_tables_on_every_engine(
    name: str,
    engines: dict,
    tasks: list[ChunkTask],
    inline_outputs: dict[int, ChunkOutput],
) -> None:
    outputs = []
    for out in engines[name].run(tasks):
        outputs.append(out)
        if len(outputs) == 1:
            time.sleep(0.5)  # a slow write: the chunks in flight finish meanwhile, together
    chunks = [o.chunk for o in outputs]
    assert sorted(chunks) == sorted(inline_outputs) and len(set(chunks)) == len(chunks)
    for out in outputs:
        ref = inline_outputs[out.chunk]
        assert (out.statuses, out.errors) == (ref.statuses, ref.errors)
        for table in TABLES:
            if table == "runs":  # `wall_s` is measured, not simulated
                pd.testing.assert_frame_equal(_frame(out, table), _frame(ref, table))
            else:
                assert out.blobs[table] == ref.blobs[table], (name, out.chunk, table)
        assert len(_frame(out, "messages")) > 0


@pytest.mark.parametrize("name", ["inline", "local", "dask"])
def test_a_chunk_that_raises_in_its_worker_raises_out_of_run(
    name: str, engines: dict, tasks: list[ChunkTask]
) -> None:
    # A parameter type the runs table does not know: run_chunk itself raises (a run that
    # raises would only be an error row), as a worker dying would.
    broken = ChunkTask(9, tasks[0].base, tasks[0].runs[:1], tasks[0].root_seed, False,
                       (("network.loss", "complex128"),), "/data/sweep")  # fmt: skip
    with pytest.raises(KeyError, match="complex128"):
        list(engines[name].run([broken]))


def test_an_engine_closes_twice_and_runs_nothing_for_no_tasks() -> None:
    for engine in (InlineEngine(), make_engine(1, None, None, 1)):
        assert list(engine.run([])) == []
        engine.close()
        engine.close(terminate=True)  # the runner closes again on its error path


# --------------------------------------------------------------------------- bad flags


@pytest.mark.parametrize(
    ("workers", "scheduler", "dask_local", "needle"),
    [
        (None, "tcp://127.0.0.1:8786", 2, "--scheduler and --dask-local"),
        (2, "tcp://127.0.0.1:8786", None, "--workers"),
        (2, None, 2, "--workers"),
        (None, None, 0, "--dask-local must be >= 1, got 0"),
        (-1, None, None, "--workers must be >= 0, got -1"),
    ],
)
def test_bad_engine_flags_are_one_line_sweep_errors(
    workers: int | None, scheduler: str | None, dask_local: int | None, needle: str
) -> None:
    with pytest.raises(SweepError) as info:
        make_engine(workers, scheduler, dask_local, 4)
    assert needle in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    "address", ["bogus", "nonsense://127.0.0.1:8786", "tcp://host:port", "tcp://host:0"]
)
def test_a_malformed_scheduler_address_is_a_one_line_sweep_error(address: str) -> None:
    with pytest.raises(SweepError, match="--scheduler"):
        make_engine(None, address, None, 4)
