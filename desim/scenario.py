"""Typed, validated configuration of one simulated run (the in-memory scenario).

`scenarios` parses TOML files and built-in names into a :class:`Scenario`; the engine
(`desim.simulate`) consumes it.  The model lives here, not in `scenarios`, because the
dependency arrows point one way (``protocol <- desim <- analysis``, ``scenarios`` on top):
the engine must be able to type its input without importing the layer above it.

Every model is frozen and forbids unknown keys, so a typo in a scenario file is an error
naming the field rather than a silently ignored setting.  Numbers and booleans are
strict (``help = "yes"`` or ``duration = "60"`` is an error, not a coercion; an integer
is accepted where a float is expected), every float is finite, and a scenario that
validates is one the engine can run to its end (docs/architecture.md section 2,
"Loading"): vehicle ids in range, a positive definite density, obstacles inside Q and
apart, a random placement that fits, and a bounded amount of work (the ``MAX_*`` and
``MIN_*`` constants below, each with its reason).  Every problem is a one-line error
naming the dotted field and the value.
"""

from __future__ import annotations

import json
import math
from typing import Annotated, Any, Literal

import numpy as np
import shapely
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    StrictBool,
    model_serializer,
    model_validator,
)

from desim.detector import DetectorConfig
from desim.navigation import NavigationConfig
from desim.network import NetworkConfig, max_vehicle, vehicle_refs
from protocol.config import ProtocolConfig

__all__ = [
    "MAX_COORDINATE",
    "MAX_EVENTS",
    "MAX_FLEET",
    "MAX_OBSTACLES",
    "MAX_SEED",
    "MAX_WEIGHT",
    "MAX_WHITENED",
    "MIN_DIAMETER",
    "MIN_LENGTH_FRACTION",
    "MIN_WEIGHT",
    "PLACEMENT_RISK",
    "DensityConfig",
    "FaultConfig",
    "FleetConfig",
    "ObstacleConfig",
    "RecordingConfig",
    "RegionConfig",
    "Scenario",
    "SensingConfig",
    "TimingConfig",
    "placement_risk",
    "placement_tries",
]

# ------------------------------------------------------------------------------ bounds

#: Largest seed.  numpy's SeedSequence takes any integer >= 0, but the seed is stored
#: in int64 columns (the `runs` table's ``seed``, ``plan.parquet``'s ``seed``): a larger
#: one would fail only when the first table is written, after the run.
MAX_SEED = 2**63 - 1
#: Largest fleet.  Every per-vehicle step of a tick is local (the planner's obstacles come
#: from a spatial index shared by the fleet, random placement from a grid of cells), so
#: the work grows linearly with the fleet at a fixed density of vehicles
#: (``benchmarks/engine.py``); the bound keeps one run's tables in memory (10^4 vehicles:
#: under 2 GB).  Beacon knowledge keeps n x n tables (desim.sizes.BEACON_TABLE_MAX), bounded
#: by MAX_EVENTS' beacon copies.
MAX_FLEET = 10_000
#: Largest number of static obstacles: every plan filters all of them (desim.flow) and
#: every tick projects the goal off each (desim.navigation.project_goal).
MAX_OBSTACLES = 1000
#: Largest number of events of one kind a run may schedule: sensing ticks
#: (vehicles x duration / sensing_period), motion steps (duration / motion_step),
#: timeseries rows, beacon and protocol re-broadcast copies (:meth:`Scenario.workload`).
#: At the measured 0.05-0.35 ms per vehicle tick that is at most about an hour of CPU
#: and a few GB of rows: bounded, far above any built-in (fleet-stress: 3000 ticks).
#: It also keeps every period above 1e-7 of the duration, so ``t + period > t`` holds in
#: floating point for the whole run (a timer at ``t + period == t`` would never advance).
MAX_EVENTS = 10_000_000
#: Largest |coordinate| of any point (vertices, positions, obstacle centres, means).  The
#: kernels square lengths and the navigation function raises ``||q - goal||²`` to the
#: power k <= desim.navigation.MAX_K = 20: (2.9e6)^40 ~ 1e258 still is a float.
MAX_COORDINATE = 1e6
#: Smallest diameter of Q.  A few lengths of the engine are absolute and sized for the
#: seed's unit square (desim.planning.GOAL_EVENT_DISTANCE = 0.02, the 0.01 separation of
#: random placement, the 1e-12 s timer tolerance of desim.radio); below 1e-3 they are no
#: longer small against the region.
MIN_DIAMETER = 1e-3
#: Navigation lengths (``d``, ``step``, ``goal_tolerance``, a unicycle's ``lookahead``)
#: are at most diam(Q) and at least this fraction of it (the noise: at most diam(Q)).
#: Above diam(Q) they mean nothing (every
#: point of Q is in range of every obstacle, a flow step crosses Q) and d⁴ overflows at
#: d ~ 1e77 (``navigation.d = 1e300`` raised OverflowError in the first tick); below
#: 1e-6 diam(Q) a length is under the rounding of the cell geometry (desim.geometry
#: treats frontiers under 1e-9 diam(Q) as points) and λ = (1 + d⁴) / d⁴ leaves the floats.
MIN_LENGTH_FRACTION = 1e-6
#: Random placement (desim.world.initial_positions) draws uniform points in the bounding
#: box of Q and gives up after 200 n + 1000 tries.  A random fleet is accepted only if
#: the chance that it gives up is at most this (:func:`placement_risk`), whatever the
#: seed: one failed run in 10^12, with the estimate's tries doubled (the calibration
#: against the sampler in tests/desim/test_scenario.py found it within a factor 2).
PLACEMENT_RISK = 1e-12
#: Largest covered fraction θ = (n - 1) π (sep / 2)² / |free area| a random placement
#: may reach: the sampler is random sequential adsorption, which jams at θ ≈ 0.547 for
#: discs; the series for its acceptance rate (:func:`placement_tries`) holds up to here.
_MAX_FILL = 0.4
#: Largest extent of Q in a mixture component's standard deviations: max over Q and
#: components of ||L⁻¹(q - μ)|| (Σ = L Lᵀ).  The mass integrals of desim.quadrature take
#: about ell (r_max + 3) / 8 sub-intervals per cell edge, both whitened, so a tick costs
#: ~W²: measured (5 vehicles) 0.3 ms a tick at W = 7 (paper-fig5's σ), 0.8 ms at 70,
#: 5 ms at 240, 46 ms at 700, 0.65 s at 2400 and out of memory at 7000 (σ = 1e-4 on the
#: unit square: 62 GB asked).  At 200 a tick costs at most ~15 times paper-fig5's.
MAX_WHITENED = 200.0
#: Bounds of a mixture weight.  Only the ratios of the weights move the vehicles; their
#: scale multiplies every mass and cost, which must stay far inside the floats.
MIN_WEIGHT, MAX_WEIGHT = 1e-6, 1e6
#: The factor by which placement_risk inflates the estimated tries (see PLACEMENT_RISK).
_PLACEMENT_SAFETY = 2.0


def _strict(**kw: Any) -> Any:
    """A strict, finite float field (``Field`` arguments ``kw`` added)."""
    return Field(strict=True, allow_inf_nan=False, **kw)


def _coordinate(x: float) -> float:
    if abs(x) > MAX_COORDINATE:
        raise ValueError(
            f"coordinate {x!r} is beyond MAX_COORDINATE = {MAX_COORDINATE:g} in magnitude"
        )
    return x


def _fleet_size(n: int) -> int:
    if n > MAX_FLEET:
        raise ValueError(f"{n} vehicles exceed MAX_FLEET = {MAX_FLEET}")
    return n


def _fleet_positions(points: list[Any]) -> list[Any]:
    _fleet_size(len(points))
    return points


def _seed(n: int) -> int:
    if n > MAX_SEED:
        raise ValueError(f"seed {n} exceeds MAX_SEED = 2**63 - 1 (int64 seed columns)")
    return n


Finite = Annotated[float, _strict()]
Coordinate = Annotated[float, _strict(), AfterValidator(_coordinate)]
Point = tuple[Coordinate, Coordinate]
PositiveFloat = Annotated[float, _strict(gt=0)]
NonNegativeFloat = Annotated[float, _strict(ge=0)]
Seed = Annotated[int, Field(strict=True, ge=0), AfterValidator(_seed)]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class RegionConfig(_Frozen):
    """The convex region Q (seed Section II), vertices in any orientation.

    Its diameter is at least :data:`MIN_DIAMETER`, its coordinates at most
    :data:`MAX_COORDINATE` in magnitude.
    """

    vertices: list[Point] = Field(
        default_factory=lambda: [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)],
        min_length=3,
    )

    @model_validator(mode="after")
    def _convex(self) -> RegionConfig:
        from desim.region import as_region

        region = as_region(self.array())
        if not region.diam >= MIN_DIAMETER:
            raise ValueError(
                f"vertices span a diameter of {region.diam:g}, below MIN_DIAMETER = "
                f"{MIN_DIAMETER:g}"
            )
        return self

    def array(self) -> np.ndarray:
        from desim.region import validate_region

        return validate_region(np.asarray(self.vertices, dtype=float))

    def diameter(self) -> float:
        """diam(Q): the largest distance between two vertices."""
        from desim.region import as_region

        return as_region(self.array()).diam

    def polygon(self) -> shapely.Polygon:
        """Q as a shapely polygon (counter-clockwise)."""
        return shapely.Polygon(self.array())


class DensityConfig(_Frozen):
    """The importance density φ of eq. (2).

    A mixture is checked by building it (:class:`desim.density.GaussianMixture`: finite,
    symmetric positive definite covariances), so what validates is what the engine takes.
    """

    kind: Literal["uniform", "gaussian_mixture"] = "uniform"
    weights: list[Annotated[float, _strict(ge=MIN_WEIGHT, le=MAX_WEIGHT)]] = Field(
        default_factory=list
    )
    means: list[Point] = Field(default_factory=list)
    covariances: list[tuple[tuple[Finite, Finite], tuple[Finite, Finite]]] = Field(
        default_factory=list
    )

    @model_validator(mode="after")
    def _shapes(self) -> DensityConfig:
        if self.kind == "gaussian_mixture":
            c = len(self.weights)
            if c == 0 or len(self.means) != c or len(self.covariances) != c:
                raise ValueError(
                    "gaussian_mixture needs as many weights, means and covariances "
                    f"(got {len(self.weights)}, {len(self.means)}, {len(self.covariances)})"
                )
            try:
                self.build()
            except ValueError as exc:  # covariances[k] must be symmetric / positive definite
                raise ValueError(f"density.{exc}") from None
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
    """The vehicles: initial placement, model and limits (seed Sections II and VI).

    At most :data:`MAX_FLEET` vehicles.  A random placement must fit in Q (checked by
    :class:`Scenario`, which knows the region and the obstacles).
    """

    count: Annotated[int, Field(strict=True, ge=1), AfterValidator(_fleet_size)] | None = None
    positions: Annotated[list[Point], AfterValidator(_fleet_positions)] | None = None
    placement: Literal["given", "random"] = "given"
    margin: NonNegativeFloat = 0.05  # random placement keeps this far from the boundary
    model: Literal["single_integrator", "unicycle"] = "single_integrator"
    max_speed: PositiveFloat = 0.1  # region units per second
    max_turn_rate: PositiveFloat = 3.0  # rad/s, unicycle only
    lookahead: PositiveFloat = 0.02  # feedback-linearization offset point, unicycle only
    radius: NonNegativeFloat = 0.02  # body radius; vehicles are discs for avoidance
    headings: list[Finite] | None = None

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
    """A static disc obstacle (seed II.D): it blocks motion, not sensing.

    Inside Q and apart from the others (checked by :class:`Scenario`): the navigation
    function's β is a product over disjoint discs (docs/reading.md 3.2).
    """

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

    vehicle: Annotated[int, Field(strict=True, ge=0)]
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
    """Run length and periods; the events they make are bounded (:data:`MAX_EVENTS`)."""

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
    timeseries: StrictBool = True
    interval: PositiveFloat = 0.5
    detector: StrictBool = True
    messages: StrictBool = True


def placement_tries(
    fleet: FleetConfig, region: RegionConfig, obstacles: list[ObstacleConfig]
) -> tuple[float, float, int]:
    """Expected tries of random placement, the smallest acceptance rate, and the budget.

    :func:`desim.world.initial_positions` draws uniform points in the bounding box B of
    Q and keeps one if it lies in the free set F (``margin`` inside Q, ``radius`` clear
    of every obstacle) and at least ``sep`` from the points kept so far; it gives up
    after 200 n + 1000 tries.  With k points kept, the part of F still open is taken as
    the random-sequential-adsorption value for discs of diameter ``sep``: Φ(θ) = 1 - 4θ +
    (6√3/π) θ² + (40/(√3π) - 176/(3π²)) θ³ (the low-density series), θ = k π (sep/2)² /
    |F| (against F itself, not its dilation: in a small F the discs' overhang excludes
    nothing, but the series' overlap terms overrate what is left).  The try that keeps
    point k + 1 then succeeds with probability p_k = |F| Φ(θ) / |B|.  Returns ``(Σ 1 /
    p_k, min p_k, budget)``: infinite tries, and p = 0, when F is empty or θ passes
    :data:`_MAX_FILL`.  Checked against the sampler itself (tests/desim/test_scenario.py).
    """
    n = fleet.size
    verts = region.array()
    poly = shapely.Polygon(verts)
    budget = 200 * n + 1000
    # The sampler's separation, as desim.world.initial_positions computes it.
    r = fleet.radius
    sep = max(3 * r, min(max(4 * r, 0.01), 0.5 * math.sqrt(poly.area / n)))
    free = poly.buffer(-fleet.margin, join_style="mitre") if fleet.margin > 0 else poly
    if obstacles and not free.is_empty:
        discs = [shapely.Point(o.center).buffer(o.radius + r, quad_segs=32) for o in obstacles]
        free = free.difference(shapely.union_all(discs))
    area = float(free.area)
    theta = (n - 1) * math.pi * (sep / 2) ** 2 / area if area > 0 else math.inf
    if not theta <= _MAX_FILL:
        return math.inf, 0.0, budget
    span = verts.max(axis=0) - verts.min(axis=0)
    box = float(span[0] * span[1])
    c2 = 6 * math.sqrt(3) / math.pi
    c3 = 40 / (math.sqrt(3) * math.pi) - 176 / (3 * math.pi**2)
    k = np.arange(n) * (math.pi * (sep / 2) ** 2 / area)
    p = np.minimum(1.0, area * (1 - 4 * k + c2 * k**2 + c3 * k**3) / box)
    return float(np.sum(1.0 / p)), float(p.min()), budget


def placement_risk(tries: float, p_min: float, budget: int) -> float:
    """Upper bound on the chance that random placement runs out of tries.

    The tries are a sum of independent geometric variables (one per vehicle) of mean
    ``tries`` and smallest success rate ``p_min``; Janson's bound (Statist. Probab. Lett.
    135, 2018, Thm 2.1) gives P(sum >= λ mean) <= exp(-p_min mean (λ - 1 - ln λ)).  The
    estimate's mean is doubled and its rate halved (:data:`_PLACEMENT_SAFETY`).
    """
    mean, p = tries * _PLACEMENT_SAFETY, p_min / _PLACEMENT_SAFETY
    if not mean < budget:
        return 1.0
    lam = budget / mean
    return math.exp(-p * mean * (lam - 1.0 - math.log(lam)))


class Scenario(_Frozen):
    """One simulated run's full configuration."""

    name: str = "custom"
    description: str = ""
    seed: Seed = 0
    region: RegionConfig = Field(default_factory=RegionConfig)
    density: DensityConfig = Field(default_factory=DensityConfig)
    fleet: FleetConfig
    obstacles: list[ObstacleConfig] = Field(default_factory=list, max_length=MAX_OBSTACLES)
    navigation: NavigationConfig = Field(default_factory=NavigationConfig)
    timing: TimingConfig = Field(default_factory=TimingConfig)
    sensing: SensingConfig = Field(default_factory=SensingConfig)
    detector: DetectorConfig = Field(default_factory=DetectorConfig)
    network: NetworkConfig = Field(default_factory=NetworkConfig)
    protocol: ProtocolConfig = Field(default_factory=ProtocolConfig)
    help: StrictBool = True  # run the help protocol at all (False = the no-help baseline)
    faults: list[FaultConfig] = Field(default_factory=list)
    recording: RecordingConfig = Field(default_factory=RecordingConfig)

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        # Cheap checks first; the geometric ones (shapely) and the placement estimate last.
        n = self.fleet.size
        for k, f in enumerate(self.faults):
            if f.vehicle >= n:
                raise ValueError(f"faults[{k}].vehicle={f.vehicle} but the fleet has {n} vehicles")
        if max_vehicle(self.network) >= n:
            for path, v in vehicle_refs(self.network):
                if v >= n:
                    raise ValueError(f"network.{path}={v} is not a vehicle of a fleet of {n}")
        if self.timing.motion_step > self.timing.sensing_period:
            raise ValueError(
                f"timing.motion_step={self.timing.motion_step} exceeds "
                f"timing.sensing_period={self.timing.sensing_period}"
            )
        for count, formula, kind in self.workload():
            if count > MAX_EVENTS:
                raise ValueError(
                    f"{formula} = {count:.3g} {kind}, over MAX_EVENTS = {MAX_EVENTS:.0e} per run"
                )
        diam = self.region.diameter()
        self._lengths(diam)
        self._density()
        poly = self.region.polygon()
        self._obstacles(poly, diam)
        self._fleet(poly, diam)
        return self

    def workload(self) -> list[tuple[float, str, str]]:
        """Events of each periodic kind the run may schedule (each bounded by MAX_EVENTS).

        Rows ``(count, how it is counted, kind)``; the protocol rows count the worst case
        (every vehicle re-broadcasting, or polling, for the whole run).
        """
        n, t = self.fleet.size, self.timing.duration
        tm, rec, sen, pro = self.timing, self.recording, self.sensing, self.protocol
        dur = f"timing.duration={t}"
        rows = [
            (n * t / tm.sensing_period,
             f"{n} vehicles x {dur} / timing.sensing_period={tm.sensing_period}",
             "sensing ticks"),
            (t / tm.motion_step, f"{dur} / timing.motion_step={tm.motion_step}",
             "motion steps"),
        ]  # fmt: skip
        if rec.timeseries:
            rows.append((n * t / rec.interval,
                         f"{n} vehicles x {dur} / recording.interval={rec.interval}",
                         "timeseries rows"))  # fmt: skip
        copies = max(n * (n - 1), n)  # a broadcast is one copy per other vehicle
        if sen.knowledge == "beacons":
            rows.append((copies * t / sen.beacon_period,
                         f"{copies} copies x {dur} / sensing.beacon_period={sen.beacon_period}",
                         "beacon copies"))  # fmt: skip
        if self.help:
            rows.append((copies * t / pro.rerequest_delay,
                         f"{copies} copies x {dur} / protocol.rerequest_delay="
                         f"{pro.rerequest_delay}", "re-request copies"))  # fmt: skip
            if pro.variant == "robust":
                rows.append((n * t / pro.poll_interval,
                             f"{n} vehicles x {dur} / protocol.poll_interval={pro.poll_interval}",
                             "polls"))  # fmt: skip
        return rows

    def _lengths(self, diam: float) -> None:
        """Navigation lengths and a unicycle's lookahead within [1e-6, 1] x diam(Q), the
        noise at most diam(Q)."""
        low = MIN_LENGTH_FRACTION * diam
        nav = self.navigation
        lengths = [("navigation.d", nav.d), ("navigation.step", nav.step),
                   ("navigation.goal_tolerance", nav.goal_tolerance)]  # fmt: skip
        if self.fleet.model == "unicycle":  # lookahead 1e300 raised OverflowError in a step
            lengths.append(("fleet.lookahead", self.fleet.lookahead))
        for name, value in lengths:
            if not low <= value <= diam:
                raise ValueError(
                    f"{name}={value} is outside [{low:.3g}, {diam:.6g}]: between "
                    f"MIN_LENGTH_FRACTION = {MIN_LENGTH_FRACTION:g} and 1 times the "
                    "region's diameter"
                )
        if self.sensing.noise_sigma > diam:
            raise ValueError(
                f"sensing.noise_sigma={self.sensing.noise_sigma} exceeds the region's "
                f"diameter {diam:.6g}"
            )

    def _density(self) -> None:
        """A mixture whose components see Q within MAX_WHITENED standard deviations."""
        dens = self.density
        if dens.kind != "gaussian_mixture":
            return
        verts = self.region.array()
        for c, (mean, cov) in enumerate(zip(dens.means, dens.covariances, strict=True)):
            s = np.asarray(cov, float)
            chol = np.linalg.cholesky(0.5 * (s + s.T))  # positive definite: checked
            w = np.linalg.solve(chol, (verts - np.asarray(mean, float)).T)
            extent = float(np.max(np.hypot(w[0], w[1])))
            if not extent <= MAX_WHITENED:
                raise ValueError(
                    f"density.covariances[{c}]={s.tolist()} with density.means[{c}]="
                    f"{tuple(mean)}: the region reaches {extent:.3g} standard deviations "
                    f"from the mean, over MAX_WHITENED = {MAX_WHITENED:g}"
                )

    def _obstacles(self, poly: shapely.Polygon, diam: float) -> None:
        """Every obstacle disc inside Q, no two overlapping (touching is allowed)."""
        if not self.obstacles:
            return
        tol = 1e-9 * diam
        centres = shapely.points([o.center for o in self.obstacles])
        radii = np.array([o.radius for o in self.obstacles])
        inside = shapely.contains(poly, centres)
        clearance = shapely.distance(poly.exterior, centres)
        for k, ob in enumerate(self.obstacles):
            if not inside[k] or clearance[k] < ob.radius - tol:
                where = (
                    "is outside the region"
                    if not inside[k]
                    else f"reaches {ob.radius - clearance[k]:.3g} outside the region"
                )
                raise ValueError(f"obstacles[{k}] (center={ob.center}, radius={ob.radius}) {where}")
        tree = shapely.STRtree(centres)
        pairs = tree.query(centres, predicate="dwithin", distance=2 * float(radii.max()))
        pairs = pairs[:, pairs[0] < pairs[1]]
        if pairs.shape[1]:
            gap = shapely.distance(centres[pairs[0]], centres[pairs[1]])
            gap = gap - radii[pairs[0]] - radii[pairs[1]]
            overlapping = sorted(
                (int(i), int(j)) for i, j in pairs[:, gap < -tol].T
            )  # the first pair in index order
            if overlapping:
                a, b = overlapping[0]
                oa, ob = self.obstacles[a], self.obstacles[b]
                raise ValueError(
                    f"obstacles[{a}] (center={oa.center}, radius={oa.radius}) and "
                    f"obstacles[{b}] (center={ob.center}, radius={ob.radius}) overlap"
                )

    def _fleet(self, poly: shapely.Polygon, diam: float) -> None:
        """Bodies that fit in Q; given positions in Q and clear; random ones placeable."""
        from desim.region import validate_points

        fleet = self.fleet
        inradius = float(shapely.maximum_inscribed_circle(poly, 1e-9 * diam).length)
        if fleet.radius >= inradius:
            raise ValueError(
                f"fleet.radius={fleet.radius} does not fit in the region (its largest "
                f"inscribed disc has radius {inradius:.6g})"
            )
        if fleet.placement == "given" and fleet.positions is not None:
            pts = np.asarray(fleet.positions, float)
            try:
                validate_points(pts, self.region.array())
            except ValueError as exc:
                raise ValueError(f"fleet.positions: {exc}") from None
            for k, ob in enumerate(self.obstacles):
                gap = np.hypot(*(pts - np.asarray(ob.center)).T) - ob.radius - fleet.radius
                if np.any(gap <= 0):
                    bad = int(np.argmax(gap <= 0))
                    at = tuple(pts[bad].tolist())
                    raise ValueError(f"fleet.positions[{bad}]={at} is inside obstacles[{k}]")
            return
        tries, p_min, budget = placement_tries(fleet, self.region, self.obstacles)
        risk = placement_risk(tries, p_min, budget)
        if not risk <= PLACEMENT_RISK:
            what = (
                "too little free area"
                if math.isinf(tries)
                else f"about {tries:.3g} expected tries of the sampler's {budget}, a failure "
                f"risk up to {risk:.2g}"
            )
            # Worded as desim.world.initial_positions words the failure, now met up front.
            raise ValueError(
                f"fleet.count={fleet.size}: could not place that many vehicles at random "
                f"(fleet.margin={fleet.margin}, fleet.radius={fleet.radius}, "
                f"{len(self.obstacles)} obstacles): {what}, over PLACEMENT_RISK = "
                f"{PLACEMENT_RISK:g}"
            )

    def flat(self) -> dict[str, object]:
        """Flattened parameters with dotted names (the `runs` table columns)."""
        out: dict[str, object] = {}

        def walk(prefix: str, value: object) -> None:
            if isinstance(value, dict):
                for k, v in value.items():
                    walk(f"{prefix}.{k}" if prefix else k, v)
            elif isinstance(value, list | tuple):
                # JSON text, which any Parquet reader can parse (not a Python repr).
                out[prefix] = json.dumps(list(value), sort_keys=True)
            else:
                out[prefix] = value

        walk("", self.model_dump(mode="json"))
        return out
