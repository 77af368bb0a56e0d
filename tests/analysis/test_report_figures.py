"""analysis.report_figures: embedded PNGs, nothing drawn without data, the same bytes again."""

from __future__ import annotations

import base64
import io

import numpy as np
import pandas as pd
from PIL import Image

from analysis.report_figures import (
    COST_PANELS,
    DETECTION_PANELS,
    against_params,
    fates_figure,
    histograms,
    is_numeric,
)

PREFIX = '<img alt="figure" src="data:image/png;base64,'


def _image(tag: str) -> Image.Image:
    """The PNG embedded in one ``<img>`` element."""
    assert tag.startswith(PREFIX) and tag.endswith('">')
    data = base64.b64decode(tag[len(PREFIX) : -2])
    assert data.startswith(b"\x89PNG")
    return Image.open(io.BytesIO(data))


def _tables() -> tuple[dict[str, pd.DataFrame], pd.DataFrame]:
    runs = pd.DataFrame({"network.loss": [0.0, 0.0, 0.2, 0.2], "variant": list("aabb")})
    by_loss = pd.DataFrame(
        {
            "network.loss": [0.0, 0.2],
            "detected_fraction": [1.0, 0.5],
            "detected_fraction_lo": [0.6, 0.1],
            "detected_fraction_hi": [1.0, 0.9],
            "latency_median": [2.0, np.nan],  # no data: marked n/a
        }
    )
    by_variant = pd.DataFrame({"variant": ["a", "b"], "detected_fraction": [0.9, 0.7]})
    return {"network.loss": by_loss, "variant": by_variant}, runs


def test_numeric_parameters_exclude_booleans_and_text() -> None:
    runs = pd.DataFrame({"i": [1, 2], "f": [0.5, 1.5], "b": [True, False], "s": ["x", "y"]})
    assert [is_numeric(runs, p) for p in runs.columns] == [True, True, False, False]


def test_one_row_of_panels_per_parameter_and_one_column_per_metric() -> None:
    tables, runs = _tables()
    one = _image(against_params({"network.loss": tables["network.loss"]}, DETECTION_PANELS,
                                runs, "t"))  # fmt: skip
    both = _image(against_params(tables, DETECTION_PANELS, runs, "t"))
    # two metrics present of four (detected fraction, median latency): two columns
    assert both.size[0] == one.size[0] and both.size[1] > one.size[1]
    assert against_params(tables, DETECTION_PANELS, runs, "t") == against_params(
        tables, DETECTION_PANELS, runs, "t"
    )  # no timestamp: the same bytes


def test_nothing_to_draw_gives_no_element() -> None:
    tables, runs = _tables()
    assert against_params(tables, COST_PANELS, runs, "t") == ""  # no cost column
    assert against_params({}, DETECTION_PANELS, runs, "t") == ""
    assert histograms([(np.array([np.nan, np.inf]), "x")], "t") == ""
    assert histograms([], "t") == ""
    assert fates_figure(runs, []) == ""
    silent = runs.assign(messages_delivered=0)
    assert fates_figure(silent, ["network.loss"]) == ""


def test_histograms_and_fates() -> None:
    wide = _image(histograms([(np.arange(10.0), "a"), (np.array([1.0, np.nan]), "b")], "t"))
    single = _image(histograms([(np.arange(10.0), "a")], "t"))
    assert wide.size[0] > single.size[0]  # one panel per non-empty series
    runs = pd.DataFrame(
        {"network.loss": [0.0, 0.2], "messages_delivered": [8, 5], "messages_dropped_loss": [0, 3]}
    )
    _image(fates_figure(runs, ["network.loss"]))
