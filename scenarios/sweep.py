"""Monte Carlo sweep specs and their plans (docs/reading.md 4-5).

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
plan (run id, point, replicate, parameters as canonical JSON, chunk) is fixed and every
planned scenario validated before anything runs: a bad spec is a one-line
:class:`SweepError` and nothing is written.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import pandas as pd
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    model_validator,
)

from desim.scenario import Scenario
from desim.rng import STREAM_IDS
from scenarios import toml
from scenarios.loader import ScenarioError, apply_overrides, load_dict, read_source

__all__ = [
    "ChoiceFactor",
    "LogUniformFactor",
    "Plan",
    "PlannedRun",
    "SwarmSpec",
    "SweepError",
    "SweepSpec",
    "UniformFactor",
    "build_scenario",
    "builtin_sweep_names",
    "load_spec",
    "make_plan",
    "read_spec",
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
_MAX_RUNS = 10_000_000


class SweepError(ScenarioError):
    """Bad sweep input; ``str(err)`` is one line naming field and value."""


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


Finite = Annotated[float, Field(allow_inf_nan=False)]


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
    low: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    high: Annotated[float, Field(gt=0, allow_inf_nan=False)]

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
    weights: list[Annotated[float, Field(gt=0, allow_inf_nan=False)]] | None = None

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


Range = tuple[Finite, Finite]
SwarmFeature = Literal["faults", "loss", "burst", "duplication", "partition", "outage", "noise"]
#: Append only: a feature's index keys its own draw stream.
FaultKind = Literal["navigation", "stuck", "total"]


def _default_kinds() -> list[FaultKind]:
    return ["navigation", "stuck"]


SWARM_FEATURES: tuple[SwarmFeature, ...] = (
    "faults", "loss", "burst", "duplication", "partition", "outage", "noise",
)  # fmt: skip
_SWARM_KEYS = {
    "faults": "faults",
    "loss": "network.loss",
    "burst": "network.burst",
    "duplication": "network.duplication",
    "partition": "network.partitions",
    "outage": "network.outages",
    "noise": "sensing.noise_sigma",
}


class SwarmSpec(_Frozen):
    """Swarm mode: each run switches every listed feature on with probability ``p``.

    Rates are uniform in the stated ranges; fault, partition and outage windows start
    uniformly in the first half of the run and last 10-40% of it (a fault is permanent
    with probability ``permanent``).  A feature left off keeps the base scenario's value;
    drawn faults replace the base's unless ``keep_base_faults``.

    ``always`` lists features switched on in every run whatever ``p`` (their on/off
    flag is still drawn, so it shifts no other draw).

    Many concurrent failures (each off by default, and then drawing nothing, so plans
    of specs without them are unchanged; each draws from its own new child stream):

    * ``fault_fraction = [low, high]``: ``max(1, round(u * n))`` distinct vehicles fail
      (the first of a permutation of the fleet), ``u`` uniform in the range, instead of
      ``1..max_faults`` vehicles drawn with repetition.
    * ``flap``: probability that a failing vehicle's fault flaps: 2 or 3 failure
      windows alternating with recoveries (fail, recover, fail[, recover, fail]), every
      window and gap a fraction of the run uniform in ``flap_length`` (default 4-12%),
      the first starting uniformly in the first ``1 - 5 * flap_length[1]`` of the run
      (40%), so all end inside the run and none overlap.  With ``permanent`` the last
      window has no end.
    * ``helping``: probability that a failing vehicle's fault (the last window of a
      flapping one, so a late start cannot run into the earlier windows) has
      ``trigger = "waypoint"``: it is armed at its start and begins when the vehicle
      next heads for a protocol waypoint, a helper failing while it moves
      (:class:`desim.scenario.FaultConfig`).
    """

    features: list[SwarmFeature] = Field(default_factory=lambda: list(SWARM_FEATURES))
    p: Annotated[float, Field(ge=0, le=1)] = 0.5
    always: list[SwarmFeature] = Field(default_factory=list)  # on in every run
    max_faults: Annotated[int, Field(ge=1, le=1000)] = 2
    fault_kinds: list[FaultKind] = Field(default_factory=_default_kinds, min_length=1)
    permanent: Annotated[float, Field(ge=0, le=1)] = 0.3
    keep_base_faults: bool = False  # append drawn faults to the base's instead of replacing
    loss: Range = (0.0, 0.3)
    duplication: Range = (0.0, 0.1)
    noise_sigma: Range = (0.0, 0.005)
    burst_p_good_to_bad: Range = (0.01, 0.1)
    burst_p_bad_to_good: Range = (0.2, 0.6)
    fault_fraction: Range | None = None  # fraction of the fleet failing (distinct vehicles)
    flap: Annotated[float, Field(ge=0, le=1)] = 0.0  # probability a fault flaps
    flap_length: Range = (0.04, 0.12)  # each flap window and gap, fraction of the run
    helping: Annotated[float, Field(ge=0, le=1)] = 0.0  # probability of trigger "waypoint"

    @model_validator(mode="after")
    def _ranges(self) -> SwarmSpec:
        if len(set(self.features)) != len(self.features):
            raise ValueError(f"features has duplicates: {self.features!r}")
        missing = [f for f in self.always if f not in self.features]
        if missing:
            raise ValueError(f"always={self.always!r} lists {missing[0]!r}, not in features")
        if self.fault_fraction is not None:
            lo, hi = self.fault_fraction
            if not 0 < lo <= hi <= 1:
                raise ValueError(f"fault_fraction=({lo}, {hi}) must satisfy 0 < low <= high <= 1")
        lo, hi = self.flap_length
        if not 0 < lo <= hi <= 0.2:
            raise ValueError(f"flap_length=({lo}, {hi}) must satisfy 0 < low <= high <= 0.2")
        for name in ("loss", "duplication", "noise_sigma", "burst_p_good_to_bad"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"{name}=({lo}, {hi}) must satisfy 0 <= low <= high")
        lo, hi = self.burst_p_bad_to_good
        if not 0 < lo <= hi:
            raise ValueError(f"burst_p_bad_to_good=({lo}, {hi}) must satisfy 0 < low <= high")
        return self

    def keys(self) -> set[str]:
        """Scenario fields this mode may set (a factor may not set them too)."""
        return {_SWARM_KEYS[f] for f in self.features}


#: Child streams of the fault options (``_swarm_rng(root, r, 3, k)``); flags use
#: ``(1,)``, feature values ``(2, index)`` and random factors ``(0, key id)``.
_FAULT_FRACTION_STREAM, _FLAP_STREAM, _HELPING_STREAM = (3, 0), (3, 1), (3, 2)


def _flap_windows(
    rng: np.random.Generator, duration: float, length: tuple[float, float]
) -> list[tuple[float, float]]:
    """2 or 3 failure windows alternating with recoveries, each window and gap a
    fraction ``length`` of the run; the first starts early enough (3 windows and 2 gaps
    of the longest length fit after it) that all end inside the run."""
    t = float(rng.uniform(0.0, (1.0 - 5 * length[1]) * duration))
    windows = []
    for k in range(int(rng.integers(2, 4))):
        if k:
            t += float(rng.uniform(*length)) * duration  # recovered meanwhile
        end = t + float(rng.uniform(*length)) * duration
        windows.append((t, end))
        t = end
    return windows


def _swarm_rng(root: int, run_id: int, *tail: int) -> np.random.Generator:
    seq = np.random.SeedSequence(root, spawn_key=(run_id, STREAM_IDS["swarm"], *tail))
    return np.random.Generator(np.random.PCG64(seq))


def draw_swarm(
    spec: SwarmSpec, scenario: Scenario, root: int, run_id: int
) -> tuple[dict[str, Any], list[str]]:
    """Run ``run_id``'s swarm draws: ``({dotted key: value}, [features on])``.

    On/off flags come from one stream (one draw per known feature, listed or not, so
    listing a feature never shifts another's flag); each feature's values from its own.
    """
    flags = _swarm_rng(root, run_id, 1).random(len(SWARM_FEATURES)) < spec.p
    n, duration = scenario.fleet.size, scenario.timing.duration
    out: dict[str, Any] = {}
    on: list[str] = []

    def window(rng: np.random.Generator) -> tuple[float, float]:
        start = float(rng.uniform(0.0, 0.5 * duration))
        return start, start + float(rng.uniform(0.1, 0.4)) * duration

    for index, feature in enumerate(SWARM_FEATURES):
        drawn = flags[index] or feature in spec.always
        if feature not in spec.features or not drawn or (feature == "partition" and n < 2):
            continue
        rng = _swarm_rng(root, run_id, 2, index)
        on.append(feature)
        if feature == "faults":
            faults = []
            vehicles: list[int] | None = None
            if spec.fault_fraction is None:
                count = int(rng.integers(1, spec.max_faults + 1))
            else:
                pick = _swarm_rng(root, run_id, *_FAULT_FRACTION_STREAM)
                count = max(1, round(float(pick.uniform(*spec.fault_fraction)) * n))
                vehicles = [int(v) for v in pick.permutation(n)[:count]]
            flap = _swarm_rng(root, run_id, *_FLAP_STREAM) if spec.flap > 0 else None
            helping = _swarm_rng(root, run_id, *_HELPING_STREAM) if spec.helping > 0 else None
            for k in range(count):
                vehicle = int(rng.integers(n)) if vehicles is None else vehicles[k]
                kind = spec.fault_kinds[int(rng.integers(len(spec.fault_kinds)))]
                start, end = window(rng)
                permanent = rng.random() < spec.permanent
                windows = [(start, end)]
                if flap is not None and flap.random() < spec.flap:
                    windows = _flap_windows(flap, duration, spec.flap_length)
                moving = helping is not None and helping.random() < spec.helping
                for w, (start, end) in enumerate(windows):
                    last = w == len(windows) - 1
                    faults.append(
                        {"vehicle": vehicle, "kind": kind, "start": start}
                        | ({} if permanent and last else {"end": end})
                        | ({"trigger": "waypoint"} if moving and last else {})
                    )
            base = [f.model_dump(mode="json") for f in scenario.faults]
            out["faults"] = (base if spec.keep_base_faults else []) + faults
        elif feature == "partition":
            start, end = window(rng)
            members = sorted(int(v) for v in rng.permutation(n)[: int(rng.integers(1, n))])
            out["network.partitions"] = [{"start": start, "end": end, "groups": [members]}]
        elif feature == "outage":
            start, end = window(rng)
            out["network.outages"] = [{"vehicle": int(rng.integers(n)), "start": start, "end": end}]
        elif feature == "burst":
            out["network.burst"] = {
                "p_good_to_bad": float(rng.uniform(*spec.burst_p_good_to_bad)),
                "p_bad_to_good": float(rng.uniform(*spec.burst_p_bad_to_good)),
            }
        else:
            lo, hi = {"loss": spec.loss, "duplication": spec.duplication}.get(
                feature, spec.noise_sigma
            )
            out[_SWARM_KEYS[feature]] = float(rng.uniform(lo, hi))
    return out, on


class RecordingSpec(_Frozen):
    """Recording overrides applied to every run (decimate or drop the timeseries)."""

    timeseries: bool | None = None
    interval: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    detector: bool | None = None
    messages: bool | None = None


class SweepSpec(_Frozen):
    """A validated sweep specification."""

    name: str = "sweep"
    description: str = ""
    base: str = Field(min_length=1)
    set: list[str] = Field(default_factory=list)
    seed: Annotated[int, Field(ge=0)]
    replications: Annotated[int, Field(ge=1, le=_MAX_RUNS)] = 1
    baseline: bool = True
    chunk_size: Annotated[int, Field(ge=1, le=100_000)] | None = None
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
        points = math.prod(len(f.grid) for f in self.factors.values() if isinstance(f, GridFactor))
        if points * self.replications > _MAX_RUNS:
            raise ValueError(
                f"{points} points x {self.replications} replications exceed {_MAX_RUNS} runs"
            )
        return self

    @property
    def grid_keys(self) -> list[str]:
        return [k for k, f in self.factors.items() if isinstance(f, GridFactor)]

    @property
    def random_keys(self) -> list[str]:
        return sorted(k for k, f in self.factors.items() if not isinstance(f, GridFactor))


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
