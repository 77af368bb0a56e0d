"""The per-cell Gaussian kernel equals the vectorised one (desim.gauss_cell)."""

from __future__ import annotations

import numpy as np
import pytest

from desim.density import GaussianMixture
from desim.gauss_cell import GaussCells
from desim.geometry import voronoi_cells

MIXTURES = {
    "fig5": GaussianMixture([1.0, 1.0], [[0.25, 0.75], [0.78, 0.22]],
                            [[[0.012, 0.0], [0.0, 0.012]]] * 2),
    "skewed": GaussianMixture([2.0, 0.5], [[0.4, 0.6], [1.4, -0.3]],
                              [[[0.09, 0.03], [0.03, 0.02]], [[0.004, -0.001], [-0.001, 0.002]]]),
    "wide": GaussianMixture.isotropic([[0.5, 0.5]], [3.0]),
}  # fmt: skip


def _cells(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    return [c for c in voronoi_cells(rng.uniform(0, 1, (n, 2))) if len(c) >= 3]


@pytest.mark.parametrize("name", sorted(MIXTURES))
def test_mass_and_first_moment_match_cell_moments(name: str) -> None:
    gm = MIXTURES[name]
    kernel = GaussCells(gm)
    rng = np.random.default_rng(3)
    checked = 0
    for n in (1, 2, 3, 5, 12, 40):
        for cell in _cells(rng, n):
            got = kernel.mass_first([(x, y, 0) for x, y in cell.tolist()])
            if got is None:  # tiny against σ: the fan rule's domain
                continue
            mass, first, _ = gm.moments(cell)
            assert got[0] == pytest.approx(mass, rel=1e-12, abs=1e-300)
            assert got[1:] == pytest.approx(tuple(first), rel=1e-11, abs=1e-14 * abs(mass))
            checked += 1
    assert checked > 20


def test_tail_cells_keep_relative_precision() -> None:
    """A cell 20 σ from the only mean: mass ~1e-90, still to 1e-12 relative."""
    gm = GaussianMixture.isotropic([[0.0, 0.0]], [0.05])
    cell = [(1.0, 1.0, 0), (1.2, 1.0, 0), (1.2, 1.3, 0), (1.0, 1.3, 0)]
    mass, fx, fy = GaussCells(gm).mass_first(cell)
    ref_m, ref_f, _ = gm.moments(np.array([c[:2] for c in cell]))
    assert 0 < mass < 1e-80
    assert mass == pytest.approx(ref_m, rel=1e-12)
    assert (fx / mass, fy / mass) == pytest.approx(tuple(ref_f / ref_m), rel=1e-12)


def test_cells_tiny_against_sigma_are_left_to_the_fan_rule() -> None:
    gm = GaussianMixture.isotropic([[0.5, 0.5]], [1.0])
    tiny = [(0.5, 0.5, 0), (0.5001, 0.5, 0), (0.5001, 0.5001, 0)]
    assert GaussCells(gm).mass_first(tiny) is None
