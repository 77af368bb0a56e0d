"""analysis.plots: the single-run figure (seed Figures 1, 4 and 5(d)) on the Agg backend.

The checks read the artists back (lines, patches, images, legends, texts), never pixels:
each vehicle's trajectory is its timeseries, the cost curve the recorded cost, each
fault event a vertical line, each p-value curve the detector's, and the dashed
controller curve :func:`controller_state`.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from matplotlib.patches import Circle
from PIL import Image

from analysis.plots import controller_state, draw_region, plot_run
from desim import simulate
from scenarios import load

# 3 random vehicles for 4 s round a disc: vehicle 0 dies at 1 s, vehicle 1's controller
# is off from 0.5 s to 2.5 s; a short detector window so that p-values exist.
RUN = ["fleet.count=3", "timing.duration=4", "detector.window=5", "detector.period=0.2",
       "obstacles=[{center=[0.5, 0.5], radius=0.08}]",
       "faults=[{vehicle=0, kind='total', start=1.0}, "
       "{vehicle=1, kind='navigation', start=0.5, end=2.5}]"]  # fmt: skip


@pytest.fixture(scope="module")
def run() -> tuple:
    scenario = load("random", RUN)
    return scenario, simulate(scenario, baseline=False).tables()


@pytest.fixture
def drawn(monkeypatch: pytest.MonkeyPatch):
    """plot_run's figures, kept open: ``plt.close`` records them instead, and saving does
    not render (the test of the file itself is below)."""
    figures: list = []
    monkeypatch.setattr(plt, "close", figures.append)
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: None)
    yield figures
    monkeypatch.undo()
    for fig in figures:
        plt.close(fig)


def _same(line, x, y) -> bool:
    """The line's data is exactly (x, y); missing values (NaN) match each other."""
    return all(
        np.array_equal(np.asarray(got, float), np.asarray(want, float), equal_nan=True)
        for got, want in ((line.get_xdata(), x), (line.get_ydata(), y))
    )


def test_the_backend_is_agg() -> None:
    assert matplotlib.get_backend().lower() == "agg"  # files only, no display


# --------------------------------------------------------------------------- controller


_event = st.tuples(
    st.sampled_from([0, 1]),
    st.sampled_from(["fault_injected", "fault_cleared", "fault_detected", "goal_changed"]),
    st.floats(0, 10, allow_nan=False),
)


@settings(max_examples=100, deadline=None)
@given(st.lists(_event, max_size=8), st.randoms(use_true_random=False))
def test_controller_state_follows_the_last_fault_event_in_seq_order(events, rnd) -> None:
    seqs = list(range(len(events)))
    frame = pd.DataFrame(
        {
            "seq": seqs,
            "vehicle": [e[0] for e in events],
            "kind": [e[1] for e in events],
            "t": [e[2] for e in events],
        }
    )
    rows = list(frame.index)
    rnd.shuffle(rows)  # the table's row order does not matter, `seq` does
    times = np.linspace(0.0, 10.0, 41)
    got = controller_state(frame.loc[rows], 0, times)
    for t, value in zip(times, got, strict=True):
        last = [k for v, k, te in events if v == 0 and te <= t and k.startswith("fault_")
                and k != "fault_detected"]  # fmt: skip
        assert value == (0.0 if last and last[-1] == "fault_injected" else 1.0)


def test_controller_state_of_a_run_is_off_exactly_during_its_fault(run) -> None:
    _, tables = run
    times = np.linspace(0.0, 4.0, 81)
    state = controller_state(tables["events"], 1, times)
    assert np.array_equal(state, np.where((times >= 0.5) & (times < 2.5), 0.0, 1.0))
    assert np.array_equal(controller_state(tables["events"], 2, times), np.ones_like(times))


# --------------------------------------------------------------------------- region


@pytest.mark.parametrize("name", ["paper-fig5", "random"])
def test_draw_region_outlines_the_region_with_its_obstacles_and_density(name: str) -> None:
    scenario = load(name, ["obstacles=[{center=[0.3, 0.6], radius=0.05}]"])
    fig, ax = plt.subplots()
    try:
        draw_region(ax, scenario)
        region = scenario.region.array()
        closed = np.vstack([region, region[:1]])
        assert any(_same(line, closed[:, 0], closed[:, 1]) for line in ax.get_lines())
        circles = [p for p in ax.patches if isinstance(p, Circle)]
        assert [(tuple(c.center), c.radius) for c in circles] == [
            (tuple(o.center), o.radius) for o in scenario.obstacles
        ]
        lo, hi = region.min(axis=0), region.max(axis=0)
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        assert x0 < lo[0] and hi[0] < x1 and y0 < lo[1] and hi[1] < y1
        assert ax.get_aspect() == 1.0
        images = [a for a in ax.get_children() if isinstance(a, AxesImage)]
        if scenario.density.kind == "uniform":
            assert images == []  # nothing to shade
        else:
            (image,) = images
            assert tuple(image.get_extent()) == (lo[0], hi[0], lo[1], hi[1])
            z = image.get_array()
            assert z.shape == (120, 120) and np.all(z >= 0) and np.ptp(z) > 0
    finally:
        plt.close(fig)


# --------------------------------------------------------------------------- plot_run


def test_plot_run_draws_trajectories_cells_cost_and_detector(run, drawn, tmp_path) -> None:
    scenario, tables = run
    plot_run(scenario, tables, tmp_path / "run.png")
    (fig,) = drawn
    ax, axc, axp, axs = fig.axes
    ts, events, det = tables["timeseries"], tables["events"], tables["detector"]

    # Trajectories: one line per vehicle, the recorded positions in time order.
    for _, g in ts.groupby("vehicle"):
        g = g.sort_values("t")
        assert any(_same(line, g["x"], g["y"]) for line in ax.get_lines())
    last = ts[ts["t"] == ts["t"].max()].sort_values("vehicle")
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == [
        f"vehicle {v}" + (" (dead)" if s == "dead" else "")
        for v, s in zip(last["vehicle"], last["state"], strict=True)
    ]
    assert "vehicle 0 (dead)" in labels
    # Final cells: one closed outline per live vehicle, in the region's colour.
    cells = [line for line in ax.get_lines() if line.get_color() == "0.45"]
    assert len(cells) == int((last["state"] != "dead").sum())
    for line in cells:
        xy = np.column_stack([line.get_xdata(), line.get_ydata()])
        assert np.array_equal(xy[0], xy[-1])
    stars = [line for line in ax.get_lines() if line.get_marker() == "*"]
    assert sorted((s.get_xdata()[0], s.get_ydata()[0]) for s in stars) == sorted(
        zip(last["goal_x"], last["goal_y"], strict=True)
    )

    # Cost over time, and one vertical line per injected or detected fault.
    cost = ts.groupby("t")["cost"].first()
    (curve,) = [line for line in axc.get_lines() if line.get_label().startswith("total cost")]
    assert _same(curve, cost.index, cost.to_numpy())
    marks = events[events["kind"].isin(["fault_injected", "fault_detected"])]
    vlines = [line for line in axc.get_lines() if line is not curve]
    assert sorted(line.get_xdata()[0] for line in vlines) == sorted(marks["t"])
    assert len(marks) >= 2

    # p-values and the α line; the controller state (0/1) on an axis of its own, each
    # vehicle's steps offset a little so that they stay apart.
    states = axs.get_lines()
    for i, (v, g) in enumerate(det.groupby("vehicle")):
        g = g.sort_values("t")
        by_label = {line.get_label(): line for line in axp.get_lines()}
        assert _same(by_label[f"vehicle {v}"], g["t"], g["p_value"])
        expected = controller_state(events, int(v), g["t"].to_numpy())
        offset = states[i].get_ydata() - expected
        assert np.ptp(offset) < 1e-12 and abs(offset[0]) < 0.2
    assert [t.get_text() for t in axs.get_yticklabels()] == ["disabled", "enabled"]
    alpha = scenario.detector.alpha
    (alpha_line,) = [line for line in axp.get_lines() if line.get_label() == f"α = {alpha:g}"]
    assert np.allclose(alpha_line.get_ydata(), alpha)
    assert axp.get_ylim() == (-0.05, 1.05)


def test_plot_run_without_detector_samples_says_so(run, drawn, tmp_path) -> None:
    scenario, tables = run
    plot_run(scenario, {**tables, "detector": tables["detector"].iloc[0:0]}, tmp_path / "a.png")
    plot_run(scenario, {k: v for k, v in tables.items() if k != "detector"}, tmp_path / "b.png")
    for fig in drawn:
        axp = fig.axes[2]
        assert len(axp.get_lines()) == 0
        assert [t.get_text() for t in axp.texts] == ["no detector samples recorded"]


def test_plot_run_writes_a_png_of_the_figure_size_and_closes_it(run, tmp_path: Path) -> None:
    scenario, tables = run
    open_before = plt.get_fignums()
    target = tmp_path / "deep" / "er" / "run.png"  # parents are created
    path = plot_run(scenario, tables, str(target))
    assert path == target and isinstance(path, Path)
    with Image.open(path) as im:
        assert im.format == "PNG"
        assert im.size == (14 * 110, round(7.4 * 110))  # figsize x dpi
    assert plt.get_fignums() == open_before  # no figure left open per call
