"""analysis.optimum: known optima, centroidal fixed points, never worse than the protocol."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analysis.optimum import (
    best_configuration,
    lloyd,
    run_best_costs,
    run_problem,
)
from desim import simulate
from desim.density import GaussianMixture
from desim.geometry import coverage_cost, tessellate
from scenarios import builtin_names, load

NONE = np.zeros((0, 2))


@pytest.mark.parametrize(
    ("n", "expected"),
    [
        (1, 1 / 6),  # the square about its centre: (1/12)(1 + 1)
        (2, 5 / 48),  # two 1 x 1/2 halves: 2 * (1/12)(1 + 1/4)(1/2)
        (4, 1 / 24),  # four 1/2 x 1/2 quadrants: 4 * (1/12)(1/4 + 1/4)(1/4)
    ],
)
def test_unit_square_known_optima(n: int, expected: float) -> None:
    best = best_configuration(NONE, n, rng=np.random.default_rng(0), starts=6)
    assert best.cost == pytest.approx(expected, rel=1e-9)
    assert best.converged
    assert best.positions.shape == (n, 2)
    assert coverage_cost(best.positions) == pytest.approx(best.cost, rel=1e-12)


def test_optimum_is_centroidal_and_keeps_fixed_vehicles() -> None:
    fixed = np.array([[0.5, 0.4], [0.1, 0.9]])
    best = best_configuration(fixed, 3, rng=np.random.default_rng(2), starts=4, tol=1e-10)
    assert np.array_equal(best.positions[:2], fixed)
    tess = tessellate(best.positions)
    assert np.allclose(tess.centroid[2:], best.positions[2:], atol=1e-7)  # Section II.C
    assert not np.allclose(tess.centroid[:2], fixed, atol=1e-3)  # the fixed ones are not
    assert best.cost == pytest.approx(tess.total_cost)
    assert best.cost == pytest.approx(float(np.min(best.start_costs)))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31), st.integers(0, 2), st.integers(1, 5))
def test_lloyd_never_worse_than_its_start(seed: int, m: int, f: int) -> None:
    rng = np.random.default_rng(seed)
    P = rng.random((m + f, 2))
    free = np.r_[np.zeros(m, bool), np.ones(f, bool)]
    for memory in (0, 5):
        Q, J, _, _ = lloyd(P, free, memory=memory, max_iter=60)
        assert J <= coverage_cost(P) + 1e-15
        assert J == pytest.approx(coverage_cost(Q), rel=1e-12)
        assert np.array_equal(Q[:m], P[:m])


def test_acceleration_reaches_the_same_optimum_faster() -> None:
    P0 = np.random.default_rng(5).random((9, 2))
    free = np.ones(9, bool)
    _, J_plain, n_plain, ok_plain = lloyd(P0, free, memory=0, max_iter=5000)
    _, J_fast, n_fast, ok_fast = lloyd(P0, free, memory=5, max_iter=5000)
    assert ok_plain and ok_fast
    assert J_fast == pytest.approx(J_plain, rel=1e-7)
    assert n_fast * 5 < n_plain  # measured: ~40 vs ~1900 tessellations


def test_gaussian_density_by_symmetry() -> None:
    dens = GaussianMixture.isotropic([[0.5, 0.5]], [0.15])
    best = best_configuration(NONE, 1, density=dens, rng=np.random.default_rng(0), starts=3)
    assert np.allclose(best.positions[0], [0.5, 0.5], atol=1e-6)


def test_obstacles_are_respected() -> None:
    centres, radii = np.array([[0.25, 0.25], [0.75, 0.75]]), np.array([0.12, 0.12])
    best = best_configuration(
        NONE, 4, rng=np.random.default_rng(1), starts=4, obstacles=(centres, radii)
    )
    d = np.linalg.norm(best.positions[:, None] - centres[None], axis=2)
    assert np.all(d >= radii - 1e-9)
    assert best.cost > 1 / 24  # two quadrant centroids are inside the discs


def test_bad_arguments() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="rng"):
        best_configuration(NONE, 2, rng=0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="n_free"):
        best_configuration(NONE, -1, rng=rng)
    with pytest.raises(ValueError, match="init"):
        best_configuration(NONE, 2, rng=rng, init=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="no vehicle"):
        best_configuration(NONE, 0, rng=rng)


def _row(faults: str, n: int = 3) -> pd.Series:
    return pd.Series(
        {
            "run_id": 7, "n_vehicles": n, "timing.duration": 10.0, "fleet.radius": 0.02,
            "region.vertices": "[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]",
            "density.kind": "uniform", "obstacles": "[]", "faults": faults,
        }
    )  # fmt: skip


def _last_sample(states=("-", "-", "-")) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "run_id": 7, "t": [9.5] * 3, "vehicle": [0, 1, 2], "x": [0.2, 0.5, 0.8],
            "y": [0.5, 0.5, 0.5], "state": list(states),
        }
    )  # fmt: skip


def test_run_problem_reads_which_vehicles_failed() -> None:
    faults = (
        "[{'vehicle': 0, 'kind': 'stuck', 'start': 0.0, 'end': None}, "
        "{'vehicle': 1, 'kind': 'navigation', 'start': 1.0, 'end': 3.0}, "
        "{'vehicle': 2, 'kind': 'total', 'start': 2.0, 'end': None}]"
    )
    prob = run_problem(_row(faults), _last_sample())
    assert prob.fixed.tolist() == [0] and prob.free.tolist() == [1] and prob.dead.tolist() == [2]
    events = pd.DataFrame(
        {
            "seq": [0, 1, 2], "t": [0.0, 1.0, 3.0], "vehicle": [1, 1, 2],
            "kind": ["fault_injected", "fault_cleared", "fault_injected"],
            "detail": ["navigation", "navigation", "stuck"],
        }
    )  # fmt: skip
    prob = run_problem(_row(faults), _last_sample(("-", "-", "dead")), events)
    # Events win over the schedule; a `dead` state marks a total failure.
    assert prob.fixed.tolist() == [] and prob.free.tolist() == [0, 1]
    assert prob.dead.tolist() == [2]


def _simulated(name: str):
    sc = load(name)
    r = simulate(sc)
    t = r.tables()
    return t["runs"], t["timeseries"], t["events"]


@pytest.mark.parametrize("name", [n for n in ("paper-fig1", "paper-fig5") if n in builtin_names()])
def test_never_worse_than_the_protocol_on_paper_scenarios(name: str) -> None:
    runs, ts, ev = _simulated(name)
    best = run_best_costs(runs, ts, ev, starts=4)
    assert best["note"].isna().all()
    final = float(runs["final_cost"].iloc[0])
    assert best["best_cost"].iloc[0] <= final * (1 + 1e-9)
    assert best["n_fixed"].iloc[0] >= 1  # the stuck vehicle


def test_run_best_costs_is_order_independent_and_reports_missing_data() -> None:
    row = _row("[{'vehicle': 0, 'kind': 'stuck', 'start': 0.0, 'end': None}]")
    runs = pd.DataFrame([row, row.copy().set_axis(row.index)])
    runs.loc[1, "run_id"] = 8
    ts = pd.concat([_last_sample(), _last_sample().assign(run_id=8, x=[0.2, 0.4, 0.9])])
    runs.loc[:, "run_id"] = [7, 8]
    a = run_best_costs(runs, ts, seed=3, starts=3)
    b = run_best_costs(runs.iloc[::-1], ts.iloc[::-1], seed=3, starts=3)
    pd.testing.assert_frame_equal(a, b)
    # Same fixed vehicle, region and fleet: one problem, one answer.
    assert a["best_cost"].iloc[0] == pytest.approx(a["best_cost"].iloc[1], rel=1e-9)
    no_ts = run_best_costs(runs, ts[ts["run_id"] == 7])
    assert no_ts.set_index("run_id").loc[8, "note"] == "no timeseries"
    assert np.isnan(no_ts.set_index("run_id").loc[8, "best_cost"])
