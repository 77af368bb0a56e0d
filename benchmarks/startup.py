"""CPU of a sweep worker's start-up, against ``python -c pass`` and a baseline revision.

    python benchmarks/startup.py [--baseline REV] [--repeat 5]

Each line is the median CPU (user + sys, ``resource.getrusage`` of the child, interpreter
start included) of ``--repeat`` fresh processes, with the numba cache warm (one
untimed process fills it first):

* ``python -c pass``: the interpreter alone, the floor;
* ``import scenarios.chunks``: what a pool worker imports (scenarios/engines.py);
* ``+ first kernel calls``: that import, then one call of each compiled kernel a run
  uses (flow path, small-fleet cell and centroid, Gaussian cell moments), loaded from
  the cache: the worker start-up the target is about (< 0.5 s);
* ``+ first run``: that import, then one whole ``fig5-corridor`` run (every lazy
  import paid: pandas for the tables, shapely for validation, SimPy).

Every figure is measured on this worktree and on ``--baseline`` (extracted with
``git archive``, the engine before this work) in alternation, the load average printed.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "19c842e"

_KERNELS = """
import numpy as np
from desim.density import GaussianMixture
from desim.flow import flow_path
from desim.kernels import poly
from desim.navigation import NavigationConfig
from desim.region import as_region
sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
flow_path([0.1, 0.1], [0.9, 0.9], [[0.5, 0.5]], [0.1], NavigationConfig(), sq)
gm = GaussianMixture([1.0], [[0.5, 0.5]], [[[0.01, 0.0], [0.0, 0.01]]])
gm.mass_first(sq)
reg = as_region(sq)
P = np.array([[0.2, 0.2], [0.7, 0.6]])
v, _, _ = poly.own_cell(P, np.ones(2, bool), 0, reg.verts, reg.labels, reg.tol, 0.0)
poly.uniform_moments(v, 0.2, 0.2)
"""

_RUN = """
import scenarios
from desim import simulate
simulate(scenarios.load("fig5-corridor"), 1)
"""

CASES = {
    "python -c pass": "pass",
    "import scenarios.chunks": "import scenarios.chunks",
    "+ first kernel calls": "import scenarios.chunks\n" + _KERNELS,
    "+ first run (fig5-corridor)": "import scenarios.chunks\n" + _RUN,
}


def load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def child_cpu(code: Path, src: str, env: dict[str, str]) -> float:
    """CPU seconds (user + sys) of one fresh ``python -c src`` run in ``code``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-c", src], cwd=code, env={**env, "PYTHONPATH": str(code)},
                   check=True, capture_output=True)  # fmt: skip
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=BASELINE, help="git revision to compare with")
    ap.add_argument("--repeat", type=int, default=5, help="processes per figure (median)")
    args = ap.parse_args()
    print(f"cores {os.cpu_count()}, {load()}")
    with tempfile.TemporaryDirectory(prefix="desim-start-") as tmp:
        base = Path(tmp) / "base"
        base.mkdir()
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.baseline],
                                 capture_output=True, check=True).stdout  # fmt: skip
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
        env = {**os.environ, "NUMBA_CACHE_DIR": str(Path(tmp) / "numba")}
        for code in (ROOT, base):  # fill the numba caches: start-up is measured warm
            child_cpu(code, CASES["+ first kernel calls"], env)
            child_cpu(code, CASES["+ first run (fig5-corridor)"], env)
        print(f"  {'median CPU per fresh process':<32} {'this tree':>10} {args.baseline:>10}")
        for name, src in CASES.items():
            new, old = [], []
            for _ in range(args.repeat):
                new.append(child_cpu(ROOT, src, env))
                old.append(child_cpu(base, src, env))
            print(f"  {name:<32} {statistics.median(new):9.2f}s {statistics.median(old):9.2f}s"
                  f"  ({load()})")  # fmt: skip


if __name__ == "__main__":
    main()
