"""The certified scan of the terminal level: it keeps a certified level, lowers one that the
y-box bounds cannot certify to the first level of its scan they do certify, and stays out of
the way where the directional certificate is affordable (the four-tank)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rnmpct_cli.certify import TerminalFunctions, certify_linear, certify_terminal
from rnmpct_cli.certify.ybox import TerminalMethod
from rnmpct_cli.design import design_all, terminal_inflation
from rnmpct_cli.design.certified import LEVEL_FACTOR, LEVELS, CertifiedOutcome, scan_levels
from rnmpct_cli.design.level import TerminalChecker
from rnmpct_cli.model.plant import build_plant
from rnmpct_cli.model.spec import load_spec
from rnmpct_cli.sets.ellipsoid import rho_omega
from rnmpct_cli.verify.level_scan import certified_level_scan, point_bounds_hold

CASCADE6 = Path(__file__).resolve().parents[2] / "configs" / "cascade" / "cascade_n6.yaml"


@pytest.fixture(scope="module")
def cascade6():
    """A design of the six-tank cascade (about 7 s), its plant and terminal ingredients."""
    spec = load_spec(CASCADE6)
    design, _ = design_all(spec)
    plant = build_plant(spec)
    fns = TerminalFunctions.for_design(design, plant)
    return design, plant, {"functions": fns, "linear": certify_linear(design, plant, functions=fns)}


def _certified(design, plant, reuse, rho) -> bool:
    cert = certify_terminal(design, plant, rho, method=TerminalMethod.YBOX, **reuse)
    assert cert is not None
    return bool(cert.invariance_certified and cert.decrease_certified)


def _brute_force_holds(design, plant, rho) -> bool:
    """f(Ω) ⊆ X_f and the decrease at sampled points of Ω over Y_t's vertices and interior
    samples (the design's sampled checker, independent of the interval bounds)."""
    V = design.setpoints.polytope.vertices
    ys = np.vstack([V, design.setpoints.polytope.interior_samples(30, seed=3)])
    xs, us = plant.closed_form.map(ys.shape[0])(ys.T)
    chk = TerminalChecker(plant, design.gain.K, design.gain.P)
    c = terminal_inflation(design)
    m_c, m_d, _ = chk.worst(np.asarray(xs).T, np.asarray(us).T, rho, rho_omega(rho, c), 200, 1)
    return bool(m_c <= 0 and m_d <= 0)


def test_scan_levels_are_geometric_from_the_sampled_level() -> None:
    lv = scan_levels(0.3)
    assert lv.shape == (LEVELS,) and lv[0] == 0.3
    np.testing.assert_allclose(lv[1:] / lv[:-1], LEVEL_FACTOR)


def test_the_six_tank_level_is_held_as_designed(cascade6) -> None:
    """The six-tank's sampled level is certified: the scan keeps it (not lowered), and the
    y-box certificate holds there."""
    design, plant, reuse = cascade6
    scan = certified_level_scan(design, plant, **reuse)
    assert scan is not None and scan.outcome is CertifiedOutcome.HELD
    assert scan.rho == design.level.rho and scan.searched == (design.level.rho,)
    assert scan.invariance_margin > 0 and scan.decrease_margin > 0
    assert _brute_force_holds(design, plant, scan.rho)


def test_a_level_the_bounds_cannot_certify_is_lowered_to_a_certified_one(cascade6) -> None:
    """At 2ρ the y-box bounds fail; the scan returns a lower level of its own at which the
    certificate holds, and brute force over Ω agrees there (f(Ω) ⊆ X_f, the decrease)."""
    design, plant, reuse = cascade6
    high = 2.0 * design.level.rho
    raised = replace(design, level=replace(design.level, rho=high))
    assert not _certified(design, plant, reuse, high)
    scan = certified_level_scan(raised, plant, **reuse)
    assert scan is not None and scan.outcome is CertifiedOutcome.LOWERED
    levels = scan_levels(high)
    k = int(np.flatnonzero(np.isclose(levels, scan.rho, rtol=0, atol=0))[0])
    assert k > 0 and scan.rho < high and scan.rho_sampled == high
    assert _certified(design, plant, reuse, scan.rho)
    assert scan.searched[-1] == scan.rho and len(scan.searched) + scan.skipped == k + 1
    fns, c = reuse["functions"], terminal_inflation(design)
    V = design.setpoints.polytope.vertices
    assert point_bounds_hold(fns, np.vstack([V, V.mean(axis=0, keepdims=True)]), scan.rho, c)
    assert _brute_force_holds(design, plant, scan.rho)
    assert scan.invariance_margin > 0 and scan.decrease_margin > 0


def test_the_scan_stays_out_where_the_directional_certificate_is_affordable(reference) -> None:
    """The four-tank (n + p = 6): no scan, so design all gives the reference as before."""
    assert certified_level_scan(reference, build_plant(reference.spec)) is None
