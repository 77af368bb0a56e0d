"""Cost of flow_path and SignTestDetector.update against naive baselines (same run).

Run from the repository root: ``python -m benchmarks.navigation [--configs 200] [--quick]``.

flow_path cases (unit square region, default NavigationConfig: k = 2, d = 0.15, step 0.01):

- ``3 veh, in range``: 2 obstacles (the other vehicles, effective radius 0.1) of which at
  least one zone (radius ρ + d) meets the straight segment start -> goal;
- ``3 veh, out of range``: 2 obstacles, no zone meets the segment (the O(1) jump);
- ``10 obstacles`` (ρ = 0.05) and ``100 obstacles`` (ρ = 0.02), random placement.

Baseline: a naive fixed-step Euler integrator of the same flow with the vectorised
numpy ``eta_gradient`` at every step (no jump, no pre-filter), same step, same stopping
rule (within one step of the goal, or max_steps).  Each configuration is timed
``--repeats`` times; the figure is the median per call over all configurations.
``ratio`` is naive median / ours median; ``conv.`` is the median per-configuration
ratio over the paths that converge (the naive loop has no stall test, so in traps it
runs to max_steps and inflates ``ratio``).  For the
in-range case both methods' length error against a fine-step reference is printed too.

Detector: median per update (batches of 1000 samples) of :class:`SignTestDetector`
against recomputing ``count_decreases`` + ``sign_test_pvalue`` over the window each time.
Target: flow_path < 200 µs median at 3 vehicles.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import deque

import numpy as np

from desim.detector import DetectorConfig, SignTestDetector, count_decreases, sign_test_pvalue
from desim.flow import flow_path
from desim.navigation import NavigationConfig, eta_gradient

SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
CFG = NavigationConfig()


def naive_flow_length(start, goal, c, r, cfg: NavigationConfig) -> float:
    """Fixed-step Euler on -∇η/|∇η| with numpy at every step (the baseline)."""
    q = np.array(start, dtype=float)
    goal = np.asarray(goal, dtype=float)
    length = 0.0
    for _ in range(cfg.max_steps):
        gap = float(np.hypot(*(goal - q)))
        if gap <= cfg.step:
            return length + gap
        g = eta_gradient(q, goal, c, r, cfg.k, cfg.d)
        n = float(np.hypot(*g))
        if n == 0.0:
            break
        nxt = np.clip(q - cfg.step * g / n, 0.0, 1.0)
        length += float(np.hypot(*(nxt - q)))
        q = nxt
    return length


def _segment_gap(s, g, c, r) -> np.ndarray:
    """Clearance of each disc to the segment s-g, shape (o,)."""
    v = g - s
    t = np.clip(((c - s) @ v) / (v @ v), 0.0, 1.0)
    p = s + t[:, None] * v
    return np.hypot(*(p - c).T) - r


def make_cases(n_obs: int, rho: float, count: int, rng, want: str | None):
    cases = []
    while len(cases) < count:
        c = rng.uniform(0.05, 0.95, (n_obs, 2))
        r = np.full(n_obs, rho)
        s, g = rng.uniform(0.05, 0.95, (2, 2))
        if (np.hypot(*(c - s).T) <= r).any() or (np.hypot(*(c - g).T) <= r).any():
            continue
        in_range = (_segment_gap(s, g, c, r) < CFG.d).any()
        if (want == "in" and not in_range) or (want == "out" and in_range):
            continue
        cases.append((s, g, c, r))
    return cases


def time_calls(fn, cases, repeats: int) -> list[float]:
    out = []
    for case in cases:
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn(*case)
            out.append(time.perf_counter() - t0)
    return out


def bench_flow(args, rng) -> None:
    rows = [
        ("3 veh, in range", 2, 0.1, "in"),
        ("3 veh, out of range", 2, 0.1, "out"),
        ("10 obstacles", 10, 0.05, None),
        ("100 obstacles", 100, 0.02, None),
    ]
    print(f"flow_path: median µs per call over {args.configs} configurations x {args.repeats}")
    print(
        f"{'case':22s} {'ours':>9s} {'naive':>9s} {'ratio':>7s} {'conv.':>7s}"
        f" {'steps':>6s} {'stalled':>8s}"
    )
    for name, n_obs, rho, want in rows:
        cases = make_cases(n_obs, rho, args.configs, rng, want)
        ours = time_calls(
            lambda s, g, c, r: flow_path(s, g, c, r, CFG, SQUARE), cases, args.repeats
        )
        base = time_calls(lambda s, g, c, r: naive_flow_length(s, g, c, r, CFG), cases, 1)
        paths = [flow_path(s, g, c, r, CFG, SQUARE) for s, g, c, r in cases]
        m_ours, m_base = statistics.median(ours) * 1e6, statistics.median(base) * 1e6
        steps = statistics.median(p.steps for p in paths)
        stalled = sum(p.stalled for p in paths) / len(paths)
        # The naive loop has no stall test (it oscillates until max_steps in a trap), so
        # also compare on converged paths only.
        conv = [i for i, p in enumerate(paths) if p.converged]
        r_conv = (
            statistics.median(
                base[i] / statistics.median(ours[i * args.repeats : (i + 1) * args.repeats])
                for i in conv
            )
            if conv
            else float("nan")
        )
        print(
            f"{name:22s} {m_ours:9.1f} {m_base:9.1f} {m_base / m_ours:6.1f}x {r_conv:6.1f}x"
            f" {steps:6.0f} {stalled:8.0%}"
        )
        if want == "in":
            accuracy(cases[: args.accuracy])


def accuracy(cases) -> None:
    fine = CFG.model_copy(update={"step": 2e-5, "max_steps": 10**6})
    e_ours, e_base = [], []
    for s, g, c, r in cases:
        ref = flow_path(s, g, c, r, fine, SQUARE)
        if not ref.converged:
            continue
        e_ours.append(abs(flow_path(s, g, c, r, CFG, SQUARE).length - ref.length) / ref.length)
        e_base.append(abs(naive_flow_length(s, g, c, r, CFG) - ref.length) / ref.length)
    if e_ours:
        print(
            f"{'':22s} relative length error vs step 2e-5 over {len(e_ours)} converged paths:"
            f" ours median {statistics.median(e_ours):.1e} max {max(e_ours):.1e};"
            f" naive median {statistics.median(e_base):.1e} max {max(e_base):.1e}"
        )


class NaiveDetector:
    """Recompute k and p from the window on every sample (the baseline)."""

    def __init__(self, cfg: DetectorConfig) -> None:
        self.cfg = cfg
        self.window: deque[float] = deque(maxlen=cfg.window + 1)

    def update(self, t: float, distance: float) -> bool:
        self.window.append(distance)
        if len(self.window) <= self.cfg.window:
            return False
        k = count_decreases(np.fromiter(self.window, float), self.cfg.deadband)
        p = sign_test_pvalue(k, self.cfg.window)
        return p < self.cfg.alpha and distance > self.cfg.threshold


def bench_detector(args, rng) -> None:
    cfg = DetectorConfig()
    x = (1.0 + 0.01 * rng.standard_normal(1000)).tolist()

    def per_update(make) -> float:
        out = []
        for _ in range(args.batches):
            det = make(cfg)
            t0 = time.perf_counter()
            for i, v in enumerate(x):
                det.update(i * 0.5, v)
            out.append((time.perf_counter() - t0) / len(x))
        return statistics.median(out) * 1e6

    ours, naive = per_update(SignTestDetector), per_update(NaiveDetector)
    print(f"\nSignTestDetector.update: {ours:.2f} µs; naive recompute {naive:.2f} µs;")
    print(f"ratio {naive / ours:.1f}x (N = {cfg.window}, median of {args.batches} batches)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--accuracy", type=int, default=20, help="in-range paths checked")
    parser.add_argument("--batches", type=int, default=15)
    parser.add_argument("--quick", action="store_true", help="30 configurations, 5 batches")
    args = parser.parse_args()
    if args.quick:
        args.configs, args.accuracy, args.batches = 30, 5, 5
    rng = np.random.default_rng(12345)
    bench_flow(args, rng)
    bench_detector(args, rng)


if __name__ == "__main__":
    main()
