"""scenarios: typed scenario specs (TOML in, validated), built-ins, datasets and the CLI.

Public API: :func:`load` a built-in name or TOML path into a :class:`desim.scenario.Scenario`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from scenarios.loader import ScenarioError, builtin_names, load
    from scenarios.runner import run_sweep

__all__ = ["ScenarioError", "builtin_names", "load", "run_sweep"]

# The loader imports the engine's scenario model (pydantic, shapely, scipy): loaded on
# first use, so that `desim --help` (scenarios.cli, a module of this package) starts fast.
_LAZY = {
    "ScenarioError": "scenarios.loader",
    "builtin_names": "scenarios.loader",
    "load": "scenarios.loader",
    "run_sweep": "scenarios.runner",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'scenarios' has no attribute {name!r}")
