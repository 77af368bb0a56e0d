"""Speed of the exhaustive protocol checker, against baselines measured in the same run.

For each variant and option set it times:

- ``naive``             an obvious BFS that calls ``step`` for every successor
                        (``tests/protocol/naive_bfs.py``): the baseline;
- ``explore raw``       the checker without pruning (``prune=False``): the same raw
                        space as ``naive``, so the ratio is like for like;
- ``explore``           the default (memoized steps, dead-message pruning, no graph),
                        run to completion: its seconds are the time to verify;
- ``explore graph``     the default plus the networkx state graph (``graph=True``).

It prints medians over ``--repeats`` runs (wall and CPU seconds, states per CPU
second) and the ratio of each rate to the naive baseline's.  Capped runs (``*``)
explore the first states of the breadth-first order only; their rate is still a
rate over the same prefix.

    python benchmarks/checker.py            # full table (a few minutes)
    python benchmarks/checker.py --quick    # one repeat, smaller caps
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.checker import explore
from tests.protocol.naive_bfs import naive_explore

OPTIONS = {
    "plain": {},
    "loss": {"loss": True},
    "dup": {"duplication": True},
    "loss+dup": {"loss": True, "duplication": True},
}


def _time(fn) -> tuple[float, float, int]:
    # CPU time as well as wall time: the benchmark machine may be shared
    t0, c0 = time.perf_counter(), time.process_time()
    states = fn()
    return time.perf_counter() - t0, time.process_time() - c0, states


def _median(fn, repeats: int) -> tuple[float, float, int]:
    runs = [_time(fn) for _ in range(repeats)]
    wall = statistics.median(r[0] for r in runs)
    return wall, statistics.median(r[1] for r in runs), runs[0][2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    repeats = 1 if args.quick else args.repeats
    # the baselines explore the same first `cap` states of the raw space
    cap = 5_000 if args.quick else 20_000

    print(f"{'variant':9} {'options':9} {'method':14} {'states':>9} {'wall s':>7} "
          f"{'cpu s':>7} {'states/cpu-s':>12} {'vs naive':>8}")  # fmt: skip
    for variant in ("paper", "hardened"):
        for name, opts in OPTIONS.items():

            def naive(v=variant, o=opts, c=cap):
                return naive_explore(v, max_states=c, **o)[0]

            w, c, n = _median(naive, repeats)
            base = n / c
            rows = [("naive", n, w, c, n >= cap)]
            graph_limit = 10**7 if name in ("plain", "loss") else cap
            for method, kw, limit in (
                ("explore raw", {"prune": False}, cap),
                ("explore", {}, 10**7),
                ("explore graph", {"graph": True}, graph_limit),
            ):

                def run(v=variant, kw=kw, limit=limit, opts=opts):
                    return explore(v, max_states=limit, **kw, **opts).states

                w, c, n = _median(run, repeats)
                rows.append((method, n, w, c, n >= limit))
            for method, n, w, c, capped in rows:
                mark = "*" if capped else " "
                print(f"{variant:9} {name:9} {method:14} {n:>8}{mark} {w:7.2f} {c:7.2f} "
                      f"{n / c:12.0f} {n / c / base:7.1f}x")  # fmt: skip
    print("* capped by max_states: the rate is over the first states of the BFS order")


if __name__ == "__main__":
    main()
