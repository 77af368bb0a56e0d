"""desim.scenario: the validated, frozen scenario model, its defaults and flat().

Every model forbids unknown keys and validates its fields, so a bad value is a pydantic
ValidationError whose location names the field; cross-field rules (placement, fault
windows and vehicles, positions in Q and clear of obstacles, motion step within the
sensing period) name the fields in the message (docs/architecture.md section 2,
"Loading").  flat() gives the dotted `runs` columns (docs/reading.md 5).
"""

from __future__ import annotations

import ast
import copy
import math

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
            value = ast.literal_eval(value)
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
    assert flat["obstacles"] == repr([{"center": [0.5, 0.5], "radius": 0.05}])
    assert flat["name"] == "t" and "fleet" not in flat and "network" not in flat
    # changing one parameter changes exactly its column
    other = sc.model_copy(update={"timing": sc.timing.model_copy(update={"duration": 7.0})})
    changed = {k for k in flat if other.flat()[k] != flat[k]}
    assert changed == {"timing.duration"} and other.flat().keys() == flat.keys()
    assert Scenario.model_validate(BASE).flat()["obstacles"] == "[]"
