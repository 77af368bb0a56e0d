"""desim.scenario: the validated, frozen scenario model, its defaults and flat().

Every model forbids unknown keys and validates its fields, so a bad value is a pydantic
ValidationError whose location names the field; cross-field rules (placement, fault
windows and vehicles, positions in Q and clear of obstacles, motion step within the
sensing period) name the fields in the message (docs/architecture.md section 2,
"Loading").  flat() gives the dotted `runs` columns (docs/reading.md 5).
"""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
from pydantic import ValidationError

from desim.density import GaussianMixture, Uniform
from desim.scenario import (
    DensityConfig,
    FaultConfig,
    FleetConfig,
    RegionConfig,
    Scenario,
)

BASE: dict = {"fleet": {"positions": [[0.2, 0.2], [0.8, 0.3]]}}


def _with(path: str, value: object) -> dict:
    """BASE with the dotted ``path`` set to ``value`` (tables created on the way)."""
    data = copy.deepcopy(BASE)
    *head, last = path.split(".")
    node = data
    for key in head:
        node = node.setdefault(key, {})
    node[last] = value
    return data


def _locs(err: pytest.ExceptionInfo[ValidationError]) -> list[tuple]:
    return [tuple(e["loc"]) for e in err.value.errors()]


FAULT = {"vehicle": 0, "kind": "stuck", "start": 1.0}


@pytest.mark.parametrize(
    ("path", "value", "loc"),
    [
        ("seed", -1, ("seed",)),
        ("help", "sometimes", ("help",)),
        ("timing.duration", 0.0, ("timing", "duration")),
        ("timing.duration", math.inf, ("timing", "duration")),
        ("timing.sensing_period", -0.1, ("timing", "sensing_period")),
        ("timing.motion_step", "fast", ("timing", "motion_step")),
        ("timing.sensing_phase", "sometimes", ("timing", "sensing_phase")),
        ("fleet.count", 0, ("fleet", "count")),
        ("fleet.count", 100_001, ("fleet", "count")),
        ("fleet.max_speed", 0.0, ("fleet", "max_speed")),
        ("fleet.max_turn_rate", -3.0, ("fleet", "max_turn_rate")),
        ("fleet.lookahead", math.nan, ("fleet", "lookahead")),
        ("fleet.margin", -0.1, ("fleet", "margin")),
        ("fleet.radius", math.nan, ("fleet", "radius")),
        ("fleet.model", "car", ("fleet", "model")),
        ("fleet.placement", "grid", ("fleet", "placement")),
        ("fleet.positions", [[0.2], [0.8, 0.3]], ("fleet", "positions", 0, 1)),
        ("region.vertices", [[0, 0], [1, 0]], ("region", "vertices")),
        ("density.kind", "triangular", ("density", "kind")),
        ("density.weights", [-1.0], ("density", "weights", 0)),
        ("obstacles", [{"center": [0.5, 0.5], "radius": 0.0}], ("obstacles", 0, "radius")),
        ("obstacles", [{"center": [0.5, 0.5]}], ("obstacles", 0, "radius")),
        ("faults", [{**FAULT, "vehicle": -1}], ("faults", 0, "vehicle")),
        ("faults", [{**FAULT, "kind": "melted"}], ("faults", 0, "kind")),
        ("faults", [{**FAULT, "start": -1.0}], ("faults", 0, "start")),
        ("faults", [{**FAULT, "trigger": "detector"}], ("faults", 0, "trigger")),
        ("sensing.knowledge", "gps", ("sensing", "knowledge")),
        ("sensing.noise_sigma", -0.01, ("sensing", "noise_sigma")),
        ("sensing.beacon_period", 0.0, ("sensing", "beacon_period")),
        ("sensing.beacon_timeout", math.inf, ("sensing", "beacon_timeout")),
        ("recording.interval", 0.0, ("recording", "interval")),
        ("recording.timeseries", "maybe", ("recording", "timeseries")),
        ("protocol.variant", "seed", ("protocol", "variant")),
        ("detector.alpha", 1.0, ("detector", "alpha")),
        ("navigation.k", 0.0, ("navigation", "k")),
        ("navigation.settle", "loose", ("navigation", "settle")),
        # a typo is an error naming it, at any depth
        ("timming", {"duration": 1.0}, ("timming",)),
        ("fleet.cout", 3, ("fleet", "cout")),
        ("timing.durration", 5.0, ("timing", "durration")),
    ],
)
def test_each_bad_field_is_a_validation_error_naming_it(path, value, loc):
    with pytest.raises(ValidationError) as err:
        Scenario.model_validate(_with(path, value))
    assert loc in _locs(err), _locs(err)
    assert ".".join(str(x) for x in loc) in str(err.value)


@pytest.mark.parametrize(
    ("path", "value", "words"),
    [
        ("fleet", {"placement": "given"}, ["placement 'given' needs positions"]),
        ("fleet", {"placement": "random"}, ["placement 'random' needs count"]),
        ("fleet.count", 3, ["count=3 disagrees with 2 positions"]),
        ("fleet.headings", [0.0], ["headings has 1 entries for 2 vehicles"]),
        ("faults", [{**FAULT, "start": 2.0, "end": 1.0}], ["faults.0", "end=1.0", "start=2.0"]),
        ("faults", [{**FAULT, "start": 2.0, "end": 2.0}], ["end=2.0 must be after start=2.0"]),
        ("faults", [{**FAULT, "vehicle": 2}], ["faults[0].vehicle=2", "fleet has 2 vehicles"]),
        ("timing.motion_step", 0.2, ["timing.motion_step=0.2", "timing.sensing_period=0.1"]),
        ("fleet.positions", [[0.2, 0.2], [1.3, 0.3]], ["fleet.positions", "points[1]"]),
        ("fleet.positions", [[0.2, 0.2], [0.2, 0.2]], ["fleet.positions", "coincide"]),
        ("obstacles", [{"center": [0.8, 0.35], "radius": 0.05}],
         ["fleet.positions[1]=", "is inside obstacles[0]"]),
        ("region.vertices", [[0, 0], [2, 0], [1, 0.2], [1, 2]], ["region", "not convex"]),
        ("density", {"kind": "gaussian_mixture", "weights": [1.0]},
         ["gaussian_mixture needs as many weights, means and covariances (got 1, 0, 0)"]),
    ],
)  # fmt: skip
def test_cross_field_rules_name_the_fields_in_the_message(path, value, words):
    with pytest.raises(ValidationError) as err:
        Scenario.model_validate(_with(path, value))
    text = str(err.value)
    for w in words:
        assert w in text, text


def test_a_position_inside_an_obstacle_is_printed_as_plain_numbers():
    with pytest.raises(ValidationError) as err:
        Scenario.model_validate(_with("obstacles", [{"center": [0.8, 0.35], "radius": 0.05}]))
    assert "fleet.positions[1]=(0.8, 0.3) is inside obstacles[0]" in str(err.value)


def test_the_limits_themselves_are_accepted():
    ok = [
        ("timing.motion_step", 0.1),  # = sensing_period
        ("fleet.margin", 0.0),
        ("fleet.radius", 0.0),
        ("sensing.noise_sigma", 0.0),
        ("fleet.count", 2),  # = len(positions)
        ("faults", [{**FAULT, "vehicle": 1, "start": 0.0, "end": 1e-9}]),
        ("obstacles", [{"center": [0.8, 0.37], "radius": 0.05 - 1e-9}]),  # gap 1e-9 > 0
    ]
    for path, value in ok:
        Scenario.model_validate(_with(path, value))


def test_defaults_are_the_documented_ones_and_consistent():
    sc = Scenario.model_validate(BASE)
    # docs/reading.md 3.1: Q defaults to the unit square
    assert sorted(map(tuple, sc.region.array().tolist())) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    # docs/reading.md 3.5 and seed VI.A.2: N = 20, α = 0.05, MovingToWaypoint 10 s
    assert (sc.detector.window, sc.detector.alpha) == (20, 0.05)
    assert sc.protocol.waypoint_timeout == 10.0 and sc.protocol.variant == "paper"
    # the seed's setting: an exact camera system (oracle, no noise), help on, no faults
    assert (sc.sensing.knowledge, sc.sensing.noise_sigma) == ("oracle", 0.0)
    assert sc.help and sc.faults == [] and sc.obstacles == []
    assert isinstance(sc.density.build(), Uniform)
    assert sc.timing.motion_step <= sc.timing.sensing_period  # the defaults validate
    assert sc.fleet.placement == "given" and sc.fleet.size == 2
    # the dict and the object forms build the same scenario
    assert sc == Scenario(fleet=FleetConfig(positions=[(0.2, 0.2), (0.8, 0.3)]))


def test_models_are_frozen():
    sc = Scenario.model_validate(BASE)
    with pytest.raises(ValidationError, match="frozen"):
        sc.timing.duration = 5.0  # type: ignore[misc]
    with pytest.raises(ValidationError, match="frozen"):
        sc.help = False  # type: ignore[misc]


def test_fleet_size_region_orientation_fault_duration_and_density_build():
    assert FleetConfig(placement="random", count=7).size == 7
    assert FleetConfig(positions=[(0.1, 0.1)] * 3).size == 3
    # clockwise vertices in, counter-clockwise out (positive shoelace area)
    cw = RegionConfig(vertices=[(0, 0), (0, 2), (3, 2), (3, 0)]).array()
    x, y = cw[:, 0], cw[:, 1]
    area = 0.5 * sum(x[i] * y[(i + 1) % 4] - x[(i + 1) % 4] * y[i] for i in range(4))
    assert area == pytest.approx(6.0)
    assert FaultConfig(vehicle=0, kind="total", start=1.5, end=4.0).duration == 2.5
    assert FaultConfig(vehicle=0, kind="total", start=1.5).duration is None
    # one isotropic component of weight 2, σ² = 0.01: φ(μ) = 2 / (2π · 0.01)
    g = DensityConfig(kind="gaussian_mixture", weights=[2.0], means=[(0.5, 0.5)],
                      covariances=[((0.01, 0.0), (0.0, 0.01))]).build()  # fmt: skip
    assert isinstance(g, GaussianMixture)
    assert float(g([[0.5, 0.5]])[0]) == pytest.approx(2.0 / (2 * math.pi * 0.01), rel=1e-12)


# ------------------------------------------------------------------------- flat()


def _unflatten(flat: dict[str, object]) -> dict:
    """Nest dotted keys again, reading list values back from their repr."""
    out: dict = {}
    for key, value in flat.items():
        *head, last = key.split(".")
        node = out
        for k in head:
            node = node.setdefault(k, {})
        if isinstance(value, str) and value.startswith("["):
            value = json.loads(value)
        node[last] = value
    return out


def _rich() -> Scenario:
    return Scenario.model_validate({
        "name": "t",
        "fleet": {"positions": [[0.2, 0.2], [0.8, 0.3], [0.5, 0.8]], "headings": [0, 1, 2]},
        "obstacles": [{"center": [0.5, 0.5], "radius": 0.05}],
        "faults": [FAULT, {"vehicle": 2, "kind": "total", "start": 0.5, "end": 3.0,
                           "trigger": "waypoint"}],
        "density": {"kind": "gaussian_mixture", "weights": [1.0], "means": [[0.3, 0.3]],
                    "covariances": [[[0.02, 0.0], [0.0, 0.02]]]},
        "network": {"loss": 0.1, "latency": {"base": 0.02}},
    })  # fmt: skip


@pytest.mark.parametrize("make", [lambda: Scenario.model_validate(BASE), _rich])
def test_flat_loses_nothing_of_the_dump(make):
    """Dotted keys nest back, and list reprs read back, to the JSON dump exactly."""
    sc = make()
    flat = sc.flat()
    assert _unflatten(flat) == sc.model_dump(mode="json")
    # every column is a scalar (Parquet-friendly): no nested tables or lists left
    assert all(v is None or isinstance(v, str | int | float | bool) for v in flat.values())


def test_flat_names_columns_by_dotted_paths():
    sc = _rich()
    flat = sc.flat()
    assert flat["network.loss"] == 0.1  # docs/reading.md 5's example column
    assert flat["network.latency.base"] == 0.02  # any depth
    assert flat["fleet.max_speed"] == sc.fleet.max_speed and flat["protocol.variant"] == "paper"
    assert flat["fleet.headings"] == "[0.0, 1.0, 2.0]"
    assert json.loads(flat["obstacles"]) == [{"center": [0.5, 0.5], "radius": 0.05}]
    assert flat["name"] == "t" and "fleet" not in flat and "network" not in flat
    # changing one parameter changes exactly its column
    other = sc.model_copy(update={"timing": sc.timing.model_copy(update={"duration": 7.0})})
    changed = {k for k in flat if other.flat()[k] != flat[k]}
    assert changed == {"timing.duration"} and other.flat().keys() == flat.keys()
    assert Scenario.model_validate(BASE).flat()["obstacles"] == "[]"


# ------------------------------------------------------------- validation before any work
#
# Every scenario that validates runs to its end (tests/desim/test_validation_fuzz.py);
# each test below is one class of input that used to validate and then crash inside
# simulate, run unbounded, or be accepted silently.


def _refused(data: dict, *words: str) -> str:
    """The one-line loader error for ``data``, which must contain every word."""
    from scenarios.loader import ScenarioError, load_dict

    with pytest.raises(ScenarioError) as err:
        load_dict(data, "t")
    msg = str(err.value)
    assert "\n" not in msg, msg
    for w in words:
        assert w in msg, msg
    return msg


def _run_ok(data: dict, seeds: int = 1) -> None:
    from desim import simulate

    sc = Scenario.model_validate(data)
    for seed in range(seeds):
        simulate(sc, seed=seed, baseline=False)


SHORT = {**BASE, "timing": {"duration": 0.5}}
MIXTURE = {"kind": "gaussian_mixture", "weights": [1.0], "means": [[0.5, 0.5]]}


@pytest.mark.parametrize(
    ("path", "value", "words"),
    [
        ("network.outages", [{"vehicle": 7, "start": 0.0, "end": 1.0}],
         ["network.outages[0].vehicle=7 is not a vehicle of a fleet of 2"]),
        ("network.partitions", [{"start": 0.0, "end": 1.0, "groups": [[0], [1, 5]]}],
         ["network.partitions[0].groups[1][1]=5 is not a vehicle of a fleet of 2"]),
        ("network.links", [{"src": 0, "dst": 2, "latency": {}}],
         ["network.links[0].dst=2 is not a vehicle of a fleet of 2"]),
        ("network.links", [{"src": 1, "dst": 1, "latency": {}}],
         ["network.links.0", "src=1 and dst=1"]),
    ],
)  # fmt: skip
def test_network_vehicle_ids_are_checked_against_the_fleet(path, value, words):
    # Before: a ValueError out of desim.channel.Channel when the run started.
    _refused(_with(path, value), *words)
    _refused({**_with(path, value), "help": False}, *words)  # with no channel as well


@pytest.mark.parametrize(
    ("cov", "words"),
    [
        ([[0.01, 0.01], [0.01, 0.01]], ["density.covariances[0] must be positive definite",
                                        "[[0.01, 0.01], [0.01, 0.01]]"]),
        ([[0.01, 0.0], [0.0, -0.01]], ["density.covariances[0] must be positive definite"]),
        ([[0.01, 0.005], [-0.005, 0.01]], ["density.covariances[0] must be symmetric"]),
        ([[math.nan, 0.0], [0.0, 0.01]], ["density.covariances.0.0.0", "finite", "nan"]),
        ([[0.01, 0.0], [0.0, math.inf]], ["density.covariances.0.1.1", "finite", "inf"]),
        # the region 7e9 standard deviations wide: the quadrature asked for 62 GB
        ([[1e-20, 0.0], [0.0, 1e-20]], ["density.covariances[0]=", "MAX_WHITENED = 200"]),
    ],
)  # fmt: skip
def test_a_mixture_the_engine_cannot_integrate_is_refused(cov, words):
    _refused(_with("density", {**MIXTURE, "covariances": [cov]}), *words)


def test_a_mixture_mean_must_be_finite_and_see_the_region():
    cov = [[[0.01, 0.0], [0.0, 0.01]]]
    far = {**MIXTURE, "covariances": cov, "means": [[1e5, 0.5]]}  # 1e6 deviations away
    _refused(_with("density", far), "density.means[0]=(100000.0, 0.5)", "MAX_WHITENED")
    _refused(_with("density", {**far, "means": [[math.inf, 0.5]]}), "density.means.0.0", "inf")
    _refused(_with("density", {**far, "means": [[0.5, 0.5]], "weights": [1e300]}),
             "density.weights.0", "1e+300")  # fmt: skip
    Scenario.model_validate(_with("density", {**far, "means": [[0.5, 0.5]]}))  # paper-like


@pytest.mark.parametrize(
    ("path", "value", "field"),
    [
        ("obstacles", [{"center": [math.inf, 0.5], "radius": 0.1}], "obstacles.0.center.0"),
        ("fleet.positions", [[0.2, 0.2], [math.nan, 0.3]], "fleet.positions.1.0"),
        ("fleet.headings", [0.0, math.nan], "fleet.headings.1"),
        ("region.vertices", [[0, 0], [2e6, 0], [0, 1]], "region.vertices.1.0"),  # MAX_COORDINATE
        ("density.means", [[math.nan, 0.5]], "density.means.0.0"),
    ],
)
def test_no_number_anywhere_is_infinite_nan_or_beyond_the_coordinate_bound(path, value, field):
    # Before: obstacles at infinity raised in the first plan; NaN headings simulated.
    _refused(_with(path, value), field)


@pytest.mark.parametrize(
    ("path", "value", "words"),
    [
        # d⁴ overflowed: OverflowError in the first tick
        ("navigation.d", 1e300, ["navigation.d=1e+300 is outside", "region's diameter"]),
        ("navigation.d", 1e-300, ["navigation.d=1e-300 is outside"]),  # λ = 1/d⁴ overflows
        ("navigation.step", 2.0, ["navigation.step=2.0 is outside [1.41e-06, 1.41421]"]),
        ("navigation.goal_tolerance", 1e300, ["navigation.goal_tolerance=1e+300"]),
        ("navigation.k", 1e300, ["navigation.k", "less than or equal to 20"]),  # γ^k
        ("navigation.k", 0.01, ["navigation.k", "greater than or equal to 1"]),
        ("navigation.max_steps", 10**9, ["navigation.max_steps", "1000000"]),
        ("sensing.noise_sigma", 1e300, ["sensing.noise_sigma=1e+300 exceeds"]),
    ],
)
def test_navigation_lengths_are_bounded_by_the_region(path, value, words):
    _refused(_with(path, value), *words)


def test_a_unicycle_lookahead_is_bounded_by_the_region():
    data = _with("fleet.model", "unicycle")
    data["fleet"]["lookahead"] = 1e300  # before: OverflowError in the first motion step
    _refused(data, "fleet.lookahead=1e+300 is outside")
    data["fleet"]["model"] = "single_integrator"  # unused there: not checked
    Scenario.model_validate(data)


def test_lengths_scale_with_the_region():
    big = [[0, 0], [100, 0], [100, 100], [0, 100]]
    data = _with("region.vertices", big)
    data["fleet"]["positions"] = [[20, 20], [80, 30]]
    data["navigation"] = {"d": 15.0, "step": 1.0}
    Scenario.model_validate(data)
    _refused({**data, "navigation": {"d": 150.0}}, "navigation.d=150.0 is outside")


@pytest.mark.parametrize(
    ("fleet", "obstacles", "words"),
    [
        ({"placement": "random", "count": 500, "radius": 0.05}, [],
         ["fleet.count=500: could not place", "PLACEMENT_RISK"]),
        ({"placement": "random", "count": 3, "margin": 0.6}, [],
         ["fleet.count=3: could not place", "too little free area"]),
        ({"placement": "random", "count": 50, "margin": 0.45, "radius": 0.02}, [],
         ["fleet.count=50: could not place"]),
        ({"placement": "random", "count": 30, "radius": 0.02},
         [{"center": [0.5, 0.5], "radius": 0.5}], ["fleet.count=30: could not place"]),
    ],
)  # fmt: skip
def test_a_random_placement_that_cannot_fit_is_refused(fleet, obstacles, words):
    # Before: a ValueError out of desim.world.initial_positions when the run started.
    _refused({"fleet": fleet, "obstacles": obstacles}, *words)


def test_the_placement_estimate_agrees_with_the_sampler():
    """Accepted fleets near the limit place with every seed; refused ones (the estimate
    says "too full") do fail with the sampler itself.  The wider calibration (~1000
    configurations of regions, margins, radii, obstacles and fleets of 1-300) found the
    real mean tries within a factor 2 of placement_tries and no accepted one failing."""
    from desim.scenario import placement_risk, placement_tries
    from desim.world import initial_positions

    accepted = [
        {"placement": "random", "count": 40, "margin": 0.3, "radius": 0.01},  # fleet-stress
        {"placement": "random", "count": 150, "margin": 0.05, "radius": 0.01},
        {"placement": "random", "count": 20, "margin": 0.1, "radius": 0.03},
    ]
    for fleet in accepted:
        sc = Scenario.model_validate({"fleet": fleet})
        for seed in range(5):
            assert len(initial_positions(sc, np.random.default_rng(seed))) == fleet["count"]
    full = FleetConfig(placement="random", count=12, margin=0.3, radius=0.05)
    tries, p_min, budget = placement_tries(full, RegionConfig(), [])
    assert placement_risk(tries, p_min, budget) == 1.0
    sc = Scenario.model_construct(**{**Scenario.model_validate(BASE).__dict__, "fleet": full})
    with pytest.raises(ValueError, match="could not place"):
        initial_positions(sc, np.random.default_rng(0))


@pytest.mark.parametrize("seed", [2**63, 2**200])
def test_the_seed_fits_the_int64_seed_columns(seed):
    # Before: 2**63 simulated, and failed only when the runs table was written.
    _refused(_with("seed", seed), "seed", f"seed {seed} exceeds MAX_SEED = 2**63 - 1")
    _refused(_with("seed", -1), "seed", "greater than or equal to 0")
    Scenario.model_validate(_with("seed", 2**63 - 1))


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"timing": {"duration": 1e9}},
         ["2 vehicles x timing.duration=1000000000.0 / timing.sensing_period=0.1", "sensing ticks",
          "MAX_EVENTS = 1e+07"]),
        ({"timing": {"sensing_period": 1e-9, "motion_step": 1e-9}}, ["sensing ticks"]),
        ({"timing": {"motion_step": 1e-9}}, ["timing.motion_step=1e-09", "motion steps"]),
        ({"recording": {"interval": 1e-9}}, ["recording.interval=1e-09", "timeseries rows"]),
        ({"sensing": {"knowledge": "beacons", "beacon_period": 1e-9}},
         ["sensing.beacon_period=1e-09", "beacon copies"]),
        ({"protocol": {"rerequest_delay": 1e-9}}, ["protocol.rerequest_delay=1e-09"]),
        ({"protocol": {"variant": "robust", "poll_interval": 1e-9}}, ["protocol.poll_interval"]),
        ({"fleet": {"placement": "random", "count": 100_000}},
         ["fleet.count", "MAX_FLEET = 10000"]),
        ({"fleet": {"positions": [[0.001 * k, 0.5] for k in range(10_001)]}},
         ["fleet.positions", "10001 vehicles exceed MAX_FLEET"]),
        ({"obstacles": [{"center": [0.5, 0.5], "radius": 1e-5}] * 1001}, ["obstacles", "1000"]),
        ({"detector": {"window": 10**8}}, ["detector.window", "10000"]),
    ],
)  # fmt: skip
def test_the_work_of_a_run_is_bounded(changes, words):
    # Before: duration 1e9 or count 100000 validated and ran for hours.
    _refused({**BASE, **changes}, *words)


def test_only_the_events_a_run_makes_are_counted():
    # No timeseries, no beacons, no help: those periods make no events ...
    fine = {"recording": {"timeseries": False, "interval": 1e-9}, "help": False,
            "protocol": {"rerequest_delay": 1e-9, "poll_interval": 1e-9},
            "sensing": {"beacon_period": 1e-9}}  # fmt: skip
    Scenario.model_validate({**BASE, **fine})
    # ... until they are on.
    _refused({**BASE, **fine, "recording": {"interval": 1e-9}}, "timeseries rows")
    _refused({**BASE, **fine, "help": True}, "re-request copies")


@pytest.mark.parametrize(
    ("obstacles", "words"),
    [
        ([{"center": [0.5, 0.5], "radius": 0.1}, {"center": [0.55, 0.5], "radius": 0.1}],
         ["obstacles[0] (center=(0.5, 0.5), radius=0.1) and obstacles[1]", "overlap"]),
        ([{"center": [5.0, 5.0], "radius": 0.1}], ["obstacles[0]", "is outside the region"]),
        ([{"center": [0.98, 0.6], "radius": 0.1}], ["obstacles[0]", "reaches 0.08 outside"]),
        ([{"center": [0.5, 0.5], "radius": 0.7}], ["obstacles[0]", "outside the region"]),
        ([{"center": [0.4, 0.7], "radius": 0.05}, {"center": [0.6, 0.7], "radius": 0.05},
          {"center": [0.5, 0.75], "radius": 0.07}],
         ["obstacles[0]", "and obstacles[2]", "overlap"]),
    ],
)  # fmt: skip
def test_obstacles_lie_inside_the_region_and_apart(obstacles, words):
    _refused(_with("obstacles", obstacles), *words)


def test_obstacles_may_touch_each_other_and_the_boundary_but_not_more():
    touching = [{"center": [0.4, 0.7], "radius": 0.1}, {"center": [0.6, 0.7], "radius": 0.1},
                {"center": [0.9, 0.7], "radius": 0.1}]  # fmt: skip
    _run_ok({**SHORT, "obstacles": touching})
    deeper = [touching[0], {**touching[1], "radius": 0.1 + 1e-6}]
    _refused({**SHORT, "obstacles": deeper}, "obstacles[0]", "obstacles[1]", "overlap")
    _refused({**SHORT, "obstacles": [{"center": [0.9, 0.7], "radius": 0.1 + 1e-6}]},
             "obstacles[0]", "outside the region")  # fmt: skip


@pytest.mark.parametrize("radius", [10.0, 0.5, 0.6])
def test_a_vehicle_larger_than_the_region_is_refused(radius):
    _refused(_with("fleet.radius", radius), f"fleet.radius={radius} does not fit in the region",
             "radius 0.5")  # fmt: skip


@pytest.mark.parametrize(
    ("path", "value"),
    [
        ("help", "yes"),
        ("help", 1),
        ("recording.timeseries", "yes"),
        ("protocol.exit_on_waypoint", "true"),
        ("protocol.adaptive_timeouts", "no"),
        ("network.partitions", [{"start": 0.0, "end": 1.0, "groups": [[0]], "one_way": "yes"}]),
        ("timing.duration", "60"),
        ("timing.duration", True),
        ("fleet.count", "2"),
        ("fleet.count", 2.0),
        ("seed", "3"),
        ("faults", [{"vehicle": "0", "kind": "stuck", "start": 1.0}]),
        ("network.loss", "0.1"),
        ("network.latency", {"base": "0.01"}),
        ("detector.window", 20.0),
        ("navigation.k", "2"),
        ("fleet.positions", [["0.2", 0.2], [0.8, 0.3]]),
    ],
)
def test_strings_and_booleans_are_not_coerced(path, value):
    # pydantic's lax mode took help = "yes" as True and "60" as 60.0, silently.
    _refused(_with(path, value), path.split(".")[0])


def test_an_integer_still_does_for_a_float_but_not_its_text():
    sc = Scenario.model_validate({**BASE, "timing": {"duration": 5, "sensing_period": 1}})
    assert sc.timing.duration == 5.0 and isinstance(sc.timing.duration, float)
    _refused({**BASE, "timing": {"duration": "5"}}, "timing.duration", "'5'")


@pytest.mark.parametrize(
    ("path", "value", "field"),
    [
        ("network.latency", {"kind": "lognormal", "sigma": 1e3}, "network.latency.sigma"),
        ("network.latency", {"kind": "exponential", "mean": 1e300}, "network.latency.mean"),
        ("network.links", [{"src": 0, "dst": 1, "latency": {"base": 1e300}}],
         "network.links.0.latency.base"),
    ],
)  # fmt: skip
def test_latencies_are_bounded(path, value, field):
    # exp(sigma z) overflowed (math.exp raises) for a lognormal sigma of 1e3.
    _refused(_with(path, value), field)
