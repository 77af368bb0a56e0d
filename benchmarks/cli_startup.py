"""Start-up time of the ``desim`` command line: ``--help`` against a bare interpreter.

Runs ``python -m scenarios.cli --help`` (what the ``desim`` script does before parsing)
and, as the baseline measured in the same run, ``python -c pass``, each ``--repeat``
times in fresh processes; prints the median wall and CPU seconds of each, their
difference (what desim itself costs) and the load average, since the machine is shared.
The target is 0.3 s of wall for ``--help``.

    python benchmarks/cli_startup.py
    python benchmarks/cli_startup.py --repeat 20 --args="run --help"
"""

from __future__ import annotations

import argparse
import os
import resource
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 0.3


def measure(argv: list[str], repeat: int) -> tuple[float, float]:
    """Median wall and CPU seconds (user + system of the child) of ``argv``."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    walls, cpus = [], []
    for _ in range(repeat):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(argv, env=env, cwd=ROOT, stdout=subprocess.DEVNULL, check=True)
        walls.append(time.perf_counter() - t0)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return statistics.median(walls), statistics.median(cpus)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=10, help="processes per command")
    ap.add_argument("--args", default="--help", help="desim arguments to time")
    a = ap.parse_args()
    base_wall, base_cpu = measure([sys.executable, "-c", "pass"], a.repeat)
    cli = [sys.executable, "-m", "scenarios.cli", *shlex.split(a.args)]
    wall, cpu = measure(cli, a.repeat)
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"load average {load}; {os.cpu_count()} cores; median of {a.repeat}")
    print(f"python -c pass        {base_wall:.3f} s wall  {base_cpu:.3f} s CPU")
    print(f"desim {a.args:<15s} {wall:.3f} s wall  {cpu:.3f} s CPU")
    verdict = "within" if wall < TARGET_S else "OVER"
    print(f"desim's own share     {wall - base_wall:.3f} s wall ({verdict} {TARGET_S} s target)")


if __name__ == "__main__":
    main()
