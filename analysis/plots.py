"""Single-run figures shared by ``desim run --plot`` and ``desim replay --plot``.

One PNG in the style of the seed's Figures 1, 3, 4 and 5: the region with density
shading, static obstacles, the final Voronoi cells, each vehicle's trajectory (initial
position hollow, final filled, centroid as a star); the total coverage cost over time
(Figure 5(d)); and, when the detector ran, each vehicle's sign-test p-value with the α
threshold (Figure 4), and on an axis of its own the controller state; the title names
what is shown and the properties the run violated, marked on the cost's time axis.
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

__all__ = ["controller_state", "draw_region", "plot_run", "run_title"]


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


def _violations(events: pd.DataFrame) -> pd.DataFrame:
    """The run's ``violation`` events (t, vehicle, property in ``trigger``)."""
    if not len(events) or "kind" not in events:
        return events.iloc[:0]
    return events[events["kind"] == "violation"]


def run_title(scenario: Scenario, events: pd.DataFrame, what: str | None = None) -> str:
    """What a single-run figure shows: ``what`` (e.g. "sweep corridor-swarm, run 12"; by
    default the scenario's name) and the properties the run violated, if any."""
    head = what or f"scenario {scenario.name}"
    vio = _violations(events)
    if not len(vio):
        return head
    props = sorted({str(p) for p in vio["trigger"].dropna()})
    return f"{head}: VIOLATES {', '.join(props)} (first at t = {float(vio['t'].min()):.2f} s)"


def _cost_title(ts: pd.DataFrame, events: pd.DataFrame, messages: pd.DataFrame | None) -> str:
    """The cost panel's title: what `desim run` prints, J from start to end and the help
    episodes (desim.outcomes), so that the figure tells the summary's story."""
    title = "total cost over time"
    if len(ts):
        cost = ts.groupby("t")["cost"].first()
        title += f": J {cost.iloc[0]:.4g} → {cost.iloc[-1]:.4g}"
    if len(events) and "role" in events:
        from desim.outcomes import protocol_outcomes

        msgs = messages if messages is not None else pd.DataFrame({"episode": []})
        p = protocol_outcomes(events, msgs)
        title += f"; help episodes {p['episodes_started']}, succeeded {p['episodes_succeeded']}"
    return title


def plot_run(
    scenario: Scenario,
    tables: dict[str, pd.DataFrame],
    path: str | Path,
    title: str | None = None,
) -> Path:
    """Draw one run (tables as returned by ``RunResult.tables()``) to a PNG at ``path``.

    ``title`` names what is shown (``desim replay``: the sweep and run id); the
    properties the run violated are appended (:func:`run_title`). The sign test's
    p-value and the controller state (enabled 1, disabled 0 during injected faults) are
    separate quantities and get separate axes; legends sit outside the data.
    """
    ts, events, det = tables["timeseries"], tables["events"], tables.get("detector")
    has_det = det is not None and len(det) and det["p_value"].notna().any()
    fig = plt.figure(figsize=(14, 7.4), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, width_ratios=[1.0, 1.05], height_ratios=[1.1, 1.1, 0.6])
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
                ax.plot(c[:, 0], c[:, 1], color="0.45", lw=0.8, alpha=0.8)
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
    ax.set_title(
        "trajectories (hollow: start, filled: end), final cells (grey), goals (stars)",
        fontsize=9,
    )
    ax.set_xlabel("x (region units)")
    ax.set_ylabel("y (region units)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=4, fontsize=8)

    axc = fig.add_subplot(grid[0, 1])
    if len(ts):
        cost = ts.groupby("t")["cost"].first()
        axc.plot(cost.index, cost.to_numpy(), color="black", label="total cost J (eq. 2)")
    marks = {"fault_injected": ("tab:red", "fault injected"),
             "fault_detected": ("tab:orange", "fault detected"),
             "violation": ("magenta", "property violated")}  # fmt: skip
    seen: set[str] = set()
    for row in events[events["kind"].isin(list(marks))].itertuples():
        mcol, lab = marks[str(row.kind)]
        axc.axvline(row.t, color=mcol, ls=":" if row.kind != "violation" else "-", lw=1,
                    label=None if lab in seen else lab)  # fmt: skip
        seen.add(lab)
    axc.set_ylabel("coverage cost J")
    axc.set_title(_cost_title(ts, events, tables.get("messages")), fontsize=9)
    axc.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)

    axp = fig.add_subplot(grid[1, 1], sharex=axc)
    axs = fig.add_subplot(grid[2, 1], sharex=axc)
    if has_det and det is not None:
        alpha = scenario.detector.alpha
        n = max(1, det["vehicle"].nunique())
        for i, (v, g) in enumerate(det.groupby("vehicle")):
            g = g.sort_values("t")
            col = colours(int(v) % 10)
            axp.plot(g["t"], g["p_value"], color=col, lw=1.4, label=f"vehicle {v}")
            # offset a little per vehicle so that overlapping 0/1 steps stay visible
            state = controller_state(events, int(v), g["t"].to_numpy()) + 0.06 * (i - n / 2)
            axs.step(g["t"], state, where="post", color=col, lw=1.2)
        axp.axhline(alpha, color="tab:red", lw=1, ls="--", label=f"α = {alpha:g}")
        axp.set_ylim(-0.05, 1.05)
        axp.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
        axs.set_yticks([0, 1], ["disabled", "enabled"])
        axs.set_ylim(-0.4, 1.4)
    else:
        axp.text(0.5, 0.5, "no detector samples recorded", ha="center", va="center")
    axp.set_ylabel("sign test p-value")
    axp.set_title("self-monitoring (seed Figure 4): faulty when p < α", fontsize=9)
    axs.set_ylabel("controller")
    axs.set_xlabel("time (s)")
    axs.set_title("low-level controller (disabled during an injected fault)", fontsize=9)
    fig.suptitle(run_title(scenario, events, title))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
