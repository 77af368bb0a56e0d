"""Monte Carlo sweep specs (docs/reading.md 4-5).

A sweep spec is a TOML document validated into :class:`SweepSpec`: a base scenario (a
built-in name or a path, relative to the spec file, plus ``set`` overrides), factors,
replications per point, a root seed and an optional ``swarm`` mode.  A factor is a grid
(a TOML list: every value is a point) or a random draw (``{dist = "uniform" | "log-uniform"
| "choice", ...}``).  Grid factors are crossed in the order written; random factors and
the swarm features are drawn **independently for every run** from that run's own stream,
so ``replications`` is the number of runs (and of draws) per grid point::

    name = "loss"
    base = "random"
    set = ["fleet.count=3", "timing.duration=3"]
    seed = 7
    replications = 4
    [factors]
    network.loss = [0.0, 0.1]                               # grid: 2 points
    detector.alpha = { dist = "log-uniform", low = 0.01, high = 0.1 }

Run ``r`` (``r = point * replications + replicate``) uses
``SeedSequence(root, spawn_key=(r,))`` (docs/reading.md 4).  Its plan-time draws come from
children of its ``"swarm"`` stream (key ``(r, STREAM_IDS["swarm"], ...)``), which no
engine stream uses, so drawing parameters never shifts the simulation's randomness.  The
plan (:mod:`scenarios.plan`: run id, point, replicate, parameters as canonical JSON,
chunk) is fixed and every planned scenario validated before anything runs: a bad spec is
a one-line :class:`SweepError` and nothing is written.  Swarm mode is
:mod:`scenarios.swarm`.
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    StrictBool,
    Tag,
    ValidationError,
    model_validator,
)

from desim.scenario import MAX_SEED, Scenario
from scenarios import toml
from scenarios.loader import ScenarioError, load_dict
from scenarios.swarm import SwarmSpec

__all__ = [
    "MAX_PLANNED_RUNS",
    "ChoiceFactor",
    "GridFactor",
    "LogUniformFactor",
    "RecordingSpec",
    "SweepError",
    "SweepSpec",
    "UniformFactor",
    "build_scenario",
    "builtin_sweep_names",
    "load_spec",
    "read_spec",
]

#: Largest number of planned runs (grid points x replications).  The plan is built, every
#: run's scenario validated and held in memory before anything is written: measured
#: 0.4-0.9 ms and 1-2 KB a run (the built-in 10^4-run sweeps plan in 4-9 s), so 10^5
#: runs plan in about a minute and 100-200 MB, where 10^7 took over an hour and ~15 GB.
#: Ten times the largest built-in sweep; a larger study is several sweeps with other
#: root seeds.  Checked before anything is drawn (SweepSpec and make_plan).
MAX_PLANNED_RUNS = 100_000


class SweepError(ScenarioError):
    """Bad sweep input; ``str(err)`` is one line naming field and value."""


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Positive = Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)]


def _seed(n: int) -> int:
    if n > MAX_SEED:
        raise ValueError(f"seed {n} exceeds MAX_SEED = 2**63 - 1 (int64 seed columns)")
    return n


class UniformFactor(_Frozen):
    """``low + (high - low) * u``, ``u ~ U[0, 1)``."""

    dist: Literal["uniform"]
    low: Finite
    high: Finite

    @model_validator(mode="after")
    def _order(self) -> UniformFactor:
        if not self.low < self.high:
            raise ValueError(f"low={self.low} must be below high={self.high}")
        return self

    def draw(self, rng: np.random.Generator) -> float:
        return float(self.low + (self.high - self.low) * rng.random())


class LogUniformFactor(_Frozen):
    """``exp(U[log low, log high))`` for positive bounds (rates, thresholds)."""

    dist: Literal["log-uniform"]
    low: Positive
    high: Positive

    @model_validator(mode="after")
    def _order(self) -> LogUniformFactor:
        if not self.low < self.high:
            raise ValueError(f"low={self.low} must be below high={self.high}")
        return self

    def draw(self, rng: np.random.Generator) -> float:
        lo, hi = math.log(self.low), math.log(self.high)
        return float(math.exp(lo + (hi - lo) * rng.random()))


class ChoiceFactor(_Frozen):
    """One of ``values`` (any TOML values), with optional relative ``weights``."""

    dist: Literal["choice"]
    values: list[Any] = Field(min_length=1)
    weights: list[Positive] | None = None

    @model_validator(mode="after")
    def _weights(self) -> ChoiceFactor:
        if self.weights is not None and len(self.weights) != len(self.values):
            raise ValueError(
                f"weights has {len(self.weights)} entries for {len(self.values)} values"
            )
        return self

    def draw(self, rng: np.random.Generator) -> Any:
        p = None if self.weights is None else np.asarray(self.weights) / sum(self.weights)
        return copy.deepcopy(self.values[int(rng.choice(len(self.values), p=p))])


class GridFactor(_Frozen):
    """Every value is a point (a plain TOML list, or ``{grid = [...]}``)."""

    grid: list[Any] = Field(min_length=1)


def _factor_kind(value: Any) -> str | None:
    if isinstance(value, dict):
        return "grid" if "grid" in value else value.get("dist")
    return "grid" if isinstance(value, GridFactor) else getattr(value, "dist", None)


# Tagged so an error names the one kind the table is (not every union member's complaint).
Factor = Annotated[
    Annotated[GridFactor, Tag("grid")]
    | Annotated[UniformFactor, Tag("uniform")]
    | Annotated[LogUniformFactor, Tag("log-uniform")]
    | Annotated[ChoiceFactor, Tag("choice")],
    Discriminator(_factor_kind),
]


class RecordingSpec(_Frozen):
    """Recording overrides applied to every run (decimate or drop the timeseries)."""

    timeseries: StrictBool | None = None
    interval: Positive | None = None
    detector: StrictBool | None = None
    messages: StrictBool | None = None


class SweepSpec(_Frozen):
    """A validated sweep specification."""

    name: str = "sweep"
    description: str = ""
    base: str = Field(min_length=1)
    set: list[str] = Field(default_factory=list)
    seed: Annotated[int, Field(strict=True, ge=0), AfterValidator(_seed)]
    replications: Annotated[int, Field(strict=True, ge=1, le=MAX_PLANNED_RUNS)] = 1
    baseline: StrictBool = True
    chunk_size: Annotated[int, Field(strict=True, ge=1, le=100_000)] | None = None
    recording: RecordingSpec = Field(default_factory=RecordingSpec)
    factors: dict[str, Factor] = Field(default_factory=dict)
    swarm: SwarmSpec | None = None

    @model_validator(mode="before")
    @classmethod
    def _flatten_factors(cls, data: Any) -> Any:
        # TOML turns `network.loss = [...]` into nested tables; a list, or a table with
        # `dist` or `grid`, ends a factor's dotted name.
        if not isinstance(data, dict) or not isinstance(data.get("factors"), dict):
            return data
        flat: dict[str, Any] = {}

        def walk(prefix: str, node: dict[str, Any]) -> None:
            for key, value in node.items():
                name = f"{prefix}.{key}" if prefix else key
                if isinstance(value, list):
                    flat[name] = {"grid": value}
                elif isinstance(value, dict) and not ({"dist", "grid"} & value.keys()):
                    walk(name, value)
                else:
                    flat[name] = value

        walk("", data["factors"])
        return {**data, "factors": flat}

    @model_validator(mode="after")
    def _consistent(self) -> SweepSpec:
        if self.swarm is not None:
            clash = sorted(set(self.factors) & set(self.swarm.keys()))
            if clash:
                raise ValueError(f"factor {clash[0]!r} is also drawn by swarm mode")
        too_many = self.size_error()
        if too_many:
            raise ValueError(too_many)
        return self

    @property
    def points(self) -> int:
        """Grid points: the product of the grid factors' lengths."""
        return math.prod(len(f.grid) for f in self.factors.values() if isinstance(f, GridFactor))

    @property
    def planned(self) -> int:
        """Runs the plan will hold: grid points x replications."""
        return self.points * self.replications

    def size_error(self) -> str | None:
        """Why the plan would be too large (:data:`MAX_PLANNED_RUNS`), or None."""
        if self.planned <= MAX_PLANNED_RUNS:
            return None
        return (
            f"{self.points} grid points x replications={self.replications} = {self.planned} "
            f"runs exceed MAX_PLANNED_RUNS = {MAX_PLANNED_RUNS}"
        )

    @property
    def grid_keys(self) -> list[str]:
        return [k for k, f in self.factors.items() if isinstance(f, GridFactor)]

    @property
    def random_keys(self) -> list[str]:
        return sorted(k for k, f in self.factors.items() if not isinstance(f, GridFactor))


def builtin_sweep_names() -> list[str]:
    """Names of the built-in sweep specs (files of ``scenarios/builtin/sweeps``)."""
    return toml.builtin_names("builtin/sweeps")


def read_spec(name_or_path: str | Path) -> tuple[dict[str, Any], str, Path | None]:
    """The raw TOML table of a built-in sweep name or path, a label, and its directory."""
    return toml.read_toml(name_or_path, "builtin/sweeps", "sweep", SweepError)


def load_spec(
    source: str | Path | dict[str, Any], label: str = "sweep"
) -> tuple[SweepSpec, Path | None]:
    """Validate a spec (built-in name, TOML path or table); returns it and its directory."""
    where: Path | None = None
    if isinstance(source, dict):
        data = source
    else:
        data, label, where = read_spec(source)
    try:
        return SweepSpec.model_validate(data), where
    except ValidationError as exc:
        raise SweepError(toml.one_line(exc, label, "sweep")) from None


def build_scenario(base: dict[str, Any], params: dict[str, Any] | str, label: str) -> Scenario:
    """The scenario of one run: ``base`` with ``params`` applied in key order, validated.

    ``params`` maps dotted keys (list items by index: ``faults.0.start``) to values, as a
    dict or its canonical JSON text (the plan's ``params`` column).
    """
    values = json.loads(params) if isinstance(params, str) else params
    data: Any = base
    try:
        for key in sorted(values):  # prefixes first: `network` before `network.loss`
            data = toml.set_path(data, toml.split_key(key), values[key], key)
    except ValueError as exc:
        raise SweepError(f"{label}: {exc}") from None
    return load_dict(data, label)
