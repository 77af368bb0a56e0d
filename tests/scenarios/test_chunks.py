"""scenarios.chunks: what a worker does with one chunk (docs/architecture.md 3).

A chunk's runs come back in order as five encoded tables; a run depends only on (base,
params, root seed, run id), so how the plan is cut into chunks does not change a table;
the `runs` shard has the fixed :data:`RUN_COLUMNS` schema whatever its rows; a run that
raises becomes an error row with a replay command.
"""

from __future__ import annotations

import io
import math
import pickle
import shlex
import signal
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from desim.tables import RUN_COLUMNS
from scenarios.chunks import (
    ChunkOutput,
    ChunkTask,
    run_chunk,
    runs_table,
    shard_name,
    worker_init,
)
from scenarios.cli import main
from scenarios.dataset import TABLES
from scenarios.plan import make_plan
from scenarios.sweep import load_spec

from .conftest import PLANTED
from .helpers import SPEC, TINY, read_table, write_spec

# 6 runs (2 loss points x 3 replications), beacons on so the `messages` table is not empty.
SMALL = {**SPEC, "set": [*TINY, "sensing.knowledge='beacons'"], "replications": 3}
# fleet.margin = 0.061 plants a failure inside `simulate` (conftest.py): runs 2 and 3.
FAILING = {
    "name": "failing", "base": "random", "set": TINY, "seed": 3, "replications": 2,
    "baseline": False, "factors": {"fleet.margin": [0.05, 0.061, 0.1]},
}  # fmt: skip


def _tasks(spec: dict, chunk_size: int, replay_dir: str = "/data/sweep") -> list[ChunkTask]:
    plan = make_plan(load_spec({**spec, "chunk_size": chunk_size})[0])
    return [
        ChunkTask(c, plan.base, plan.chunk_runs(c), plan.root_seed, plan.spec.baseline,
                  plan.columns, replay_dir)
        for c in range(plan.n_chunks)
    ]  # fmt: skip


def _decode(blob: bytes) -> pd.DataFrame:
    return pq.read_table(io.BytesIO(blob)).to_pandas()


def _concat(outputs: list[ChunkOutput], table: str) -> pd.DataFrame:
    df = pd.concat([_decode(o.blobs[table]) for o in outputs], ignore_index=True)
    if table == "runs":
        df = df.drop(columns="wall_s")
    keys = ["run_id"] + [k for k in ("seq", "message_id", "copy", "t", "vehicle") if k in df]
    return df.sort_values(keys).reset_index(drop=True)


@pytest.fixture(scope="module")
def whole() -> tuple[ChunkTask, ChunkOutput]:
    """SMALL as one chunk of all six runs."""
    (task,) = _tasks(SMALL, chunk_size=6)
    return task, run_chunk(task)


# --------------------------------------------------------------------------- names


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 999_999), st.integers(0, 999_999))
def test_shard_names_round_trip_and_sort_like_chunk_numbers(a: int, b: int) -> None:
    name = shard_name(a)
    assert name.startswith("chunk-") and int(name.removeprefix("chunk-")) == a
    # Readers and `ls` list shards by name: lexical order must be chunk order.
    assert (shard_name(a) < shard_name(b)) == (a < b)


def test_a_tasks_shard_is_its_chunks_shard_name(whole: tuple[ChunkTask, ChunkOutput]) -> None:
    task, _ = whole
    assert task.shard == shard_name(task.chunk)


# --------------------------------------------------------------------------- run_chunk


def test_a_chunk_returns_its_runs_in_order_in_the_five_tables(
    whole: tuple[ChunkTask, ChunkOutput],
) -> None:
    task, out = whole
    assert out.chunk == task.chunk and set(out.blobs) == set(TABLES)
    runs = _decode(out.blobs["runs"])
    assert runs["run_id"].tolist() == [r.run_id for r in task.runs]
    assert runs["point"].tolist() == [r.point for r in task.runs]
    assert runs["replicate"].tolist() == [r.replicate for r in task.runs]
    assert runs["swarm"].tolist() == [r.swarm for r in task.runs]
    assert (runs["seed"] == task.root_seed).all()
    assert list(out.statuses) == runs["status"].tolist() and out.errors == ()
    assert out.compute_s > 0
    ids = set(runs["run_id"])
    for table in TABLES:
        df = _decode(out.blobs[table])
        assert len(df) > 0, table
        assert set(df["run_id"]) <= ids, table
    # Each run's events are all in the chunk's events table, and nothing else is.
    per_run = _decode(out.blobs["events"]).groupby("run_id").size()
    assert per_run.reindex(runs["run_id"], fill_value=0).tolist() == runs["n_events"].tolist()


def test_tables_do_not_depend_on_how_the_plan_is_chunked(
    whole: tuple[ChunkTask, ChunkOutput],
) -> None:
    _, out = whole
    pieces = [run_chunk(t) for t in _tasks(SMALL, chunk_size=4)]  # chunks of 4 and 2 runs
    assert [p.chunk for p in pieces] == [0, 1]
    for table in TABLES:
        pd.testing.assert_frame_equal(_concat(pieces, table), _concat([out], table))


def test_a_task_survives_pickling_and_reruns_to_the_same_bytes(
    whole: tuple[ChunkTask, ChunkOutput],
) -> None:
    task, out = whole
    copy = pickle.loads(pickle.dumps(task))  # what a process pool or Dask ships
    assert copy == task
    again = run_chunk(copy)
    for table in TABLES:
        if table != "runs":  # `wall_s` is the only figure that may differ
            assert again.blobs[table] == out.blobs[table], table
    pd.testing.assert_frame_equal(_concat([again], "runs"), _concat([out], "runs"))


def test_a_raising_run_becomes_an_error_row_with_a_replay_command_that_parses() -> None:
    replay_dir = "/data/it's a sweep"  # a space and a quote: the command must be quoted
    outs = [run_chunk(t) for t in _tasks(FAILING, chunk_size=2, replay_dir=replay_dir)]
    assert [o.statuses for o in outs] == [("ok", "ok"), ("error", "error"), ("ok", "ok")]
    bad = _decode(outs[1].blobs["runs"])
    assert [run_id for run_id, _ in outs[1].errors] == bad["run_id"].tolist() == [2, 3]
    assert [e for _, e in outs[1].errors] == bad["error"].tolist()
    for row in bad.itertuples():
        assert shlex.split(row.replay) == ["desim", "replay", replay_dir, str(row.run_id)]
    # No tables but `runs` for a chunk whose every run raised, yet every table is there.
    assert set(outs[1].blobs) == set(TABLES)
    for table in TABLES:
        if table != "runs":
            assert len(_decode(outs[1].blobs[table])) == 0, table
    # An error row lacks the engine's outcome figures, but every column the error chunk
    # shares with the ok chunks has the same type: the shards unify without promotion.
    ok, err = (pq.read_schema(io.BytesIO(o.blobs["runs"])) for o in outs[:2])
    assert all(ok.field(f.name).type == f.type for f in err if f.name in ok.names)
    assert set(ok.names) - set(err.names)  # the outcome figures


def test_an_error_row_has_no_column_an_ok_row_lacks() -> None:
    outs = [run_chunk(t) for t in _tasks(FAILING, chunk_size=2)[:2]]
    assert [o.statuses for o in outs] == [("ok", "ok"), ("error", "error")]
    ok, err = (set(pq.read_schema(io.BytesIO(o.blobs["runs"])).names) for o in outs)
    assert err - ok == set()


def test_a_raising_run_is_recorded_and_the_sweep_goes_on(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # fleet.margin = 0.061 plants a failure inside `simulate` (conftest.py); it used to be
    # a margin no random placement could fit (validation now refuses those up front).
    spec = write_spec(
        tmp_path,
        {"base": "random", "set": TINY, "seed": 3, "replications": 3, "baseline": False,
         "factors": {"fleet.margin": [0.05, 0.061, 0.1]}},
    )  # fmt: skip
    out = tmp_path / "ds"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "0", "--no-progress"]) == 1
    stdout = capsys.readouterr().out
    runs = read_table(out, "runs")
    assert list(runs["status"]) == ["ok"] * 3 + ["error"] * 3 + ["ok"] * 3
    bad = runs[runs["status"] == "error"]
    assert bad["error"].str.startswith(f"ValueError: {PLANTED}").all()
    assert bad["traceback"].str.contains("raise ValueError(PLANTED)", regex=False).all()
    assert bad["traceback"].str.contains("Traceback").all()
    assert list(bad["replay"]) == [f"desim replay {out.resolve()} {r}" for r in (3, 4, 5)]
    assert (bad["fleet.margin"] == 0.061).all() and bad["event_digest"].isna().all()
    assert runs.loc[runs["status"] == "ok", "traceback"].isna().all()
    assert "error 3" in stdout and "desim replay" in stdout
    assert set(read_table(out, "events")["run_id"]) == {0, 1, 2, 6, 7, 8}


# --------------------------------------------------------------------------- runs_table

PLAN_COLUMNS = (("network.loss", "float64"), ("fleet.count", "int64"), ("help", "bool"),
                ("protocol.variant", "string"))  # fmt: skip
_VALUES = {
    pa.int64(): st.integers(-(2**62), 2**62),
    pa.float64(): st.floats(allow_nan=False),
    pa.bool_(): st.booleans(),
    pa.large_string(): st.text(max_size=8),
    pa.list_(pa.float64()): st.lists(st.floats(allow_nan=False), max_size=3),
}
_row = st.dictionaries(
    st.sampled_from(sorted(RUN_COLUMNS)), st.none(), max_size=len(RUN_COLUMNS)
).flatmap(
    lambda keys: st.fixed_dictionaries({k: st.none() | _VALUES[RUN_COLUMNS[k]] for k in keys})
)


@settings(max_examples=60, deadline=None)
@given(st.lists(_row, max_size=5))
def test_the_runs_schema_is_fixed_whatever_the_rows(rows: list[dict]) -> None:
    table = runs_table(rows, PLAN_COLUMNS)
    fixed = list(RUN_COLUMNS.items())
    assert [(f.name, f.type) for f in table.schema][: len(fixed)] == fixed
    tags = {"float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_(),
            "string": pa.large_string()}  # fmt: skip
    params = [(k, tags[t]) for k, t in PLAN_COLUMNS if k not in RUN_COLUMNS]
    assert [(f.name, f.type) for f in table.schema][len(fixed) :] == params
    assert table.num_rows == len(rows)
    for name in RUN_COLUMNS:  # values of the right type are kept as they are
        assert table.column(name).to_pylist() == [r.get(name) for r in rows]


@pytest.mark.parametrize(
    ("values", "expected"),
    [
        ([1, None, 3], pa.int64()),
        ([1, 2.5], pa.float64()),
        ([True, None], pa.bool_()),
        ([[1.0, 2.0], None], pa.list_(pa.float64())),
        (["a", 1], pa.large_string()),
        ([None, None], pa.large_string()),
    ],
)
def test_unknown_columns_are_inferred_and_placed_before_the_parameters(
    values: list, expected: pa.DataType
) -> None:
    rows = [{"run_id": i, "zz_new": v, "aa_new": 1} for i, v in enumerate(values)]
    schema = runs_table(rows, PLAN_COLUMNS).schema
    names = schema.names
    # Unknown columns (figures a newer engine adds) come after the fixed ones, sorted,
    # then the plan's parameters.
    assert names[len(RUN_COLUMNS) : len(RUN_COLUMNS) + 2] == ["aa_new", "zz_new"]
    assert names[len(RUN_COLUMNS) + 2 :] == [k for k, _ in PLAN_COLUMNS if k not in RUN_COLUMNS]
    assert schema.field("zz_new").type == expected


def test_values_are_coerced_to_the_fixed_types() -> None:
    rows = [
        {"run_id": 0, "n_vehicles": 3.0, "status": "ok", "fleet.count": 4.0},
        {"run_id": 1, "n_vehicles": math.nan, "status": 7, "fleet.count": math.nan},
    ]
    table = runs_table(rows, PLAN_COLUMNS)
    # Integer-valued floats are integers, a NaN in an integer column is missing, and a
    # non-string in a string column is its text.
    assert table.column("n_vehicles").to_pylist() == [3, None]
    assert table.column("fleet.count").to_pylist() == [4, None]
    assert table.column("status").to_pylist() == ["ok", "7"]
    assert table.schema.field("fleet.count").type == pa.int64()


# --------------------------------------------------------------------------- workers


def test_a_worker_ignores_ctrl_c() -> None:
    old = signal.getsignal(signal.SIGINT)
    try:
        worker_init()  # the driver owns Ctrl-C and terminates its workers itself
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, old)
