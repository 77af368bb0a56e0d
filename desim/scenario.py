"""Typed, validated configuration of one simulated run (the in-memory scenario).

`scenarios` parses TOML files and built-in names into a :class:`Scenario`; the engine
(`desim.simulate`) consumes it.  The model lives here, not in `scenarios`, because the
dependency arrows point one way (``protocol <- desim <- analysis``, ``scenarios`` on top):
the engine must be able to type its input without importing the layer above it.

Every model is frozen and forbids unknown keys, so a typo in a scenario file is an error
naming the field rather than a silently ignored setting.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    model_serializer,
    model_validator,
)

from desim.detector import DetectorConfig
from desim.navigation import NavigationConfig
from desim.network import NetworkConfig
from protocol.config import ProtocolConfig

__all__ = [
    "DensityConfig",
    "FaultConfig",
    "FleetConfig",
    "ObstacleConfig",
    "RecordingConfig",
    "RegionConfig",
    "Scenario",
    "SensingConfig",
    "TimingConfig",
]

Point = tuple[float, float]
PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class RegionConfig(_Frozen):
    """The convex region Q (seed Section II), vertices in any orientation."""

    vertices: list[Point] = Field(
        default_factory=lambda: [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)],
        min_length=3,
    )

    @model_validator(mode="after")
    def _convex(self) -> RegionConfig:
        from desim.region import validate_region

        validate_region(np.asarray(self.vertices, dtype=float))
        return self

    def array(self) -> np.ndarray:
        from desim.region import validate_region

        return validate_region(np.asarray(self.vertices, dtype=float))


class DensityConfig(_Frozen):
    """The importance density φ of eq. (2)."""

    kind: Literal["uniform", "gaussian_mixture"] = "uniform"
    weights: list[PositiveFloat] = Field(default_factory=list)
    means: list[Point] = Field(default_factory=list)
    covariances: list[tuple[Point, Point]] = Field(default_factory=list)

    @model_validator(mode="after")
    def _shapes(self) -> DensityConfig:
        if self.kind == "gaussian_mixture":
            c = len(self.weights)
            if c == 0 or len(self.means) != c or len(self.covariances) != c:
                raise ValueError(
                    "gaussian_mixture needs as many weights, means and covariances "
                    f"(got {len(self.weights)}, {len(self.means)}, {len(self.covariances)})"
                )
        return self

    def build(self):  # -> desim.density.Density
        from desim.density import GaussianMixture, Uniform

        if self.kind == "uniform":
            return Uniform()
        return GaussianMixture(
            weights=np.asarray(self.weights, float),
            means=np.asarray(self.means, float),
            covariances=np.asarray(self.covariances, float),
        )


class FleetConfig(_Frozen):
    """The vehicles: initial placement, model and limits (seed Sections II and VI)."""

    count: Annotated[int, Field(ge=1, le=100_000)] | None = None
    positions: list[Point] | None = None
    placement: Literal["given", "random"] = "given"
    margin: NonNegativeFloat = 0.05  # random placement keeps this far from the boundary
    model: Literal["single_integrator", "unicycle"] = "single_integrator"
    max_speed: PositiveFloat = 0.1  # region units per second
    max_turn_rate: PositiveFloat = 3.0  # rad/s, unicycle only
    lookahead: PositiveFloat = 0.02  # feedback-linearization offset point, unicycle only
    radius: NonNegativeFloat = 0.02  # body radius; vehicles are discs for avoidance
    headings: list[float] | None = None

    @model_validator(mode="after")
    def _placement(self) -> FleetConfig:
        if self.placement == "given":
            if not self.positions:
                raise ValueError("placement 'given' needs positions")
            if self.count is not None and self.count != len(self.positions):
                raise ValueError(
                    f"count={self.count} disagrees with {len(self.positions)} positions"
                )
        elif self.count is None:
            raise ValueError("placement 'random' needs count")
        n = self.size
        if self.headings is not None and len(self.headings) != n:
            raise ValueError(f"headings has {len(self.headings)} entries for {n} vehicles")
        return self

    @property
    def size(self) -> int:
        return (
            len(self.positions)
            if self.placement == "given" and self.positions
            else int(self.count or 0)
        )


class ObstacleConfig(_Frozen):
    """A static disc obstacle (seed II.D): it blocks motion, not sensing."""

    center: Point
    radius: PositiveFloat


class FaultConfig(_Frozen):
    """One entry of the fault schedule (seed VI.A: failures injected as data).

    ``trigger = "time"`` (the default): the fault begins at ``start`` and clears at
    ``end`` (never, without one).  ``trigger = "waypoint"``: a helper failing while it
    moves (seed IV, MovingToWaypoint).  The fault is armed at ``start`` and begins at
    the first moment at or after it when the vehicle heads for a protocol waypoint (at
    :meth:`desim.world.World.set_waypoint`, or at ``start`` itself if it has one then);
    with an ``end`` it lasts ``end - start`` from that moment.  If the vehicle never
    heads for a waypoint before the run ends, the fault never begins and nothing is
    recorded.  Either way it is recorded by ``fault_injected`` / ``fault_cleared``
    events (``detail`` = kind).  No randomness is involved.

    A time-triggered fault serializes without ``trigger``, as before the field existed,
    so the `runs` table's ``faults`` column, ``sweep.json`` and plan digests of existing
    scenarios and sweeps are unchanged.
    """

    vehicle: Annotated[int, Field(ge=0)]
    kind: Literal["navigation", "total", "stuck"]
    start: NonNegativeFloat
    end: NonNegativeFloat | None = None
    trigger: Literal["time", "waypoint"] = "time"

    @model_validator(mode="after")
    def _window(self) -> FaultConfig:
        if self.end is not None and self.end <= self.start:
            raise ValueError(f"end={self.end} must be after start={self.start}")
        return self

    @model_serializer(mode="wrap")
    def _dump(self, handler: SerializerFunctionWrapHandler) -> dict[str, object]:
        data = handler(self)
        if self.trigger == "time":
            data.pop("trigger", None)
        return data

    @property
    def duration(self) -> float | None:
        """How long the fault lasts once it began (None: permanent)."""
        return None if self.end is None else self.end - self.start


class TimingConfig(_Frozen):
    duration: PositiveFloat = 60.0
    sensing_period: PositiveFloat = 0.1
    sensing_phase: Literal["aligned", "random"] = "aligned"
    motion_step: PositiveFloat = 0.01


class SensingConfig(_Frozen):
    """How a vehicle knows positions: the seed's camera system (oracle) or beacons."""

    knowledge: Literal["oracle", "beacons"] = "oracle"
    noise_sigma: NonNegativeFloat = 0.0
    beacon_period: PositiveFloat = 0.2
    beacon_timeout: PositiveFloat = 1.0


class RecordingConfig(_Frozen):
    timeseries: bool = True
    interval: PositiveFloat = 0.5
    detector: bool = True
    messages: bool = True


class Scenario(_Frozen):
    """One simulated run's full configuration."""

    name: str = "custom"
    description: str = ""
    seed: Annotated[int, Field(ge=0)] = 0
    region: RegionConfig = Field(default_factory=RegionConfig)
    density: DensityConfig = Field(default_factory=DensityConfig)
    fleet: FleetConfig
    obstacles: list[ObstacleConfig] = Field(default_factory=list)
    navigation: NavigationConfig = Field(default_factory=NavigationConfig)
    timing: TimingConfig = Field(default_factory=TimingConfig)
    sensing: SensingConfig = Field(default_factory=SensingConfig)
    detector: DetectorConfig = Field(default_factory=DetectorConfig)
    network: NetworkConfig = Field(default_factory=NetworkConfig)
    protocol: ProtocolConfig = Field(default_factory=ProtocolConfig)
    help: bool = True  # run the help protocol at all (False = the no-help baseline)
    faults: list[FaultConfig] = Field(default_factory=list)
    recording: RecordingConfig = Field(default_factory=RecordingConfig)

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        from desim.region import validate_points

        n = self.fleet.size
        region = self.region.array()
        if self.fleet.positions is not None and self.fleet.placement == "given":
            pts = np.asarray(self.fleet.positions, float)
            try:
                validate_points(pts, region)
            except ValueError as exc:
                raise ValueError(f"fleet.positions: {exc}") from None
            for k, ob in enumerate(self.obstacles):
                gap = np.hypot(*(pts - np.asarray(ob.center)).T) - ob.radius - self.fleet.radius
                if np.any(gap <= 0):
                    bad = int(np.argmax(gap <= 0))
                    at = tuple(pts[bad].tolist())
                    raise ValueError(f"fleet.positions[{bad}]={at} is inside obstacles[{k}]")
        for k, f in enumerate(self.faults):
            if f.vehicle >= n:
                raise ValueError(f"faults[{k}].vehicle={f.vehicle} but the fleet has {n} vehicles")
        if self.timing.motion_step > self.timing.sensing_period:
            raise ValueError(
                f"timing.motion_step={self.timing.motion_step} exceeds "
                f"timing.sensing_period={self.timing.sensing_period}"
            )
        return self

    def flat(self) -> dict[str, object]:
        """Flattened parameters with dotted names (the `runs` table columns)."""
        out: dict[str, object] = {}

        def walk(prefix: str, value: object) -> None:
            if isinstance(value, dict):
                for k, v in value.items():
                    walk(f"{prefix}.{k}" if prefix else k, v)
            elif isinstance(value, list | tuple) and value and isinstance(value[0], dict):
                out[prefix] = repr(value)
            elif isinstance(value, list | tuple):
                out[prefix] = repr(list(value))
            else:
                out[prefix] = value

        walk("", self.model_dump(mode="json"))
        return out
