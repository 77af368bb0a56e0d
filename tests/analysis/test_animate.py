"""analysis.animate: bounded frames, messages in flight, a readable GIF."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from analysis.animate import _in_window, animate_run, frame_times
from desim import simulate
from scenarios import load


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 100, allow_nan=False), min_size=1, max_size=300), st.integers(1, 50))
def test_frame_times_bounded_sorted_with_both_ends(times: list[float], k: int) -> None:
    f = frame_times(np.array(times), k)
    u = np.unique(times)
    assert 1 <= len(f) <= min(k, len(u))
    assert np.all(np.diff(f) > 0) and set(f) <= set(u)
    assert f[0] == u[0] and (f[-1] == u[-1] or len(f) == 1)
    if len(u) <= k:
        assert len(f) == len(u)


def test_frame_times_rejects_a_bad_budget() -> None:
    with pytest.raises(ValueError, match="max_frames"):
        frame_times(np.arange(3.0), 0)


def test_messages_in_flight_meet_the_frame_window() -> None:
    m = pd.DataFrame(
        {
            "kind": ["Request", "Offer", "Accept", "Decline"],
            "src": [0, 1, 0, 1], "dst": [1, 0, 1, 0],
            "t_send": [0.9, 0.2, 1.6, 1.2],
            "t_deliver": pd.array([1.05, 0.4, None, 1.3], dtype="Float64"),
        }
    )  # fmt: skip
    got = _in_window(m, 1.0, 1.5)["kind"].tolist()
    # Request still flying at 1.0+, Decline sent and delivered inside; Offer long done;
    # the dropped Accept is sent after the window.
    assert got == ["Request", "Decline"]
    assert _in_window(m, 1.5, 2.0)["kind"].tolist() == ["Accept"]


def test_gif_of_a_short_run(tmp_path: Path) -> None:
    sc = load("paper-fig1", ["timing.duration=6"])
    tables = simulate(sc).tables()
    n_samples = tables["timeseries"]["t"].nunique()
    out = animate_run(sc, tables, tmp_path / "fig" / "run.gif", max_frames=5, fps=4)
    assert out.is_file()
    with Image.open(out) as im:
        assert im.format == "GIF"
        assert im.n_frames == min(5, n_samples)
        assert im.size == (672, 512)  # the region and, beside it, the legend
        im.seek(0)
        first = np.asarray(im.convert("RGB"))
        im.seek(im.n_frames - 1)
        last = np.asarray(im.convert("RGB"))
    assert not np.array_equal(first, last)  # the vehicles moved


def test_gif_needs_a_timeseries(tmp_path: Path) -> None:
    sc = load("paper-fig1")
    with pytest.raises(ValueError, match="timeseries"):
        animate_run(sc, {"timeseries": pd.DataFrame()}, tmp_path / "x.gif")
    with pytest.raises(ValueError, match="fps"):
        animate_run(sc, simulate(load("paper-fig1", ["timing.duration=1"])).tables(),
                    tmp_path / "x.gif", fps=0)  # fmt: skip


def test_every_message_kind_has_a_colour_of_its_own() -> None:
    import typing

    from matplotlib.colors import to_rgb

    from analysis.animate import _KIND_COLOURS
    from protocol.messages import Message

    kinds = [c.__name__ for c in typing.get_args(Message)]
    assert "Confirm" in kinds and set(kinds) <= set(_KIND_COLOURS)
    rgb = [to_rgb(_KIND_COLOURS[k]) for k in kinds]
    assert len(set(rgb)) == len(rgb)


def test_violations_are_marked_from_their_instant_on(tmp_path: Path) -> None:
    from analysis.animate import _draw_frame, _figure, _frames, _shown_messages

    sc = load("paper-fig5", ["timing.duration=12"])
    tables = simulate(sc).tables()
    vio = tables["events"][tables["events"]["kind"] == "violation"]
    assert len(vio), "paper-fig5 violates orphan early (README: What we found)"
    ts = tables["timeseries"]
    times = np.unique(ts["t"].to_numpy())
    fr = _frames(sc, ts, _shown_messages(tables["messages"], False), tables["events"], times)
    fig, ax = _figure(sc, False)
    fig.set_dpi(40)  # drawn, not saved: only the artists matter
    before = int(np.searchsorted(times, vio["t"].min()) - 1)
    _draw_frame(ax, fr, max(before, 0))
    assert "violation" not in ax.get_title()
    _draw_frame(ax, fr, len(times) - 1)
    assert "violation" in ax.get_title()
    assert str(vio["trigger"].iloc[-1]) in ax.get_title()
    assert any(str(vio["trigger"].iloc[0]) in t.get_text() for t in ax.texts)
    plt.close(fig)
