"""analysis.report_figures and report_factors: groups a reader can trust, embedded PNGs,
nothing drawn without data, the same bytes again."""

from __future__ import annotations

import base64
import io

import numpy as np
import pandas as pd
from PIL import Image

from analysis.report_factors import (
    MIN_BIN,
    factor_groups,
    influence,
    per_run_outcomes,
    summarize_params,
)
from analysis.report_figures import (
    factor_figure,
    fates_figure,
    histograms,
    interaction_figure,
    runs_scatter,
)

PREFIX = '<img alt="figure" src="data:image/png;base64,'


def _image(tag: str) -> Image.Image:
    """The PNG embedded in one ``<img>`` element."""
    assert tag.startswith(PREFIX) and tag.endswith('">')
    data = base64.b64decode(tag[len(PREFIX) : -2])
    assert data.startswith(b"\x89PNG")
    return Image.open(io.BytesIO(data))


def _runs(n: int = 200) -> pd.DataFrame:
    """n synthetic runs: a drawn loss, a grid noise, a variant; help pays less with loss."""
    rng = np.random.default_rng(3)
    loss = rng.uniform(0, 0.5, n)
    variant = np.where(np.arange(n) % 2 == 0, "paper", "hardened")
    final = 1.0 - 0.5 * (1 - loss) * np.where(variant == "paper", 0.5, 1.0)
    return pd.DataFrame({
        "run_id": np.arange(n), "status": "ok", "final_cost": final,
        "no_help_final_cost": np.ones(n), "faults_injected": 2,
        "detection_latencies": [[4.0, np.nan]] * n, "missed_detections": 0,
        "false_alarms": rng.integers(0, 2, n), "n_vehicles": 3, "timing.duration": 60.0,
        "episodes_started": 2, "episodes_succeeded": 1,
        "violations_orphan": (variant == "paper").astype(int),
        "network.loss": loss, "sensing.noise_sigma": np.repeat([0.0, 0.001], n // 2),
        "protocol.variant": variant,
    })  # fmt: skip


def test_groups_are_categories_grids_or_bins_of_at_least_min_bin_runs() -> None:
    runs = _runs()
    cat = factor_groups(runs["protocol.variant"])
    grid = factor_groups(runs["sensing.noise_sigma"])
    drawn = factor_groups(runs["network.loss"])
    assert cat is not None and cat.kind == "categorical" and cat.labels == ["hardened", "paper"]
    assert grid is not None and grid.kind == "grid" and list(grid.x) == [0.0, 0.001]
    assert drawn is not None and drawn.kind == "binned" and drawn.edges is not None
    assert np.bincount(drawn.codes).min() >= MIN_BIN
    assert drawn.edges[0] == runs["network.loss"].min()
    assert drawn.edges[-1] == runs["network.loss"].max()
    # A drawn factor of too few runs has no trend: never one-run bins.
    assert factor_groups(runs["network.loss"].head(2 * MIN_BIN - 1)) is None
    assert factor_groups(runs["status"]) is None  # one value


def test_influence_ranks_what_drives_the_outcome() -> None:
    runs = _runs()
    per = per_run_outcomes(runs)
    groups = [factor_groups(runs[p]) for p in ("network.loss", "sensing.noise_sigma")]
    eta = influence(per, [g for g in groups if g is not None], "cost_change")
    assert eta["network.loss"] > 0.2 > 0.01 > eta["sensing.noise_sigma"]
    assert per["violating"].sum() == 100 and per["detected"].iloc[0] == 1.0


def test_parameters_are_summarized_never_dumped() -> None:
    runs = _runs()
    runs["faults"] = [f'[{{"vehicle": {i % 3}, "start": {i}}}]' for i in range(len(runs))]
    s = summarize_params(runs, ["network.loss", "protocol.variant", "faults"]).set_index(
        "parameter"
    )
    assert s.loc["network.loss", "kind"] == "continuous"
    assert "quartiles" in s.loc["network.loss", "distribution"]
    assert s.loc["protocol.variant", "values or range"] == "hardened (100), paper (100)"
    assert s.loc["faults", "values or range"] == "200 distinct values"


def test_figures_embed_pngs_and_are_deterministic() -> None:
    runs = _runs()
    per = per_run_outcomes(runs)
    loss, variant = factor_groups(runs["network.loss"]), factor_groups(runs["protocol.variant"])
    assert loss is not None and variant is not None
    one = factor_figure(per, loss, "t")
    assert _image(one).size[0] <= 1200  # fits the report's body
    assert one == factor_figure(per, loss, "t")
    inter = interaction_figure(per, loss, variant, "cost_change", "cost (%)", "t")
    assert _image(inter).size[0] <= 1200
    empty = per.assign(cost_change=np.nan)
    assert interaction_figure(empty, loss, variant, "cost_change", "c", "t") == ""


def test_nothing_to_draw_is_empty() -> None:
    assert histograms([(np.array([np.nan, np.inf]), "x")], "t") == ""
    assert histograms([], "t") == ""
    assert fates_figure(pd.DataFrame({"delivered": [0, 0]}), "f") == ""


def test_histograms_and_fates() -> None:
    wide = _image(histograms([(np.arange(10.0), "a"), (np.array([1.0, np.nan]), "b")], "t"))
    single = _image(histograms([(np.arange(10.0), "a")], "t"))
    assert wide.size[0] > single.size[0]
    fates = pd.DataFrame({"delivered": [8, 5], "dropped_loss": [0, 3]}, index=["0", "0.2"])
    _image(fates_figure(fates, "network.loss"))


def test_a_small_sweeps_drawn_factors_are_shown_run_by_run() -> None:
    runs = _runs(40)  # too few for two bins of MIN_BIN
    per = per_run_outcomes(runs)
    assert factor_groups(runs["network.loss"]) is None
    img = runs_scatter(runs, per, ["network.loss"], "cost_change", "cost (%)")
    assert _image(img).size[0] <= 1200
    assert runs_scatter(runs, per.assign(cost_change=np.nan), ["network.loss"], "cost_change",
                        "c") == ""  # fmt: skip
