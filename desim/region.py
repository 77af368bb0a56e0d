"""The region Q and the generators P, validated at the boundary (seed Section II).

Q is a convex polygon ``(k, 2)`` (default :data:`UNIT_SQUARE`), normalised counter-clockwise
with repeated and collinear vertices dropped; :func:`as_region` returns it as a
:class:`Region` with what the cell kernels of :mod:`desim.geometry` and
:mod:`desim.movecost` need precomputed (normals, offsets, tolerances), cached by value.
:func:`prepare` checks ``P (n, 2)`` and an active index set I against it. Bad input raises
a one-line ``ValueError`` naming the argument.
"""

from __future__ import annotations

import math

import numpy as np

from desim import polygon as pg
from desim.sizes import SCALAR_CHECKS

__all__ = [
    "UNIT_SQUARE",
    "Region",
    "as_region",
    "check_index",
    "prepare",
    "separate_coincident",
    "validate_points",
    "validate_region",
]

UNIT_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
UNIT_SQUARE.setflags(write=False)


# ---------------------------------------------------------------------------- region


class Region:
    """A validated convex region with everything the kernels need precomputed."""

    __slots__ = (
        "area",
        "centre",
        "diam",
        "edges",
        "labels",
        "len_tol",
        "lim",
        "normals",
        "offsets",
        "poly",
        "tol",
        "verts",
    )

    def __init__(self, verts: np.ndarray) -> None:
        self.verts = verts
        self.verts.setflags(write=False)
        e = np.roll(verts, -1, axis=0) - verts
        nrm = np.column_stack([e[:, 1], -e[:, 0]])
        nrm /= np.hypot(nrm[:, 0], nrm[:, 1])[:, None]
        self.normals = nrm
        self.offsets = np.einsum("ij,ij->i", nrm, verts)
        self.centre = verts.mean(axis=0)
        self.diam = float(np.max(np.linalg.norm(verts[:, None] - verts[None], axis=2)))
        # Rounding in n·q - c grows with |q|, hence the absolute coordinate term.
        self.tol = 1e-12 * (self.diam + float(np.max(np.abs(verts))))
        self.len_tol = 1e-9 * self.diam
        self.area = pg.polygon_area(verts)
        self.poly = [(x, y, -(e + 1)) for e, (x, y) in enumerate(verts.tolist())]
        self.labels = -np.arange(1, len(verts) + 1, dtype=np.int64)  # edge e is -(e + 1)
        self.labels.setflags(write=False)
        self.edges = list(
            zip(nrm[:, 0].tolist(), nrm[:, 1].tolist(), self.offsets.tolist(), strict=True)
        )
        self.lim = 1e3 * self.tol  # points this far outside Q (1e-9 diam) are still accepted


_REGIONS: dict[bytes, Region] = {}


def as_region(region: object) -> Region:
    """The validated :class:`Region` of ``region (k, 2)`` (cached by value)."""
    if region is UNIT_SQUARE:
        return _UNIT
    arr = np.asarray(region, dtype=float)
    key = arr.tobytes() + bytes(str(arr.shape), "ascii")
    reg = _REGIONS.get(key)
    if reg is None:
        reg = Region(_check_region(arr))
        if len(_REGIONS) > 64:
            _REGIONS.clear()
        _REGIONS[key] = reg
    return reg


def _check_region(arr: np.ndarray) -> np.ndarray:
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"region must have shape (k, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"region has non-finite vertices: {arr.tolist()}")
    v = arr.copy()
    if len(v) > 1 and np.array_equal(v[0], v[-1]):
        v = v[:-1]
    keep = np.any(v != np.roll(v, -1, axis=0), axis=1)
    v = v[keep]
    if len(v) < 3:
        raise ValueError(f"region needs at least 3 distinct vertices, got {arr.tolist()}")
    scale = float(np.max(np.abs(v - v.mean(0))))
    x, y = v[:, 0], v[:, 1]
    area = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
    if abs(area) <= 1e-12 * scale * scale:
        raise ValueError(f"region is degenerate (zero area): {arr.tolist()}")
    if area < 0:
        v = v[::-1].copy()
    for _ in range(len(v)):
        ein = v - np.roll(v, 1, axis=0)
        eout = np.roll(v, -1, axis=0) - v
        cross = ein[:, 0] * eout[:, 1] - ein[:, 1] * eout[:, 0]
        bad = np.flatnonzero(cross < -1e-12 * scale * scale)
        if len(bad):
            raise ValueError(f"region is not convex: reflex vertex {v[bad[0]].tolist()}")
        flat = np.abs(cross) <= 1e-12 * scale * scale
        if not flat.any():
            break
        v = v[~flat] if (~flat).sum() >= 3 else v  # drop collinear vertices
        if len(v) < 3:
            raise ValueError(f"region is degenerate: {arr.tolist()}")
    ein = v - np.roll(v, 1, axis=0)
    eout = np.roll(v, -1, axis=0) - v
    turn = np.arctan2(
        ein[:, 0] * eout[:, 1] - ein[:, 1] * eout[:, 0], np.einsum("ij,ij->i", ein, eout)
    )
    if abs(float(turn.sum()) - 2 * math.pi) > 1e-6:
        raise ValueError(
            f"region is self-intersecting (winds {turn.sum() / (2 * math.pi):.0f} times)"
        )
    return v


_UNIT = Region(UNIT_SQUARE.copy())


def validate_region(region: object) -> np.ndarray:
    """Check that ``region (k, 2)`` is a convex non-degenerate polygon; return it CCW.

    A repeated closing vertex, repeated consecutive vertices and collinear vertices are
    dropped; clockwise input is reversed. Raises ``ValueError`` otherwise.
    """
    return as_region(region).verts.copy()


# ---------------------------------------------------------------------------- points


def _points_array(points: object) -> np.ndarray:
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        if pts.size == 0:
            return np.zeros((0, 2))
        raise ValueError(f"points must have shape (n, 2), got {pts.shape}")
    return pts


def _check_points(pts: np.ndarray, reg: Region, act: np.ndarray | None) -> None:
    """Finite, inside Q (within ``reg.lim``), no coincident pair among ``act``."""
    n = len(pts)
    if n == 0:
        return
    if n <= SCALAR_CHECKS:  # plain Python beats numpy's per-call overhead here
        lst = pts.tolist()
        lim, edges = reg.lim, reg.edges
        for k, (x, y) in enumerate(lst):
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError(f"points[{k}] is not finite: {[x, y]}")
            for nx, ny, off in edges:
                if nx * x + ny * y - off > lim:
                    raise ValueError(f"points[{k}] = {[x, y]} is outside the region")
        idx = range(n) if act is None else act.tolist()
        tol2 = reg.tol * reg.tol
        seen = [(lst[k][0], lst[k][1], k) for k in idx]
        for a, (xa, ya, ka) in enumerate(seen):
            for xb, yb, kb in seen[a + 1 :]:
                if (xa - xb) ** 2 + (ya - yb) ** 2 <= tol2:
                    raise ValueError(f"points[{ka}] and points[{kb}] coincide: {[xa, ya]}")
        return
    if not math.isfinite(float(pts.sum())):
        bad = np.flatnonzero(~np.isfinite(pts).all(axis=1))
        if len(bad):
            raise ValueError(f"points[{bad[0]}] is not finite: {pts[bad[0]].tolist()}")
    x, y = pts[:, 0], pts[:, 1]
    for nx, ny, off in reg.edges:  # k cheap 1-D passes beat an (n, 2) @ (2, k) matmul
        s = nx * x + ny * y
        if s.max() > off + reg.lim:
            k = int(np.argmax(s > off + reg.lim))
            raise ValueError(f"points[{k}] = {pts[k].tolist()} is outside the region")
    sub = pts if act is None else pts[act]
    pair = _coincident(sub, reg.tol)
    if pair is not None:
        a, b = pair if act is None else (int(act[pair[0]]), int(act[pair[1]]))
        raise ValueError(f"points[{a}] and points[{b}] coincide: {pts[a].tolist()}")


def _coincident(P: np.ndarray, tol: float) -> tuple[int, int] | None:
    """A pair of rows closer than ``tol``, found from the x-sorted gaps (fast when none)."""
    if not np.any(np.diff(np.sort(P[:, 0])) <= tol):
        return None
    order = np.argsort(P[:, 0], kind="stable")
    close = np.diff(P[order, 0]) <= tol
    cand = np.unique(np.concatenate([order[:-1][close], order[1:][close]]))
    from scipy.spatial import cKDTree  # lazily: scipy.spatial costs ~0.3 s of CPU per process

    for a, b in sorted(cKDTree(P[cand]).query_pairs(tol)):
        return int(cand[a]), int(cand[b])
    return None


def _active(active: object, n: int) -> np.ndarray:
    if active is None:
        return np.arange(n)
    if not isinstance(active, np.ndarray):
        active = list(active)  # type: ignore[call-overload]
    arr = np.asarray(active)
    if arr.dtype == bool:
        if arr.shape != (n,):
            raise ValueError(f"active as a mask must have shape ({n},), got {arr.shape}")
        return np.flatnonzero(arr)
    arr = arr.ravel()
    if arr.size == 0:
        return np.zeros(0, dtype=np.int64)
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"active must hold integer indices, got {arr.tolist()}")
    bad = np.flatnonzero((arr < 0) | (arr >= n))
    if len(bad):
        raise ValueError(f"active index {int(arr[bad[0]])} out of range for {n} points")
    srt = np.sort(arr)
    dup = np.flatnonzero(srt[1:] == srt[:-1])
    if len(dup):
        raise ValueError(f"active has duplicate index {int(srt[dup[0]])}")
    return srt.astype(np.int64)


def check_index(i: object, n: int, name: str = "i") -> int:
    """``i`` as an int index in ``[0, n)``; a one-line ``ValueError`` naming it otherwise."""
    if isinstance(i, bool) or not isinstance(i, int | np.integer) or not 0 <= i < n:
        raise ValueError(f"{name} must be an index in [0, {n}), got {i!r}")
    return int(i)


def prepare(
    points: object, region: object, active: object
) -> tuple[np.ndarray, Region, np.ndarray]:
    """Validated ``(P (n, 2), Q, I (m,) sorted int64)``; coincidence is checked within I."""
    reg = as_region(region)
    pts = _points_array(points)
    act = _active(active, len(pts))
    _check_points(pts, reg, None if active is None else act)
    return pts, reg, act


def validate_points(points: object, region: object = UNIT_SQUARE) -> np.ndarray:
    """Check ``points (n, 2)``: finite, inside the region (boundary ok, tolerance
    ``1e-9 diam``), no two closer than ``1e-12 diam``. Returns a float copy."""
    pts, _, _ = prepare(points, region, None)
    return pts.copy()


def separate_coincident(points: object, region: object, active: object = None) -> np.ndarray:
    """``points (n, 2)`` with coincident generators among ``active`` moved apart.

    Coincident generators have no Voronoi partition (eq. 1), so the checked cell
    functions refuse them.  A running fleet can still produce them: two vehicles that
    never heard each other (beacon knowledge) head for one centroid and meet, and two
    noisy measurements beyond one corner are clamped onto the same vertex.  The engine
    then splits the cell between them, as two real vehicles on one spot would: each
    generator within ``tol`` of an earlier one (in index order, so the result is
    deterministic) is put at the first free multiple of ``2e-9 diam`` from it on the ray
    towards the centre of Q (along +x near the centre itself), which keeps it inside the
    convex region, changes the cost by O(1e-18 diam^2) and gives the pair two half-cells
    they then leave.

    Returns ``points`` itself when nothing coincides (the common case costs one check),
    else a moved copy.  Points are not otherwise validated here.
    """
    reg = as_region(region)
    pts = _points_array(points)
    act = _active(active, len(pts))
    if len(act) < 2 or _coincident(pts[act], reg.tol) is None:
        return pts
    out = pts.copy()
    step = 2.0 * reg.len_tol
    n = len(act)
    for _ in range(n * n):  # each pass places one duplicate
        pair = _coincident(out[act], reg.tol)
        if pair is None:
            return out
        a, b = int(act[min(pair)]), int(act[max(pair)])
        # Along a fixed ray from the earlier point: towards the centre (inside a convex
        # Q), or along +x when the centre is too near for the ray to have a direction.
        d = reg.centre - out[a]
        norm = float(np.hypot(d[0], d[1]))
        u = d / norm if norm > (n + 1) * step else np.array([1.0, 0.0])
        for k in range(1, n + 1):
            out[b] = out[a] + k * step * u
            others = np.delete(out[act], int(np.searchsorted(act, b)), axis=0)
            if not np.any(np.hypot(*(others - out[b]).T) <= reg.tol):
                break
    raise AssertionError(f"separate_coincident: no separation after {n * n} steps")
