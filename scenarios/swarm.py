"""Swarm mode: many concurrent faults and channel troubles drawn per run (docs/reading.md 4).

A sweep's ``[swarm]`` table (:class:`SwarmSpec`) switches each listed feature on in each
run with probability ``p``, and draws its rates and windows; :func:`draw_swarm` returns
the run's dotted-key parameters.  Every draw comes from the run's own ``"swarm"`` stream
(key ``(r, STREAM_IDS["swarm"], 1 + feature index, ...)``), which no engine stream uses.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictBool, model_validator

from desim.rng import STREAM_IDS
from desim.scenario import Scenario

__all__ = ["SWARM_FEATURES", "FaultKind", "SwarmFeature", "SwarmSpec", "draw_swarm"]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


# Strict: a string or a bool for a number (TOML `p = "0.5"`, `p = true`) is refused,
# never coerced, like every scenario field.
Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Probability = Annotated[float, Field(strict=True, ge=0, le=1)]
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
    p: Probability = 0.5
    always: list[SwarmFeature] = Field(default_factory=list)  # on in every run
    max_faults: Annotated[int, Field(strict=True, ge=1, le=1000)] = 2
    fault_kinds: list[FaultKind] = Field(default_factory=_default_kinds, min_length=1)
    permanent: Probability = 0.3
    keep_base_faults: StrictBool = False  # append drawn faults to the base's instead of replacing
    loss: Range = (0.0, 0.3)
    duplication: Range = (0.0, 0.1)
    noise_sigma: Range = (0.0, 0.005)
    burst_p_good_to_bad: Range = (0.01, 0.1)
    burst_p_bad_to_good: Range = (0.2, 0.6)
    fault_fraction: Range | None = None  # fraction of the fleet failing (distinct vehicles)
    flap: Probability = 0.0  # probability a fault flaps
    flap_length: Range = (0.04, 0.12)  # each flap window and gap, fraction of the run
    helping: Probability = 0.0  # probability of trigger "waypoint"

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
