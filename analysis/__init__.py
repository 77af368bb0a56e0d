"""analysis: read desim datasets, compute metrics, write reports and figures.

Works on a dataset directory without running anything (docs/reading.md 2): it imports
desim (geometry, table schemas) but never ``scenarios``.

Public API
----------
:func:`load` / :class:`Dataset` / :func:`param_columns`
    open a dataset directory (lazily, with column selection and filters).
:func:`detection_metrics`, :func:`cost_metrics`, :func:`run_costs`,
:func:`protocol_metrics`, :func:`violation_metrics`, :func:`network_metrics`
    tidy DataFrames grouped by parameter columns.
:func:`best_configuration`, :func:`run_best_costs`, :func:`dataset_best_costs`
    the best configuration reachable with the failed vehicles fixed (regret baseline).
:func:`write_report`
    one self-contained HTML report of a dataset.
:func:`animate_run`, :func:`plot_run`
    single-run GIF and PNG figures.
"""

from analysis.best_costs import dataset_best_costs, run_best_costs
from analysis.load import Dataset, load, param_columns
from analysis.metrics import (
    cost_metrics,
    detection_metrics,
    network_metrics,
    protocol_metrics,
    run_costs,
    violation_metrics,
)
from analysis.optimum import BestConfiguration, best_configuration

__all__ = [
    "BestConfiguration",
    "Dataset",
    "animate_run",
    "best_configuration",
    "cost_metrics",
    "dataset_best_costs",
    "detection_metrics",
    "load",
    "network_metrics",
    "param_columns",
    "plot_run",
    "protocol_metrics",
    "run_best_costs",
    "run_costs",
    "violation_metrics",
    "write_report",
]


def __getattr__(name: str):
    # The figure modules import matplotlib (slow to import): load them on first use, so
    # that `import analysis` stays cheap for a notebook that only computes metrics.
    if name == "write_report":
        from analysis.report import write_report

        return write_report
    if name == "animate_run":
        from analysis.animate import animate_run

        return animate_run
    if name == "plot_run":
        from analysis.plots import plot_run

        return plot_run
    raise AttributeError(f"module 'analysis' has no attribute {name!r}")
