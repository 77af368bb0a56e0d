"""A GIF of one run: cells, vehicles, help-protocol messages and FSM states over time.

Each frame is one timeseries sample (docs/reading.md 5; frames are subsampled evenly to at
most ``max_frames``): the region with density shading and static obstacles, the bounded
Voronoi cells of the live vehicles at that instant (eq. 1), each vehicle with its recent
trail and its goal (the centroid of its cell, Section II.C, as a star), its FSM state
from the timeseries ``state`` column (Section IV, Figure 2) written next to it, a red
ring while an injected fault is in force (from the events, when given), and the
messages of the `messages` table in flight during the frame's interval, ``[t_send,
t_deliver]`` (a dropped message is drawn at its send instant only) as arrows from sender
to receiver, coloured by kind (and bent by kind, so that messages between the same two
vehicles stay apart), dashed when the message was not delivered. A property violated
by the invariant monitor (a ``violation`` event) is marked from its instant on: a
magenta square on the vehicle with the property's name, and the title counts them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # files only: no display on CI machines
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.animation import PillowWriter
from matplotlib.lines import Line2D

from analysis.plots import controller_state, draw_region
from desim.geometry import voronoi_cells

if TYPE_CHECKING:
    from desim.scenario import Scenario

__all__ = ["animate_run", "frame_times"]

#: Every message kind of protocol/messages.py, each its own hue (told apart from the
#: others and from the grey cells, also after the GIF's palette); unknown kinds are black.
_KIND_COLOURS = {
    "Request": "tab:red",
    "Response": "tab:olive",
    "Offer": "tab:purple",
    "Accept": "tab:green",
    "Confirm": "tab:blue",
    "Decline": "tab:brown",
    "Beacon": "0.75",
}
_TRAIL = 6  # samples of trail behind each vehicle


def _bend(kind: str) -> float:
    """The arc of a message's arrow, one per kind."""
    kinds = list(_KIND_COLOURS)
    return 0.12 + 0.08 * (kinds.index(kind) if kind in kinds else len(kinds))


def frame_times(times: np.ndarray, max_frames: int) -> np.ndarray:
    """At most ``max_frames`` of the sorted distinct sample ``times``, evenly spaced,
    first and last always included."""
    if isinstance(max_frames, bool) or not isinstance(max_frames, int) or max_frames < 1:
        raise ValueError(f"max_frames must be an integer >= 1, got {max_frames!r}")
    t = np.unique(np.asarray(times, dtype=float))
    if len(t) <= max_frames:
        return t
    idx = np.unique(np.round(np.linspace(0, len(t) - 1, max_frames)).astype(int))
    return t[idx]


def _in_window(messages: pd.DataFrame, t0: float, t1: float) -> pd.DataFrame:
    """Messages whose flight [t_send, t_deliver] meets the window (t0, t1]."""
    if not len(messages):
        return messages
    end = messages["t_deliver"].astype("float64").to_numpy()
    send = messages["t_send"].to_numpy(float)
    end = np.where(np.isnan(end), send, end)  # never delivered: shown when sent
    return messages[(send <= t1) & (end > t0)]


def animate_run(
    scenario: Scenario,
    tables: dict[str, pd.DataFrame],
    gif_path: str | Path,
    *,
    max_frames: int = 120,
    fps: int = 8,
    show_beacons: bool = False,
) -> Path:
    """Write a GIF of one run to ``gif_path`` (see module docstring).

    Parameters
    ----------
    scenario : the run's scenario (region, density, obstacles).
    tables : the run's tables as ``RunResult.tables()`` returns them (``timeseries``
        required; ``messages`` optional).
    gif_path : the file to write (parent directories are created).
    max_frames : frame budget (<= 120 keeps files small).
    fps : frames per second of the GIF.
    show_beacons : also draw position beacons (off: they would hide the protocol).

    Returns
    -------
    The path written.
    """
    ts = tables.get("timeseries")
    if ts is None or not len(ts):
        raise ValueError("tables['timeseries'] is empty: record the run with timeseries on")
    if isinstance(fps, bool) or not isinstance(fps, int) or fps < 1:
        raise ValueError(f"fps must be an integer >= 1, got {fps!r}")
    msgs = _shown_messages(tables.get("messages"), show_beacons)
    times = frame_times(ts["t"].to_numpy(), max_frames)
    frames = _frames(scenario, ts, msgs, tables.get("events"), times)
    fig, ax = _figure(scenario, show_beacons)
    path = Path(gif_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = PillowWriter(fps=fps)
    dynamic: list = []
    with writer.saving(fig, str(path), dpi=80):
        for k in range(len(times)):
            for artist in dynamic:
                artist.remove()
            dynamic = _draw_frame(ax, frames, k)
            writer.grab_frame()
    plt.close(fig)
    return path


def _shown_messages(msgs: pd.DataFrame | None, show_beacons: bool) -> pd.DataFrame:
    """The `messages` rows to draw: all of them, or all but the beacons."""
    msgs = msgs if msgs is not None else pd.DataFrame(columns=["kind", "t_send", "t_deliver"])
    if len(msgs) and not show_beacons:
        msgs = msgs[msgs["kind"].astype(str) != "Beacon"]
    return msgs


@dataclass(frozen=True, eq=False)
class _Frames:
    """What the frames draw: the samples by time, the messages shown, faults in force."""

    name: str  # the scenario's, in every title
    region: np.ndarray
    times: np.ndarray  # the frame times
    ts: pd.DataFrame  # the timeseries sorted by (t, vehicle)
    by_t: dict[float, pd.DataFrame]
    all_t: np.ndarray  # every sample time (the trails)
    n: int
    msgs: pd.DataFrame
    faulty: np.ndarray  # (n, frames) an injected fault in force
    violations: pd.DataFrame  # t, vehicle, trigger (the property) of violation events


def _frames(
    scenario: Scenario,
    ts: pd.DataFrame,
    msgs: pd.DataFrame,
    events: pd.DataFrame | None,
    times: np.ndarray,
) -> _Frames:
    """Index the run's samples by time and find, from the events, the faults in force."""
    ts = ts.sort_values(["t", "vehicle"])
    by_t = {float(t): g for t, g in ts.groupby("t")}
    n = int(ts["vehicle"].max()) + 1
    faulty = np.zeros((n, len(times)), dtype=bool)
    violations = pd.DataFrame(columns=["t", "vehicle", "trigger"])
    if events is not None and len(events):
        for v in range(n):
            faulty[v] = controller_state(events, v, times) == 0.0
        violations = events.loc[events["kind"] == "violation", ["t", "vehicle", "trigger"]]
    return _Frames(
        name=scenario.name, region=scenario.region.array(), times=times, ts=ts, by_t=by_t,
        all_t=np.array(sorted(by_t)), n=n, msgs=msgs, faulty=faulty, violations=violations,
    )  # fmt: skip


def _figure(scenario: Scenario, show_beacons: bool) -> tuple[plt.Figure, plt.Axes]:
    """The figure with its static layers: region, density, obstacles, axis labels, legend."""
    # Static layers are drawn once and each frame only swaps its own artists; fixed
    # margins instead of a layout engine: re-running constrained layout every frame
    # tripled the drawing time (measured).
    fig, ax = plt.subplots(figsize=(8.4, 6.4))
    fig.subplots_adjust(left=0.085, right=0.76, bottom=0.09, top=0.91)
    draw_region(ax, scenario)
    ax.set_xlabel("x (region units)")
    ax.set_ylabel("y (region units)")
    handles = [
        Line2D([], [], color=c, lw=3, label=kind)
        for kind, c in _KIND_COLOURS.items()
        if show_beacons or kind != "Beacon"
    ]
    handles += [Line2D([], [], color="0.4", ls="--", lw=1.4, label="not delivered"),
                Line2D([], [], marker="*", color="w", mfc="0.5", mec="k", ms=11,
                       label="goal (centroid)"),
                Line2D([], [], marker="o", color="w", mfc="none", mec="tab:red", ms=11, mew=2,
                       label="fault injected"),
                Line2D([], [], marker="s", color="w", mfc="none", mec="magenta", ms=13, mew=2.5,
                       label="property violated")]  # fmt: skip
    # Beside the region, not over it: the legend never hides a vehicle or a message.
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7,
              borderaxespad=0)  # fmt: skip
    return fig, ax


def _draw_frame(ax: plt.Axes, fr: _Frames, k: int) -> list:
    """Draw frame ``k`` (cells, vehicles, messages, title); return the artists to remove."""
    t = float(fr.times[k])
    now = fr.by_t[t]
    pos = now[["x", "y"]].to_numpy(float)
    states = now["state"].astype(str).to_numpy()
    alive = states != "dead"
    artists = _draw_cells(ax, pos, alive, fr.region)
    artists += _draw_vehicles(ax, fr, k, now, pos, states)
    t0 = float(fr.times[k - 1]) if k else -np.inf
    artists += _draw_messages(ax, _in_window(fr.msgs, t0, t), pos, fr.n)
    vio = fr.violations[fr.violations["t"] <= t]
    artists += _draw_violations(ax, vio, pos, fr.n)
    cost = float(now["cost"].iloc[0]) if "cost" in now else float("nan")
    title = f"{fr.name}   t = {t:6.2f} s   J = {cost:.5f}"
    if len(vio):
        title += f"\n{len(vio)} violation(s), last: {vio['trigger'].iloc[-1]}"
    ax.set_title(title, fontsize=10, color="magenta" if len(vio) else "black")
    return artists


def _draw_violations(ax: plt.Axes, vio: pd.DataFrame, pos: np.ndarray, n: int) -> list:
    """A magenta square and the property's name on each vehicle that violated one so far
    (a property with no vehicle, e.g. one about the fleet, is in the title only)."""
    artists: list = []
    for v, g in vio.groupby("vehicle"):
        if pd.isna(v) or not 0 <= int(v) < n:
            continue
        x, y = pos[int(v)]
        artists.extend(ax.plot(x, y, "s", mfc="none", mec="magenta", ms=19, mew=2.5))
        names = ", ".join(sorted({str(p) for p in g["trigger"]}))
        artists.append(ax.annotate(names, (x, y), xytext=(6, -14), textcoords="offset points",
                                   fontsize=7, color="magenta", weight="bold"))  # fmt: skip
    return artists


def _draw_cells(ax: plt.Axes, pos: np.ndarray, alive: np.ndarray, region: np.ndarray) -> list:
    """The bounded Voronoi cells of the live vehicles (eq. 1)."""
    artists: list = []
    for cell in voronoi_cells(pos, region, np.flatnonzero(alive)):
        if len(cell):
            c = np.vstack([cell, cell[:1]])
            artists.extend(ax.plot(c[:, 0], c[:, 1], color="0.45", lw=0.7, alpha=0.7))
    return artists


def _draw_vehicles(
    ax: plt.Axes, fr: _Frames, k: int, now: pd.DataFrame, pos: np.ndarray, states: np.ndarray
) -> list:
    """Each vehicle with its trail, goal, fault ring (or a cross if dead) and FSM state."""
    t = float(fr.times[k])
    alive = states != "dead"
    past = fr.all_t[(fr.all_t <= t)][-_TRAIL:]
    trail = fr.ts[fr.ts["t"].isin(past)]
    goals = now[["goal_x", "goal_y"]].to_numpy(float)
    colours = plt.get_cmap("tab10")
    artists: list = []
    for v in range(fr.n):
        col = colours(v % 10)
        tr = trail[trail["vehicle"] == v]
        artists.extend(ax.plot(tr["x"], tr["y"], color=col, lw=1.2, alpha=0.6))
        x, y = pos[v]
        if fr.faulty[v, k]:
            artists.extend(ax.plot(x, y, "o", mfc="none", mec="tab:red", ms=15, mew=2))
        if alive[v]:
            artists.extend(ax.plot(x, y, "o", color=col, ms=9, mec="k"))
            artists.extend(ax.plot(*goals[v], "*", color=col, ms=11, mec="k"))
        else:
            artists.extend(ax.plot(x, y, "x", color="0.3", ms=10, mew=2))
        artists.append(ax.annotate(
            f"{v}: {states[v]}", (x, y), xytext=(6, 6), textcoords="offset points",
            fontsize=7, bbox={"fc": "white", "alpha": 0.7, "lw": 0},
        ))  # fmt: skip
    return artists


def _draw_messages(ax: plt.Axes, msgs: pd.DataFrame, pos: np.ndarray, n: int) -> list:
    """One arrow per message, sender to receiver, coloured and bent by kind."""
    artists: list = []
    for m in msgs.itertuples(index=False):
        s, d = int(m.src), int(m.dst)
        if not (0 <= s < n and 0 <= d < n):
            continue
        delivered = not pd.isna(m.t_deliver)
        artists.append(ax.annotate(
            "", xy=pos[d], xytext=pos[s],
            arrowprops={"arrowstyle": "->", "color": _KIND_COLOURS.get(str(m.kind), "k"),
                        "lw": 2.0, "ls": "-" if delivered else "--", "alpha": 0.9,
                        # bent by kind so a Request and its Response/Decline between
                        # the same two vehicles stay apart
                        "connectionstyle": f"arc3,rad={_bend(str(m.kind))}"},
        ))  # fmt: skip
    return artists
