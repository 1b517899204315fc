"""The chain-rule forms over Krawczyk enclosures (:mod:`rnmpct_cli.certify.implicit_forms`):
the interval products against sampled products, and the terminal certificate of a plant
that has no closed form."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rnmpct_cli.certify import certify_design
from rnmpct_cli.certify.implicit_forms import chain, chain2_mag
from rnmpct_cli.model.plant import build_plant
from rnmpct_cli.model.spec import LipschitzOptions, load_spec
from rnmpct_cli.verify.checks import design_and_verify

BRANCHES = Path(__file__).parents[1] / "data" / "three_branches.yaml"


def test_chain_encloses_every_product_of_members() -> None:
    rng = np.random.default_rng(0)
    N, K, k, p = 5, 3, 4, 2
    jc, dc = rng.standard_normal((N, K, k)), rng.standard_normal((N, k, p))
    jr, dr = 0.1 * rng.random((N, K, k)), 0.1 * rng.random((N, k, p))
    lo, hi = chain(jc - jr, jc + jr, dc - dr, dc + dr)
    for _ in range(200):
        J = jc + jr * rng.uniform(-1, 1, jc.shape)
        D = dc + dr * rng.uniform(-1, 1, dc.shape)
        X = np.einsum("nek,nkp->nep", J, D)
        assert ((lo <= X) & (X <= hi)).all()
    # the second-order bound against q = ½ zᵀ A z with z = B y (exact |∂²q/∂y²| = |BᵀAB|)
    A = rng.standard_normal((k, k))
    A = A + A.T
    B = rng.standard_normal((k, p))
    exact = np.abs(B.T @ A @ B)
    bound = chain2_mag(
        np.abs(A)[None, None], np.zeros((1, 1, k)), np.abs(B)[None], np.zeros((1, k, p, p))
    )
    assert (exact <= bound[0, 0]).all()
    assert np.isinf(
        chain2_mag(
            np.full((1, 1, k, k), np.inf),
            np.zeros((1, 1, k)),
            np.abs(B)[None],
            np.zeros((1, k, p, p)),
        )
    ).all()


@pytest.fixture(scope="module")
def branches():
    """A design of the cubic x³ − 3x = y (three equilibrium branches, no closed form)."""
    spec = load_spec(BRANCHES)
    lip = LipschitzOptions(grid=3, random=20_000, seed=0, margin=0.01, local_starts=1)
    spec = replace(spec, design=replace(spec.design, lipschitz=lip))
    design, _ = design_and_verify(spec)
    plant = build_plant(spec)
    assert plant.closed_form is None
    return design, plant


@pytest.mark.slow
def test_a_plant_without_a_closed_form_gets_certified_terminal_checks(branches) -> None:
    """The cubic: Y_t, the room, Ass. 7.5 and the decrease certified at the design's ρ over
    the Krawczyk enclosures; three times that ρ is not certified (its decrease fails)."""
    design, plant = branches
    rho = float(design.level.rho)
    cert = certify_design(design, plant, search_level=False)
    assert cert.all_certified, cert.status
    assert all(c.margin >= 0 for c in cert.conditions)
    assert "Krawczyk" in cert.admissibility.method
    big = certify_design(design, plant, rho=3 * rho, search_level=False)
    assert not big.all_certified and not big.certified_decrease
