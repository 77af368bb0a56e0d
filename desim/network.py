"""What the channel does to messages, as configuration (seed Section IV; docs/reading.md 4-5).

:class:`NetworkConfig` (the scenario's ``[network]`` table) and its parts: latency
(:mod:`desim.latency`), per-link overrides, Bernoulli and Gilbert-Elliott burst loss,
duplication, partitions, radio outages and a communication range; and the names of the
fates a message can meet (:data:`FATES`).  The channel that carries messages out under this
configuration is :class:`desim.channel.Channel`; its module docstring gives the order in
which the fates are decided.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, StrictBool, model_validator

from desim.latency import LatencyConfig

__all__ = [
    "FATES",
    "FINAL_FATES",
    "GilbertElliott",
    "LatencyConfig",
    "LinkOverride",
    "NetworkConfig",
    "Partition",
    "RadioOutage",
    "max_vehicle",
    "vehicle_refs",
]

#: Every fate a record can have (``messages.fate`` column, docs/reading.md 5).
FATES: tuple[str, ...] = (
    "delivered",
    "duplicated",
    "dropped_loss",
    "dropped_partition",
    "dropped_range",
    "undeliverable",
    "in_flight",
)
#: The fates a record ends with (``in_flight`` is not one), in the order of the runs
#: table's ``messages_<fate>`` columns.
FINAL_FATES: tuple[str, ...] = tuple(sorted(f for f in FATES if f != "in_flight"))

# Strict: a string or a boolean is not coerced into a number (docs/architecture.md 2).
_CONFIG = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
_Vehicle = Field(strict=True, ge=0)
_VehicleId = Annotated[int, Field(strict=True)]


class LinkOverride(BaseModel):
    """Latency of the *directed* link ``src -> dst`` (the reverse link is not affected)."""

    model_config = _CONFIG
    src: int = _Vehicle
    dst: int = _Vehicle
    latency: LatencyConfig

    @model_validator(mode="after")
    def _two_ends(self) -> LinkOverride:
        if self.src == self.dst:  # the channel never sends a message to its sender
            raise ValueError(f"src={self.src} and dst={self.dst}: a link joins two vehicles")
        return self


class GilbertElliott(BaseModel):
    """Two-state (Good/Bad) burst-loss chain, one per directed link.

    The chain starts Good and makes one transition per message transmitted on its link
    (steps 1-3 of the module docstring passed), then loses the message with probability
    ``loss_good`` or ``loss_bad``.  A Bad sojourn lasts ``1 / p_bad_to_good`` messages on
    average; the stationary Bad share is ``p_good_to_bad / (p_good_to_bad + p_bad_to_good)``.
    """

    model_config = _CONFIG
    p_good_to_bad: float = Field(strict=True, ge=0, le=1)
    p_bad_to_good: float = Field(strict=True, gt=0, le=1)
    loss_good: float = Field(0.0, strict=True, ge=0, le=1)
    loss_bad: float = Field(1.0, strict=True, ge=0, le=1)


class Partition(BaseModel):
    """Cut between vehicle groups during ``[start, end)``.

    Vehicles listed in no group form one more, implicit group.  With ``one_way`` only
    messages from ``groups[0]`` to any other vehicle are cut.
    """

    model_config = _CONFIG
    start: float = Field(strict=True, ge=0)
    end: float = Field(strict=True)
    groups: list[list[_VehicleId]] = Field(min_length=1)
    one_way: StrictBool = False

    @model_validator(mode="after")
    def _check(self) -> Partition:
        if self.end <= self.start:
            raise ValueError(f"partition end must exceed start, got [{self.start}, {self.end})")
        seen: set[int] = set()
        for g in self.groups:
            if not g:
                raise ValueError(f"partition groups must be non-empty, got {self.groups!r}")
            for v in g:
                if v < 0 or v in seen:
                    raise ValueError(f"partition vehicle {v!r} negative or in two groups")
                seen.add(v)
        return self


class RadioOutage(BaseModel):
    """Vehicle whose radio neither sends nor receives during ``[start, end)``."""

    model_config = _CONFIG
    vehicle: int = _Vehicle
    start: float = Field(strict=True, ge=0)
    end: float = Field(strict=True)

    @model_validator(mode="after")
    def _check(self) -> RadioOutage:
        if self.end <= self.start:
            raise ValueError(f"outage end must exceed start, got [{self.start}, {self.end})")
        return self


class NetworkConfig(BaseModel):
    """Everything the channel does to messages; see the module docstring for the order.

    ``loss`` (Bernoulli, per record) and ``burst`` act independently: a record is lost if
    either loses it.  ``range`` is the communication radius (``None``: unlimited).
    """

    model_config = _CONFIG
    latency: LatencyConfig = LatencyConfig()
    links: list[LinkOverride] = Field(default_factory=list)
    loss: float = Field(0.0, strict=True, ge=0, lt=1)
    burst: GilbertElliott | None = None
    duplication: float = Field(0.0, strict=True, ge=0, lt=1)
    partitions: list[Partition] = Field(default_factory=list)
    outages: list[RadioOutage] = Field(default_factory=list)
    range: float | None = Field(None, strict=True, gt=0)

    @model_validator(mode="after")
    def _unique_links(self) -> NetworkConfig:
        keys = [(o.src, o.dst) for o in self.links]
        if len(set(keys)) != len(keys):
            raise ValueError(f"links has duplicate (src, dst) overrides: {keys!r}")
        return self


def vehicle_refs(config: NetworkConfig) -> list[tuple[str, int]]:
    """Every vehicle id the config mentions, with its dotted place (``outages[0].vehicle``).

    The scenario checks each against the fleet (desim.scenario.Scenario), so an id out
    of range is a validation error naming the field rather than a failure of the channel.
    """
    refs = [(f"links[{k}].{end}", getattr(o, end)) for k, o in enumerate(config.links)
            for end in ("src", "dst")]  # fmt: skip
    refs += [(f"partitions[{k}].groups[{g}][{m}]", v) for k, p in enumerate(config.partitions)
             for g, group in enumerate(p.groups) for m, v in enumerate(group)]  # fmt: skip
    refs += [(f"outages[{k}].vehicle", o.vehicle) for k, o in enumerate(config.outages)]
    return refs


def max_vehicle(config: NetworkConfig) -> int:
    """Largest vehicle id the config mentions (-1 if none)."""
    return max((v for _, v in vehicle_refs(config)), default=-1)
