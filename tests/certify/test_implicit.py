"""Krawczyk enclosures of the implicit steady-state map, against independent roots: the
cubic's roots by numpy, the four-tank's closed form."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from rnmpct_cli.certify.admissibility import certify_admissibility
from rnmpct_cli.certify.implicit import ImplicitSteadyState
from rnmpct_cli.certify.linear import certify_linear
from rnmpct_cli.certify.steady_state import certify_steady_state_jacobian
from rnmpct_cli.design.types import terminal_inflation
from rnmpct_cli.model.plant import build_plant, steady_state
from rnmpct_cli.model.spec import load_spec
from rnmpct_cli.verify.certified import certified_checks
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


def test_certificates_without_a_closed_form_match_those_with_one(
    reference, plant, implicit_four_tank
) -> None:
    """verify without a closed form: Ass. 3, 9, 7.2, 7.3 and the linearised LMIs certified
    from the Krawczyk enclosures, with the closed form's margins; the rest named not
    certified."""
    checks = certified_checks(
        reference, implicit_four_tank, sampled_checks(reference, implicit_four_tank)
    )
    by = {c.name: c for c in checks}
    closed = certify_admissibility(reference, plant, n_samples=2000)
    m72, m73 = closed.room_margins(reference.level.rho, terminal_inflation(reference))
    # the room margins are differences s − √ρ(Ω): compared on the scale of s
    for name, ref, scale in (
        ("ass9.setpoints_admissible", closed.margin_lower, closed.margin_lower),
        ("ass7.2_omega_in_Z", m72, closed.s_omega_lower),
        ("ass7.3_xf_in_Z", m73, closed.s_xf_lower),
    ):
        c = by[name]
        assert c.evidence is Evidence.CERTIFIED, c
        assert abs(c.margin - ref) <= 2e-3 * scale, (name, c.margin, ref)
    # a lower bound: never above the sampled minimum
    assert by["ass9.setpoints_admissible"].margin <= closed.margin_sampled
    jac = by["ass3.steady_state_jacobian"]
    assert jac.evidence is Evidence.CERTIFIED and "Krawczyk" in jac.method
    ref = certify_steady_state_jacobian(reference, plant)
    assert 0 < jac.margin <= 1 and ref.certified
    # the linearised LMIs over the enclosures: the closed form's lambda_bar and mu to 2e-3
    lin = certify_linear(reference, plant)
    c = by["lmi.contraction"]
    assert c.evidence is Evidence.CERTIFIED
    assert c.margin == pytest.approx(reference.gain.zeta - lin.lambda_bar, abs=2e-3)
    assert c.margin <= reference.gain.zeta - lin.lambda_sampled
    assert by["lmi.lyapunov_decrease"].evidence is Evidence.CERTIFIED
    for name in ("ass7.5_invariance", "ass7.lyapunov_decrease", "ass10.offset_vs_terminal"):
        assert by[name].evidence is not Evidence.CERTIFIED
        assert "no closed-form steady state" in by[name].not_certified
