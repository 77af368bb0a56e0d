"""The dataset's tables, defined once: columns with their types, sort keys, empty tables.

A dataset (docs/reading.md 5, :mod:`desim.dataset`) holds five tables.  Four have fixed
columns whatever the scenario: ``events``, ``timeseries``, ``detector`` and ``messages``.
``runs`` has fixed columns (:data:`RUN_COLUMNS`: identity, outcomes, provenance) followed
by the swept parameters of the plan, whose names depend on the sweep.  The producers
(:mod:`desim.recording`, :mod:`desim.channel`, :mod:`desim.engine`, the sweep workers),
the one writer (:mod:`scenarios.dataset`) and the readers (:mod:`analysis.load`) all take
the columns from here, so a reader and the writer cannot disagree on a table.

Types are given twice on purpose, in the two forms the code needs: pandas dtypes (what a
producer builds and a reader returns; nullable integers are ``Int64``) and the Arrow type
each becomes in a shard (:func:`arrow_schema`; pandas' ``string`` is Arrow's
``large_string``).  Nested values (a run's detection latencies) are Arrow lists; nested
*parameters* of a plan are JSON text (:meth:`desim.scenario.Scenario.flat`).
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import pyarrow as pa

from desim.network import FINAL_FATES

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "DETECTOR_COLUMNS",
    "EVENT_COLUMNS",
    "MESSAGE_COLUMNS",
    "RUN_COLUMNS",
    "RUN_KEY_COLUMNS",
    "SORT_KEYS",
    "TABLES",
    "TIMESERIES_COLUMNS",
    "arrow_schema",
    "columns",
    "empty",
    "runs_table",
    "schema_block",
]

TABLES = ("runs", "events", "timeseries", "detector", "messages")

#: The order every reader returns a table in (the writer's shards come in file order).
SORT_KEYS: dict[str, tuple[str, ...]] = {
    "runs": ("run_id",),
    "events": ("run_id", "seq"),
    "timeseries": ("run_id", "t", "vehicle"),
    "detector": ("run_id", "t", "vehicle"),
    "messages": ("run_id", "message_id", "copy"),
}

#: One row per protocol event (docs/reading.md 5): FSM transitions, faults, detections.
EVENT_COLUMNS: dict[str, str] = {
    "run_id": "int64",
    "seq": "int64",
    "t": "float64",
    "vehicle": "int64",
    "kind": "string",
    "role": "string",
    "from_state": "string",
    "to_state": "string",
    "trigger": "string",
    "episode": "Int64",
    "peer": "Int64",
    "detail": "string",
}
#: One row per vehicle per recording tick.
TIMESERIES_COLUMNS: dict[str, str] = {
    "run_id": "int64",
    "t": "float64",
    "vehicle": "int64",
    "x": "float64",
    "y": "float64",
    "heading": "float64",
    "goal_x": "float64",
    "goal_y": "float64",
    "cost_share": "float64",
    "cost": "float64",
    "state": "string",
}
#: One row per sign-test sample (section V): the distance, the window's k and p-value.
DETECTOR_COLUMNS: dict[str, str] = {
    "run_id": "int64",
    "t": "float64",
    "vehicle": "int64",
    "distance": "float64",
    "k": "Int64",
    "p_value": "float64",
    "faulty": "bool",
    # Both detectors' inputs (desim.selfmotion): measured position, commanded
    # displacement over the next period, planner trap; an offline replay needs them.
    "x": "float64",
    "y": "float64",
    "cmd_x": "float64",
    "cmd_y": "float64",
    "stalled": "bool",
}
#: One row per message copy the channel carried, with its fate.
MESSAGE_COLUMNS: dict[str, str] = {
    "run_id": "int64",
    "message_id": "int64",
    "copy": "int8",
    "episode": "Int64",
    "kind": "string",
    "src": "int32",
    "dst": "int32",
    "t_send": "float64",
    "t_deliver": "Float64",
    "fate": "string",
}
#: The columns every `runs` row has, a sweep's or a single run's.
RUN_KEY_COLUMNS: dict[str, str] = {
    "run_id": "int64",
    "seed": "int64",
    "status": "string",
    "scenario": "string",
}

_STR = pa.large_string()  # what pandas' "string" dtype becomes, so shards agree
#: The fixed `runs` columns of a sweep shard, in order, with their Arrow types: error rows
#: (mostly nulls) and empty lists must not change a shard's schema.  The plan's parameter
#: columns follow them (:func:`scenarios.chunks.runs_table`).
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
    **{f"messages_{fate}": pa.int64() for fate in (*FINAL_FATES, "sent")},
    "event_digest": _STR,
    "n_events": pa.int64(),
    "wall_s": pa.float64(),
    "error": _STR,
    "traceback": _STR,
    "replay": _STR,
    "swarm": _STR,
}

_FIXED = {
    "runs": RUN_KEY_COLUMNS,
    "events": EVENT_COLUMNS,
    "timeseries": TIMESERIES_COLUMNS,
    "detector": DETECTOR_COLUMNS,
    "messages": MESSAGE_COLUMNS,
}
_ARROW = {
    "int64": pa.int64(),
    "Int64": pa.int64(),
    "int32": pa.int32(),
    "int8": pa.int8(),
    "float64": pa.float64(),
    "Float64": pa.float64(),
    "bool": pa.bool_(),
    "string": _STR,
}


_TAGS = {"bool": pa.bool_(), "int64": pa.int64(), "float64": pa.float64(), "string": _STR}


def _known(table: str) -> None:
    if table not in _FIXED:
        raise ValueError(f"table: {table!r} is not one of {', '.join(TABLES)}")


def columns(table: str) -> dict[str, str]:
    """The fixed columns of ``table`` and their pandas dtypes, in order (a copy)."""
    _known(table)
    return dict(_FIXED[table])


def arrow_schema(table: str) -> pa.Schema:
    """The Arrow schema of ``table``'s fixed columns as a shard stores them.

    For ``runs`` these are the fixed columns of a sweep shard (:data:`RUN_COLUMNS`); a
    one-run dataset's ``runs`` row carries the key columns (:data:`RUN_KEY_COLUMNS`) and
    the engine's outcomes.
    """
    _known(table)
    if table == "runs":
        return pa.schema(list(RUN_COLUMNS.items()))
    return pa.schema([(c, _ARROW[t]) for c, t in _FIXED[table].items()])


def empty(table: str) -> pd.DataFrame:
    """An empty frame of ``table`` with its fixed columns and dtypes."""
    import pandas as pd  # lazily: a sweep worker starts without pandas

    return pd.DataFrame({c: pd.Series(dtype=t) for c, t in columns(table).items()})


def _coerce(value: Any, typ: pa.DataType) -> Any:
    if value is None:
        return None
    if typ == _STR and not isinstance(value, str):
        # Nested parameters (fault lists, partitions, a burst table) as JSON text, which
        # every Parquet reader can parse (a Python repr is readable by Python only).
        return json.dumps(value, sort_keys=True, default=str)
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
    if kinds <= {list} and all(type(x) in (int, float) for v in values if v is not None for x in v):
        return pa.list_(pa.float64())
    return _STR  # nested values (lists of tables) become JSON text in _coerce


def runs_table(rows: list[dict[str, Any]], columns: tuple[tuple[str, str], ...] = ()) -> pa.Table:
    """The `runs` shard with the fixed schema: :data:`RUN_COLUMNS`, then other columns.

    ``columns``: the plan's parameters as ``(name, tag)`` pairs, tags ``bool``, ``int64``,
    ``float64`` or ``string`` (``scenarios.plan.Plan.columns``); they come last, in that
    order.  Columns unknown to both (a scenario's own figures, a one-run dataset's
    parameters) are put between, sorted, with a type inferred from these rows' values.
    Values that do not fit their column's type are stored as text, never dropped.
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
            text = [None if v is None else _coerce(v, _STR) for v in values]
            arrays.append(
                pa.array([v if isinstance(v, str | None) else str(v) for v in text], type=_STR)
            )
    return pa.Table.from_arrays(arrays, names=list(schema))


_BEGIN, _END = "<!-- BEGIN dataset-tables -->", "<!-- END dataset-tables -->"
_MEANING = {
    "runs": "one row per run: identity, outcomes, provenance, then the swept parameters",
    "events": "FSM transitions, goal changes, faults injected and detected, violations",
    "timeseries": "each vehicle at each recording tick",
    "detector": "each detector sample, with both tests' inputs",
    "messages": "each message copy the channel carried, with its fate",
}


def schema_block() -> str:
    """The tables as the Markdown block the README shows (between its markers)."""

    def typed(table: str) -> str:
        nullable = {c for c, d in _FIXED[table].items() if d[0].isupper()}  # Int64, Float64
        return ", ".join(
            f"`{f.name}` {_short(f.type)}{' (nullable)' if f.name in nullable else ''}"
            for f in arrow_schema(table)
        )

    lines = [_BEGIN, "| table | sorted by | what a row is | fixed columns |", "|---|---|---|---|"]
    for t in TABLES:
        key = ", ".join(SORT_KEYS[t])
        lines.append(f"| `{t}` | {key} | {_MEANING[t]} | {typed(t)} |")
    return "\n".join([*lines, _END])


def _short(typ: pa.DataType) -> str:
    if typ == _STR:
        return "string"
    if pa.types.is_list(typ):
        return f"list<{typ.value_type}>"
    return "bool" if typ == pa.bool_() else str(typ)
