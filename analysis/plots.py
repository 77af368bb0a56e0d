"""Single-run figures shared by ``desim run --plot`` and ``desim replay --plot``.

One PNG in the style of the seed's Figures 1, 3, 4 and 5: the region with density
shading, static obstacles, the final Voronoi cells, each vehicle's trajectory (initial
position hollow, final filled, centroid as a star); the total coverage cost over time
(Figure 5(d)); and, when the detector ran, each vehicle's sign-test p-value with the α
threshold and the controller state as a dashed line (Figure 4).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # files only: no display on CI machines
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from desim.geometry import voronoi_cells

if TYPE_CHECKING:
    from desim.scenario import Scenario

__all__ = ["controller_state", "draw_region", "plot_run"]


def controller_state(events: pd.DataFrame, vehicle: int, times: np.ndarray) -> np.ndarray:
    """1 where vehicle's low-level controller is enabled, 0 during injected faults."""
    state = np.ones_like(times, dtype=float)
    ev = events[
        (events["vehicle"] == vehicle) & events["kind"].isin(["fault_injected", "fault_cleared"])
    ]
    for row in ev.sort_values("seq").itertuples(index=False):
        state[times >= row.t] = 0.0 if row.kind == "fault_injected" else 1.0
    return state


def draw_region(ax, scenario: Scenario) -> None:
    region = scenario.region.array()
    lo, hi = region.min(axis=0), region.max(axis=0)
    if scenario.density.kind != "uniform":
        dens = scenario.density.build()
        xs, ys = np.meshgrid(np.linspace(lo[0], hi[0], 120), np.linspace(lo[1], hi[1], 120))
        z = np.asarray(dens(np.stack([xs.ravel(), ys.ravel()], axis=1))).reshape(xs.shape)
        ax.imshow(
            z,
            origin="lower",
            extent=(lo[0], hi[0], lo[1], hi[1]),
            cmap="Greys",
            alpha=0.5,
            aspect="auto",
        )
    closed = np.vstack([region, region[:1]])
    ax.plot(closed[:, 0], closed[:, 1], color="black", lw=1.2)
    for ob in scenario.obstacles:
        ax.add_patch(plt.Circle(ob.center, ob.radius, color="0.4", alpha=0.6))
    ax.set_xlim(lo[0] - 0.02, hi[0] + 0.02)
    ax.set_ylim(lo[1] - 0.02, hi[1] + 0.02)
    ax.set_aspect("equal")


def plot_run(scenario: Scenario, tables: dict[str, pd.DataFrame], path: str | Path) -> Path:
    """Draw one run (tables as returned by ``RunResult.tables()``) to a PNG at ``path``."""
    ts, events, det = tables["timeseries"], tables["events"], tables.get("detector")
    has_det = det is not None and len(det) and det["p_value"].notna().any()
    fig = plt.figure(figsize=(13, 6.2), constrained_layout=True)
    grid = fig.add_gridspec(2, 2, width_ratios=[1.15, 1])
    ax = fig.add_subplot(grid[:, 0])
    draw_region(ax, scenario)
    colours = plt.get_cmap("tab10")
    final_t = ts["t"].max() if len(ts) else 0.0
    if len(ts):
        last = ts[ts["t"] == final_t].sort_values("vehicle")
        pts = last[["x", "y"]].to_numpy()
        alive = (last["state"] != "dead").to_numpy()
        cells = voronoi_cells(pts, scenario.region.array(), np.flatnonzero(alive))
        for cell in cells:
            if len(cell):
                c = np.vstack([cell, cell[:1]])
                ax.plot(c[:, 0], c[:, 1], color="tab:blue", lw=0.8, alpha=0.7)
        for v, g in ts.groupby("vehicle"):
            g = g.sort_values("t")
            col = colours(int(v) % 10)
            ax.plot(g["x"], g["y"], color=col, lw=1.4, alpha=0.9)
            ax.plot(g["x"].iloc[0], g["y"].iloc[0], "o", mfc="none", mec=col, ms=9)
            ax.plot(
                g["x"].iloc[-1],
                g["y"].iloc[-1],
                "o",
                color=col,
                ms=9,
                label=f"vehicle {v}" + (" (dead)" if g["state"].iloc[-1] == "dead" else ""),
            )
            ax.plot(g["goal_x"].iloc[-1], g["goal_y"].iloc[-1], "*", color=col, ms=12, mec="k")
    ax.set_title(f"{scenario.name}: trajectories, final cells (lines), centroids (stars)")
    ax.set_xlabel("x (region units)")
    ax.set_ylabel("y (region units)")
    ax.legend(loc="upper right", fontsize=8)

    axc = fig.add_subplot(grid[0, 1])
    if len(ts):
        cost = ts.groupby("t")["cost"].first()
        axc.plot(cost.index, cost.to_numpy(), color="black", label="total cost J (eq. 2)")
    for row in events[events["kind"].isin(["fault_injected", "fault_detected"])].itertuples():
        axc.axvline(
            row.t, color="tab:red" if row.kind == "fault_injected" else "tab:orange", ls=":", lw=1
        )
    axc.set_xlabel("time (s)")
    axc.set_ylabel("coverage cost J")
    axc.set_title("total cost over time (red: fault injected, orange: detected)")
    axc.legend(fontsize=8)

    axp = fig.add_subplot(grid[1, 1])
    if has_det and det is not None:
        alpha = scenario.detector.alpha
        for v, g in det.groupby("vehicle"):
            g = g.sort_values("t")
            col = colours(int(v) % 10)
            axp.plot(g["t"], g["p_value"], color=col, lw=1.4, label=f"p-value, vehicle {v}")
            axp.plot(
                g["t"],
                controller_state(events, int(v), g["t"].to_numpy()),
                color=col,
                ls="--",
                lw=1,
                label=f"controller enabled, vehicle {v}",
            )
        axp.axhline(alpha, color="tab:red", lw=1, label=f"α = {alpha:g}")
        axp.set_ylim(-0.05, 1.05)
        axp.legend(fontsize=7, loc="lower right", ncol=2)
    else:
        axp.text(0.5, 0.5, "no detector samples recorded", ha="center", va="center")
    axp.set_xlabel("time (s)")
    axp.set_ylabel("sign test p-value")
    axp.set_title("self-monitoring (seed Figure 4)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
