"""Draw the README's example figure from the `examples/noise-loss.toml` sweep.

desim sweep examples/noise-loss.toml --out sweeps/noise-loss
python examples/noise_loss_figure.py sweeps/noise-loss docs/example-noise-loss.png
"""

from __future__ import annotations

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

import analysis


def main(src: str, png: str) -> None:
    runs = analysis.load(src).runs
    cost = analysis.cost_metrics(runs, by=["protocol.variant", "network.loss"])
    det = analysis.detection_metrics(runs, by=["sensing.noise_sigma"])
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    for variant, g in cost.groupby("protocol.variant"):
        g = g.sort_values("network.loss")
        a.errorbar(
            g["network.loss"], 100 * g["cost_vs_no_help_mean"],
            yerr=[100 * (g["cost_vs_no_help_mean"] - g["cost_vs_no_help_lo"]),
                  100 * (g["cost_vs_no_help_hi"] - g["cost_vs_no_help_mean"])],
            marker="o", capsize=3, label=f"{variant} variant",
        )  # fmt: skip
    a.axhline(0, color="k", lw=0.8)
    a.set_xlabel("message loss probability p")
    a.set_ylabel("final cost vs no-help run (%)")
    a.set_title("help benefit (paper-fig5, 95% CI)")
    a.legend()
    b.errorbar(
        det["sensing.noise_sigma"], det["latency_median"],
        yerr=[det["latency_median"] - det["latency_median_lo"],
              det["latency_median_hi"] - det["latency_median"]],
        marker="s", capsize=3, color="tab:green",
    )  # fmt: skip
    b.set_xticks(sorted(det["sensing.noise_sigma"].unique()))
    b.set_xlabel("position noise σ (region units)")
    b.set_ylabel("detection latency, median (s)")
    b.set_title("fault detection (dead-band δ = 0.003)")
    fig.savefig(png, dpi=100)
    print(cost.round(3).to_string())
    print(det[["sensing.noise_sigma", "detected_fraction", "latency_median", "latency_p90",
               "false_alarms"]].to_string())  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
