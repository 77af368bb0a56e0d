"""The fixed plan of a sweep: every run's parameters, seed and chunk (docs/reading.md 4-5).

:func:`make_plan` resolves a :class:`scenarios.sweep.SweepSpec`'s base scenario, crosses
its grid factors, draws its random factors and swarm features for every run from that
run's own stream, and validates every planned scenario before anything runs: a bad spec
is a one-line :class:`scenarios.sweep.SweepError` and nothing is written.  Run ``r``
(``r = point * replications + replicate``) simulates with
``SeedSequence(root, spawn_key=(r,))``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from desim.rng import STREAM_IDS
from desim.scenario import Scenario
from scenarios.loader import ScenarioError, apply_overrides, load_dict, read_source
from scenarios.swarm import draw_swarm
from scenarios.sweep import SweepError, SweepSpec, build_scenario

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "CHUNK_TARGET_S",
    "Plan",
    "PlannedRun",
    "auto_chunk_size",
    "estimate_run_seconds",
    "make_plan",
]

#: Runs per chunk are chosen so one chunk is estimated to take this long.  The fixed cost
#: of a chunk (task dispatch, Parquet encoding, five fsync-ed files) measured ~60 ms, far
#: under 5%; the five Parquet footers per chunk (~10 KB for `runs`) are what needs long
#: chunks: at 12 runs per chunk they were 3 of the 25 KB a Figure 5 run takes.
CHUNK_TARGET_S = 30.0
#: Estimated engine cost per vehicle per simulated second at a 0.1 s sensing period.
#: Rough on purpose (measured, 3 vehicles, 60 s: ~0.4 s for `random`, ~1.1 s for
#: `paper-fig5` with help on); only the chunk size depends on it, never a result.
_COST_PER_VEHICLE_SECOND = 2.5e-3


@dataclass(frozen=True)
class PlannedRun:
    """One row of the plan: run ``run_id`` = ``point * replications + replicate``."""

    run_id: int
    point: int
    replicate: int
    params: str  # canonical JSON object {dotted key: value} applied to the base scenario
    swarm: str | None  # comma-separated swarm features switched on (None: no swarm mode)


@dataclass(frozen=True)
class Plan:
    """The fixed plan of a sweep: every run's parameters, seed and chunk.

    Attributes
    ----------
    spec : the validated spec.
    base : the resolved base scenario (every field, defaults included, JSON-able): what
        the runs use and replay rebuilds from, whatever later code changes to defaults.
    source : the base table as read, after ``set`` and ``recording`` overrides only; the
        sweep's identity (a resume under newer code with new defaults still matches).
    runs : tuple of :class:`PlannedRun`, in run id order (length ``planned``).
    chunk_size : runs per chunk; chunk ``c`` holds run ids ``[c * size, (c + 1) * size)``.
    columns : ``(dotted name, type)`` of the flattened parameters over all planned runs
        (type ``bool``, ``int64``, ``float64`` or ``string``), so every shard of the
        `runs` table has one schema even when runs differ in which optional fields exist.
    """

    spec: SweepSpec
    base: dict[str, Any]
    source: dict[str, Any]
    base_label: str
    runs: tuple[PlannedRun, ...]
    chunk_size: int
    columns: tuple[tuple[str, str], ...] = ()  # flattened parameter columns and their types

    @property
    def root_seed(self) -> int:
        return self.spec.seed

    @property
    def planned(self) -> int:
        return len(self.runs)

    @property
    def n_chunks(self) -> int:
        return -(-self.planned // self.chunk_size)

    def chunk_runs(self, chunk: int) -> tuple[PlannedRun, ...]:
        return self.runs[chunk * self.chunk_size : (chunk + 1) * self.chunk_size]

    def frame(self) -> pd.DataFrame:
        """The plan as the ``plan.parquet`` table (one row per run)."""
        import pandas as pd  # lazily: a sweep worker starts without pandas

        return pd.DataFrame(
            {
                "run_id": pd.Series([r.run_id for r in self.runs], dtype="int64"),
                "point": pd.Series([r.point for r in self.runs], dtype="int64"),
                "replicate": pd.Series([r.replicate for r in self.runs], dtype="int64"),
                "chunk": pd.Series([r.run_id // self.chunk_size for r in self.runs], dtype="int64"),
                "seed": pd.Series([self.root_seed] * self.planned, dtype="int64"),
                "params": pd.Series([r.params for r in self.runs], dtype="string"),
                "swarm": pd.Series([r.swarm for r in self.runs], dtype="string"),
            }
        )

    def digest(self) -> str:
        """SHA-256 of the base source table, the chunk size and every planned row."""
        h = hashlib.sha256(json.dumps(self.source, sort_keys=True).encode())
        h.update(f"|{self.root_seed}|{self.chunk_size}\n".encode())
        for r in self.runs:
            h.update(f"{r.run_id}|{r.point}|{r.replicate}|{r.params}|{r.swarm}\n".encode())
        return h.hexdigest()


def _canon(params: dict[str, Any]) -> str:
    return json.dumps(params, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _key_id(name: str) -> int:
    # A stable 32-bit id per factor name (not hash(): salted per process).
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "big")


def _factor_rng(root: int, run_id: int, name: str) -> np.random.Generator:
    seq = np.random.SeedSequence(root, spawn_key=(run_id, STREAM_IDS["swarm"], 0, _key_id(name)))
    return np.random.Generator(np.random.PCG64(seq))


def estimate_run_seconds(scenario: Scenario, baseline: bool) -> float:
    """A deterministic, rough engine cost model used only to size chunks."""
    steps = scenario.timing.duration * 0.1 / scenario.timing.sensing_period
    cost = _COST_PER_VEHICLE_SECOND * max(scenario.fleet.size, 1) * steps
    return cost * (2.0 if baseline and scenario.help else 1.0)


def auto_chunk_size(planned: int, run_seconds: float) -> int:
    """Runs per chunk: about :data:`CHUNK_TARGET_S` of work, at least 16 chunks if possible."""
    size = max(1, math.ceil(CHUNK_TARGET_S / max(run_seconds, 1e-6)))
    # Enough chunks to balance a few workers and to keep resume granularity useful.
    return max(1, min(size, math.ceil(planned / 16)))


def make_plan(spec: SweepSpec, where: Path | None = None, label: str | None = None) -> Plan:
    """Resolve the base scenario, draw every run's parameters and validate each run.

    Parameters
    ----------
    spec : the validated spec.
    where : directory a relative ``base`` path is resolved against (the spec's own).
    """
    label = label or spec.name
    too_many = spec.size_error()  # again: a spec copied without validation; before any draw
    if too_many:
        raise SweepError(f"{label}: {too_many}")
    base_src: str | Path = spec.base
    if where is not None and not Path(spec.base).is_absolute():
        candidate = where / spec.base
        if candidate.is_file():
            base_src = candidate
    try:
        base, base_label = read_source(base_src)
        base = apply_overrides(base, list(spec.set), base_label)
        rec = {k: v for k, v in spec.recording.model_dump().items() if v is not None}
        if rec:
            base.setdefault("recording", {}).update(rec)
        base_sc = load_dict(base, f"{label}: base {base_label}")
    except SweepError:
        raise
    except ScenarioError as exc:
        raise SweepError(f"{label}: base: {exc}") from None
    source = json.loads(json.dumps(base))  # the identity recorded in sweep.json
    base = base_sc.model_dump(mode="json")  # resolved, so sweep.json is self-contained
    grid_keys, random_keys = spec.grid_keys, spec.random_keys
    grids = [spec.factors[k].grid for k in grid_keys]  # type: ignore[union-attr]
    runs: list[PlannedRun] = []
    cache: dict[str, Scenario] = {}
    types: dict[str, str | None] = {}
    typed: set[tuple[tuple[str, str], ...]] = set()
    R = spec.replications
    for point, combo in enumerate(itertools.product(*grids)):
        for rep in range(R):
            r = point * R + rep
            params: dict[str, Any] = dict(zip(grid_keys, combo, strict=True))
            for key in random_keys:
                params[key] = spec.factors[key].draw(_factor_rng(spec.seed, r, key))  # type: ignore[union-attr]
            sc = _validated(base, params, cache, f"{label}: run {r}")
            features: str | None = None
            if spec.swarm is not None:
                extra, on = draw_swarm(spec.swarm, sc, spec.seed, r)
                params.update(extra)
                features = ",".join(on)
                sc = _validated(base, params, cache, f"{label}: run {r} (swarm)")
            text = _canon(params)
            # Column names and types depend on which keys a run sets and their types only.
            shape = tuple(sorted((k, type(v).__name__) for k, v in params.items()))
            if shape not in typed:
                typed.add(shape)
                _merge_types(types, sc.flat())
            runs.append(PlannedRun(r, point, rep, text, features))
    size = spec.chunk_size or auto_chunk_size(
        len(runs), estimate_run_seconds(base_sc, spec.baseline)
    )
    columns = tuple((k, t or "string") for k, t in types.items() if k not in _IDENTITY)
    return Plan(spec, base, source, base_label, tuple(runs), size, columns)


_IDENTITY = frozenset({"name", "seed", "description"})  # as desim.engine: not parameters


def _type_of(value: Any) -> str | None:
    if value is None:
        return None
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int64"
    if isinstance(value, float):
        return "float64"
    return "string"


def _merge_types(types: dict[str, str | None], flat: dict[str, Any]) -> None:
    for key, value in flat.items():
        new, old = _type_of(value), types.get(key)
        if key not in types or old is None:
            types[key] = new
        elif new is not None and new != old:
            types[key] = "float64" if {new, old} == {"int64", "float64"} else "string"


def _validated(
    base: dict[str, Any], params: dict[str, Any], cache: dict[str, Scenario], label: str
) -> Scenario:
    try:
        key = _canon(params)
    except ValueError:
        raise SweepError(f"{label}: a parameter is not finite: {params!r}") from None
    sc = cache.get(key)
    if sc is None:
        shown = ", ".join(f"{k}={v!r}" for k, v in params.items())
        try:
            sc = build_scenario(base, params, f"{label} [{shown}]" if shown else label)
        except SweepError:
            raise
        except ScenarioError as exc:
            raise SweepError(str(exc)) from None
        if len(cache) < 4096:  # grid-only sweeps repeat points; random ones rarely do
            cache[key] = sc
    return sc
