"""Knowledge from position beacons over the channel."""

from __future__ import annotations

import numpy as np

from desim import simulate
from desim.engine import build_world
from desim.geometry import cell_centroids
from desim.rng import run_seed_sequence
from scenarios import load

BASE = ["fleet.count=6", "timing.duration=40"]
FAST = 'network.latency={kind="constant_jitter", base=0.001, jitter=0.0005}'


def _residual(points: np.ndarray, active: list[int]) -> float:
    c = cell_centroids(points, active=active)
    return float(np.max(np.hypot(*(c[active] - points[active]).T)))


def test_tiny_latency_no_loss_approaches_the_oracle_run() -> None:
    oracle = simulate(load("random", BASE), seed=3, baseline=False)
    beacons = simulate(load("random", [*BASE, "sensing.knowledge='beacons'", FAST]), seed=3,
                       baseline=False)  # fmt: skip
    assert beacons.run["messages_sent"] > 0
    assert abs(beacons.run["final_cost"] - oracle.run["final_cost"]) < 1e-3
    assert np.max(np.abs(beacons.final_positions - oracle.final_positions)) < 0.02


def _moved_last_10s(res) -> float:
    ts = res.timeseries
    t1 = ts["t"].max()
    a = ts[ts["t"] == t1][["x", "y"]].to_numpy()
    b = ts[ts["t"] == t1 - 10][["x", "y"]].to_numpy()
    return float(np.abs(a - b).max())


def test_loss_half_still_converges_heavy_loss_keeps_the_fleet_wandering() -> None:
    """Measured (6 vehicles, seed 3, beacons every 0.2 s, peers dropped after 1 s):
    at 50 % loss the fleet settles to within 1 % of the lossless cost; at 90 % loss a
    peer goes unheard for a whole timeout with probability 0.9^5 = 0.59, views flicker,
    goals jump, and after 60 s the vehicles are still moving (a worse, unsettled cover)."""
    runs = {
        loss: simulate(
            load(
                "random",
                [
                    "fleet.count=6",
                    "timing.duration=60",
                    "sensing.knowledge='beacons'",
                    f"network.loss={loss}",
                ],
            ),
            seed=3,
            baseline=False,
        )
        for loss in (0.0, 0.5, 0.9)
    }
    lossless = runs[0.0].run["final_cost"]
    assert runs[0.5].run["messages_dropped_loss"] > 0
    assert abs(runs[0.5].run["final_cost"] - lossless) < 0.01 * lossless
    assert _moved_last_10s(runs[0.5]) < 0.05
    assert runs[0.9].run["final_cost"] > lossless * 1.1
    assert _moved_last_10s(runs[0.9]) > 0.1


def test_dead_vehicle_is_dropped_from_every_view_after_the_timeout() -> None:
    sc = load(
        "random",
        [*BASE, "sensing.knowledge='beacons'", "faults=[{vehicle=0, kind='total', start=10.0}]"],
    )
    world = build_world(sc, run_seed_sequence(4), help_enabled=False)
    world.env.run(until=9.9)
    assert all(world.measure(i)[1][0] for i in range(1, 6))  # everyone hears vehicle 0
    world.env.run(until=10.0 + sc.sensing.beacon_timeout + 0.3)
    assert not any(world.measure(i)[1][0] for i in range(1, 6))
    world.env.run(until=sc.timing.duration)
    # The survivors re-cover the region without it: a CVT of the five live vehicles.
    assert _residual(world.pos, [1, 2, 3, 4, 5]) < 0.02
    ch = world.channel.records_frame()
    assert (
        not ((ch["src"] == 0) & (ch["t_send"] > 10.0)).any()
        or (ch[(ch["src"] == 0) & (ch["t_send"] > 10.0)]["fate"] != "delivered").all()
    )
