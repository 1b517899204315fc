"""The whole certificate of a design (:mod:`rnmpct_cli.certify.design_certificate`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rnmpct_cli.certify import (
    NO_CLOSED_FORM,
    certified_level,
    certify_admissibility,
    certify_design,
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


def test_no_closed_form_is_reported_not_guessed(ref):
    design, plant = ref
    bare = replace(plant, closed_form=None)
    cert = certify_design(design, bare)
    assert cert.status == NO_CLOSED_FORM
    assert not cert.all_certified and cert.rho_certified == 0.0
    assert all(not c.certified and c.detail == NO_CLOSED_FORM for c in cert.conditions)
    assert np.isnan(cert.lambda_bar)
    # Y_t and the room need no closed form: the Krawczyk enclosures of the steady states
    adm = certify_admissibility(design, bare, n_samples=500)
    assert adm is not None and "Krawczyk" in adm.method and adm.admissible
    assert certified_level(design, bare) == 0.0


def test_a_P_that_fails_the_decrease_is_refuted_not_certified(ref):
    """P/2 breaks A_K'PA_K - P <= -Q (Q does not scale): at a level with room to spare the
    decrease must not be certified, and the branch and bound finds a violating point."""
    design, plant = ref
    bad = replace(design, gain=replace(design.gain, P=0.5 * design.gain.P))
    cert = certify_design(bad, plant, rho=0.25 * design.level.rho, search_level=False)
    assert cert.certified_omega_in_Z and cert.certified_xf_in_Z  # the room is not the issue
    assert cert.mu < 0 and not cert.certified_decrease and not cert.all_certified
    assert any(d.refuted == "decrease" for d in cert.directional)
