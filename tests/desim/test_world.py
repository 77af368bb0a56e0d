"""desim.world: initial placement and the operations of one run's World.

The World holds the true state (poses, goals, the alive / nav_ok masks, detectors, the
recorder) and offers the operations the processes of desim.agents carry out
(docs/architecture.md section 2, "The World"); these tests drive the operations directly,
with no process running.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from desim.detector import DetectorConfig
from desim.rng import Streams
from desim.scenario import FleetConfig, ObstacleConfig, RegionConfig, Scenario
from desim.world import World, initial_positions

POS = [(0.2, 0.2), (0.8, 0.3), (0.5, 0.8)]


def _scenario(positions=POS, **kw) -> Scenario:
    fleet = kw.pop("fleet", None) or FleetConfig(positions=list(positions))
    return Scenario(fleet=fleet, **kw)


def _world(sc: Scenario | None = None, seed: int = 1, **kw) -> World:
    sc = sc if sc is not None else _scenario()
    return World(sc, Streams(np.random.SeedSequence(seed)), **kw)


def _events(world: World, kind: str | None = None) -> list[tuple]:
    """(t, vehicle, kind, detail) of the recorded events, optionally of one kind."""
    rows = [(e[2], e[3], e[4], e[11]) for e in world.rec.events]
    return [r for r in rows if kind is None or r[2] == kind]


# ---------------------------------------------------------------- initial positions


def test_given_positions_are_returned_as_a_fresh_array():
    sc = _scenario()
    got = initial_positions(sc, np.random.default_rng(0))
    assert got.tolist() == [list(p) for p in POS]
    got[0] = (9.0, 9.0)  # the caller owns it: the scenario is not changed
    assert initial_positions(sc, np.random.default_rng(0))[0].tolist() == [0.2, 0.2]


def test_random_placement_keeps_margin_obstacle_clearance_and_separation():
    fleet = FleetConfig(placement="random", count=25, margin=0.1, radius=0.02)
    obstacles = [ObstacleConfig(center=(0.5, 0.5), radius=0.15)]
    region = RegionConfig(vertices=[(0.0, 0.0), (2.0, 0.0), (1.5, 1.0), (0.2, 1.2)])
    sc = _scenario(fleet=fleet, obstacles=obstacles, region=region)
    P = initial_positions(sc, np.random.default_rng(3))
    assert P.shape == (25, 2)
    # margin: at least 0.1 inside every edge of the (CCW) region
    reg = sc.region.array()
    edges = np.roll(reg, -1, axis=0) - reg
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    offsets = np.einsum("ij,ij->i", normals, reg)
    assert np.all(P @ normals.T - offsets <= -0.1)
    # clear of the obstacle by more than a body radius
    assert np.all(np.hypot(*(P - [0.5, 0.5]).T) > 0.15 + 0.02)
    # never closer than three body radii (contact is two)
    d = np.hypot(*(P[:, None] - P[None]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    assert d.min() >= 3 * 0.02
    # the draw is the generator's: same seed, same fleet; another seed, another one
    assert np.array_equal(P, initial_positions(sc, np.random.default_rng(3)))
    assert not np.array_equal(P, initial_positions(sc, np.random.default_rng(4)))


def test_random_placement_that_cannot_fit_names_the_count():
    # margin 0.45 leaves a 0.1 x 0.1 square; 50 vehicles 0.07 apart do not fit there
    fleet = FleetConfig(placement="random", count=50, margin=0.45, radius=0.02)
    with pytest.raises(ValueError, match=r"fleet\.count=50: could not place"):
        initial_positions(_scenario(fleet=fleet), np.random.default_rng(0))


# ------------------------------------------------------------------------ creation


def test_a_new_world_is_healthy_at_rest_and_aims_where_it_stands():
    w = _world()
    assert w.n == 3 and w.env.now == 0
    assert w.pos.tolist() == [list(p) for p in POS]
    assert np.array_equal(w.goal, w.pos) and np.array_equal(w.target, w.pos)
    assert w.alive.all() and w.nav_ok.all() and not w.plans.active.any()
    assert w.fault_kind == [None] * 3 and w.waypoint == [None] * 3
    assert w.channel is None and w.monitor is None and w.drivers == []
    assert np.all((w.heading >= -np.pi) & (w.heading <= np.pi))
    assert [w.state_label(i) for i in range(3)] == ["-"] * 3
    assert _world(network=True).channel is not None


def test_given_headings_are_used_and_the_initial_stream_is_drawn_the_same():
    """docs/architecture.md section 8: headings are drawn even when given, so the
    'initial' stream's later draws do not depend on whether they were."""
    fleet = FleetConfig(placement="random", count=4, headings=[0.1, 0.2, 0.3, 0.4])
    given = _world(_scenario(fleet=fleet), seed=5)
    drawn = _world(_scenario(fleet=FleetConfig(placement="random", count=4)), seed=5)
    assert given.heading.tolist() == [0.1, 0.2, 0.3, 0.4]
    assert not np.array_equal(drawn.heading, given.heading)
    assert np.array_equal(given.pos, drawn.pos)
    nxt = given.streams.get("initial").random(3)
    assert np.array_equal(nxt, drawn.streams.get("initial").random(3))


def test_attach_radio_needs_the_channel_and_happens_once():
    with pytest.raises(RuntimeError, match="run 7: a radio needs the world's channel"):
        _world(run_id=7).attach_radio([], None)
    w = _world(network=True)
    drivers = [object(), object(), object()]
    w.attach_radio(drivers, None)  # type: ignore[arg-type]
    assert w.drivers is drivers
    with pytest.raises(RuntimeError, match="attached already"):
        w.attach_radio(drivers, None)  # type: ignore[arg-type]


# -------------------------------------------------------------------------- faults


def test_faults_set_the_masks_record_events_and_clear_again():
    w = _world()
    w.apply_fault(0, "total", True)
    w.apply_fault(1, "navigation", True)
    w.apply_fault(2, "stuck", True)
    assert w.alive.tolist() == [False, True, True]
    assert w.nav_ok.tolist() == [True, False, False]
    assert w.fault_kind == ["total", "navigation", "stuck"]
    assert [w.state_label(i) for i in range(3)] == ["dead", "-", "-"]
    for i, kind in enumerate(("total", "navigation", "stuck")):
        w.apply_fault(i, kind, False)
    assert w.alive.all() and w.nav_ok.all() and w.fault_kind == [None] * 3
    assert [e[2:] for e in _events(w)] == [
        ("fault_injected", "total"), ("fault_injected", "navigation"),
        ("fault_injected", "stuck"), ("fault_cleared", "total"),
        ("fault_cleared", "navigation"), ("fault_cleared", "stuck"),
    ]  # fmt: skip


@pytest.mark.parametrize("kind", ["total", "navigation", "stuck"])
def test_a_fault_freezes_the_vehicle_from_the_moment_it_begins(kind):
    """Motion steps due before the fault run with the old state (the world syncs first);
    from then on the faulty vehicle stays put while a healthy one goes on."""
    w = _world()
    for i in (0, 1):
        w.plans.set(i, np.array([w.pos[i], w.pos[i] + [0.0, 0.3]]))
    # steps are due at the float sums 0.01 + 0.01 + ...; 1.005 lies between the 100th
    # and the 101st: 100 steps of 0.01 s at 0.1 region units / s, both moved 0.1 up
    w.env.run(until=1.005)
    w.apply_fault(0, kind, True)
    assert w.pos[:2, 1] == pytest.approx([0.3, 0.4], abs=1e-12)
    frozen = w.pos[0].copy()
    w.env.run(until=2.005)
    assert w.pos[0].tolist() == frozen.tolist()
    assert w.pos[1, 1] == pytest.approx(0.5, abs=1e-12)
    assert _events(w, "fault_injected") == [(1.005, 0, "fault_injected", kind)]


# ----------------------------------------------------------------------- waypoints


def test_set_waypoint_redirects_counts_and_starts_a_new_detector_window():
    sc = _scenario(detector=DetectorConfig(window=2))
    w = _world(sc)
    ks = [w.detectors[1].update(t, d).k for t, d in ((0.0, 0.5), (0.5, 0.4), (1.0, 0.3))]
    assert ks == [None, None, 2]  # the window of 2 pairs is full: two decreases
    w.set_waypoint(1, (0.6, 0.6))
    assert w.waypoint[1].tolist() == [0.6, 0.6] and w.waypoints_set == 1
    assert not w.waypoint_reported[1]
    assert w.detectors[1].update(1.5, 0.2).k is None  # the window starts afresh
    w.clear_waypoint(1)
    assert w.waypoint[1] is None and w.waypoints_set == 1


def test_waypoint_event_is_shared_until_the_next_waypoint_then_renewed():
    w = _world()
    ev = w.waypoint_event(2)
    assert w.waypoint_event(2) is ev and not ev.triggered
    assert w.waypoint_event(1) is not ev  # one per vehicle
    w.set_waypoint(2, (0.1, 0.9))
    assert ev.triggered
    nxt = w.waypoint_event(2)
    assert nxt is not ev and not nxt.triggered
    w.set_waypoint(1, (0.4, 0.4))
    assert not nxt.triggered  # another vehicle's waypoint is not this one's


# ------------------------------------------------------------------------ detector


def test_detector_samples_read_the_path_or_the_straight_distance():
    plan = np.array([[0.8, 0.3], [0.5, 0.7]])
    path = SimpleNamespace(length_to_goal=0.75, stalled=False, points=plan)
    w = _world()
    w.target[1] = (0.5, 0.7)
    w.detector_sample(1, path, np.array([0.8, 0.3]))  # type: ignore[arg-type]
    w2 = _world(_scenario(detector=DetectorConfig(distance="euclidean")))
    w2.target[1] = (0.5, 0.7)
    # |(0.5, 0.7) - (0.8, 0.3)| = |(-0.3, 0.4)| = 0.5
    w2.detector_sample(1, path, np.array([0.8, 0.3]))  # type: ignore[arg-type]
    assert w.rec.detector[0][2:4] == (1, 0.75)
    assert w2.rec.detector[0][2:4] == (1, pytest.approx(0.5, abs=1e-15))
    assert w.detector_samples[1] is not None and w.detector_samples[0] is None
    # Both tests' inputs are recorded: the measured position and the command, the plan's
    # first v_max * period (0.1 * 0.5 = 0.05 along (-0.6, 0.8)), and the trap flag.
    assert w.rec.detector[0][7:9] == (0.8, 0.3)
    assert w.rec.detector[0][9:11] == (pytest.approx(-0.03), pytest.approx(0.04))
    assert w.rec.detector[0][11] is False


def test_a_detector_flip_is_an_event_and_reaches_every_listener():
    # window 1, α = 0.6: one pair without a decrease gives p = Pr(B(1, 1/2) <= 0) = 0.5
    # < α, a fault (distance above the 0.05 threshold); a decrease gives p = 1, recovery
    sc = _scenario(detector=DetectorConfig(window=1, alpha=0.6))
    w = _world(sc)
    heard: list[tuple[int, str]] = []
    w.listeners.append(lambda i, kind: heard.append((i, kind)))
    w.listeners.append(lambda i, kind: heard.append((-i, kind)))
    flips = []
    for d in (1.0, 1.0, 1.0, 0.5):
        path = SimpleNamespace(length_to_goal=d, stalled=True, points=w.pos[2:3])
        flips.append(w.detector_sample(2, path, w.pos[2]).changed)  # type: ignore[arg-type]
    assert flips == [None, "fault_detected", None, "recovery_detected"]
    assert heard == [(2, "fault_detected"), (-2, "fault_detected"),
                     (2, "recovery_detected"), (-2, "recovery_detected")]  # fmt: skip
    kinds = [e[2] for e in _events(w)]
    assert kinds == ["fault_detected", "recovery_detected"]
    assert "stalled=True" in _events(w)[0][3]


# ---------------------------------------------------------------- tessellation, rows


def test_the_tessellation_is_of_live_vehicles_and_cached_until_the_fleet_moves():
    w = _world()
    t0 = w.tessellation()
    assert w.tessellation() is t0  # nothing moved: the same object
    assert t0.mass.sum() == pytest.approx(1.0, rel=1e-12)  # uniform φ on the unit square
    w.apply_fault(0, "total", True)
    w.plans.set(1, np.array([w.pos[1], [0.8, 0.6]]))
    w.env.run(until=0.5)
    t1 = w.tessellation()
    assert t1 is not t0 and w.version > 0
    assert len(t1.cells[0]) == 0  # the dead vehicle owns no cell
    assert t1.mass[1:].sum() == pytest.approx(1.0, rel=1e-12)  # the others share all of Q


def test_the_tessellation_follows_the_live_set_even_when_nothing_moved():
    w = _world()
    w.tessellation()
    w.apply_fault(0, "total", True)
    assert len(w.tessellation().cells[0]) == 0
    w.apply_fault(0, "total", False)
    assert len(w.tessellation().cells[0]) > 0


def test_a_sample_row_per_vehicle_whose_cost_shares_sum_to_the_total():
    w = _world()
    w.apply_fault(2, "total", True)
    w.protocol_state[1] = "WaitingOffer"
    w.record_sample()
    rows = w.rec.timeseries
    assert [r[2] for r in rows] == [0, 1, 2]
    for r in rows:
        assert (r[3], r[4]) == tuple(w.pos[r[2]])
    assert [r[10] for r in rows] == ["-", "WaitingOffer", "dead"]
    assert np.isnan(rows[2][8])  # a dead vehicle has no share
    total = rows[0][9]
    assert all(r[9] == total for r in rows)
    assert rows[0][8] + rows[1][8] == pytest.approx(total, rel=1e-12)


def test_a_violation_becomes_a_violation_event():
    w = _world()
    v = SimpleNamespace(t=2.5, vehicle=1, property="orphan", episode=1_000_001, detail="why")
    w.record_violation(v)
    (ev,) = w.rec.events
    assert (ev[2], ev[3], ev[4], ev[8], ev[9], ev[11]) == (
        2.5, 1, "violation", "orphan", 1_000_001, "why")  # fmt: skip


def test_heard_beacons_are_what_the_vehicle_measures():
    w = _world(_scenario(sensing={"knowledge": "beacons", "beacon_timeout": 1.0}))
    w.hear(0, 2, 0.45, 0.75)
    P, known = w.measure(0)
    assert known.tolist() == [True, False, True]
    assert P[2].tolist() == [0.45, 0.75] and P[0].tolist() == [0.2, 0.2]
