"""Loading a Parquet dataset directory into pandas (docs/reading.md 5).

A dataset directory ``DIR`` holds one folder per table, each with shards::

    DIR/runs/<shard>.parquet   DIR/events/...   DIR/timeseries/...   DIR/detector/...
    DIR/messages/...

``desim run`` writes a one-run dataset, ``desim sweep`` many shards (plus ``sweep.json``
and ``plan.parquet``), possibly while we read. :func:`load` therefore

* reads only the shards whose manifests verify (:func:`desim.dataset.verify`: every
  listed file present, with its size and SHA-256): a shard missing, truncated, altered
  or copied over another, a stray file, or a format this code does not read is a
  :class:`desim.dataset.DatasetError` naming the file; shards a live writer has not yet
  listed are left out, not reported;
* reads through ``pyarrow.dataset`` with column selection and filters pushed down, so a
  large sweep loads only what is asked, and tolerates a table with no shard yet (an
  empty frame with the engine's schema);
* unifies the shards' schemas permissively, because runs of different scenarios can
  disagree (``fleet.count`` null in one shard, int in another; a protocol counter added
  by a newer engine) and pyarrow would otherwise trust the first file only;
* restricts every other table to the runs listed in ``runs``: the writer puts the
  ``runs`` shard last, so a run in ``runs`` is complete and a half-written run is
  invisible, and a ``filters`` expression on ``runs`` selects the rows of the other tables
  too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeAlias

import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
import pyarrow.fs as pafs

from desim.dataset import SORT_KEYS, TABLES, DatasetError, verify, writer_active
from desim.dataset import columns as table_columns

__all__ = ["TABLES", "Dataset", "DatasetError", "load", "param_columns"]


#: Top-level scenario fields that are parameters although their names have no dot.
_TOP_LEVEL_PARAMS = ("scenario", "help", "obstacles", "faults")
#: Outcome columns never counted as parameters even if a writer gives them a dot.
_OUTCOME_PREFIXES = ("messages_", "violations_", "episodes_", "detection_")

Filter: TypeAlias = ds.Expression | Sequence[tuple[str, str, Any]] | Mapping[str, Any]


def _expression(filters: Filter | None) -> ds.Expression | None:
    """A pyarrow expression from an expression, ``(col, op, value)`` tuples (ANDed, as in
    ``pyarrow.parquet.read_table``) or a ``{col: value-or-list}`` mapping."""
    if filters is None or isinstance(filters, ds.Expression):
        return filters
    if isinstance(filters, Mapping):
        items = [
            (k, "in" if isinstance(v, list | tuple | set) else "==", v) for k, v in filters.items()
        ]
    else:
        items = list(filters)
    expr: ds.Expression | None = None
    ops = {
        "==": pc.equal, "=": pc.equal, "!=": pc.not_equal, "<": pc.less,
        "<=": pc.less_equal, ">": pc.greater, ">=": pc.greater_equal,
    }  # fmt: skip
    for item in items:
        if not (isinstance(item, tuple) and len(item) == 3):
            raise ValueError(f"filters: expected (column, op, value) tuples, got {item!r}")
        col, op, value = item
        f = ds.field(col)
        if op == "in":
            term = f.isin(list(value))
        elif op == "not in":
            term = ~f.isin(list(value))
        elif op in ops:
            term = ops[op](f, value)
        else:
            raise ValueError(f"filters: unknown operator {op!r} in {item!r}")
        expr = term if expr is None else expr & term
    return expr


def _empty(table: str, columns: Sequence[str] | None) -> pd.DataFrame:
    schema = table_columns(table)
    cols = [c for c in schema if columns is None or c in columns]
    return pd.DataFrame({c: pd.Series(dtype=schema[c]) for c in cols})


def _table_dataset(files: Sequence[Path]) -> ds.Dataset | None:
    """The verified shards of one table, schemas unified; None if none."""
    if not files:
        return None
    fs = pafs.LocalFileSystem()
    factory = ds.FileSystemDatasetFactory(
        fs, [str(p) for p in files], ds.ParquetFileFormat(), ds.FileSystemFactoryOptions()
    )
    try:
        schema = factory.inspect(promote_options="permissive", fragments=None)
        return factory.finish(schema)
    except (OSError, pa.ArrowInvalid) as exc:  # verified a moment ago: changed since
        raise DatasetError(f"{files[0].parent}: a shard changed while reading ({exc})") from None


@dataclass(frozen=True)
class Dataset:
    """A dataset directory, its tables loaded on first access and then cached.

    Attributes
    ----------
    path : the dataset directory.
    columns : per-table column selections (None: all columns).
    filters : filter on the ``runs`` table; the other tables keep the matching runs only.

    The frames returned by :attr:`runs`, :attr:`events`, ... are the cached objects:
    copy one before modifying it in place.
    """

    path: Path
    columns: Mapping[str, tuple[str, ...] | None] = field(default_factory=dict)
    filters: ds.Expression | None = None
    files: Mapping[str, tuple[Path, ...]] = field(default_factory=dict)
    _cache: dict[str, pd.DataFrame] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def table(self, name: str) -> pd.DataFrame:
        """One table as a DataFrame (an empty frame with the engine's schema if no shard)."""
        if name not in TABLES:
            raise ValueError(f"table must be one of {TABLES}, got {name!r}")
        if name not in self._cache:
            self._cache[name] = self._read(name)
        return self._cache[name]

    def has(self, name: str) -> bool:
        """Whether ``name`` has at least one finished shard on disk."""
        return bool(self.files.get(name))

    @property
    def runs(self) -> pd.DataFrame:
        return self.table("runs")

    @property
    def events(self) -> pd.DataFrame:
        return self.table("events")

    @property
    def timeseries(self) -> pd.DataFrame:
        return self.table("timeseries")

    @property
    def detector(self) -> pd.DataFrame:
        return self.table("detector")

    @property
    def messages(self) -> pd.DataFrame:
        return self.table("messages")

    def read(
        self,
        name: str,
        columns: Sequence[str] | None = None,
        where: Filter | None = None,
    ) -> pd.DataFrame:
        """Read part of a table now, uncached: ``columns`` and ``where`` (same forms as
        :func:`load`'s ``filters``) are pushed down to Parquet, on top of the dataset's
        own selection (complete, filtered runs only). For large tables, e.g. the last
        timeseries samples of each run."""
        if name not in TABLES:
            raise ValueError(f"table must be one of {TABLES}, got {name!r}")
        return self._read(name, None if columns is None else tuple(columns), _expression(where))

    def _read(
        self, name: str, wanted: tuple[str, ...] | None = None, extra: ds.Expression | None = None
    ) -> pd.DataFrame:
        if wanted is None:
            wanted = self.columns.get(name)
        dset = _table_dataset(self.files.get(name, ()))
        if dset is None:
            return _empty(name, wanted)
        names = dset.schema.names
        cols = None if wanted is None else [c for c in names if c in wanted]
        if cols is not None and "run_id" not in cols and "run_id" in names:
            cols = ["run_id", *cols]  # so that the tables can be joined
        if name == "runs":
            flt = self.filters
        else:
            keep = self._complete_runs()
            flt = None if keep is None else ds.field("run_id").isin(keep)
        if extra is not None:
            flt = extra if flt is None else flt & extra
        df = dset.to_table(columns=cols, filter=flt).to_pandas()
        return _sorted(name, df)

    def _complete_runs(self) -> pa.Array | None:
        """run_ids present in `runs` (after filters); None when `runs` has no shard."""
        if "runs" in self._cache and "run_id" in self._cache["runs"]:
            return pa.array(self._cache["runs"]["run_id"].to_numpy(), pa.int64())
        dset = _table_dataset(self.files.get("runs", ()))
        if dset is None:
            return None
        return dset.to_table(columns=["run_id"], filter=self.filters).column("run_id")


def _sorted(name: str, df: pd.DataFrame) -> pd.DataFrame:
    """Shards come back in file order; give every table its documented order."""
    keys = [k for k in SORT_KEYS[name] if k in df.columns]
    if keys and len(df):
        df = df.sort_values(keys, kind="stable").reset_index(drop=True)
    return df


def load(
    path: str | Path,
    tables: Sequence[str] | None = None,
    columns: Sequence[str] | Mapping[str, Sequence[str] | None] | None = None,
    filters: Filter | None = None,
) -> Dataset:
    """Open a dataset directory written by ``desim run`` or ``desim sweep``.

    Parameters
    ----------
    path : the dataset directory (holding ``runs/``, ``events/``, ...).
    tables : tables to read now; the others are read on first access. None: all lazily.
    columns : a list of column names applied to every table (each keeps the names it
        has), or a mapping ``{table: [columns] or None}``; ``run_id`` is always kept.
    filters : a filter on ``runs`` (a ``pyarrow.dataset`` expression, ``(column, op,
        value)`` tuples ANDed together, or a ``{column: value or [values]}`` mapping);
        the other tables keep only the rows of the selected runs. Dotted parameter names
        work as they are: ``[("network.loss", ">", 0.1)]``.

    Returns
    -------
    Dataset

    Examples
    --------
    >>> ds = load("out/sweep", columns={"runs": ["run_id", "final_cost", "network.loss"]})
    ... # doctest: +SKIP
    """
    root = Path(path)
    if not root.is_dir():
        raise ValueError(f"path must be a dataset directory, got {str(path)!r}")
    if tables is not None:
        bad = [t for t in tables if t not in TABLES]
        if bad:
            raise ValueError(f"tables must be among {TABLES}, got {bad[0]!r}")
    if columns is None:
        cols: dict[str, tuple[str, ...] | None] = {}
    elif isinstance(columns, Mapping):
        bad = [t for t in columns if t not in TABLES]
        if bad:
            raise ValueError(f"columns: unknown table {bad[0]!r} (tables are {TABLES})")
        cols = {t: None if c is None else tuple(c) for t, c in columns.items()}
    elif isinstance(columns, str):
        raise ValueError(f"columns must be a list of names or a mapping, got {columns!r}")
    else:
        cols = {t: tuple(columns) for t in TABLES}
    dataset = Dataset(root, cols, _expression(filters), _verified_files(root))
    for t in tables or ():
        dataset.table(t)
    return dataset


def _verified_files(root: Path) -> dict[str, tuple[Path, ...]]:
    """The shards listed by manifests that verify (desim.dataset); any other finding is a
    :class:`DatasetError` naming the file, except shards a live writer has not finished."""
    found = verify(root)
    if found.bad:
        raise DatasetError(found.first_problem())
    if found.stray and not writer_active(root):
        raise DatasetError(found.first_problem())
    return dict(found.files)


def _hashable(value: object) -> object:
    if isinstance(value, float) and math.isnan(value):
        return None  # NaN != NaN would make every missing value distinct
    try:
        hash(value)
    except TypeError:
        return repr(value)
    return value


def param_columns(runs: pd.DataFrame) -> list[str]:
    """The parameter columns of ``runs`` that take more than one value, in column order.

    Parameters are the flattened scenario fields (dotted names such as ``network.loss``)
    and the top-level fields ``scenario``, ``help``, ``obstacles``, ``faults``; identity
    (``run_id``, ``seed``) and outcome columns are not parameters. Missing values count
    as one value of their own.
    """
    if not isinstance(runs, pd.DataFrame):
        raise ValueError(f"runs must be a DataFrame, got {type(runs).__name__}")
    out = []
    for col in runs.columns:
        is_param = ("." in col or col in _TOP_LEVEL_PARAMS) and not col.startswith(
            _OUTCOME_PREFIXES
        )
        if not is_param:
            continue
        values = {_hashable(v) for v in runs[col].tolist()}
        if len(values) > 1:
            out.append(col)
    return out
