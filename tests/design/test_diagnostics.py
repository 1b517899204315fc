"""Design diagnostics: the ζ threshold is where the LMIs switch from infeasible to
feasible, and the advice names what limits ρ."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rnmpct_cli.design.diagnostics import (
    diagnose,
    lmi_zeta_threshold,
    region_linearisations,
    zeta_threshold,
)
from rnmpct_cli.design.gain import lmi_residuals, solve_design_lmi
from rnmpct_cli.errors import DesignError
from rnmpct_cli.model.spec import SlackRule


def coarse(spec, grid: int = 2):
    """The spec with an LMI grid of ``grid`` points per axis (fewer LMI rows: fast tests)."""
    t = replace(spec.design.terminal, lmi_grid=grid)
    return replace(spec, design=replace(spec.design, terminal=t))


@pytest.fixture(scope="module")
def vertices(spec, plant):
    sp = spec.design.setpoints
    return region_linearisations(plant, sp.region_min, sp.region_max, 5)


@pytest.mark.slow  # 25 s: a bisection of LMIs, each solved in full
def test_zeta_threshold_separates_feasible_from_infeasible(spec, vertices) -> None:
    _, A, B = vertices
    z = zeta_threshold(spec, A, B, tol=0.01)
    assert 0.05 < z < 0.999
    slack = spec.design.terminal.lmi_slack
    K, P, _, _ = solve_design_lmi(spec, A, B, z, slack)
    c, d = lmi_residuals(K, P, A, B, spec.Q, spec.R, z)
    assert c.max() <= 1e-6 and d.max() <= 1e-6  # feasible at the threshold...
    # ...not below: within a few 1e-2 of the boundary the solver's answers are not monotone
    # in zeta (an inaccurate point at 0.379 between optima at 0.374 and 0.384), so well below
    with pytest.raises(DesignError):
        solve_design_lmi(spec, A, B, z - 0.05, slack)


def test_diagnosis_of_the_reference_design(reference, plant) -> None:
    diag = diagnose(replace(reference, spec=coarse(reference.spec)), plant)
    text = " ".join(diag.advice)
    assert "zeta >=" in text and "rho" in text
    # the linearised invariance limit is below the design's rho (else 7.5 could not hold)
    assert 0 < diag.rho_low < reference.level.rho
    assert 0 < diag.zeta_eff < 1
    # zeta_eff is the largest contraction over the check set, at least the LMI's own
    # bound at the vertices up to the slack
    assert diag.zeta_eff <= reference.gain.zeta * (1 + 0.05)
    assert np.isfinite(diag.zeta_min)


@pytest.mark.slow  # 17 s: the same bisection over the region's LMI grid
def test_lmi_zeta_threshold_is_that_of_the_region_lmi_grid(spec, plant) -> None:
    """The threshold design_all uses after a failed LMI: the spec's region at its LMI grid."""
    spec = coarse(spec)
    sp, t = spec.design.setpoints, spec.design.terminal
    _, A, B = region_linearisations(plant, sp.region_min, sp.region_max, t.lmi_grid)
    assert lmi_zeta_threshold(spec, plant) == zeta_threshold(spec, A, B)


def test_lqr_contraction_of_a_scalar_plant_is_the_closed_loop_pole_squared() -> None:
    """x+ = a x + b u: the Riccati equation is a quadratic in p, the contraction (a + b k)²."""
    from types import SimpleNamespace

    from rnmpct_cli.design.diagnostics import _zeta_advice, lqr_contraction

    a, b, q, r = 1.1, 0.5, 2.0, 0.3
    # p = q + a² p r / (r + b² p)  <=>  b² p² + (r − a² r − q b²) p − q r = 0
    c1 = r - a * a * r - q * b * b
    p = (-c1 + np.sqrt(c1 * c1 + 4 * b * b * q * r)) / (2 * b * b)
    k = -a * b * p / (r + b * b * p)
    spec = SimpleNamespace(Q=np.array([[q]]), R=np.array([[r]]))
    got = lqr_contraction(spec, np.array([[[a]]]), np.array([[[b]]]))
    assert got == pytest.approx((a + b * k) ** 2, rel=1e-10)
    # the advice when no zeta < 1 is feasible quotes what the LMIs ask and what LQR reaches
    text = _zeta_advice(float("nan"), 0.9985, 0.1, SlackRule.LINEAR)[0]
    assert "<= 0.979" in text and "0.9985" in text and "lmi_slack" in text
    assert "slack_rule: power" in text
    assert "LQR" not in _zeta_advice(float("nan"), 0.5, 0.1, SlackRule.LINEAR)[0]
    # the power rule asks 0.999^1.02 = 0.99898 and no longer names itself
    text = _zeta_advice(float("nan"), 0.9995, 0.1, SlackRule.POWER)[0]
    assert "zeta^(1 + lmi_slack/5) <= 0.999" in text and "slack_rule" not in text
