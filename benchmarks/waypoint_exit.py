"""MovingToWaypoint left on a timer or near the goal: oscillations and final cost.

    python benchmarks/waypoint_exit.py [--runs 150] [--swarm-runs 150]

The seed (VI.A.2) waits a fixed 10 s in MovingToWaypoint and proposes to leave it
instead "when the vehicle is near its optimal position", to prevent "the oscillation
between two configurations".  ``protocol.exit_on_waypoint = true`` is that exit (the
helper's plan to p* shorter than ``detector.threshold``, desim/planning.py; the
exhaustive checker explores it, ``desim check --exit-on-waypoint``).  On the same runs
with either exit, this prints per run: episodes, helper moves (entries into
MovingToWaypoint), repeated moves (a vehicle sent to a waypoint again in the run), swaps
back (i helps j after j helped i), the final cost and how often help ends worse than the
no-help baseline.  Workloads: ``paper-fig5-churn`` over seeds 0 .. runs - 1 (only the
latency jitter differs) and the first planned runs of the ``fig5-swarm`` sweep (run in
this process, one worker).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd

from desim import simulate
from scenarios import load


def oscillation(events: pd.DataFrame) -> pd.DataFrame:
    """Helper moves, repeated moves and swaps back per run of an events table."""
    t = events[events["kind"] == "transition"]
    req = t[t["to_state"] == "SendingRequest"].groupby(["run_id", "episode"])["vehicle"].first()
    moves = t[t["to_state"] == "MovingToWaypoint"].sort_values(["run_id", "t", "seq"])
    rows = []
    for rid, g in moves.groupby("run_id"):
        seen: set = set()
        pairs: set = set()
        rep = back = 0
        for v, ep in zip(g["vehicle"].tolist(), g["episode"].tolist(), strict=True):
            p = req.get((rid, ep), -1)
            rep += v in seen
            back += (p, v) in pairs
            seen.add(v)
            pairs.add((v, p))
        rows.append((rid, len(g), rep, back))
    return pd.DataFrame(rows, columns=["run_id", "moves", "repeated", "swaps_back"])


def churn(runs: int, exit_on: bool) -> tuple[pd.DataFrame, pd.DataFrame]:
    rows, evs = [], []
    for seed in range(runs):
        sc = load("paper-fig5-churn", [f"protocol.exit_on_waypoint={str(exit_on).lower()}"])
        res = simulate(sc, seed=seed, run_id=seed)
        rows.append(dict(res.run))
        evs.append(res.events)
    return pd.DataFrame(rows), pd.concat(evs)


def swarm(runs: int, exit_on: bool, where: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    out = where / f"swarm-{exit_on}"
    # check=False: the paper variant's runs violate properties (exit 1), as expected.
    subprocess.run(
        [sys.executable, "-m", "desim", "sweep", "fig5-swarm", "--limit", str(runs),
         "--workers", "0", "--no-progress", "--out", str(out),
         "--set", f"protocol.exit_on_waypoint={str(exit_on).lower()}"],
        check=False, stdout=subprocess.DEVNULL,
    )  # fmt: skip

    def read(table: str) -> pd.DataFrame:
        return pd.concat(pd.read_parquet(f) for f in sorted((out / table).glob("*.parquet")))

    return read("runs"), read("events")


def summary(name: str, label: str, runs: pd.DataFrame, events: pd.DataFrame) -> str:
    d = runs.merge(oscillation(events), on="run_id", how="left").fillna(
        {"moves": 0, "repeated": 0, "swaps_back": 0}
    )
    worse = (d["final_cost"] > d["no_help_final_cost"] + 1e-9).mean()
    return (
        f"{name:16s} {label:10s} {len(d):5d} {d['episodes_started'].mean():8.2f} "
        f"{d['moves'].mean():6.2f} {d['repeated'].mean():8.2f} {d['swaps_back'].mean():6.3f} "
        f"{d['final_cost'].mean():7.4f} {d['final_cost'].median():7.4f} "
        f"{d['no_help_final_cost'].mean():7.4f} {worse:6.2f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=150)
    ap.add_argument("--swarm-runs", type=int, default=150)
    args = ap.parse_args()
    print("workload         exit        runs episodes  moves repeated  swaps  mean J  "
          "median  no-help  worse")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for exit_on in (False, True):
            label = "near goal" if exit_on else "timer 10 s"
            print(summary("paper-fig5-churn", label, *churn(args.runs, exit_on)), flush=True)
        for exit_on in (False, True):
            label = "near goal" if exit_on else "timer 10 s"
            runs, events = swarm(args.swarm_runs, exit_on, Path(tmp))
            print(summary("fig5-swarm", label, runs, events), flush=True)


if __name__ == "__main__":
    main()
