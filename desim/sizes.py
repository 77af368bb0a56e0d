"""Every size cut-off of the engine in one table: where one code path hands over to another.

Each is a crossover measured on this repository's benchmarks (``benchmarks/``) or a
memory bound; the modules that branch on a size import it from here, so a cut-off is
changed in one place.  :data:`CUTOFFS` lists them with the reason for each.

Nothing is imported here: the table is read at import time by the modules below.
"""

from __future__ import annotations

__all__ = [
    "BEACON_TABLE_MAX",
    "CUTOFFS",
    "DIRECT_CELLS",
    "INDEXED_DISCS",
    "INDEXED_FLEET",
    "MANY_OBSTACLES",
    "MEMO_DISCS",
    "SCALAR_CHECKS",
    "SCALAR_MOTION",
    "SMALL_FLEET",
]

#: Fleets up to this size plan on the small-fleet backend (desim.planning.FloatPlanner:
#: own cell and centroid compiled, no per-tick numpy arrays of the fleet).
SMALL_FLEET = 20
#: Up to this many active generators, every Voronoi cell is clipped directly (compiled,
#: nearest generators first) instead of read off one Delaunay triangulation
#: (desim.geometry: voronoi_cell, voronoi_cells, tessellate).
DIRECT_CELLS = 20
#: Above this many obstacles the flow drops those it cannot reach before integrating
#: (desim.kernels.flow._reachable, desim.flow).
MANY_OBSTACLES = 8
#: Up to this many moving vehicles, the motion step is scalar Python per vehicle
#: (desim.vehicles.step_single_integrator, advance_single_integrator).
SCALAR_MOTION = 12
#: Up to this many points, desim.region validates them in plain Python, not numpy.
SCALAR_CHECKS = 8
#: Above this many vehicles the (n, n) beacon tables are not kept (desim.knowledge).
BEACON_TABLE_MAX = 2000

#: Live vehicles above which the array planner takes the other vehicles from the fleet's
#: k-d tree (desim.spatial): per tick with the flow, 100 vehicles per unit area, 300
#: vehicles 108 us indexed / 86 whole, 600: 93 / 85, 1000: 82 / 103.
INDEXED_FLEET = 800
#: Expected discs in the first index query above which the whole fleet is passed: the
#: float loop over them then costs more than the numpy pass (1000 vehicles in the unit
#: square, ~130 discs per query: 1.55x slower per tick indexed).
INDEXED_DISCS = 64
#: Plans with at most this many obstacle discs are remembered with their inputs and
#: reused when the inputs repeat (desim.planning.ArrayPlanner); with more the key costs
#: more and hits less (100 vehicles in the unit square: 5 % more CPU a run).
MEMO_DISCS = 64

#: name -> (value, why): the table the constants above make.
CUTOFFS: dict[str, tuple[int, str]] = {
    "SMALL_FLEET": (SMALL_FLEET, "per-vehicle compiled tick beats whole-fleet arrays"),
    "DIRECT_CELLS": (DIRECT_CELLS, "clipping against the nearest beats one Delaunay"),
    "MANY_OBSTACLES": (MANY_OBSTACLES, "pruning unreachable obstacles pays above this"),
    "SCALAR_MOTION": (SCALAR_MOTION, "scalar Python beats numpy per-call overhead (~3x)"),
    "SCALAR_CHECKS": (SCALAR_CHECKS, "scalar Python beats numpy per-call overhead"),
    "BEACON_TABLE_MAX": (BEACON_TABLE_MAX, "(n, n) beacon tables grow as n²: memory"),
    "INDEXED_FLEET": (INDEXED_FLEET, "a k-d tree query beats passing the whole fleet"),
    "INDEXED_DISCS": (INDEXED_DISCS, "dense queries: the numpy pass beats the float loop"),
    "MEMO_DISCS": (MEMO_DISCS, "remembering larger plans costs more than it saves"),
}
