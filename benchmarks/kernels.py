"""Compiled kernels against the Python kernels they replaced, and whole runs against the
engine before them.

    python benchmarks/kernels.py [--runs 20] [--baseline REV] [--repeat 2] [--quick]

Every ratio compares two timings taken in this run; the machine is shared, so the load
average is printed beside each block.

* per kernel: median time per call of the compiled kernel (``desim.kernels``) and of its
  Python reference (``tests/desim/kernels_reference.py``, the code as it was) on the same
  inputs: Gaussian mass and first moment of one cell (the sensing tick of fig5-swarm),
  the batched Gaussian moments of a tessellation, one vehicle's cell and uniform
  centroid among three (corridor-swarm's tick), one flow path among 2 peers and among
  60 discs (``tests/desim/flow_reference.py``);
* per run: CPU seconds per run (warm, imports and compilation excluded) of the first
  ``--runs`` runs of ``fig5-swarm`` and ``corridor-swarm``, in subprocesses on this
  worktree and on ``--baseline`` (default: the last commit before ``desim/kernels``,
  extracted with ``git archive``), alternated ``--repeat`` times against drift; the
  projected wall time of 10,000 runs on 2 workers is ``CPU/run x 10,000 / 2 / 0.9``
  (the parallel efficiency benchmarks/sweep.py measures, >= 0.9 here);
* start-up: CPU of the first kernel calls in a fresh process with an empty numba cache
  (compilation) and again with the cache filled (load); benchmarks/startup.py measures
  a worker's whole start-up against ``python -c pass``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from desim.density import GaussianMixture  # noqa: E402
from desim.flow import flow_core, region_edges  # noqa: E402
from desim.geometry import voronoi_cells  # noqa: E402
from desim.kernels import poly  # noqa: E402
from desim.navigation import NavigationConfig, convex_polygon  # noqa: E402
from desim.region import as_region  # noqa: E402
from tests.desim import flow_reference as fref  # noqa: E402
from tests.desim import kernels_reference as ref  # noqa: E402

BASELINE = "19c842e"  # the engine before the compiled flow path (f8f9557: before kernels)
FIG5 = GaussianMixture([1.0, 1.0], [[0.25, 0.75], [0.78, 0.22]], [[[0.012, 0.0], [0.0, 0.012]]] * 2)


def load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def per_call(fn, reps: int) -> float:
    fn()
    best = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        best.append((time.perf_counter() - t0) / reps)
    return statistics.median(best)


def row(name: str, compiled: float, python: float) -> None:
    print(f"  {name:<44} {compiled * 1e6:9.1f} us {python * 1e6:9.1f} us {python / compiled:7.1f}x")


def kernels(reps: int) -> None:
    print(f"kernels, median per call ({load()})")
    print(f"  {'':<44} {'compiled':>12} {'python ref':>12} {'ratio':>8}")
    rng = np.random.default_rng(1)
    cells = [c for _ in range(40) for c in voronoi_cells(rng.random((3, 2))) if len(c) >= 3]
    tuples = [[(x, y, 0) for x, y in c.tolist()] for c in cells]
    old = ref.GaussCellsRef(FIG5)
    n = len(cells)
    t_new = per_call(lambda: [FIG5.mass_first(c) for c in cells], reps) / n
    t_old = per_call(lambda: [old.mass_first(t) for t in tuples], reps) / n
    row("gauss mass_first, one 3-vehicle cell", t_new, t_old)
    for m in (3, 100, 1000):
        cs = voronoi_cells(rng.random((m, 2)))
        counts = np.array([len(c) for c in cs])
        verts, starts = np.concatenate(cs), np.cumsum(counts) - counts
        about = rng.random((m, 2))
        r = max(3, reps // m)
        t_new = per_call(lambda v=verts, s=starts, a=about: FIG5.cell_moments(v, s, a), r)
        t_old = per_call(
            lambda v=verts, s=starts, a=about: ref.gaussian_cell_moments(FIG5, v, s, a), r
        )
        row(f"gauss cell_moments, {m} cells", t_new, t_old)
    reg = as_region(np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 1.0], [0.0, 1.0]]))
    fleets = [rng.random((3, 2)) * [3.0, 1.0] for _ in range(100)]
    known = np.ones(3, bool)

    def compiled() -> None:
        for P in fleets:
            v, _, _ = poly.own_cell(np.array(P.tolist()), np.array([True] * 3), 0, reg.verts,
                                    reg.labels, reg.tol, reg.tol**2)  # fmt: skip
            poly.uniform_moments(v, P[0, 0], P[0, 1])

    lists = [P.tolist() for P in fleets]

    def python() -> None:
        for P in lists:
            px, py = P[0]
            cand = sorted(((qx - px) ** 2 + (qy - py) ** 2, j)
                          for j, (qx, qy) in enumerate(P) if known[j] and j != 0)  # fmt: skip
            ref.moments_py(ref.clip_cell_py(px, py, cand, P, reg.poly, reg.tol), px, py)

    row("own cell + uniform centroid, 3 vehicles", per_call(compiled, reps // 10) / 100,
        per_call(python, reps // 10) / 100)  # fmt: skip
    flows(rng, reps)


def flows(rng: np.random.Generator, reps: int) -> None:
    """The flow path of one tick: 2 peers in the corridor (corridor-swarm), 60 discs."""
    cfg = NavigationConfig()
    corridor = [[0.0, 0.0], [3.0, 0.0], [3.0, 1.0], [0.0, 1.0]]
    edges, edges_ref = region_edges(corridor), fref.edges_ref(convex_polygon(corridor))
    for o, label in ((2, "flow path, 2 peers in a corridor"), (60, "flow path, 60 discs")):
        cases = []
        for _ in range(50):
            s = rng.random(2) * [3.0, 1.0]
            g = np.clip(s + rng.normal(0.0, 0.15, 2), 0.01, [2.99, 0.99])
            c = rng.random((o, 2)) * [3.0, 1.0]
            c = c[np.hypot(*(c - s).T) > 0.06]
            cases.append((s.tolist(), g.tolist(), c, np.full(len(c), 0.04)))
        r = max(2, reps // 50)
        t_new = per_call(lambda cs=cases: [flow_core(*s, *g, c, q, cfg, edges)
                                           for s, g, c, q in cs], r) / len(cases)  # fmt: skip
        t_old = per_call(lambda cs=cases: [fref.flow_core_ref(*s, *g, c, q, cfg, edges_ref)
                                           for s, g, c, q in cs], r) / len(cases)  # fmt: skip
        row(label, t_new, t_old)


_RUNS = """
import json, sys, time
from desim import simulate
from desim.rng import run_seed_sequence
from scenarios.plan import make_plan
from scenarios.sweep import build_scenario, load_spec
name, n = sys.argv[1], int(sys.argv[2])
spec, where = load_spec(name)
plan = make_plan(spec, where)
def run(pr):
    sc = build_scenario(plan.base, pr.params, "bench")
    seq = run_seed_sequence(plan.root_seed, pr.run_id)
    return simulate(sc, plan.root_seed, run_id=pr.run_id, seed_sequence=seq,
                    baseline=spec.baseline)
run(plan.runs[0])  # imports, caches, compilation
t0 = time.process_time()
costs = [run(pr).run["final_cost"] for pr in plan.runs[:n]]
print(json.dumps([(time.process_time() - t0) / n, costs]))
"""


def runs_cpu(code: Path, sweep: str, n: int) -> tuple[float, list[float]]:
    env = {**os.environ, "PYTHONPATH": str(code)}
    out = subprocess.run([sys.executable, "-c", _RUNS, sweep, str(n)], env=env, cwd=code,
                         capture_output=True, text=True, check=True)  # fmt: skip
    cpu, costs = json.loads(out.stdout.strip().splitlines()[-1])
    return cpu, costs


def per_run(n: int, baseline: str, repeat: int) -> None:
    with tempfile.TemporaryDirectory(prefix="desim-base-") as tmp:
        base = Path(tmp)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", baseline],
                                 capture_output=True, check=True).stdout  # fmt: skip
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
        for sweep in ("fig5-swarm", "corridor-swarm"):
            new_t, old_t = [], []
            for _ in range(repeat):
                t, c_new = runs_cpu(ROOT, sweep, n)
                new_t.append(t)
                t, c_old = runs_cpu(base, sweep, n)
                old_t.append(t)
            tn, to = statistics.median(new_t), statistics.median(old_t)
            worst = max(abs(a - b) / abs(b) for a, b in zip(c_new, c_old, strict=True))
            print(
                f"  {sweep:<15} {tn:7.3f} s/run  (baseline {baseline}: {to:7.3f})  {to / tn:5.2f}x"
                f"  10k runs on 2 workers ~{tn * 1e4 / 2 / 0.9 / 60:5.1f} min (baseline "
                f"{to * 1e4 / 2 / 0.9 / 60:5.1f})  final costs within {worst:.1e}  ({load()})"
            )


_START = """
import time
t0 = time.process_time()
import numpy as np
from desim.density import GaussianMixture
from desim.kernels import poly
from desim.region import as_region
t1 = time.process_time()
gm = GaussianMixture([1.0], [[0.5, 0.5]], [[[0.01, 0.0], [0.0, 0.01]]])
sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
gm.mass_first(sq)
gm.cell_moments(sq, np.zeros(1, np.int64), np.zeros((1, 2)))
reg = as_region(sq)
P = np.array([[0.2, 0.2], [0.7, 0.6]])
v, _, _ = poly.own_cell(P, np.ones(2, bool), 0, reg.verts, reg.labels, reg.tol, 0.0)
poly.uniform_moments(v, 0.2, 0.2)
poly.cells_flat(P, np.arange(2), reg.verts, reg.labels, reg.tol)
from desim.flow import flow_path
from desim.navigation import NavigationConfig
flow_path([0.1, 0.1], [0.9, 0.9], [[0.5, 0.5]], [0.1], NavigationConfig(), sq)
print(t1 - t0, time.process_time() - t1)
"""


def startup() -> None:
    with tempfile.TemporaryDirectory(prefix="desim-numba-") as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": str(ROOT)}
        out = []
        for _ in range(2):
            res = subprocess.run([sys.executable, "-c", _START], env=env, cwd=cache,
                                 capture_output=True, text=True, check=True)  # fmt: skip
            out.append([float(x) for x in res.stdout.split()])
    (_, compile_s), (imp2, load_s) = out
    print(
        f"  first kernel calls: {compile_s:.2f} s CPU with an empty cache (compilation), "
        f"{load_s:.2f} s from the cache; import of desim.density {imp2:.2f} s  ({load()})"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20, help="runs per sweep and measurement")
    ap.add_argument("--baseline", default=BASELINE, help="git revision of the previous engine")
    ap.add_argument("--repeat", type=int, default=2, help="alternations (medians printed)")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    args = ap.parse_args()
    print(f"cores {os.cpu_count()}, {load()}")
    kernels(30 if args.quick else 300)
    print("start-up (fresh processes)")
    startup()
    print(f"per run: CPU of the first {args.runs} runs, warm ({load()})")
    per_run(args.runs, args.baseline, args.repeat)


if __name__ == "__main__":
    main()
