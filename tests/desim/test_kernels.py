"""The compiled kernels (desim.kernels) equal the Python kernels they replaced.

The references are ``tests/desim/kernels_reference.py``: the float and numpy kernels as
they were.  Each compiled kernel is held to them at 1e-12 (relative) on thousands of
random cells and on degenerate ones: slivers, cells tiny against σ (the fan rule), cells
far in a tail (mass 1e-90), a mean on a cell's edge or vertex, cells whose mass
underflows.  Closed forms check the kernel itself where one exists.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import ConvexHull
from scipy.special import ndtr
from scipy.stats import norm

from desim.density import GaussianMixture
from desim.geometry import voronoi_cells
from desim.kernels import gauss
from tests.desim import kernels_reference as ref

MIXTURES = {
    "fig5": GaussianMixture([1.0, 1.0], [[0.25, 0.75], [0.78, 0.22]],
                            [[[0.012, 0.0], [0.0, 0.012]]] * 2),
    "skewed": GaussianMixture([2.0, 0.5], [[0.4, 0.6], [1.4, -0.3]],
                              [[[0.09, 0.03], [0.03, 0.02]], [[0.004, -0.001], [-0.001, 0.002]]]),
    "wide": GaussianMixture.isotropic([[0.5, 0.5]], [3.0]),
    "narrow": GaussianMixture.isotropic([[0.3, 0.6]], [0.01]),
}  # fmt: skip
SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def _flat(cells: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    counts = np.array([len(c) for c in cells], dtype=np.int64)
    return np.concatenate(cells), np.cumsum(counts) - counts


def _convex(rng: np.random.Generator, k: int, centre: np.ndarray, scale: float) -> np.ndarray:
    raw = rng.random((k, 2)) - 0.5
    return centre + scale * raw[ConvexHull(raw).vertices]


def _sliver(rng: np.random.Generator, centre: np.ndarray, length: float, width: float):
    th = rng.uniform(0, np.pi)
    u, v = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
    return np.array([centre - length * u, centre + length * u, centre + width * v])


def random_cells(rng: np.random.Generator, gm: GaussianMixture) -> list[np.ndarray]:
    """Voronoi cells of random fleets, random convex polygons from 1e-5 to 3 units wide
    anywhere up to 25 σ from a mean, slivers, and polygons with a mean on an edge or a
    vertex."""
    cells = []
    for n in (1, 2, 3, 4, 5, 8, 12, 20, 40, 80):
        for _ in range(3):
            cells += [c for c in voronoi_cells(rng.uniform(0, 1, (n, 2))) if len(c) >= 3]
    sig = float(np.sqrt(np.max(np.linalg.eigvalsh(gm.covariances))))
    for _ in range(600):
        mu = gm.means[rng.integers(len(gm.means))]
        centre = mu + sig * rng.uniform(-25, 25, 2)
        scale = 10.0 ** rng.uniform(-5, 0.5)
        cells.append(_convex(rng, int(rng.integers(3, 10)), centre, scale))
    for _ in range(100):
        mu = gm.means[rng.integers(len(gm.means))]
        centre = mu + sig * rng.uniform(-5, 5, 2)
        cells.append(_sliver(rng, centre, 10.0 ** rng.uniform(-3, 0), 10.0 ** rng.uniform(-9, -4)))
    for _ in range(10):  # beyond ~38 σ from every mean: the mass underflows
        far = gm.means.max(axis=0) + 60.0 * sig * (1.0 + rng.random(2))
        cells.append(_convex(rng, 5, far, 0.3 * sig))
    for mu in gm.means:
        cells.append(SQUARE * 0.2 + mu)  # the mean on a vertex
        cells.append(SQUARE * 0.2 + mu - [0.1, 0.0])  # the mean on an edge
        cells.append(SQUARE * 0.2 + mu - [0.1, 0.1])  # the mean inside
    return cells


def _close(got: np.ndarray, want: np.ndarray, floor: np.ndarray, rel: float = 1e-12) -> None:
    """|got - want| <= rel (|want| + floor), per row."""
    err = np.abs(got - want).reshape(len(got), -1).max(axis=1)
    bound = rel * (np.abs(want).reshape(len(want), -1).max(axis=1) + floor)
    worst = int(np.argmax(err / np.maximum(bound, 1e-320)))
    assert np.all(err <= bound), (worst, got[worst], want[worst])


@pytest.mark.parametrize("name", sorted(MIXTURES))
def test_mixture_moments_equal_the_numpy_kernel(name: str) -> None:
    gm = MIXTURES[name]
    rng = np.random.default_rng(sorted(MIXTURES).index(name))
    cells = random_cells(rng, gm)
    verts, starts = _flat(cells)
    about = np.array([c.mean(axis=0) for c in cells]) + rng.normal(0, 0.01, (len(cells), 2))
    mass, first, second = gm.cell_moments(verts, starts, about)
    m_ref, f_ref, s_ref = ref.gaussian_cell_moments(gm, verts, starts, about)
    assert len(cells) > 1000
    assert np.all(mass >= 0) and np.all(second >= 0)
    # First and second moments about a point near the cell cancel down from mass x size;
    # thin cells' edge formulas cancel O(1) terms down to their mass (either kernel).
    s0, s1, s2 = ref.gaussian_cancellation_scales(gm, verts, starts, about)
    size = np.array([np.ptp(c, axis=0).max() for c in cells])
    _close(mass, m_ref, s0)
    _close(first, f_ref, m_ref * size + s1)
    _close(second, s_ref, m_ref * size * size + s2)
    assert (m_ref < 1e-80).sum() > 10 and (m_ref == 0).sum() > 0  # tails, underflow seen


@pytest.mark.parametrize("name", sorted(MIXTURES))
def test_mass_first_equals_the_float_kernel(name: str) -> None:
    gm = MIXTURES[name]
    rng = np.random.default_rng(10 + sorted(MIXTURES).index(name))
    old = ref.GaussCellsRef(gm)
    checked = 0
    for cell in random_cells(rng, gm):
        got = np.array(gm.mass_first(np.ascontiguousarray(cell)))
        want = old.mass_first([(x, y, 0) for x, y in cell.tolist()])
        if want is None:  # tiny against σ: the float kernel left it to the numpy one
            m, f, _ = ref.gaussian_cell_moments(gm, cell, np.zeros(1, np.int64), np.zeros((1, 2)))
            want = (m[0], *f[0])
        want = np.array(want)
        z = np.zeros((1, 2))
        s0, s1, _ = ref.gaussian_cancellation_scales(gm, cell, np.zeros(1, np.int64), z)
        _close(got[None, :1], want[None, :1], s0)
        _close(got[None, 1:], want[None, 1:], s1 + want[0] * np.abs(cell).max())
        checked += 1
    assert checked > 1000


def test_dphi_equals_the_cdf_difference_and_keeps_the_far_tail() -> None:
    rng = np.random.default_rng(0)
    t1 = rng.uniform(-3, 3, 50)
    t2 = t1 + rng.uniform(0, 2, 50)
    got = np.array([gauss._dphi(a, b) for a, b in zip(t1, t2, strict=True)])
    assert np.allclose(got, ndtr(t2) - ndtr(t1), rtol=1e-12, atol=1e-15)
    # Far right tail: the naive difference is 0.0 (both CDFs round to 1), dphi is not.
    assert ndtr(10.0) - ndtr(9.0) == 0.0
    assert gauss._dphi(9.0, 10.0) == pytest.approx(norm.sf(9.0) - norm.sf(10.0), rel=1e-12)


def test_tail_cells_keep_relative_precision() -> None:
    """A cell 20 σ from the only mean: mass ~1e-90, still to 1e-12 relative."""
    gm = GaussianMixture.isotropic([[0.0, 0.0]], [0.05])
    cell = np.array([(1.0, 1.0), (1.2, 1.0), (1.2, 1.3), (1.0, 1.3)])
    mass, fx, fy = gm.mass_first(cell)
    # Closed form: a product of two 1-D tail integrals.
    mx = norm.sf(1.0 / 0.05) - norm.sf(1.2 / 0.05)
    my = norm.sf(1.0 / 0.05) - norm.sf(1.3 / 0.05)
    assert 0 < mass < 1e-80
    assert mass == pytest.approx(mx * my, rel=1e-12)
    ref_m, ref_f, _ = ref.gaussian_cell_moments(gm, cell, np.zeros(1, np.int64), np.zeros((1, 2)))
    assert (fx / mass, fy / mass) == pytest.approx(tuple(ref_f[0] / ref_m[0]), rel=1e-12)


def test_a_cell_tiny_against_sigma_takes_the_fan_rule() -> None:
    gm = GaussianMixture.isotropic([[0.5, 0.5]], [1.0])
    tiny = np.array([(0.5, 0.5), (0.5001, 0.5), (0.5001, 0.5001)])
    assert ref.GaussCellsRef(gm).mass_first([(x, y, 0) for x, y in tiny.tolist()]) is None
    mass, fx, fy = gm.mass_first(tiny)
    # φ is nearly constant on the cell: mass ≈ area φ(centroid).
    c = tiny.mean(axis=0)
    assert mass == pytest.approx(0.5e-8 * float(gm(c[None])[0]), rel=1e-8)
    assert (fx / mass, fy / mass) == pytest.approx(tuple(c), rel=1e-8)


def test_a_huge_square_holds_the_whole_standard_normal() -> None:
    gm = GaussianMixture([1.0], [[0.0, 0.0]], [np.eye(2)])
    big = SQUARE * 80.0 - 40.0  # ±40 σ
    mass, first, second = gm.cell_moments(big, np.zeros(1, np.int64), np.zeros((1, 2)))
    assert mass[0] == pytest.approx(1.0, rel=1e-12)
    assert np.allclose(first[0], 0.0, atol=1e-12)
    assert second[0] == pytest.approx(2.0, rel=1e-12)  # E||q||² = tr I


@pytest.mark.parametrize(("lo", "want"), [(0.0, 0.5), (1.0, norm.sf(1.0)), (6.0, norm.sf(6.0))])
def test_a_half_plane_square_holds_the_normal_tail(lo: float, want: float) -> None:
    gm = GaussianMixture([1.0], [[0.0, 0.0]], [np.eye(2)])
    poly = np.array([[lo, -40.0], [40.0, -40.0], [40.0, 40.0], [lo, 40.0]])
    assert gm.mass_first(poly)[0] == pytest.approx(want, rel=1e-11)


def test_empty_and_degenerate_inputs() -> None:
    gm = MIXTURES["fig5"]
    assert gm.mass_first(np.zeros((0, 2))) == (0.0, 0.0, 0.0)
    assert gm.mass_first(np.array([[0.1, 0.1], [0.2, 0.2]])) == (0.0, 0.0, 0.0)
    line = np.array([[0.1, 0.1], [0.2, 0.2], [0.3, 0.3]])  # zero area
    assert abs(gm.mass_first(line)[0]) < 1e-15
    m, f, s = gm.cell_moments(np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros((0, 2)))
    assert m.shape == (0,) and f.shape == (0, 2) and s.shape == (0,)


# ------------------------------------------------------------------ read-only installs

_PROBE = """
import sys
import numpy as np
from desim.density import GaussianMixture
from desim.kernels import gauss
gm = GaussianMixture([1.0], [[0.5, 0.5]], [[[0.01, 0.0], [0.0, 0.01]]])
m, fx, fy = gm.mass_first(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]))
stats = gauss.mass_first.stats
print(repr(m), type(gauss.mass_first._cache).__name__, sum(stats.cache_hits.values()))
print(gauss.__file__)
"""


def _install(tmp_path, blocked: bool) -> tuple[Path, dict[str, str]]:
    """A copy of the packages as a site directory, its files read-only; with ``blocked``
    no cache location is writable even for root (a plain file where ``__pycache__`` and
    the user cache directory would go)."""
    root = Path(__file__).resolve().parents[2]
    site = tmp_path / "site"
    for pkg in ("desim", "protocol"):
        shutil.copytree(root / pkg, site / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    if blocked:
        (site / "desim" / "kernels" / "__pycache__").write_text("")
    for path in site.rglob("*"):
        path.chmod(path.stat().st_mode & ~0o222)
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(PYTHONPATH=str(site), PYTHONDONTWRITEBYTECODE="1",
               XDG_CACHE_HOME=str(blocker / "cache"), HOME=str(blocker / "home"))  # fmt: skip
    return site, env


def _probe(env: dict[str, str], cwd: Path) -> list[str]:
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                         text=True, check=True, timeout=600, cwd=cwd)  # fmt: skip
    assert out.stdout.split()[-1].startswith(str(cwd))  # the copy was imported
    return out.stdout.split()


@pytest.mark.slow
def test_a_read_only_install_without_any_cache_dir_still_computes(tmp_path) -> None:
    _, env = _install(tmp_path, blocked=True)
    mass, cache, _, _ = _probe(env, tmp_path)
    assert float(mass) == pytest.approx((1.0 - 2.0 * norm.sf(5.0)) ** 2, rel=1e-12)  # ±5 σ
    assert cache == "NullCache"  # compiled in memory: nothing written anywhere


@pytest.mark.slow
def test_a_read_only_install_caches_in_numba_cache_dir(tmp_path) -> None:
    _, env = _install(tmp_path, blocked=True)
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba")
    first = _probe(env, tmp_path)
    assert first[1] == "FunctionCache" and first[2] == "0"  # compiled, then written
    assert any((tmp_path / "numba").rglob("*.nbi"))
    again = _probe(env, tmp_path)
    assert again[0] == first[0] and int(again[2]) >= 1  # loaded from the cache


# ------------------------------------------------------------------ polygon kernels

PENTAGON = np.array([[0.0, 0.0], [1.0, 0.0], [1.3, 0.6], [0.5, 1.1], [-0.2, 0.6]])


def _fleets(rng: np.random.Generator, region: np.ndarray):
    """Random fleets in the region, and degenerate ones: vehicles on an edge and on a
    vertex of Q, on a grid (cocircular quadruples), nearly collinear, nearly coincident."""
    k = len(region)
    for _ in range(1500):
        n = int(rng.integers(1, 21))
        yield rng.dirichlet(np.ones(k), size=n) @ region
    for _ in range(300):
        n = int(rng.integers(2, 12))
        P = rng.dirichlet(np.ones(k), size=n) @ region
        e = int(rng.integers(k))
        t = rng.random()
        P[0] = (1 - t) * region[e] + t * region[(e + 1) % k]  # on an edge of Q
        P[1] = region[int(rng.integers(k))]  # on a vertex
        yield P
    g = np.linspace(0.1, 0.9, 4)
    yield np.stack(np.meshgrid(g, g), -1).reshape(-1, 2) * [1.0, 0.5] + [0.1, 0.1]
    for _ in range(100):
        x = np.sort(rng.random(6)) * 0.8 + 0.1
        yield np.column_stack([x, 0.4 + 1e-9 * rng.standard_normal(6)])  # nearly collinear
        P = rng.dirichlet(np.ones(k), size=4) @ region
        P[1] = P[0] + 1e-7 * rng.standard_normal(2)  # nearly coincident, above tol
        yield P


@pytest.mark.parametrize("region", [SQUARE * [3.0, 1.0], PENTAGON], ids=["rect", "pentagon"])
def test_cells_and_moments_equal_the_python_kernels_exactly(region: np.ndarray) -> None:
    from desim import polygon as pg
    from desim.kernels import poly
    from desim.region import as_region

    reg = as_region(region)
    rng = np.random.default_rng(5)
    checked = 0
    for P in _fleets(rng, reg.verts):
        n = len(P)
        known = rng.random(n) < 0.8
        i = int(rng.integers(n))
        known[i] = True
        px, py = P[i].tolist()
        cand = sorted(((qx - px) ** 2 + (qy - py) ** 2, j)
                      for j, (qx, qy) in enumerate(P.tolist()) if known[j] and j != i)  # fmt: skip
        want = pg.clip_cell_py(px, py, cand, P.tolist(), reg.poly, reg.tol)
        verts, labels, clash = poly.own_cell(P, known, i, reg.verts, reg.labels, reg.tol, 0.0)
        assert clash == -1
        assert verts.tolist() == [[x, y] for x, y, _ in want]  # bit for bit
        assert labels.tolist() == [lab for _, _, lab in want]
        if len(want) >= 3:
            assert poly.uniform_moments(verts, px, py) == ref.moments_py(want, px, py)
        act = np.flatnonzero(known)
        v, _, starts, counts = poly.cells_flat(P, act, reg.verts, reg.labels, reg.tol)
        a = int(np.flatnonzero(act == i)[0])
        assert v[starts[a] : starts[a] + counts[a]].tolist() == verts.tolist()
        checked += 1
    assert checked > 2000


def test_own_cell_names_the_first_coincident_peer() -> None:
    from desim.kernels import poly
    from desim.region import as_region

    reg = as_region(SQUARE)
    P = np.array([[0.5, 0.5], [0.2, 0.2], [0.5, 0.5], [0.5, 0.5]])
    known = np.array([True, True, False, True])
    _, _, clash = poly.own_cell(P, known, 0, reg.verts, reg.labels, reg.tol, reg.tol**2)
    assert clash == 3  # 2 is not known
    verts, _, _ = poly.own_cell(P[:2], known[:2], 0, reg.verts, reg.labels, reg.tol, reg.tol**2)
    assert poly.uniform_moments(verts, 0.5, 0.5)[0] == pytest.approx(1.0 - 0.5 * 0.7**2)
