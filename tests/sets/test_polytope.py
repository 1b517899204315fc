"""Y_t: vertices and interior samples admissible (checked with the hand-derived steady
state), and the cutting-plane construction on a synthetic non-convex region."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import four_tank_steady_state

from rnmpct_cli.sets.polytope import Polytope, chebyshev_center, inner_polytope, shrink


def _admissible_by_hand(reference, ys: np.ndarray) -> np.ndarray:
    """Independent of the library's steady-state code: the closed form of conftest, the
    stored tightened bounds of stage N_p shrunk by epsilon, and the ellipsoids' supports."""
    d = reference
    x, u = four_tank_steady_state(ys)
    N = d.N
    eps = d.setpoints.epsilon
    tb = d.tubes
    W = np.linalg.inv(d.gain.P)
    sig_x = np.sqrt(np.diag(W))
    sig_u = np.sqrt(np.einsum("ij,jk,ik->i", d.gain.K, W, d.gain.K))
    s = np.sqrt(d.level.rho)
    s_om = np.sqrt(d.level.rho_omega)
    ok = np.ones(len(ys), dtype=bool)
    ok &= ((x >= tb.x_lo[N] + eps) & (x <= tb.x_hi[N] - eps)).all(1)
    ok &= ((u >= tb.u_lo[N] + eps) & (u <= tb.u_hi[N] - eps)).all(1)
    # Ass. 7.3 (X_f in Z(N)) and 7.2 (Omega in Z(N-1)) at every setpoint
    ok &= ((x - s * sig_x >= tb.x_lo[N]) & (x + s * sig_x <= tb.x_hi[N])).all(1)
    ok &= ((u - s * sig_u >= tb.u_lo[N]) & (u + s * sig_u <= tb.u_hi[N])).all(1)
    ok &= ((x - s_om * sig_x >= tb.x_lo[N - 1]) & (x + s_om * sig_x <= tb.x_hi[N - 1])).all(1)
    ok &= ((u - s_om * sig_u >= tb.u_lo[N - 1]) & (u + s_om * sig_u <= tb.u_hi[N - 1])).all(1)
    return ok


def test_vertices_and_interior_samples_are_admissible(reference) -> None:
    poly = reference.setpoints.polytope
    assert _admissible_by_hand(reference, poly.vertices).all()
    rng = np.random.default_rng(5)
    lo, hi = poly.vertices.min(0), poly.vertices.max(0)
    cand = lo + rng.random((20_000, 2)) * (hi - lo)
    inside = cand[poly.contains(cand)]
    assert len(inside) > 1000
    assert _admissible_by_hand(reference, inside).all()


def test_points_outside_the_admissible_region_are_not_in_Yt(reference) -> None:
    poly = reference.setpoints.polytope
    sp = reference.setpoints
    bad = sp.grid[~sp.admissible]
    assert len(bad) > 0
    assert not poly.contains(bad).any()


def test_polytope_is_consistent(reference) -> None:
    poly = reference.setpoints.polytope
    # every vertex satisfies all inequalities, with equality on at least p = 2 of them
    slack = poly.b - poly.vertices @ poly.A.T
    assert slack.min() >= -1e-9
    assert np.all((np.abs(slack) < 1e-7).sum(axis=1) >= 2)
    assert poly.volume > 0
    assert reference.setpoints.area == pytest.approx(poly.volume)


def test_inner_polytope_of_a_nonconvex_region() -> None:
    # an L-shaped region with a circular bite: admissible iff in L and outside the disc
    g = np.linspace(0, 1, 81)
    G = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)

    def admissible(P: np.ndarray) -> np.ndarray:
        in_l = (P[:, 0] <= 0.45) | (P[:, 1] <= 0.45)
        return in_l & (np.linalg.norm(P - [0.2, 0.2], axis=1) >= 0.1)

    poly = inner_polytope(G, admissible(G), np.zeros(2), np.ones(2))
    fine = np.random.default_rng(0).random((200_000, 2))
    inside = fine[poly.contains(fine)]
    # every fine sample inside is admissible up to the grid resolution (1/80)
    bad = inside[~admissible(inside)]
    if len(bad):
        dist = np.min(np.linalg.norm(bad[:, None, :] - G[~admissible(G)][None], axis=2), axis=1)
        assert dist.max() <= np.sqrt(2) / 80
    # and it is not tiny: at least a fifth of the unit box
    assert poly.volume >= 0.2


def test_shrink_scales_about_the_centre() -> None:
    A = np.vstack([np.eye(2), -np.eye(2)])
    b = np.array([1.0, 1.0, 1.0, 1.0])
    V = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], dtype=float)
    small = shrink(Polytope(A, b, V), 0.5)
    assert small.volume == pytest.approx(1.0)
    c, r = chebyshev_center(small.A, small.b)
    np.testing.assert_allclose(c, 0, atol=1e-9)
    assert r == pytest.approx(0.5)


def test_interior_samples_of_a_broken_polytope_end(reference) -> None:
    """NaN normals or an empty polytope: a DesignError after bounded work, not a hang."""
    from rnmpct_cli.errors import DesignError, DesignFailure

    poly = reference.setpoints.polytope
    nan_a = Polytope(np.where(np.arange(poly.A.size).reshape(poly.A.shape) == 0, np.nan, poly.A),
                     poly.b, poly.vertices)  # fmt: skip
    empty = Polytope(poly.A, poly.b - 10.0, poly.vertices)  # no point of the box is inside
    for bad in (nan_a, empty):
        with pytest.raises(DesignError, match="setpoints/A") as info:
            bad.interior_samples(100)
        assert info.value.reason is DesignFailure.SETPOINT_POLYTOPE
    # the good one is unchanged: same points as the unbounded loop gave (seeded)
    pts = poly.interior_samples(50, seed=3)
    assert poly.contains(pts, tol=1e-9).all() and len(pts) >= 50


def test_distinct_vertices_drop_near_duplicates_within_the_box_tolerance() -> None:
    V = np.array([[0, 0], [2, 0], [2 + 1e-7, 1e-7], [2, 1], [0, 1], [0, 1 + 3e-6]])
    P = Polytope(np.zeros((0, 2)), np.zeros(0), V)
    # box side 2: tolerance 2e-6 at rtol 1e-6; 1e-7 apart is one vertex, 3e-6 apart is two
    np.testing.assert_array_equal(P.distinct_vertices(), V[[0, 1, 3, 4, 5]])
    np.testing.assert_array_equal(P.distinct_vertices(rtol=2e-6), V[[0, 1, 3, 4]])
    np.testing.assert_array_equal(P.distinct_vertices(rtol=0.0), V)


def test_distinct_vertices_of_the_reference(reference) -> None:
    V = reference.setpoints.polytope.vertices
    D = reference.setpoints.polytope.distinct_vertices()
    side = (V.max(axis=0) - V.min(axis=0)).max()
    # independently: the pairs of stored vertices closer than 1e-6 x side in every coordinate
    close = [
        (i, j)
        for i in range(len(V))
        for j in range(i + 1, len(V))
        if np.abs(V[i] - V[j]).max() <= 1e-6 * side
    ]
    assert len(D) == len(V) - len(close) and len(close) == 1  # one duplicated vertex
    assert {tuple(r) for r in D} == {tuple(r) for r in V} - {tuple(V[close[0][1]])}
