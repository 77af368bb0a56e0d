"""Draw the README's detector ROC from the built-in `roc` sweep (analysis/roc.py).

desim sweep roc --out sweeps/roc
python examples/roc_figure.py sweeps/roc docs/detector-roc.png

Writes the figure, the full table next to it (CSV) and prints, per noise level and
detector, the configurations on the latency / false-alarm front.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

import analysis
from analysis.roc import configs, plot_roc, roc_table
from desim.detector import DetectorConfig


def front(tab: pd.DataFrame) -> pd.DataFrame:
    """Per (noise, kind): the configurations no other beats on false alarms, latency
    and missed fraction at once."""
    keep = []
    cols = ["false_alarms_per_vehicle_hour", "latency_mean", "missed_fraction"]
    for _, g in tab.groupby(["sensing.noise_sigma", "kind"]):
        v = g[cols].fillna(float("inf")).to_numpy()
        for i in range(len(g)):
            dominated = ((v <= v[i]).all(axis=1) & (v < v[i]).any(axis=1)).any()
            if not dominated:
                keep.append(g.index[i])
    return tab.loc[keep]


def main(src: str, png: str) -> None:
    ds = analysis.load(src)
    period = float(ds.runs["detector.period"].iloc[0])
    tab = roc_table(ds.runs, ds.events, ds.detector, configs(DetectorConfig(period=period)))
    tab.to_csv(Path(png).with_suffix(".csv"), index=False)
    plot_roc(tab, Path(png))
    pd.set_option("display.width", 250)
    pd.set_option("display.max_rows", 500)
    print(front(tab).to_string(index=False))


if __name__ == "__main__":
    main(*sys.argv[1:3])
