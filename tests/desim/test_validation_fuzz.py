"""Validation before any work: every scenario table is refused in one line, or it runs.

Hypothesis generates scenario tables over every section (region, density, fleet,
obstacles, faults, network with partitions, outages and links, timing, sensing,
navigation, detector, protocol, recording, help, seed): a valid base of short duration
and a small fleet, then up to four mutations, each a field set to a value that may be
valid, extreme or nonsense (a string, a bool, NaN, 1e300, an id past the fleet...).
The property (docs/architecture.md section 2, "Loading"): ``scenarios.loader.load_dict``
either raises a one-line :class:`ScenarioError` naming a field, or the scenario
simulates to its end without an exception and with a finite final cost.

Examples: ``DESIM_FUZZ_EXAMPLES`` (default 2000: ~30 s on one core, a quarter of the
examples simulated; 3000 take ~41 s; deeper runs ``DESIM_FUZZ_EXAMPLES=20000``).
Derandomized: the same examples every run.  Each simulation is also bounded in wall
time (a validation that lets an unbounded run through fails here rather than hanging).
"""

from __future__ import annotations

import math
import os
import re
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from desim import simulate
from scenarios.loader import ScenarioError, load_dict

EXAMPLES = int(os.environ.get("DESIM_FUZZ_EXAMPLES", "2000"))
WALL_S = 20  # one accepted example must simulate within this

# Nonsense of every type, for any field.
JUNK = st.sampled_from(
    ["yes", "", "1.0", True, False, None, [], {}, [1.0], -1, 0, math.nan, math.inf,
     -math.inf, 1e300, -1e300, 2**64]
)  # fmt: skip
SECTIONS = ("seed", "help", "region", "density", "fleet", "obstacles", "navigation", "timing",
            "sensing", "detector", "network", "protocol", "faults", "recording", "name",
            "description")  # fmt: skip


def _num(valid: st.SearchStrategy[Any]) -> st.SearchStrategy[Any]:
    """Mostly a valid value, sometimes an extreme number, sometimes junk."""
    extreme = st.sampled_from([0.0, -0.0, 1e-300, 1e-9, 1e-6, 1e6, 1e9, 1e300, -1.0, 10.0])
    return st.one_of(valid, valid, valid, extreme, JUNK)


def _scale() -> st.SearchStrategy[float]:
    common = st.sampled_from([1.0, 1.0, 1.0, 1.0, 3.0, 0.05, 100.0])
    return st.one_of(common, common, common, st.sampled_from([1e-3, 1e-4, 1e5, 1e6, 1e7]))


REGIONS = {
    "square": [[0, 0], [1, 0], [1, 1], [0, 1]],
    "corridor": [[0, 0], [3, 0], [3, 1], [0, 1]],
    "triangle": [[0, 0], [1, 0], [0.2, 0.9]],
    "diamond": [[0.5, 0], [1, 0.5], [0.5, 1], [0, 0.5]],
    "sliver": [[0, 0], [1, 0.98], [0.98, 1]],
    "nonconvex": [[0, 0], [2, 0], [1, 0.2], [1, 2]],
    "collinear": [[0, 0], [1, 0], [2, 0]],
    "two": [[0, 0], [1, 0]],
}


@st.composite
def scenario_table(draw: st.DrawFn) -> dict[str, Any]:
    scale = draw(_scale())
    good = st.sampled_from(["square", "square", "corridor", "triangle", "diamond", "sliver"])
    shape = draw(st.one_of(good, good, good, good, st.sampled_from(sorted(REGIONS))))
    shift = draw(st.one_of(st.just(0.0), st.just(0.0), st.sampled_from([-0.5, 5.0, 1e5, 1e6])))
    verts = [[x * scale + shift, y * scale + shift] for x, y in REGIONS[shape]]
    width = max(v[0] for v in REGIONS[shape]) * scale

    def inside(pull: float = 0.0) -> st.SearchStrategy[list[float]]:
        """A point of the (convex) region: a convex combination of its vertices, pulled
        towards their mean by ``pull``."""
        mean = [sum(v[i] for v in verts) / len(verts) for i in (0, 1)]

        def combine(w: list[float]) -> list[float]:
            t = sum(w)
            p = [sum(wk * v[i] for wk, v in zip(w, verts, strict=False)) / t for i in (0, 1)]
            return [pull * mean[i] + (1 - pull) * p[i] for i in (0, 1)]

        return st.lists(st.floats(0.01, 1.0), min_size=len(verts), max_size=len(verts)).map(combine)

    def length(lo: float, hi: float) -> st.SearchStrategy[float]:
        return st.floats(lo, hi).map(lambda u: u * scale)

    n = draw(st.integers(1, 6))
    duration = draw(st.sampled_from([0.1, 0.5, 1.0, 2.0, 3.0]))
    data: dict[str, Any] = {"seed": draw(st.integers(0, 2**16))}
    if draw(st.booleans()) or shape != "square" or scale != 1.0 or shift:
        data["region"] = {"vertices": verts}
    placement = draw(st.sampled_from(["given", "random"]))
    fleet: dict[str, Any] = {"placement": placement}
    if placement == "random":
        fleet["count"] = n
        fleet["margin"] = draw(length(0.0, 0.3))
    else:
        fleet["positions"] = draw(st.lists(inside(), min_size=n, max_size=n))
    fleet["radius"] = draw(length(0.0, 0.04))
    fleet["max_speed"] = draw(length(0.01, 0.5))
    fleet["model"] = draw(st.sampled_from(["single_integrator", "unicycle"]))
    if fleet["model"] == "unicycle":
        fleet["lookahead"] = draw(length(0.005, 0.05))
        fleet["max_turn_rate"] = draw(st.floats(0.5, 6.0))
        if draw(st.booleans()):
            fleet["headings"] = draw(st.lists(st.floats(-4, 4), min_size=n, max_size=n))
    data["fleet"] = fleet
    data["timing"] = {
        "duration": duration,
        "sensing_period": draw(st.sampled_from([0.05, 0.1, 0.2])),
        "motion_step": draw(st.sampled_from([0.005, 0.01, 0.05])),
        "sensing_phase": draw(st.sampled_from(["aligned", "random"])),
    }
    data["navigation"] = {
        "d": 0.15 * scale, "step": 0.01 * scale, "goal_tolerance": 1e-3 * scale,
        "k": draw(st.sampled_from([1.0, 2.0, 4.0, 8.0])),
    }  # fmt: skip
    data["detector"] = {
        "window": draw(st.integers(1, 20)),
        "period": draw(st.sampled_from([0.1, 0.2, 0.5])),
        "threshold": draw(length(0.0, 0.05)),
        "deadband": draw(length(0.0, 0.01)),
        "alpha": draw(st.floats(0.001, 0.5)),
        "distance": draw(st.sampled_from(["path", "euclidean"])),
    }
    data["help"] = draw(st.booleans())
    data["protocol"] = {
        "variant": draw(st.sampled_from(["paper", "hardened", "robust"])),
        "response_timeout": draw(st.floats(0.05, 2.0)),
        "reply_timeout": draw(st.floats(0.05, 2.0)),
        "waypoint_timeout": draw(st.floats(0.5, 5.0)),
        "rerequest_delay": draw(st.floats(0.2, 2.0)),
    }
    data["sensing"] = {
        "knowledge": draw(st.sampled_from(["oracle", "beacons"])),
        # Up to noise that clamps measurements onto the vertices of Q (σ = 0.3 diam).
        "noise_sigma": draw(st.sampled_from([0.0, 0.0, 1e-4, 1e-3, 0.3])) * scale,
    }
    if draw(st.booleans()):
        data["density"] = {
            "kind": "gaussian_mixture", "weights": [1.0],
            "means": [draw(inside())],
            "covariances": [[[0.02 * scale**2, 0.0], [0.0, 0.02 * scale**2]]],
        }  # fmt: skip
    if draw(st.booleans()):
        data["obstacles"] = [
            {"center": draw(inside(0.5)), "radius": draw(length(0.01, 0.1))}
            for _ in range(draw(st.integers(1, 2)))
        ]  # fmt: skip
    if draw(st.booleans()):
        data["faults"] = [
            {"vehicle": draw(st.integers(0, n - 1)),
             "kind": draw(st.sampled_from(["navigation", "total", "stuck"])),
             "start": draw(st.floats(0.0, duration)),
             "trigger": draw(st.sampled_from(["time", "waypoint"]))}
            for _ in range(draw(st.integers(1, 3)))
        ]  # fmt: skip
    net: dict[str, Any] = {"loss": draw(st.sampled_from([0.0, 0.1, 0.5]))}
    if draw(st.booleans()):
        net["latency"] = draw(st.sampled_from([
            {"kind": "constant_jitter", "base": 0.01, "jitter": 0.002},
            {"kind": "uniform", "base": 0.05, "jitter": 1.5},
            {"kind": "exponential", "base": 0.005, "mean": 0.2},
            {"kind": "lognormal", "base": 0.0, "mean": 0.2, "sigma": 1.0},
        ]))  # fmt: skip
    if draw(st.booleans()):
        net["partitions"] = [{"start": 0.0, "end": duration / 2, "groups": [[0]]}]
        net["outages"] = [{"vehicle": n - 1, "start": 0.0, "end": duration / 2}]
    if n > 1 and draw(st.booleans()):
        net["links"] = [{"src": 0, "dst": n - 1, "latency": {"base": 0.05, "jitter": 0.01}}]
    if draw(st.booleans()):
        net["burst"] = {"p_good_to_bad": 0.1, "p_bad_to_good": 0.5}
        net["duplication"] = 0.1
    data["network"] = net
    data["recording"] = {"interval": draw(st.sampled_from([0.1, 0.5, 1.0])),
                         "timeseries": draw(st.booleans())}  # fmt: skip
    for _ in range(draw(st.sampled_from([0, 0, 0, 1, 1, 1, 2, 4]))):
        path, value = draw(_mutation(n, scale, width, shift))
        _set(data, path, value)
    return data


@st.composite
def _mutation(draw: st.DrawFn, n: int, scale: float, width: float, shift: float):
    """One field set to a valid, extreme or nonsense value."""
    vid = st.one_of(st.integers(0, n + 2), st.integers(-2, 2**31), JUNK)
    point = st.one_of(
        st.tuples(st.floats(-0.5, 1.5), st.floats(-0.5, 1.5)).map(
            lambda p: [p[0] * width + shift, p[1] * width + shift]
        ),
        st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), JUNK), max_size=3),
    )
    cov = st.one_of(
        st.sampled_from([
            [[0.01, 0.0], [0.0, 0.01]], [[0.01, 0.01], [0.01, 0.01]],
            [[0.01, 0.0], [0.0, -0.01]], [[0.01, 0.005], [-0.005, 0.01]],
            [[math.nan, 0.0], [0.0, 0.01]], [[1e-300, 0], [0, 1e-300]],
            [[1e300, 0.0], [0.0, 1e300]], [[1e-12, 0.0], [0.0, 1e-12]], [[0.01, 0.0]], "x",
        ]),
        st.lists(st.lists(st.floats(-1, 1), min_size=2, max_size=2), min_size=2, max_size=2),
        st.tuples(st.sampled_from([1e-12, 1e-8, 1e-6, 1e-4, 1e-3, 0.01, 1.0, 100.0]),
                  st.floats(-0.99, 0.99)).map(
            lambda a: [[a[0] * scale**2, a[1] * a[0] * scale**2],
                       [a[1] * a[0] * scale**2, a[0] * scale**2]]),
    )  # fmt: skip
    far = st.tuples(st.sampled_from([3.0, 30.0, 1e3, 1e5]), st.floats(-1, 1)).map(
        lambda a: [a[0] * a[1] * width + shift, a[0] * width + shift]
    )
    latency = st.fixed_dictionaries(
        {},
        optional={
            "kind": st.sampled_from(
                ["constant_jitter", "uniform", "exponential", "lognormal", "x"]
            ),
            "base": _num(st.floats(0, 1)), "jitter": _num(st.floats(0, 1)),
            "mean": _num(st.floats(1e-3, 1)), "sigma": _num(st.floats(0, 3)),
        },
    )  # fmt: skip
    window = st.fixed_dictionaries({"start": _num(st.floats(0, 3)), "end": _num(st.floats(0, 3))})
    options: list[tuple[str, st.SearchStrategy[Any]]] = [
        ("seed", st.one_of(st.integers(-5, 2**70), JUNK)),
        ("help", st.one_of(st.booleans(), JUNK, st.sampled_from(["yes", "true", 1]))),
        ("name", st.one_of(st.text(max_size=5), JUNK)),
        ("region.vertices", st.one_of(st.lists(point, max_size=6), JUNK)),
        ("region", JUNK),
        ("density.kind", st.one_of(st.sampled_from(["uniform", "gaussian_mixture"]), JUNK)),
        ("density.weights", st.lists(_num(st.floats(0.1, 3)), max_size=3)),
        ("density.means", st.lists(st.one_of(point, far), max_size=3)),
        ("density.means", st.lists(st.one_of(point, far), min_size=1, max_size=1)),
        ("density.covariances", st.lists(cov, max_size=3)),
        ("density.covariances", st.lists(cov, min_size=1, max_size=1)),
        ("fleet.count", st.one_of(st.integers(-1, 8), st.sampled_from([999, 1001, 10**5]), JUNK)),
        ("fleet.placement", st.one_of(st.sampled_from(["given", "random"]), JUNK)),
        ("fleet.positions", st.one_of(st.lists(point, max_size=n + 1), JUNK)),
        ("fleet.margin", _num(st.floats(0, 0.6).map(lambda u: u * scale))),
        ("fleet.radius", _num(st.floats(0, 0.6).map(lambda u: u * scale))),
        ("fleet.max_speed", _num(st.floats(0.01, 2).map(lambda u: u * scale))),
        ("fleet.max_turn_rate", _num(st.floats(0.1, 10))),
        ("fleet.lookahead", _num(st.floats(0.001, 0.2).map(lambda u: u * scale))),
        ("fleet.model", st.one_of(st.sampled_from(["single_integrator", "unicycle"]), JUNK)),
        ("fleet.headings", st.one_of(st.lists(_num(st.floats(-4, 4)), max_size=n + 1), JUNK)),
        ("fleet.count", st.integers(10, 60)),  # with a random placement: does it fit?
        ("obstacles", st.lists(st.fixed_dictionaries(
            {"center": point, "radius": _num(st.floats(0.01, 0.6).map(lambda u: u * scale))}),
            max_size=4)),
        ("obstacles", JUNK),
        ("navigation.k", _num(st.floats(0.5, 25))),
        ("navigation.d", _num(st.floats(1e-7, 2).map(lambda u: u * scale))),
        ("navigation.step", _num(st.floats(1e-7, 2).map(lambda u: u * scale))),
        ("navigation.goal_tolerance", _num(st.floats(1e-7, 2).map(lambda u: u * scale))),
        ("navigation.max_steps", st.one_of(st.integers(-1, 5000), st.just(10**7), JUNK)),
        ("timing.duration", _num(st.floats(0.01, 3))),
        ("timing.sensing_period", _num(st.floats(0.01, 1))),
        ("timing.motion_step", _num(st.floats(0.001, 0.2))),
        ("timing.sensing_phase", st.one_of(st.sampled_from(["aligned", "random"]), JUNK)),
        ("sensing.knowledge", st.one_of(st.sampled_from(["oracle", "beacons"]), JUNK)),
        ("sensing.noise_sigma", st.one_of(st.sampled_from([1e300, math.inf, -1e-3, "0.1"]),
                                          st.floats(0, 1e-3).map(lambda u: u * scale))),
        ("sensing.beacon_period", _num(st.floats(0.05, 1))),
        ("sensing.beacon_timeout", _num(st.floats(0.05, 2))),
        ("detector.window", st.one_of(st.integers(-1, 40), st.just(10**8), JUNK)),
        ("detector.alpha", _num(st.floats(0, 1))),
        ("detector.period", _num(st.floats(0.01, 1))),
        ("detector.threshold", _num(st.floats(0, 1))),
        ("detector.deadband", _num(st.floats(0, 0.1))),
        ("network.loss", _num(st.floats(0, 1))),
        ("network.duplication", _num(st.floats(0, 1))),
        ("network.range", _num(st.floats(0.01, 2).map(lambda u: u * scale))),
        ("network.latency", st.one_of(latency, JUNK)),
        ("network.burst", st.one_of(st.fixed_dictionaries(
            {"p_good_to_bad": _num(st.floats(0, 1)), "p_bad_to_good": _num(st.floats(0, 1))}),
            JUNK)),
        ("network.partitions", st.lists(st.builds(
            lambda w, g, o: {**w, "groups": g, "one_way": o}, window,
            st.lists(st.lists(vid, max_size=3), max_size=3), st.one_of(st.booleans(), JUNK)),
            max_size=2)),
        ("network.outages", st.lists(st.builds(lambda w, v: {**w, "vehicle": v}, window, vid),
                                     max_size=2)),
        ("network.links", st.lists(st.fixed_dictionaries(
            {"src": vid, "dst": vid, "latency": st.one_of(latency, JUNK)}), max_size=2)),
        ("protocol.variant", st.one_of(st.sampled_from(["paper", "hardened", "robust"]), JUNK)),
        ("protocol.response_timeout", _num(st.floats(0.01, 3))),
        ("protocol.offer_timeout", _num(st.floats(0.01, 3))),
        ("protocol.confirm_timeout", _num(st.floats(0.01, 3))),
        ("protocol.waypoint_timeout", _num(st.floats(0.01, 3))),
        ("protocol.rerequest_delay", _num(st.floats(0.05, 3))),
        ("protocol.poll_interval", _num(st.floats(0.05, 3))),
        ("protocol.adaptive_timeouts", st.one_of(st.booleans(), st.none(), JUNK)),
        ("protocol.exit_on_waypoint", st.one_of(st.booleans(), JUNK)),
        ("protocol.rto_min", _num(st.floats(0.01, 1))),
        ("protocol.rto_max", _num(st.floats(0.01, 20))),
        ("faults", st.lists(st.fixed_dictionaries(
            {"vehicle": vid, "kind": st.sampled_from(["navigation", "total", "stuck", "x"]),
             "start": _num(st.floats(0, 3))},
            optional={"end": _num(st.floats(0, 3)),
                      "trigger": st.sampled_from(["time", "waypoint", "x"])}), max_size=3)),
        ("recording.timeseries", st.one_of(st.booleans(), JUNK)),
        ("recording.interval", _num(st.floats(0.05, 1))),
        ("recording.detector", st.one_of(st.booleans(), JUNK)),
        ("nonsense", st.integers()),  # an unknown key
    ]  # fmt: skip
    k = draw(st.integers(0, len(options) - 1))
    path, strategy = options[k]
    return path, draw(strategy)


def _set(data: dict[str, Any], path: str, value: Any) -> None:
    *head, last = path.split(".")
    node = data
    for key in head:
        if not isinstance(node.get(key), dict):
            node[key] = {}
        node = node[key]
    node[last] = value


@contextmanager
def _wall_clock(seconds: int) -> Iterator[None]:
    def stop(signum: int, frame: object) -> None:
        raise TimeoutError(f"simulation ran longer than {seconds} s")

    old = signal.signal(signal.SIGALRM, stop)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


_FIELD = re.compile(r"\b(" + "|".join(SECTIONS) + r"|nonsense)\b")


@settings(
    max_examples=EXAMPLES,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(data=scenario_table(), baseline=st.booleans())
def test_a_scenario_is_refused_in_one_line_or_runs_to_its_end(data, baseline):
    try:
        sc = load_dict(data, "fuzz")
    except ScenarioError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith("fuzz: "), msg
        assert _FIELD.search(msg), f"no field named in {msg!r}"
        event(f"refused: {msg.split(': ')[1]}")  # --hypothesis-show-statistics
        return
    event("simulated")
    with _wall_clock(WALL_S):
        res = simulate(sc, baseline=baseline)
    assert math.isfinite(res.run["final_cost"]), res.run["final_cost"]


# Runs that once crashed inside the engine although their scenarios are sane: two
# known positions coincided and the cell code refused them.  The engine now splits such
# a cell (desim.region.separate_coincident); these pin what happens instead.

_TWO = {"region": {"vertices": [[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]},
        "fleet": {"placement": "random", "count": 2, "margin": 0.0, "max_speed": 0.5},
        "timing": {"duration": 3.0, "sensing_period": 0.05, "motion_step": 0.005},
        "help": False}  # fmt: skip


def test_two_vehicles_that_never_heard_each_other_meet_then_share_the_region():
    # Vehicle 1's radio is off for 1.5 s: neither hears the other and both head for the
    # centroid of Q, where they meet; once the beacons resume they split the square.
    data = {**_TWO, "sensing": {"knowledge": "beacons"},
            "network": {"outages": [{"vehicle": 1, "start": 0.0, "end": 1.5}]}}  # fmt: skip
    res = simulate(load_dict(data), seed=0, baseline=False)
    ts = res.timeseries
    met = ts[ts["t"] == 1.5][["x", "y"]].to_numpy()
    assert np.linalg.norm(met[0] - met[1]) < 1e-9  # the case itself: they do meet
    a, b = res.final_positions
    assert np.linalg.norm(a - b) > 0.45  # two half-squares: centroids 0.5 apart
    assert res.run["final_cost"] == pytest.approx(2 * 0.5 * 1.25 / 12, rel=1e-3)


def test_noise_that_clamps_two_measurements_onto_one_vertex_runs_to_its_end():
    # σ = 0.5 on the unit square (accepted: tests/desim/test_knowledge.py uses it): two
    # noisy measurements beyond the same corner are both clamped onto that vertex.
    data = {"fleet": {"positions": [[0.5, 0.4], [0.2, 0.2], [0.8, 0.2]]}, "help": False,
            "timing": {"duration": 20.0}, "sensing": {"noise_sigma": 0.5}}  # fmt: skip
    res = simulate(load_dict(data), seed=0, baseline=False)
    assert math.isfinite(res.run["final_cost"]) and res.run["n_events"] > 0
    assert np.isfinite(res.timeseries[["x", "y"]].to_numpy()).all()
