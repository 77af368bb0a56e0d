"""desim: a discrete-event simulator for fault-tolerant Voronoi coverage control.

Public API: :func:`simulate` runs a :class:`Scenario` and returns a :class:`RunResult`
holding the run's tables (docs/reading.md 5) in memory.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from desim.engine import RunResult, simulate
    from desim.scenario import Scenario

__all__ = ["RunResult", "Scenario", "simulate"]

# Importing the engine pulls in scipy.stats, pandas, shapely and SimPy (about a second):
# the names are loaded on first use, so that `python -m desim --help`, `desim --version`
# and any `import desim.<module>` of a light module do not pay for them.
_LAZY = {"RunResult": "desim.engine", "simulate": "desim.engine", "Scenario": "desim.scenario"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'desim' has no attribute {name!r}")
