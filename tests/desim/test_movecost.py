"""The cost criterion of eq. (5) (seed III, docs/reading.md 3.3): the seed's claims, checked.

(a) exact scope: line1 - line2 == J(P', I) - J(P, I).                        -> holds
(b) local scope never below exact (never accepts a worse position).          -> FALSE
    The seed's N_i argument for ψ_{I\\i} on V_i survives clipping to Q.      -> holds
(d) a non-centroidal requester makes line 1 larger.                          -> FALSE
((c), the optimality of the Voronoi partition, is in test_geometry.py.)
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from desim import geometry as G
from desim import movecost as M
from desim import region as R
from desim.density import GaussianMixture
from desim.polygon import convex_intersection, polygon_area

GAUSS = GaussianMixture.isotropic([[0.3, 0.6], [0.8, 0.2]], [0.2, 0.1], weights=[1.0, 0.5])

# Counterexample to (b), found by the hypothesis search below and kept deterministic.
B_P = np.array([[0.6, 0.2], [0.8, 0.6], [0.6, 0.4], [0.0, 1.0]])
B_I, B_TARGET = 1, np.array([0.3, 0.3])
# Counterexample to (d).
D_P = np.array([[0.0, 0.2], [0.0, 0.4], [0.1, 0.6]])
D_I, D_J = 1, 2


@st.composite
def moves(draw, n_min: int = 3, n_max: int = 12):
    """(P, i, target): random positions, a helper and a target (uniform or protocol-like)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n = draw(st.integers(n_min, n_max))
    P = rng.random((n, 2))
    i = int(rng.integers(n))
    if draw(st.booleans()):
        target = rng.random(2)
    else:  # the protocol's p*: centroid of the requester's cell without the helper
        others = [k for k in range(n) if k != i]
        target = G.cell_centroids(P, active=others)[int(rng.choice(others))]
    return P, i, target


def moved(P: np.ndarray, i: int, target: np.ndarray) -> np.ndarray:
    Q = P.copy()
    Q[i] = target
    return Q


@settings(max_examples=60, deadline=None)
@given(moves(), st.sampled_from(["uniform", "gauss"]))
def test_a_exact_scope_is_the_cost_difference(mv, kind):
    P, i, target = mv
    dens = None if kind == "uniform" else GAUSS
    t = M.move_cost_terms(P, R.UNIT_SQUARE, dens, i, target)
    dJ = G.coverage_cost(moved(P, i, target), density=dens) - G.coverage_cost(P, density=dens)
    assert t.delta == pytest.approx(dJ, abs=1e-13 if dens is None else 1e-11)
    assert t.move == (t.line1 < t.line2) and t.helper == i
    # the two public single-line functions agree with the pair (known = all)
    assert M.move_cost_line1(P, R.UNIT_SQUARE, dens, i, target) == t.line1
    assert M.move_cost_line2(P, R.UNIT_SQUARE, dens, i, target) == t.line2
    # j owns the target among I \ {i}
    others = np.array([k for k in range(len(P)) if k != i])
    assert t.j == others[np.argmin(((P[others] - target) ** 2).sum(1))]


def brute_lines(P, i, target, K, m=500):
    """Both lines of eq. (5) on an m x m grid, from the definition (docs/reading.md 3.3).

    The integrands jump by ψ_{K\\i} across the boundary of V (resp. V'), so the midpoint
    rule converges like O(1/m): ~2.5e-5 at m = 500, 1e-5 at m = 1000 (measured).
    """
    xs = (np.arange(m) + 0.5) / m
    q = np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2)
    K = list(K)
    ii = K.index(i)
    d = ((q[:, None] - P[K][None]) ** 2).sum(-1)
    d2 = ((q[:, None] - moved(P, i, target)[K][None]) ** 2).sum(-1)
    in_v, in_v2 = d.argmin(1) == ii, d2.argmin(1) == ii
    psi_j = np.delete(d, ii, axis=1).min(1)
    l1 = np.where(in_v2, d2[:, ii] - np.where(in_v, 0.0, psi_j), 0.0).mean()
    l2 = np.where(in_v, d[:, ii] - np.where(in_v2, 0.0, psi_j), 0.0).mean()
    return l1, l2


def test_lines_match_their_definition_on_a_grid():
    rng = np.random.default_rng(0)
    for n in (5,):
        P = rng.random((n, 2))
        i, target = 0, rng.random(2)
        nb = G.neighbours(P)
        for scope in ("exact", "local"):
            t = M.move_cost_terms(P, R.UNIT_SQUARE, None, i, target, scope=scope)
            K1 = range(n) if scope == "exact" else sorted({i, t.j, *nb[t.j]})
            K2 = range(n) if scope == "exact" else sorted({i, t.j, *nb[i]})
            assert t.line1 == pytest.approx(brute_lines(P, i, target, K1)[0], abs=5e-5)
            assert t.line2 == pytest.approx(brute_lines(P, i, target, K2)[1], abs=5e-5)


def test_local_scope_uses_the_neighbour_sets_of_the_brief():
    """line1 with K1 = {i, j} ∪ N_j, line2 with K2 = {i, j} ∪ N_i (as desim.radio calls it)."""
    rng = np.random.default_rng(1)
    for _ in range(10):
        P = rng.random((9, 2))
        i, target = 4, rng.random(2)
        t = M.move_cost_terms(P, R.UNIT_SQUARE, GAUSS, i, target, scope="local")
        nb = G.neighbours(P)
        K1 = sorted({i, t.j, *nb[t.j]})
        K2 = sorted({i, t.j, *nb[i]})
        assert t.line1 == M.move_cost_line1(P, R.UNIT_SQUARE, GAUSS, i, target, known=K1)
        assert t.line2 == M.move_cost_line2(P, R.UNIT_SQUARE, GAUSS, i, target, known=K2)


def test_degenerate_moves():
    P = np.array([[0.2, 0.2], [0.8, 0.3], [0.5, 0.9]])
    t = M.move_cost_terms(P, R.UNIT_SQUARE, None, 1, P[1])  # stay put
    assert t.delta == 0.0 and not t.move
    # a lone agent: J(P') - J(P) over the whole square, no requester
    t = M.move_cost_terms(P[:1], R.UNIT_SQUARE, None, 0, [0.5, 0.5])
    assert t.j == -1
    assert t.line1 == pytest.approx(1 / 6) and t.delta == pytest.approx(
        1 / 6 - G.coverage_cost(P[:1])
    )
    with pytest.raises(ValueError, match=r"local.*another active agent"):
        M.move_cost_terms(P[:1], R.UNIT_SQUARE, None, 0, [0.5, 0.5], scope="local")
    # inactive agents do not count
    t = M.move_cost_terms(P, R.UNIT_SQUARE, None, 0, [0.5, 0.5], active=[0, 2])
    dJ = G.coverage_cost([[0.5, 0.5], P[2]]) - G.coverage_cost(P[[0, 2]])
    assert t.j == 2 and t.delta == pytest.approx(dJ, abs=1e-14)
    # target on the region boundary or a corner
    for tgt in ([1.0, 0.5], [0.0, 1.0]):
        t = M.move_cost_terms(P, R.UNIT_SQUARE, None, 0, tgt)
        assert t.delta == pytest.approx(
            G.coverage_cost(moved(P, 0, np.array(tgt))) - G.coverage_cost(P)
        )


def test_target_on_another_vehicle_is_exact_and_never_accepted():
    """Moving i onto vehicle k: V' is empty, line1 = 0, and the difference is the exact
    ΔJ = J(P without i) - J(P) >= 0, so eq. (5) never accepts it (found by the stress
    sweeps: a re-request can name a p* that a helper already holds)."""
    P = np.array([[0.2, 0.2], [0.7, 0.3], [0.5, 0.8], [0.3, 0.6]])
    for scope in ("exact", "local"):
        t = M.move_cost_terms(P, R.UNIT_SQUARE, None, 1, P[2], scope=scope)
        assert t.line1 == 0.0
        assert t.line1 - t.line2 > 0
    exact = M.move_cost_terms(P, R.UNIT_SQUARE, None, 1, P[2], scope="exact")
    gap = G.coverage_cost(np.delete(P, 1, axis=0)) - G.coverage_cost(P)
    assert exact.line1 - exact.line2 == pytest.approx(gap, abs=1e-12)


def test_bad_arguments():
    P = np.array([[0.2, 0.2], [0.8, 0.3], [0.5, 0.9]])
    sq = R.UNIT_SQUARE
    with pytest.raises(ValueError, match="scope must be 'exact' or 'local', got 'near'"):
        M.move_cost_terms(P, sq, None, 0, [0.5, 0.5], scope="near")
    with pytest.raises(ValueError, match=r"i must be an index in \[0, 3\), got 3"):
        M.move_cost_terms(P, sq, None, 3, [0.5, 0.5])
    with pytest.raises(ValueError, match=r"target .* outside the region"):
        M.move_cost_line1(P, sq, None, 0, [1.5, 0.5])
    with pytest.raises(ValueError, match="target must be a finite point"):
        M.move_cost_line2(P, sq, None, 0, [np.nan, 0.5])
    with pytest.raises(ValueError, match="known must contain the helper i = 0"):
        M.move_cost_line1(P, sq, None, 0, [0.5, 0.5], known=[1, 2])
    with pytest.raises(ValueError, match="active index 7 out of range"):
        M.move_cost_line2(P, sq, None, 0, [0.5, 0.5], known=[0, 7])
    with pytest.raises(ValueError, match="density must be"):
        M.move_cost_terms(P, sq, "gauss", 0, [0.5, 0.5])


# ------------------------------------------------------------------------ claim (b)


def test_b_counterexample_local_accepts_a_worse_position():
    """Omitting a second neighbour k of j can make line 1 *smaller*, not larger.

    Agent 3 at the corner (0, 1) borders the helper's new cell at the target but is not a
    neighbour of the requester j = 0, so j computes V' among {0, 1, 2}: V' swallows part of
    V_3 where ψ_{K\\i} is the (large) distance to p_0 or p_2, and the -ψ_{K\\i} term of
    line 1 over V' \\ V drives it down. The seed's argument ("we are actually using
    ψ(·, p_k) rather than ψ(·, p'_i)", Section III) does not match eq. (5) as written.
    """
    P, i, target = B_P, B_I, B_TARGET
    dJ = G.coverage_cost(moved(P, i, target)) - G.coverage_cost(P)
    exact = M.move_cost_terms(P, R.UNIT_SQUARE, None, i, target)
    local = M.move_cost_terms(P, R.UNIT_SQUARE, None, i, target, scope="local")
    assert (
        local.j == 0 and 3 not in G.neighbours(P)[0] and 3 in G.neighbours(moved(P, i, target))[i]
    )
    assert dJ == pytest.approx(0.0020039682539682, rel=1e-9) and dJ > 0  # the move is worse
    assert exact.delta == pytest.approx(dJ, abs=1e-14) and not exact.move
    assert local.line1 == pytest.approx(-0.0419785493827161, rel=1e-9)
    assert local.line2 == pytest.approx(-0.0325, rel=1e-9)
    assert local.move  # ... and the local criterion accepts it
    assert local.delta < exact.delta
    # the independent grid agrees on the local line 1
    assert brute_lines(P, i, target, [0, 1, 2], m=700)[0] == pytest.approx(local.line1, abs=4e-5)


@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason=(
        "seed claim (b) is false: P=[[0.6,0.2],[0.8,0.6],[0.6,0.4],[0,1]], helper 1 -> "
        "(0.3,0.3): J rises by +0.002004 (exact delta +0.002004, rejected) but local "
        "delta = -0.041979 - (-0.0325) = -0.009479 (accepted); ~9% of random moves have "
        "local delta < exact delta"
    ),
)
@settings(max_examples=150, deadline=None, derandomize=True)
@given(moves())
@example((B_P, B_I, B_TARGET))
def test_b_local_delta_never_below_exact(mv):
    P, i, target = mv
    exact = M.move_cost_terms(P, R.UNIT_SQUARE, None, i, target)
    local = M.move_cost_terms(P, R.UNIT_SQUARE, None, i, target, scope="local")
    assert local.delta >= exact.delta - 1e-12


@settings(max_examples=60, deadline=None)
@given(moves(n_min=2))
def test_b_psi_on_own_cell_needs_only_clipped_neighbours(mv):
    """Seed III: ψ_{I\\i} on V_i(P, I) is computable from N_i(P, I). With cells clipped to a
    convex Q this still holds: V_i ∩ V_k(P, I \\ {i}) has zero area for every k ∉ N_i.
    (Proof: for q there, the segment from q to p_k stays in Q and k stays nearest among
    I \\ {i} along it, so it crosses the i-k frontier inside Q.)"""
    P, i, _ = mv
    nb = G.neighbours(P)[i]
    Vi = G.voronoi_cells(P)[i]
    others = [k for k in range(len(P)) if k != i]
    cells = G.voronoi_cells(P, active=others)
    for k in others:
        if k not in nb:
            assert polygon_area(convex_intersection(Vi, cells[k])) < 1e-12


# ------------------------------------------------------------------------ claim (d)


def line1_with_requester_at(P, i, j, pj):
    """Line 1 (exact scope) for target C_{V_j(P, I\\{i})}, requester j placed at pj."""
    others = [k for k in range(len(P)) if k != i]
    target = G.cell_centroids(P, active=others)[j]
    Q = P.copy()
    Q[j] = pj
    return M.move_cost_line1(Q, R.UNIT_SQUARE, None, i, target)


def test_d_counterexample_line1_smaller_off_centroid():
    """Seed III: "When a vehicle is not in centroidal configuration, eq. 5 has its first
    line greater than if the vehicle was in a centroidal configuration." Read precisely:
    with p' = C_{V_j(P, I\\{i})}, line1 with j at p_j >= line1 with j at C_{V_j(P, I)}.
    Line 1 contains -∫ ψ_{I\\i} over V' \\ V, which grows when j is farther from its cell."""
    P, i, j = D_P, D_I, D_J
    off = line1_with_requester_at(P, i, j, P[j])
    at_centroid = line1_with_requester_at(P, i, j, G.cell_centroids(P)[j])
    assert off == pytest.approx(-0.18285056962960813, rel=1e-9)
    assert at_centroid == pytest.approx(0.012063045357042742, rel=1e-9)
    assert off < at_centroid


@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason=(
        "seed claim (d) is false: P=[[0,0.2],[0,0.4],[0.1,0.6]], helper 1, requester 2, "
        "p'=C_{V_2(P,{0,2})}=(0.5292,0.6401): line1 = -0.18285 with j at p_j but +0.01206 "
        "with j at its centroid; smaller off-centroid in ~80% of random cases"
    ),
)
@settings(max_examples=60, deadline=None, derandomize=True)
@given(moves())
@example((D_P, D_I, None))
def test_d_line1_larger_when_requester_off_centroid(mv):
    P, i, _ = mv
    others = [k for k in range(len(P)) if k != i]
    j = D_J if P is D_P else others[0]
    assume(i in G.neighbours(P)[j])  # otherwise p' = C_{V_j(P, I)} and the claim is void
    c = G.cell_centroids(P)[j]
    assert line1_with_requester_at(P, i, j, P[j]) >= line1_with_requester_at(P, i, j, c) - 1e-12
