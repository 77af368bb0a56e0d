"""scenarios: typed scenario specs (TOML in, validated), built-ins, datasets and the CLI.

Public API: :func:`load` a built-in name or TOML path into a :class:`desim.scenario.Scenario`.
"""

from scenarios.loader import ScenarioError, builtin_names, load
from scenarios.runner import run_sweep

__all__ = ["ScenarioError", "builtin_names", "load", "run_sweep"]
