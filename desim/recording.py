"""Trace recording: events, timeseries and detector samples of one run, and its digest.

Rows are appended to plain lists during the run (cheap) and turned into pandas DataFrames
with fixed column orders and dtypes at the end (docs/reading.md 5), so every run of every
scenario has the same schema and Parquet shards of a sweep concatenate.

The *event digest* is a SHA-256 over the events table in a canonical text form (floats
as ``float.hex``) plus the final positions, so "same scenario and seed give the same event
stream bit for bit" is one string comparison, and replay can point at the first
diverging event.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from desim.tables import DETECTOR_COLUMNS, EVENT_COLUMNS, TIMESERIES_COLUMNS

__all__ = [
    "Recorder",
    "event_digest",
    "event_lines",
]


def _column(values: tuple, dtype: str) -> object:
    if dtype == "Int64":  # nullable: None -> <NA>
        n = len(values)
        mask = np.fromiter((v is None for v in values), bool, n)
        ints = np.fromiter((0 if v is None else v for v in values), np.int64, n)
        return pd.arrays.IntegerArray(ints, mask)
    if dtype in ("string", "Float64"):
        return pd.array(list(values), dtype=dtype)
    return np.asarray(values, dtype=dtype)


def _frame(rows: list[tuple], columns: dict[str, str]) -> pd.DataFrame:
    """Rows to a frame of fixed dtypes, column by column (4x faster than from_records
    followed by astype: a few ms of every run)."""
    if not rows:
        return pd.DataFrame({c: pd.Series(dtype=t) for c, t in columns.items()})
    cols = zip(*rows, strict=True)
    return pd.DataFrame({c: _column(v, t) for (c, t), v in zip(columns.items(), cols, strict=True)})


@dataclass
class Recorder:
    """Append-only buffers of one run's records."""

    run_id: int = 0
    events: list[tuple] = field(default_factory=list)
    timeseries: list[tuple] = field(default_factory=list)
    detector: list[tuple] = field(default_factory=list)
    record_timeseries: bool = True
    record_detector: bool = True

    def event(
        self,
        t: float,
        vehicle: int,
        kind: str,
        *,
        role: str | None = None,
        from_state: str | None = None,
        to_state: str | None = None,
        trigger: str | None = None,
        episode: int | None = None,
        peer: int | None = None,
        detail: str | None = None,
    ) -> None:
        self.events.append(
            (
                self.run_id,
                len(self.events),
                float(t),
                int(vehicle),
                kind,
                role,
                from_state,
                to_state,
                trigger,
                episode,
                peer,
                detail,
            )
        )

    def sample(self, rows: Iterable[tuple]) -> None:
        if self.record_timeseries:
            self.timeseries.extend(rows)

    def detector_sample(
        self,
        t: float,
        vehicle: int,
        distance: float,
        k: int | None,
        p: float | None,
        faulty: bool,
        position: tuple[float, float] = (math.nan, math.nan),
        command: tuple[float, float] = (math.nan, math.nan),
        stalled: bool = False,
    ) -> None:
        if self.record_detector:
            self.detector.append(
                (
                    self.run_id,
                    float(t),
                    int(vehicle),
                    float(distance),
                    k,
                    math.nan if p is None else float(p),
                    bool(faulty),
                    float(position[0]),
                    float(position[1]),
                    float(command[0]),
                    float(command[1]),
                    bool(stalled),
                )
            )

    def frames(self) -> dict[str, pd.DataFrame]:
        return {
            "events": _frame(self.events, EVENT_COLUMNS),
            "timeseries": _frame(self.timeseries, TIMESERIES_COLUMNS),
            "detector": _frame(self.detector, DETECTOR_COLUMNS),
        }


def _canon(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float | np.floating):
        return float(value).hex()
    return str(value)


def event_lines(events: pd.DataFrame) -> list[str]:
    """Canonical one-line form of each event (used by the digest and by replay diffs)."""
    cols = [c for c in EVENT_COLUMNS if c != "run_id"]
    out = []
    for row in events[cols].itertuples(index=False, name=None):
        out.append("|".join(_canon(v if not pd.isna(v) else None) for v in row))
    return out


def event_digest(events: pd.DataFrame, final_positions: np.ndarray) -> str:
    """SHA-256 of the canonical event lines and the final positions (hex string)."""
    h = hashlib.sha256()
    for line in event_lines(events):
        h.update(line.encode())
        h.update(b"\n")
    for x in np.asarray(final_positions, dtype=float).ravel():
        h.update(float(x).hex().encode())
    return h.hexdigest()
