"""desim: a discrete-event simulator for fault-tolerant Voronoi coverage control.

Public API: :func:`simulate` runs a :class:`Scenario` and returns a :class:`RunResult`
holding the run's tables (docs/reading.md 5) in memory.
"""

from desim.engine import RunResult, simulate
from desim.scenario import Scenario

__all__ = ["RunResult", "Scenario", "simulate"]
