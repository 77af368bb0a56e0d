"""Engine benchmark: wall time per run with a breakdown, against a bare SimPy loop.

    python benchmarks/engine.py [--quick] [--sizes 3,100,1000] [--unit-square]
                                [--previous PATH] [--breakdown]

For each fleet size it runs the full engine (navigation function, detector, recording
on; protocol off unless --help-on) for 60 s simulated, 10 Hz sensing, 100 Hz motion, and,
in the same process, a *bare* loop of the same shape (per-vehicle 10 Hz SimPy processes
that only read positions, one vectorized 100 Hz motion step) as the baseline.  Each size
runs in a fresh process, so its peak memory (``resource.getrusage``) is its own.

Fleets keep the density of 100 vehicles on the unit square (body radius 0.015): Q is a
square of side sqrt(n / 100), so a vehicle has as many neighbours within the obstacle
range d at 10,000 vehicles as at 100, and the work per vehicle should not grow.
``--unit-square`` packs every fleet into the unit square instead (body radius 0.15 /
sqrt(n)): the vehicles within d then grow as n, and so does each plan's work, by the
scenario rather than by the engine.

Printed: the load average, per size the median wall time, the bare loop and the ratio,
the log-log growth slope from the previous size, the peak RSS, and (``--breakdown``, or
sizes up to 300 without ``--quick``) cProfile's own time summed by module.  With
``--previous PATH`` each size also runs on the engine checked out at PATH (another
PYTHONPATH, same scenario) with its speedup: its ratio to its own bare loop over ours
(the two run at different moments of a shared machine's load).
Targets: paper-fig1 60 s within 150 ms median; 100 vehicles within 2 s; 1000 vehicles
within 5 s; 10,000 within 2 minutes and 2 GB.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import math
import os
import pstats
import resource
import statistics
import subprocess
import sys
import time

import numpy as np
import simpy

BUCKETS = {
    "geometry": ("desim/geometry", "desim/density", "desim/polygon", "desim/kernels",
                 "scipy/spatial"),
    "planning": ("desim/planning", "desim/spatial", "desim/sensing"),
    "flow": ("desim/flow", "desim/navigation"),
    "detector": ("desim/detector",),
    "network": ("desim/network", "desim/latency", "desim/radio", "desim/channel"),
    "protocol": ("protocol/",),
    "simpy": ("simpy/",),
    "recording": ("desim/recording", "desim/tables", "pandas/", "pyarrow/"),
    "motion": ("desim/vehicles", "desim/motion", "desim/world"),
}  # fmt: skip
TARGETS = {3: 0.150, 100: 2.0, 1000: 5.0, 10000: 120.0}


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


def scenario_for(n: int, help_on: bool, unit_square: bool = False):
    from scenarios import load

    if n == 3:
        return load("paper-fig5" if help_on else "paper-fig1")
    if unit_square or n <= 100:
        # Dense fleets need small bodies: 1000 discs of radius 0.02 exceed the square.
        return load("random", [f"fleet.count={n}", f"fleet.radius={min(0.02, 0.15 / n**0.5)}"])
    side = math.sqrt(n / 100)
    square = f"[[0.0, 0.0], [{side}, 0.0], [{side}, {side}], [0.0, {side}]]"
    return load("random", [f"fleet.count={n}", "fleet.radius=0.015", f"region.vertices={square}"])


def breakdown(sc) -> dict[str, float]:
    from desim import simulate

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


def one_size(n: int, args: argparse.Namespace) -> dict:
    """One fleet size, in this process: times, bare loop, peak RSS, breakdown."""
    from desim import simulate

    sc = scenario_for(n, args.help_on, args.unit_square)
    reps = 1 if n >= 1000 else (3 if args.quick or n >= 100 else 9)
    if n < 1000:
        simulate(sc, baseline=False)  # warm caches and imports
    else:
        simulate(scenario_for(30, False), baseline=False)  # imports and kernel caches
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        simulate(sc, baseline=False)
        times.append(time.perf_counter() - t0)
    out = {"n": n, "median": statistics.median(times)}
    out["rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["bare"] = statistics.median(bare_loop(n) for _ in range(max(1, reps // 3)))
    want = args.breakdown or (n <= 300 and not args.quick)
    out["shares"] = breakdown(sc) if want and not args.no_breakdown else {}
    return out


def run_child(n: int, argv: list[str], path: str | None) -> dict:
    env = dict(os.environ)
    if path is not None:
        env["PYTHONPATH"] = path
    cmd = [sys.executable, __file__, *argv, "--one", str(n)]
    if path is not None:
        cmd.append("--no-breakdown")
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if res.returncode != 0:  # e.g. a previous engine refusing the fleet size
        print(f"n={n}{' at ' + path if path else ''}: {res.stderr.strip()[-300:]}")
        return {}
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--sizes", default="3,100,1000")
    ap.add_argument("--help-on", action="store_true", help="protocol on (paper-fig5 at n=3)")
    ap.add_argument("--unit-square", action="store_true", help="every fleet in the unit square")
    ap.add_argument("--breakdown", action="store_true", help="cProfile breakdown at every size")
    ap.add_argument("--no-breakdown", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--previous", metavar="PATH", help="also run the engine checked out at PATH")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)  # one size, JSON on stdout
    args = ap.parse_args()
    if args.one is not None:
        print(json.dumps(one_size(args.one, args)))
        return
    argv = [a for a in ("--quick", "--help-on", "--unit-square", "--breakdown") if
            getattr(args, a[2:].replace("-", "_"))]  # fmt: skip
    sizes = [int(s) for s in args.sizes.split(",")]
    where = "in the unit square" if args.unit_square else "at 100 per unit area"
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"load average {load} on {os.cpu_count()} cores; fleets {where}")
    prev_col = f" {'prev s':>8} {'speedup':>7}" if args.previous else ""
    print(f"{'n':>6} {'median s':>9} {'bare s':>8} {'ratio':>6} {'slope':>6} {'peak MB':>8}"
          f"{prev_col} {'target':>7}  breakdown (share of own time)")  # fmt: skip
    last = None
    for n in sizes:
        r = run_child(n, argv, None)
        if not r:
            continue
        med = r["median"]
        slope = "-"
        if last is not None and n > last[0]:
            slope = f"{math.log(med / last[1]) / math.log(n / last[0]):.2f}"
        last = (n, med)
        extra = ""
        if args.previous:
            p = run_child(n, argv, args.previous)
            # Each against its own bare loop: the load changes between the two runs.
            gain = (p["median"] / p["bare"]) / (med / r["bare"]) if p else 0.0
            extra = f" {p['median']:8.3f} {gain:7.2f}" if p else f" {'-':>8} {'-':>7}"
        text = " ".join(f"{k}={v:.0%}" for k, v in r["shares"].items() if v >= 0.005)
        tgt = TARGETS.get(n)
        row = f"{n:>6} {med:9.3f} {r['bare']:8.3f} {med / r['bare']:6.1f} {slope:>6} "
        print(f"{row}{r['rss_mb']:8.0f}{extra} {tgt if tgt else '-':>7}  {text}", flush=True)
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} at the end")


if __name__ == "__main__":
    main()
