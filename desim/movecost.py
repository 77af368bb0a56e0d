"""The two lines of eq. (5): what a helper's move to a target costs and saves.

Seed Section IV, docs/reading.md 3.3.  Line 1 (``J_ij``, computed by the requester j) and
line 2 (``J_ji``, computed by the helper i) are integrals of ψ over the helper's cell
before and after the move and its overlap with the other generators' cells, built from the
cells of :mod:`desim.geometry`; under the ``exact`` scope ``line1 - line2`` equals the change
of the coverage cost J of eq. (2), under ``local`` each line uses only the neighbour sets
the agents actually know.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from desim import polygon as pg
from desim.density import Density, as_density
from desim.geometry import FlatCells, Poly, batch_moments, clip_cell, flat_cells, neighbour_sets
from desim.region import Region, check_index, prepare

__all__ = ["MoveCostTerms", "move_cost_line1", "move_cost_line2", "move_cost_terms"]


# ------------------------------------------------------------------------- eq. (5)


@dataclass(frozen=True)
class MoveCostTerms:
    """The two lines of eq. (5) for helper ``helper`` moving to a target.

    ``line1`` = J_ij (computed by the requester ``j``), ``line2`` = J_ji (computed by the
    helper). ``j`` is the agent whose cell ``V_j(P, I \\ {helper})`` contains the target
    (-1 if the helper is alone).
    """

    line1: float
    line2: float
    j: int
    helper: int

    @property
    def delta(self) -> float:
        """``line1 - line2``; equals ``J(P', I) - J(P, I)`` under the exact scope."""
        return self.line1 - self.line2

    @property
    def move(self) -> bool:
        """The seed's criterion: move iff ``line1 < line2``."""
        return self.line1 < self.line2


def _target(target: object, reg: Region) -> tuple[float, float]:
    t = np.asarray(target, dtype=float)
    if t.shape != (2,) or not np.all(np.isfinite(t)):
        raise ValueError(f"target must be a finite point of shape (2,), got {target!r}")
    if np.max(reg.normals @ t - reg.offsets) > reg.tol * 1e3:
        raise ValueError(f"target {t.tolist()} is outside the region")
    return float(t[0]), float(t[1])


def _eq5_lines(
    pts: np.ndarray, reg: Region, dens: Density, i: int, tgt: tuple[float, float], K: np.ndarray
) -> tuple[float, float]:
    """(line1, line2) of eq. (5) with generator set K (which contains i); see docs/reading.md 3.3.

    With V = V_i(P, K), V' = V_i(P', K), W = V ∩ V' and ψ_{K\\i} integrated cell by cell
    over V_k(P, K \\ {i}):  line1 = ∫_{V'} ψ(q,p') - ∫_{V'} ψ_{K\\i} + ∫_W ψ_{K\\i}  and
    line2 = ∫_V ψ(q,p_i) - ∫_V ψ_{K\\i} + ∫_W ψ_{K\\i}  (∫_{A\\B} = ∫_A - ∫_{A∩B}).
    """
    P = pts.tolist()
    others = [k for k in K.tolist() if k != i]
    # A target on another generator k: i would share k's cell, covering nothing k does
    # not, so V' is empty (line1 = 0) and line1 - line2 = J(P \ i) - J(P) >= 0, which
    # is exactly ΔJ.  (Seen in runs: a re-request naming a p* a helper already holds.)
    occupied = any((P[k][0] - tgt[0]) ** 2 + (P[k][1] - tgt[1]) ** 2 <= reg.tol**2 for k in others)
    px, py = P[i]

    def cell_of(x: float, y: float) -> Poly:
        cand = sorted(((P[k][0] - x) ** 2 + (P[k][1] - y) ** 2, k) for k in others)
        return clip_cell(x, y, cand, P, reg)

    V, V2 = cell_of(px, py), ([] if occupied else cell_of(*tgt))
    W = pg.intersect_py(V2, [(x, y) for x, y, _ in V]) if V and V2 else []
    # Each term: (polygon, reference point, weight in line1, weight in line2).
    terms: list[tuple[Poly, tuple[float, float], float, float]] = [
        (V2, tgt, 1.0, 0.0),
        (V, (px, py), 0.0, 1.0),
    ]
    if others:
        flat = flat_cells(pts, reg, np.array(others, dtype=np.int64))
        pieces = [(q, s1, s2) for q, s1, s2 in ((V2, -1.0, 0.0), (V, 0.0, -1.0), (W, 1.0, 1.0))]
        boxes = [_bbox(q) for q, _, _ in pieces]
        ends = (flat.starts + flat.counts).tolist()
        for k, st, en in zip(others, flat.starts.tolist(), ends, strict=True):
            cv = flat.verts[st:en]
            cbox = (*cv.min(axis=0).tolist(), *cv.max(axis=0).tolist())
            for (piece, s1, s2), box in zip(pieces, boxes, strict=True):
                if box is None or not _overlap(box, cbox):
                    continue
                inter = pg.intersect_py(piece, cv.tolist())
                terms.append((inter, (P[k][0], P[k][1]), s1, s2))
    terms = [t for t in terms if len(t[0]) >= 3]
    if not terms:
        return 0.0, 0.0
    fl = FlatCells.from_polys(np.arange(len(terms)), [t[0] for t in terms])
    _, _, second = batch_moments(dens, fl, np.array([t[1] for t in terms]))
    w1 = np.array([t[2] for t in terms])
    w2 = np.array([t[3] for t in terms])
    return float(w1 @ second), float(w2 @ second)


def _bbox(poly: Poly) -> tuple[float, float, float, float] | None:
    if len(poly) < 3:
        return None
    xs = [x for x, _, _ in poly]
    ys = [y for _, y, _ in poly]
    return min(xs), min(ys), max(xs), max(ys)


def _overlap(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]


def _eq5_prepare(points, region, density, i, target, known):
    pts, reg, K = prepare(points, region, known)
    i = check_index(i, len(pts))
    if not np.any(K == i):
        raise ValueError(f"known must contain the helper i = {i}, got {K.tolist()}")
    return pts, reg, as_density(density), i, _target(target, reg), K


def move_cost_line1(
    points: object, region: object, density: object, i: int, target: object, known: object = None
) -> float:
    """Line 1 of eq. (5), J_ij: ``∫_{V'∩V} ψ(q,p')φ + ∫_{V'\\V} [ψ(q,p') - ψ_{K\\i}(P,q)]φ``.

    ``V = V_i(P, K)``, ``V' = V_i(P', K)`` with ``P'`` = P with ``p_i`` at ``target``;
    ``K = known`` (indices, default all points) must contain ``i``.
    """
    pts, reg, dens, i, tgt, K = _eq5_prepare(points, region, density, i, target, known)
    return _eq5_lines(pts, reg, dens, i, tgt, K)[0]


def move_cost_line2(
    points: object, region: object, density: object, i: int, target: object, known: object = None
) -> float:
    """Line 2 of eq. (5), J_ji: ``∫_{V∩V'} ψ(q,p_i)φ + ∫_{V\\V'} [ψ(q,p_i) - ψ_{K\\i}(P,q)]φ``.

    Same conventions as :func:`move_cost_line1`.
    """
    pts, reg, dens, i, tgt, K = _eq5_prepare(points, region, density, i, target, known)
    return _eq5_lines(pts, reg, dens, i, tgt, K)[1]


def move_cost_terms(
    points: object,
    region: object,
    density: object,
    i: int,
    target: object,
    scope: str = "exact",
    active: object = None,
) -> MoveCostTerms:
    """Both lines of eq. (5) for helper ``i`` moving to ``target`` (docs/reading.md 3.3).

    scope="exact": both lines use K = I, so ``delta == J(P', I) - J(P, I)``.
    scope="local": ``j`` = owner of the target in ``V(P, I \\ {i})``; line 1 (by j) uses
    ``{i, j} ∪ N_j(P, I)``, line 2 (by i) uses ``{i, j} ∪ N_i(P, I)``.
    """
    if scope not in ("exact", "local"):
        raise ValueError(f"scope must be 'exact' or 'local', got {scope!r}")
    pts, reg, dens, i, tgt, I = _eq5_prepare(points, region, density, i, target, active)
    others = I[I != i]
    if len(others):
        d2 = ((pts[others] - np.array(tgt)) ** 2).sum(axis=1)
        j = int(others[np.argmin(d2)])  # lowest index among equidistant owners
    else:
        j = -1
    if scope == "exact":
        l1, l2 = _eq5_lines(pts, reg, dens, i, tgt, I)
        return MoveCostTerms(l1, l2, j, i)
    if j < 0:
        raise ValueError(f"scope='local' needs another active agent besides i = {i}")
    nb = neighbour_sets(flat_cells(pts, reg, I), reg, len(pts))
    K1 = np.array(sorted({i, j, *nb[j]}), dtype=np.int64)
    K2 = np.array(sorted({i, j, *nb[i]}), dtype=np.int64)
    l1 = _eq5_lines(pts, reg, dens, i, tgt, K1)[0]
    l2 = _eq5_lines(pts, reg, dens, i, tgt, K2)[1]
    return MoveCostTerms(l1, l2, j, i)
