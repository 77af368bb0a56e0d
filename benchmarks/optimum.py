"""Best-configuration solver: Anderson-accelerated vs plain constrained Lloyd.

For each fleet size, one fixed vehicle and n - 1 free ones in the unit square; the same
random starts for both solvers (memory=5 and memory=0), measured in the same run.
Prints median CPU time (process time, as the machine may be shared) and tessellations
per start, the ratio plain / accelerated of the medians and of the totals over all
starts, and the best cost each finds.

    python benchmarks/optimum.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from analysis.optimum import lloyd


def _measure(n: int, memory: int, starts: np.ndarray, repeats: int) -> tuple[float, ...]:
    free = np.r_[False, np.ones(n - 1, bool)]
    times, evals, best = [], [], np.inf
    for _ in range(repeats):
        for P0 in starts:
            t0 = time.process_time()
            _, J, k, _ = lloyd(P0, free, memory=memory, max_iter=5000, tol=1e-7)
            times.append(time.process_time() - t0)
            evals.append(k)
            best = min(best, J)
    # The total matters as much as the median: a few slow starts dominate plain Lloyd.
    return statistics.median(times), sum(times) / repeats, statistics.median(evals), best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--starts", type=int, default=8)
    args = ap.parse_args()
    print(f"{'n':>3} {'plain ms':>9} {'evals':>6} {'anderson ms':>11} {'evals':>6} "
          f"{'ratio':>6} {'total ratio':>11}  best cost plain / anderson")  # fmt: skip
    for n in (3, 5, 9, 16, 25):
        rng = np.random.default_rng(n)
        starts = np.stack([np.vstack([[0.5, 0.4], rng.random((n - 1, 2))])
                           for _ in range(args.starts)])  # fmt: skip
        tp, sp, ep, jp = _measure(n, 0, starts, args.repeats)
        ta, sa, ea, ja = _measure(n, 5, starts, args.repeats)
        print(f"{n:3d} {tp * 1e3:9.1f} {ep:6.0f} {ta * 1e3:11.1f} {ea:6.0f} {tp / ta:6.1f}x"
              f" {sp / sa:10.1f}x  {jp:.8f} / {ja:.8f}")  # fmt: skip


if __name__ == "__main__":
    main()
