"""Convergence benchmark: how close a fault-free run ends to the best configuration.

    python benchmarks/convergence.py [--sizes 10,50,100,200] [--rules fixed:1e-3,fleet:1e-3]

For each fleet size n (the built-in ``random`` scenario: n vehicles placed by the seeded
``initial`` stream, 60 s, no fault; body radius 0.02, 0.01 for n = 200) and each rule
``SETTLE:TOLERANCE`` (``navigation.settle`` and ``navigation.goal_tolerance``: the rest
distance, under which a vehicle holds still, is desim.navigation.rest_distance; ``fixed``
is the tolerance itself, the rule before the ``fleet`` one) it prints the rest distance,
the final cost J over Fejes Tóth's hexagon bound for a uniform density on the unit
square, J >= n * 5 / (18 sqrt 3) * (1 / n)^2 (every cell a regular hexagon of area
1 / n), the same for the best-configuration solver from the same start (Anderson-accelerated Lloyd,
analysis/optimum.py, run to a 1e-10 step), their ratio, and the run's CPU seconds
(process time: the machine may be shared).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from analysis.optimum import lloyd
from desim import simulate
from desim.navigation import NavigationConfig, rest_distance
from scenarios import load

#: Normalised polar moment of the regular hexagon: ∫_H |q - c|^2 = FT * area^2.
FT = 5.0 / (18.0 * math.sqrt(3.0))


def measure(n: int, tolerance: float, settle: str = "fleet") -> tuple[float, float, float]:
    """(run J / bound, solver J / bound, run CPU s) for n vehicles under one rule."""
    # 200 bodies of the default radius 0.02 do not fit the random placement's margins.
    radius = 0.02 if n <= 100 else 0.01
    sc = load(
        "random",
        [f"fleet.count={n}", f"fleet.radius={radius}", f"navigation.goal_tolerance={tolerance}",
         f"navigation.settle={settle}", "recording.interval=60.0"],
    )  # fmt: skip
    t0 = time.process_time()
    res = simulate(sc, baseline=False)
    cpu = time.process_time() - t0
    ts = res.timeseries
    start = ts[ts["t"] == 0].sort_values("vehicle")[["x", "y"]].to_numpy()
    _, best, _, _ = lloyd(start, np.ones(n, bool), max_iter=20000, tol=1e-10)
    bound = FT / n
    return float(res.run["final_cost"]) / bound, best / bound, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10,50,100,200")
    ap.add_argument("--rules", default="fixed:1e-3,fleet:1e-3")
    args = ap.parse_args()
    rules = [(r.split(":")[0], float(r.split(":")[1])) for r in args.rules.split(",")]
    head = ("n", "rule", "rest", "run/bound", "solver/bound", "run/solver", "CPU s")
    print(" ".join(f"{h:>{w}}" for h, w in zip(head, (4, 12, 8, 9, 12, 10, 6), strict=True)))
    for n in (int(x) for x in args.sizes.split(",")):
        for settle, tol in rules:
            rest = rest_distance(NavigationConfig(goal_tolerance=tol, settle=settle), 1.0, n)
            run, best, cpu = measure(n, tol, settle)
            print(
                f"{n:4d} {settle + ':' + format(tol, 'g'):>12} {rest:8.2g} {run:9.4f} "
                f"{best:12.4f} {run / best:10.4f} {cpu:6.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
