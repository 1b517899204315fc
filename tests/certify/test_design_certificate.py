"""The whole certificate of a design (:mod:`rnmpct_cli.certify.design_certificate`)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from rnmpct_cli.certify import (
    NO_CLOSED_FORM,
    certify_design,
    certify_linear,
)

pytest_plugins = ["certify_fixtures"]


def test_too_large_level_is_not_certified(ref):
    design, plant = ref
    cert = certify_design(design, plant, rho=10 * design.level.rho, search_level=False)
    assert not cert.all_certified
    assert cert.room_omega_margin < 0 and cert.room_xf_margin < 0
    assert not cert.certified_invariance and not cert.certified_decrease
    assert cert.certified_admissible  # Y_t itself stays admissible
    assert cert.directional == ()  # no refinement attempted without room


def test_without_a_closed_form_the_krawczyk_enclosures_are_certified(ref):
    """The closed form hidden: the same certificate over the Krawczyk enclosures of the
    steady states (never NO_CLOSED_FORM for a square system): Y_t admissible, λ̄, μ within
    2e-3 of the closed form's (:func:`certify_linear`); a too-large ρ is not certified."""
    design, plant = ref
    bare = replace(plant, closed_form=None)
    rho = float(design.level.rho)
    big = certify_design(design, bare, rho=10 * rho, search_level=False)
    lin = certify_linear(design, plant)
    assert big.status != NO_CLOSED_FORM and "Krawczyk" in big.admissibility.method
    assert big.lambda_bar == pytest.approx(lin.lambda_bar, abs=2e-3)
    assert big.mu == pytest.approx(lin.mu, abs=2e-3)
    assert big.lambda_bar >= big.lambda_sampled and big.mu <= big.mu_sampled
    assert big.certified_admissible  # Y_t itself stays admissible
    assert not big.all_certified and not big.certified_invariance
    assert big.room_omega_margin < 0 and big.directional == ()


def test_a_P_that_fails_the_decrease_is_refuted_not_certified(ref):
    """P/2 breaks A_K'PA_K - P <= -Q (Q does not scale): at a level with room to spare the
    decrease must not be certified, and the branch and bound finds a violating point."""
    design, plant = ref
    bad = replace(design, gain=replace(design.gain, P=0.5 * design.gain.P))
    cert = certify_design(bad, plant, rho=0.25 * design.level.rho, search_level=False)
    assert cert.certified_omega_in_Z and cert.certified_xf_in_Z  # the room is not the issue
    assert cert.mu < 0 and not cert.certified_decrease and not cert.all_certified
    assert any(d.refuted == "decrease" for d in cert.directional)
