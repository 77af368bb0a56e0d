"""Speed of the exhaustive protocol checker, against baselines measured in the same run.

For each variant and option set it times:

- ``explore``           the default (memoized local steps, dead-message pruning, no graph);
- ``explore raw``       the same without pruning (``prune=False``);
- ``explore graph``     the default plus the networkx state graph (``graph=True``);
- ``naive``             an obvious BFS that calls ``step`` for every successor
                        (``tests/protocol/naive_bfs.py``), the baseline.

It prints medians over ``--repeats`` runs (states/s and seconds) and the ratio of each
states/s to the naive baseline's.  Runs that would take too long are capped by
``max_states`` and say so (their states/s is still a fair rate).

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


def _time(fn) -> tuple[float, int]:
    t0 = time.perf_counter()
    states = fn()
    return time.perf_counter() - t0, states


def _median(fn, repeats: int) -> tuple[float, int]:
    runs = [_time(fn) for _ in range(repeats)]
    return statistics.median(r[0] for r in runs), runs[0][1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    repeats = 1 if args.quick else args.repeats
    naive_cap = 5_000 if args.quick else 20_000
    raw_cap = 50_000 if args.quick else 300_000
    graph_cap = 50_000 if args.quick else 500_000

    print(f"{'variant':9} {'options':9} {'method':14} {'states':>9} {'seconds':>8} "
          f"{'states/s':>9} {'vs naive':>8}")  # fmt: skip
    for variant in ("paper", "hardened"):
        for name, opts in OPTIONS.items():

            def naive(v=variant, o=opts):
                return naive_explore(v, max_states=naive_cap, **o)[0]

            t, n = _median(naive, repeats)
            base = n / t
            rows = [("naive", n, t, n >= naive_cap)]
            for method, kw, cap in (
                ("explore", {}, 10**7),
                ("explore raw", {"prune": False}, raw_cap),
                ("explore graph", {"graph": True}, graph_cap),
            ):

                def run(v=variant, kw=kw, cap=cap, opts=opts):
                    return explore(v, max_states=cap, **kw, **opts).states

                t, n = _median(run, repeats)
                rows.append((method, n, t, n >= cap))
            for method, n, t, capped in rows:
                mark = "*" if capped else " "
                print(f"{variant:9} {name:9} {method:14} {n:>8}{mark} {t:8.2f} {n / t:9.0f} "
                      f"{n / t / base:7.1f}x")  # fmt: skip
    print("* capped by max_states: the rate is over the first states explored")


if __name__ == "__main__":
    main()
