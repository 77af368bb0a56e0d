"""Sweep benchmark: throughput, parallel efficiency and dataset size.

    python benchmarks/sweep.py [--runs 200] [--spec fig5-swarm] [--no-baseline] [--repeat 1]

Runs the first ``--runs`` runs of a sweep spec (default the built-in ``fig5-swarm``: the
randomized Figure 5 workload, 3 vehicles, 60 s, every feature on, timeseries at 1 s)
with 1 and with 2 local worker processes into fresh directories, and measures in the
same process, as the baseline, the engine alone: ``simulate`` called in a plain loop on
the first runs of the same plan.  It prints

* per-run engine time (median of a plain ``simulate`` loop, the in-process baseline)
  and the runner's overhead with 1 worker: its wall time against the sum of the
  ``wall_s`` the workers measured around ``simulate`` for the very same runs;
* wall time and runs/s with 1 and 2 workers, and the 2-worker parallel efficiency
  ``T1 / (2 T2)`` (target >= 85 %);
* CPU seconds (driver + reaped workers) of each sweep: the work the runner adds with a
  second worker, and how far the 2-worker wall time is from CPU / 2 (1.00 means both
  cores were ours all along; above it, other jobs took them);
* bytes per run of the dataset (all files, plan and metadata included);
* an EXTRAPOLATION to ``--target`` runs (default 10,000: target < 20 min with 2 workers
  and < 200 MB), linear in the measured rate, start-up included, so slightly pessimistic.

The machine is shared (other jobs use the same cores): figures are noisy; the load
average before and after is printed so a reading can be judged.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import pandas as pd

from desim import simulate
from desim.rng import run_seed_sequence
from scenarios.loader import load_dict
from scenarios.plan import auto_chunk_size, estimate_run_seconds, make_plan
from scenarios.runner import run_sweep
from scenarios.sweep import build_scenario, load_spec, read_spec


def dataset_bytes(out: Path) -> int:
    return sum(p.stat().st_size for p in out.rglob("*") if p.is_file())


def engine_baseline(spec_table: dict, runs: int) -> list[float]:
    """Seconds per run of the bare engine loop over the first ``runs`` planned runs."""
    spec, where = load_spec(spec_table)
    plan = make_plan(spec, where)
    times = []
    for pr in plan.runs[:runs]:
        sc = build_scenario(plan.base, pr.params, "bench")
        seq = run_seed_sequence(plan.root_seed, pr.run_id)
        t0 = time.perf_counter()
        simulate(sc, plan.root_seed, run_id=pr.run_id, seed_sequence=seq, baseline=spec.baseline)
        times.append(time.perf_counter() - t0)
    return times


def _cpu() -> float:
    """CPU seconds of this process and of its reaped children (the pool's workers)."""
    own, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def timed_sweep(spec_table: dict, workers: int, root: Path) -> tuple[float, float, int, int, float]:
    """Wall and CPU seconds, dataset bytes, error runs and summed engine seconds
    (``runs.wall_s``) of one fresh sweep."""
    out = root / f"w{workers}"
    shutil.rmtree(out, ignore_errors=True)
    c0, t0 = _cpu(), time.perf_counter()
    report = run_sweep(spec_table, out, workers=workers, progress=False)
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    if report.complete != report.planned:
        raise SystemExit(f"sweep incomplete: {report}")
    engine_s = float(pd.read_parquet(out / "runs", columns=["wall_s"])["wall_s"].sum())
    return wall, cpu, dataset_bytes(out), report.error, engine_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200, help="runs per measured sweep")
    ap.add_argument("--spec", default="fig5-swarm", help="built-in sweep name or TOML path")
    ap.add_argument("--no-baseline", action="store_true", help="skip the no-help baseline runs")
    ap.add_argument("--repeat", type=int, default=1, help="repetitions (medians are printed)")
    ap.add_argument("--target", type=int, default=10_000, help="runs to extrapolate to")
    ap.add_argument("--engine-sample", type=int, default=12, help="runs in the engine loop")
    args = ap.parse_args()

    table, _, where = read_spec(args.spec)
    if where is not None and not Path(table["base"]).is_absolute():
        candidate = where / table["base"]
        table["base"] = str(candidate) if candidate.is_file() else table["base"]
    table = {**table, "replications": args.runs, "factors": {}}
    if args.no_baseline:
        table["baseline"] = False
    # Chunks as the full-size sweep would cut them, so overhead and bytes extrapolate.
    probe = make_plan(load_spec(table)[0])
    full = estimate_run_seconds(load_dict(probe.base), bool(table.get("baseline", True)))
    table.setdefault("chunk_size", auto_chunk_size(args.target, full))
    plan = make_plan(load_spec(table)[0])
    print(
        f"spec {args.spec}: {args.runs} runs, chunk size {plan.chunk_size} "
        f"({plan.n_chunks} chunks), baseline {'off' if args.no_baseline else 'on'}, "
        f"cores {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}"
    )

    per_run = engine_baseline(table, min(args.engine_sample, args.runs))
    t_run = statistics.median(per_run)
    mean_run = statistics.fmean(per_run)
    print(f"engine alone (baseline): median {t_run:.3f} s/run, mean {mean_run:.3f} s/run")

    walls: dict[int, list[float]] = {1: [], 2: []}
    cpus: dict[int, list[float]] = {1: [], 2: []}
    sizes: list[int] = []
    engine: dict[int, list[float]] = {1: [], 2: []}
    errors = 0
    with tempfile.TemporaryDirectory(prefix="desim-bench-") as tmp:
        for rep in range(args.repeat):
            for workers in (1, 2) if rep % 2 == 0 else (2, 1):  # alternate against drift
                wall, cpu, size, err, eng = timed_sweep(table, workers, Path(tmp))
                walls[workers].append(wall)
                engine[workers].append(eng)
                cpus[workers].append(cpu)
                sizes.append(size)
                errors += err
    t1, t2 = statistics.median(walls[1]), statistics.median(walls[2])
    c1, c2 = statistics.median(cpus[1]), statistics.median(cpus[2])
    bytes_per_run = statistics.median(sizes) / args.runs
    eff = t1 / (2 * t2)
    e1 = statistics.median(engine[1])
    overhead = t1 / e1 - 1
    print(
        f"1 worker : {t1:8.1f} s  {args.runs / t1:6.2f} runs/s  engine {e1 / args.runs:.3f} "
        f"s/run inside the worker, runner overhead {overhead:+.1%} (start-up included; "
        f"target < 5%)"
    )
    print(
        f"2 workers: {t2:8.1f} s  {args.runs / t2:6.2f} runs/s  speed-up {t1 / t2:.2f}x  "
        f"efficiency {eff:.1%} (target >= 85%)"
    )
    print(
        f"CPU work : {c1:.1f} s with 1 worker, {c2:.1f} s with 2 ({c2 / c1 - 1:+.1%}); "
        f"2-worker wall / (CPU / 2) = {t2 / (c2 / 2):.2f} (1.00 = both cores ours throughout)"
    )
    print(f"dataset  : {bytes_per_run / 1024:.1f} KiB per run; error runs {errors}")
    est_s = t2 * args.target / args.runs
    est_mb = bytes_per_run * args.target / 1e6
    print(
        f"EXTRAPOLATED from {args.runs} runs to {args.target}: {est_s / 60:.1f} min with 2 "
        f"workers (target < 20), {est_mb:.0f} MB (target < 200)"
    )
    print(f"load average after: {os.getloadavg()[0]:.2f} (shared machine: figures are noisy)")


if __name__ == "__main__":
    main()
