"""Engine benchmark: wall time per run with a breakdown, against a bare SimPy loop.

    python benchmarks/engine.py [--quick] [--sizes 3,100,1000]

For each fleet size it runs the full engine (navigation function, detector, recording
on; protocol off unless --help-on) for 60 s simulated, 10 Hz sensing, 100 Hz motion, and,
in the same process, a *bare* loop of the same shape (per-vehicle 10 Hz SimPy processes
that only read positions, one vectorized 100 Hz motion step) as the baseline.  The
breakdown comes from cProfile: own time summed by module (geometry, navigation,
detector, SimPy, recording, network, vehicles, other), so the next bottleneck is visible.
Targets: paper-fig1 60 s within 150 ms median; 100 vehicles within 2 s; 1000
vehicles within 15 s.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import time

import numpy as np
import simpy

from desim import simulate
from scenarios import load

BUCKETS = {
    "geometry": ("desim/geometry", "desim/density", "desim/polygon", "scipy/spatial"),
    "navigation": ("desim/navigation",),
    "detector": ("desim/detector",),
    "network": ("desim/network", "desim/latency", "desim/radio"),
    "protocol": ("protocol/",),
    "simpy": ("simpy/",),
    "recording": ("desim/recording", "pandas/", "pyarrow/"),
    "vehicles": ("desim/vehicles",),
}


def bare_loop(n: int, duration: float = 60.0) -> float:
    env = simpy.Environment()
    pos = np.random.default_rng(0).random((n, 2))
    goal = np.full((n, 2), 0.5)

    def sensing(i: int):
        while True:
            _ = pos[i] - goal[i]
            yield env.timeout(0.1)

    def motion():
        while True:
            yield env.timeout(0.01)
            pos[:] += 0.001 * (goal - pos)

    for i in range(n):
        env.process(sensing(i))
    env.process(motion())
    t0 = time.perf_counter()
    env.run(until=duration)
    return time.perf_counter() - t0


def scenario_for(n: int, help_on: bool):
    if n == 3:
        sc = load("paper-fig1")
    else:
        # Dense fleets need small bodies: 1000 discs of radius 0.02 exceed the square.
        sc = load("random", [f"fleet.count={n}", f"fleet.radius={min(0.02, 0.15 / n**0.5)}"])
    if help_on:
        sc = load("paper-fig5") if n == 3 else sc
    return sc


def breakdown(sc) -> dict[str, float]:
    prof = cProfile.Profile()
    prof.enable()
    simulate(sc, baseline=False)
    prof.disable()
    st = pstats.Stats(prof)
    out = dict.fromkeys([*BUCKETS, "other"], 0.0)
    total = 0.0
    for (file, _, _), (_, _, tottime, _, _) in st.stats.items():  # type: ignore[attr-defined]
        total += tottime
        for name, keys in BUCKETS.items():
            if any(k in file for k in keys):
                out[name] += tottime
                break
        else:
            out["other"] += tottime
    return {k: v / total for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--sizes", default="3,100,1000")
    ap.add_argument("--help-on", action="store_true", help="protocol on (paper-fig5 at n=3)")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    targets = {3: 0.150, 100: 2.0, 1000: 15.0}
    print(
        f"{'n':>6} {'median s':>9} {'bare s':>8} {'ratio':>6} {'target':>7}"
        "  breakdown (share of own time)"
    )
    for n in sizes:
        sc = scenario_for(n, args.help_on)
        reps = 1 if n >= 1000 else (3 if args.quick or n >= 100 else 9)
        simulate(sc, baseline=False)  # warm caches and imports
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            simulate(sc, baseline=False)
            times.append(time.perf_counter() - t0)
        med = statistics.median(times)
        bare = statistics.median(bare_loop(n) for _ in range(max(1, reps // 3)))
        shares = breakdown(sc) if n <= 100 or not args.quick else {}
        text = " ".join(f"{k}={v:.0%}" for k, v in shares.items() if v >= 0.005)
        tgt = targets.get(n)
        print(f"{n:>6} {med:9.3f} {bare:8.3f} {med / bare:6.1f} {tgt if tgt else '-':>7}  {text}")


if __name__ == "__main__":
    main()
