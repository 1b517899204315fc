"""Krawczyk enclosures of the implicit steady-state map, against independent roots: the
cubic's roots by numpy, the four-tank's closed form."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from rnmpct_cli.certify.admissibility import certify_admissibility
from rnmpct_cli.certify.implicit import ImplicitSteadyState, terminal_matrices
from rnmpct_cli.certify.linear import certify_linear
from rnmpct_cli.certify.steady_state import (
    certified_steady_state_lipschitz,
    certify_steady_state_jacobian,
    implicit_lipschitz_table,
)
from rnmpct_cli.design.types import terminal_inflation
from rnmpct_cli.model.plant import build_plant, steady_state
from rnmpct_cli.model.spec import load_spec
from rnmpct_cli.verify.certified import NEEDS_CLOSED_FORM, certified_checks
from rnmpct_cli.verify.checks import sampled_checks
from rnmpct_cli.verify.evidence import Evidence

BRANCHES = Path(__file__).parents[1] / "data" / "three_branches.yaml"


@pytest.fixture(scope="module")
def cubic():
    """x³ − 3x = z = u = y at steady state (no closed form)."""
    plant = build_plant(load_spec(BRANCHES))
    assert plant.closed_form is None
    return plant, ImplicitSteadyState(plant)


def _roots(y: float) -> np.ndarray:
    r = np.roots([1.0, 0.0, -3.0, -y])
    return np.sort(r[np.abs(r.imag) < 1e-12].real)


def test_every_branch_is_enclosed_alone(cubic) -> None:
    """Three centres, one per branch: three disjoint enclosures, each holding its root
    of every y of the box (and no other)."""
    _, imp = cubic
    ylo, yhi = np.array([[0.40]]), np.array([[0.50]])
    centres = np.array([[x, 0.45, 0.45] for x in _roots(0.45)])
    enc = imp.enclose(np.repeat(ylo, 3, 0), np.repeat(yhi, 3, 0), centres)
    assert enc.ok.all()
    assert (enc.contraction < 1).all()
    for y in np.linspace(0.40, 0.50, 11):
        roots = _roots(y)
        for b in range(3):
            inside = (roots >= enc.zlo[b, 0]) & (roots <= enc.zhi[b, 0])
            assert inside.tolist() == [i == b for i in range(3)], (y, b)
            # z = u = y exactly at steady state
            assert enc.zlo[b, 1] <= y <= enc.zhi[b, 1] and enc.zlo[b, 2] <= y <= enc.zhi[b, 2]
    # the default centre is the admissible branch (x in [1, 2.5]): the largest root
    default = imp.enclose(ylo, yhi)
    assert default.ok[0] and default.zlo[0, 0] > 1.0
    assert default.zlo[0, 0] <= _roots(0.45)[-1] <= default.zhi[0, 0]


def test_a_box_across_the_fold_is_refused(cubic) -> None:
    """At y = 2 the two smaller roots merge (x = −1, 3x² − 3 = 0): no box across it
    passes the test, a box short of it does, on the same branch."""
    _, imp = cubic
    x_mid = _roots(1.95)[0]  # the branch x < −1
    across = imp.enclose(np.array([[1.90]]), np.array([[2.10]]), np.array([[x_mid, 1.95, 1.95]]))
    assert not across.ok[0] and np.isinf(across.contraction[0])
    x_mid = _roots(1.55)[0]
    short = imp.enclose(np.array([[1.50]]), np.array([[1.60]]), np.array([[x_mid, 1.55, 1.55]]))
    assert short.ok[0]
    for y in (1.50, 1.55, 1.60):
        assert short.zlo[0, 0] <= _roots(y)[0] <= short.zhi[0, 0]


@pytest.fixture(scope="module")
def implicit_four_tank(reference, plant):
    return dataclasses.replace(plant, closed_form=None)


def test_enclosures_hold_the_closed_form_and_shrink_with_the_box(
    reference, plant, implicit_four_tank
) -> None:
    imp = ImplicitSteadyState(implicit_four_tank)
    rng = np.random.default_rng(1)
    V = reference.setpoints.polytope.vertices
    c = rng.uniform(V.min(0), V.max(0), (20, 2))
    widths = []
    for r in (1e-3, 1e-4):
        enc = imp.enclose(c - r, c + r)
        assert enc.ok.all()
        ys = c + rng.uniform(-r, r, c.shape)
        ss = steady_state(plant, ys)  # the closed form
        z = np.hstack([ss.x, ss.u])
        assert ((z >= enc.zlo) & (z <= enc.zhi)).all()
        widths.append((enc.zhi - enc.zlo).max())
    # first order in the box width: ten times smaller boxes, about ten times narrower
    assert 5.0 < widths[0] / widths[1] < 20.0


def test_enclosures_from_several_threads_are_those_of_one(reference, implicit_four_tank) -> None:
    """The searches call one shared instance from their threads: its cache and the Newton
    solves behind it (CasADi's symbolic steps segfaulted in two threads) give each thread
    the enclosures a serial call gives."""
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(7)
    V = reference.setpoints.polytope.vertices
    sets = [rng.uniform(V.min(0), V.max(0), (6, 2)) for _ in range(8)]
    serial = ImplicitSteadyState(implicit_four_tank)
    want = [serial.enclose(c - 1e-3, c + 1e-3) for c in sets]
    shared = ImplicitSteadyState(implicit_four_tank)
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda c: shared.enclose(c - 1e-3, c + 1e-3), sets))
    for g, w in zip(got, want, strict=True):
        assert np.array_equal(g.zlo, w.zlo) and np.array_equal(g.zhi, w.zhi)
        assert np.array_equal(g.ok, w.ok)
    # and again from the cache, in the threads
    with ThreadPoolExecutor(4) as pool:
        again = list(pool.map(lambda c: shared.enclose(c - 1e-3, c + 1e-3), sets))
    for g, w in zip(again, want, strict=True):
        assert np.array_equal(g.zlo, w.zlo) and np.array_equal(g.zhi, w.zhi)


def test_certificates_without_a_closed_form_match_those_with_one(
    reference, plant, implicit_four_tank
) -> None:
    """The certificates over one shared set of Krawczyk enclosures (no closed form): Ass. 3,
    9, 7.2, 7.3, the linearised LMIs and L_g, with the closed form's margins."""
    steady = ImplicitSteadyState(implicit_four_tank)
    adm = certify_admissibility(reference, implicit_four_tank, n_samples=2000, steady=steady)
    closed = certify_admissibility(reference, plant, n_samples=2000)
    assert adm is not None and "Krawczyk" in adm.method
    rho, c = reference.level.rho, terminal_inflation(reference)
    # the room margins are differences s − √ρ(Ω): compared on the scale of s
    for got, ref, scale in (
        (adm.margin_lower, closed.margin_lower, closed.margin_lower),
        (adm.room_margins(rho, c)[0], closed.room_margins(rho, c)[0], closed.s_omega_lower),
        (adm.room_margins(rho, c)[1], closed.room_margins(rho, c)[1], closed.s_xf_lower),
    ):
        assert got >= 0 and abs(got - ref) <= 2e-3 * scale, (got, ref)
    assert adm.margin_lower <= closed.margin_sampled  # a lower bound
    jac = certify_steady_state_jacobian(reference, implicit_four_tank, steady=steady)
    assert jac.certified and "Krawczyk" in jac.method and 0 < jac.margin <= 1
    # the linearised LMIs over the enclosures: the closed form's lambda_bar and mu to 2e-3
    g = reference.gain
    fns = terminal_matrices(implicit_four_tank, g.K, g.P, reference.spec.Q, steady)
    lin_i = certify_linear(reference, implicit_four_tank, functions=fns)
    lin = certify_linear(reference, plant)
    assert lin_i.lambda_bar == pytest.approx(lin.lambda_bar, abs=2e-3)
    assert lin_i.mu == pytest.approx(lin.mu, abs=2e-3)
    assert lin_i.lambda_bar >= lin.lambda_sampled and lin_i.mu <= lin.mu_sampled
    # L_g from the Krawczyk derivatives over Y_t, against the closed form's over the
    # bounding box of Y_t (which reaches lower levels: the larger) and the sampled maximum
    L_i = certified_steady_state_lipschitz(reference, implicit_four_tank, steady=steady)
    L_c = certified_steady_state_lipschitz(reference, plant)
    table = implicit_lipschitz_table(reference, implicit_four_tank, steady=steady)
    assert np.linalg.norm(table.sampled, 2) <= L_i <= L_c * (1 + 1e-9)
    assert L_i <= 1.05 * np.linalg.norm(table.sampled, 2)


@pytest.mark.slow
def test_four_tank_without_its_closed_form_certifies_every_terminal_check(
    reference, plant, implicit_four_tank
) -> None:
    """verify without a closed form certifies every check that needs steady states, Ass.
    7.5 and the decrease among them (the directional branch and bound over the chain-rule
    forms of the Krawczyk enclosures), at the design's ρ."""
    checks = certified_checks(
        reference, implicit_four_tank, sampled_checks(reference, implicit_four_tank)
    )
    by = {c.name: c for c in checks}
    for name in NEEDS_CLOSED_FORM:
        assert by[name].evidence is Evidence.CERTIFIED and by[name].passed, by[name]
    for name in ("ass7.5_invariance", "ass7.lyapunov_decrease"):
        # as tight as with the closed form (margins 6.8e-7 and 8.7e-8 there)
        assert 0 <= by[name].margin < 1e-4
        assert "directional" in by[name].method


def test_derivatives_enclose_the_cubics_and_the_closed_forms(
    cubic, reference, plant, implicit_four_tank
) -> None:
    """dz/dy and |d²z/dy²| over y-boxes against independent values: on the cubic
    (x³ − 3x = y) dx/dy = 1/(3x² − 3), d²x/dy² = −6x/(3x² − 3)³ and dz/dy = du/dy = 1;
    on the four-tank the derivatives of its closed form (CasADi on the spec's formula)."""
    _, imp = cubic
    ylo, yhi = np.array([[0.40]]), np.array([[0.50]])
    lo, hi = imp.derivative(ylo, yhi)
    d2 = imp.second_derivative(ylo, yhi)
    for y in np.linspace(0.40, 0.50, 11):
        x = _roots(y)[-1]
        d = 1.0 / (3 * x * x - 3)
        assert lo[0, 0, 0] <= d <= hi[0, 0, 0]
        assert abs(-6 * x * d**3) <= d2[0, 0, 0, 0]
    assert (lo[0, 1:, 0] <= 1.0).all() and (hi[0, 1:, 0] >= 1.0).all()
    assert hi[0, 0, 0] - lo[0, 0, 0] < 0.05 * abs(d)  # tight: a first-order width
    assert (d2[0, 1:] < 1e-6).all()  # z and u are affine in y
    # the four-tank: boxes of Y_t against the closed form's Jacobian and Hessian
    y = ca.SX.sym("y", 2)
    xs, us = plant.closed_form(y)
    z = ca.vertcat(xs, us)
    jac = ca.jacobian(z, y)
    hes = ca.vertcat(*[ca.vec(ca.hessian(z[i], y)[0]) for i in range(6)])
    fj, fh = ca.Function("j", [y], [jac]), ca.Function("h", [y], [hes])
    four = ImplicitSteadyState(implicit_four_tank)
    rng = np.random.default_rng(2)
    V = reference.setpoints.polytope.vertices
    c = rng.uniform(V.min(0), V.max(0), (10, 2))
    r = 1e-3 * (V.max(0) - V.min(0))
    lo, hi = four.derivative(c - r, c + r)
    d2 = four.second_derivative(c - r, c + r)
    assert np.isfinite(lo).all() and np.isfinite(d2).all()
    for b in range(len(c)):
        for t in rng.uniform(-1, 1, (5, 2)):
            J = np.asarray(fj(c[b] + t * r))
            H = np.abs(np.asarray(fh(c[b] + t * r)).reshape(6, 2, 2))
            assert ((lo[b] <= J) & (J <= hi[b])).all()
            assert (H <= d2[b] * (1 + 1e-12)).all()
        J = np.asarray(fj(c[b]))
        assert (hi[b] - lo[b] <= 0.02 * np.abs(J).max()).all()


def test_each_y_box_is_solved_once(implicit_four_tank, reference) -> None:
    """The searches that share an enclosure solve Newton and the Krawczyk test once per
    box: a second request of the same boxes (in another order, with new ones) computes
    only the new ones, and gives the same enclosures."""
    imp = ImplicitSteadyState(implicit_four_tank)
    solved: list[int] = []
    inner = imp._enclose

    def counting(ylo, yhi, centre):
        solved.append(len(ylo))
        return inner(ylo, yhi, centre)

    imp._enclose = counting
    V = reference.setpoints.polytope.vertices
    c = np.random.default_rng(3).uniform(V.min(0), V.max(0), (6, 2))
    first = imp.enclose(c - 1e-3, c + 1e-3)
    again = imp.enclose(
        np.vstack([c[::-1], c[:2] + 0.01]) - 1e-3, np.vstack([c[::-1], c[:2] + 0.01]) + 1e-3
    )
    assert solved == [6, 2]
    np.testing.assert_array_equal(again.zlo[:6], first.zlo[::-1])
    np.testing.assert_array_equal(again.zhi[:6], first.zhi[::-1])
