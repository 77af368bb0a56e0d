"""The exhaustive protocol checker on the configurations the README reports.

For each configuration and variant it runs :func:`protocol.checker.explore` (the compiled
search, the default) to completion and prints one Markdown row: states, transitions,
the properties violated (with the number of violating states or steps), CPU and wall
seconds.  Then, as the baseline measured in the same run, it explores the first
``--cap`` states of the same space with the pure-Python search (``engine="python"``)
and with the compiled one, and prints the ratio of their rates (states per CPU second).

    python benchmarks/checker.py                  # every configuration (about 25 min)
    python benchmarks/checker.py --skip-heavy     # without the two-requester loss+dup rows
    python benchmarks/checker.py --only "two requesters"

Rows whose search hits ``--max-states`` are marked ``incomplete``; their violations are
those found in the states explored.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.checker import explore

VARIANTS = ("paper", "hardened", "robust")

#: name -> (explore keywords, heavy); `desim check` flags in the comments.
CONFIGS: dict[str, tuple[dict, bool]] = {
    # --requesters 1 --helpers 2
    "one requester": ({"requesters": 1, "helpers": 2}, False),
    # --requesters 1 --helpers 2 --faults 2 --recoveries 1
    "one requester, flapping": ({"requesters": 1, "helpers": 2, "faults": 2, "recoveries": 1},
                                False),
    # --requesters 2 --helpers 2
    "two requesters": ({"requesters": 2, "helpers": 2}, False),
    # --requesters 2 --helpers 1 --recoveries 0,1 --episodes 2,1
    "run 341 (one recovers, re-elected)": (
        {"requesters": 2, "helpers": 1, "recoveries": (0, 1), "max_episodes": (2, 1)}, False),
    # --requesters 2 --helpers 1 --helper-faults 1 --helper-recoveries 1
    "helpers fail and recover": (
        {"requesters": 2, "helpers": 1, "helper_faults": 1, "helper_recoveries": 1}, False),
    # --requesters 2 --helpers 2 --points shared
    "two requesters, one shared point": ({"requesters": 2, "helpers": 2, "points": "shared"},
                                         False),
    # --requesters 1 --helpers 2 --loss --duplication
    "one requester, loss+dup": ({"requesters": 1, "helpers": 2, "loss": True,
                                 "duplication": True}, False),
    # --requesters 2 --helpers 1 --loss --duplication
    "two requesters, one helper, loss+dup": ({"requesters": 2, "helpers": 1, "loss": True,
                                              "duplication": True}, False),
    # --requesters 2 --helpers 2 --loss --duplication
    "two requesters, loss+dup": ({"requesters": 2, "helpers": 2, "loss": True,
                                  "duplication": True}, True),
}  # fmt: skip


def _timed(**kw):
    t0, c0 = time.perf_counter(), time.process_time()
    rep = explore(**kw)
    return rep, time.perf_counter() - t0, time.process_time() - c0


def _violations(rep) -> str:
    found = {k: v for k, v in sorted(rep.counts.items()) if v}
    return ", ".join(f"{k} {v:,}" for k, v in found.items()) or "none"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", action="append", help="configuration name (repeatable)")
    ap.add_argument("--variant", action="append", choices=VARIANTS)
    ap.add_argument("--skip-heavy", action="store_true")
    ap.add_argument("--max-states", type=int, default=100_000_000)
    ap.add_argument("--cap", type=int, default=100_000, help="states of the speed baseline")
    ap.add_argument("--json", type=Path, help="also write the rows here")
    args = ap.parse_args()
    names = args.only or [n for n, (_, heavy) in CONFIGS.items()
                          if not (heavy and args.skip_heavy)]  # fmt: skip
    unknown = [n for n in names if n not in CONFIGS]
    if unknown:
        ap.error(f"--only: unknown configuration {unknown[0]!r}; choose from {list(CONFIGS)}")
    variants = args.variant or list(VARIANTS)
    rows = []
    print("| configuration | variant | states | transitions | violations | CPU s | wall s "
          "| compiled / python |")  # fmt: skip
    print("|---|---|---:|---:|---|---:|---:|---:|")
    for name in names:
        kw, _ = CONFIGS[name]
        for v in variants:
            rep, wall, cpu = _timed(variant=v, max_states=args.max_states, **kw)
            cap = min(args.cap, rep.states)
            py, _, py_cpu = _timed(variant=v, max_states=cap, engine="python", **kw)
            co, _, co_cpu = _timed(variant=v, max_states=cap, **kw)
            ratio = (co.states / co_cpu) / (py.states / py_cpu)
            done = "" if rep.complete else " (incomplete)"
            row = {"configuration": name, "variant": v, "states": rep.states,
                   "transitions": rep.transitions, "complete": rep.complete,
                   "violations": {k: c for k, c in rep.counts.items() if c},
                   "cpu_s": cpu, "wall_s": wall, "compiled_vs_python": ratio}  # fmt: skip
            rows.append(row)
            print(
                f"| {name} | `{v}` | {rep.states:,}{done} | {rep.transitions:,} | "
                f"{_violations(rep)} | {cpu:.1f} | {wall:.1f} | {ratio:.1f}x |",
                flush=True,
            )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
