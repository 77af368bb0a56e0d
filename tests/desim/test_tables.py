"""desim.tables: every table defined once, and what the writer stores matches it.

The producers build their frames from these definitions and the shards a sweep and
``desim run`` write carry exactly these Arrow types (the fixed columns first, in order),
so a reader that trusts :func:`desim.tables.arrow_schema` reads what was written.
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from desim.tables import (
    RUN_COLUMNS,
    RUN_KEY_COLUMNS,
    SORT_KEYS,
    TABLES,
    arrow_schema,
    columns,
    empty,
    schema_block,
)
from scenarios.cli import main
from scenarios.runner import run_sweep

from ..scenarios.helpers import TINY

SPEC = {
    "name": "tables",
    "base": "random",
    "set": TINY,
    "seed": 5,
    "replications": 2,
    "chunk_size": 2,
    "baseline": False,
    "recording": {"interval": 1.0},
    "factors": {"network.loss": [0.0, 0.3]},
}


def test_every_table_has_columns_a_sort_key_and_an_empty_frame() -> None:
    assert set(SORT_KEYS) == set(TABLES)
    for table in TABLES:
        cols = columns(table)
        assert next(iter(cols)) == "run_id"
        assert set(SORT_KEYS[table]) <= set(cols) | set(RUN_COLUMNS)
        frame = empty(table)
        assert len(frame) == 0 and list(frame.columns) == list(cols)
        assert [str(d) for d in frame.dtypes] == list(cols.values())
        names = arrow_schema(table).names
        assert names == (list(RUN_COLUMNS) if table == "runs" else list(cols))


def test_the_key_columns_of_runs_are_fixed_columns_with_the_same_types() -> None:
    arrow = {"int64": pa.int64(), "string": pa.large_string()}
    for name, dtype in RUN_KEY_COLUMNS.items():
        assert RUN_COLUMNS[name] == arrow[dtype]


def test_columns_returns_a_copy() -> None:
    columns("events")["extra"] = "int64"
    assert "extra" not in columns("events")


@pytest.mark.parametrize("bad", ["run", "Events", "", "plan"])
def test_an_unknown_table_is_refused_by_name(bad: str) -> None:
    for f in (columns, arrow_schema, empty):
        with pytest.raises(ValueError, match=rf"table: {bad!r} is not one of runs, events"):
            f(bad)


def _assert_shards_match(root: Path) -> int:
    checked = 0
    for table in TABLES:
        want = arrow_schema(table)
        for path in sorted((root / table).glob("*.parquet")):
            got = pq.read_schema(path)
            assert got.names[: len(want)] == want.names, path
            for field in want:
                assert got.field(field.name).type == field.type, (path, field.name)
            checked += 1
    return checked


def test_sweep_shards_carry_the_defined_types(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    run_sweep(SPEC, out, workers=0, progress=False)
    assert _assert_shards_match(out) == 2 * len(TABLES)  # 4 runs in 2 chunks


def test_a_one_run_dataset_carries_the_defined_types(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["run", "fig5-corridor", "--out", str(out), "--set", "timing.duration=3"]) == 0
    for table in TABLES[1:]:
        [path] = (out / table).glob("*.parquet")
        got = pq.read_schema(path)
        want = arrow_schema(table)
        assert got.names == want.names and got.types == want.types, table
    got = pq.read_schema(out / "runs" / "run-000000.parquet")
    want = arrow_schema("runs")  # the same fixed columns as a sweep's, then parameters
    assert got.names[: len(want)] == want.names and got.types[: len(want)] == want.types
    row = pq.read_table(out / "runs").to_pylist()[0]
    faults = json.loads(row["faults"])  # nested parameters are JSON text, never a repr
    assert faults == [{"end": None, "kind": "navigation", "start": 0.0, "vehicle": 0}]
    assert json.loads(row["fleet.positions"])[0] == [1.5, 0.5]


def test_the_readme_shows_the_tables_as_defined() -> None:
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    block = schema_block()
    assert block in readme, "README's dataset-tables block differs: paste schema_block()"
    assert "`episode` int64 (nullable)" in block and "`detection_latencies` list<double>" in block
