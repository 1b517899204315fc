"""The gain LMI (Algorithm alg:terminal_ingredients): the solution satisfies its
inequalities at every linearisation, the residual at the denser check set is reported, the
unit ellipsoid fits the design margins, the paper's P fails the decrease, and the slack rule
and the typed failure reasons."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import paper_values as paper
import pytest
from conftest import PAPER_K

from rnmpct_cli.design import gain as gain_module
from rnmpct_cli.design.gain import (
    LMI_RTOL,
    design_gain,
    lmi_residuals,
    lmi_rows,
    solve_design_lmi,
    solve_gain_lmi,
    steady_linearisations,
)
from rnmpct_cli.errors import DesignError, DesignFailure
from rnmpct_cli.model.plant import build_plant, steady_state
from rnmpct_cli.model.spec import load_spec
from rnmpct_cli.sets.ellipsoid import support_widths
from rnmpct_cli.sets.polytope import region_grid

# the paper's P (tests/paper_values.py), made symmetric from its upper triangle
PAPER_P = np.triu(paper.P) + np.triu(paper.P, 1).T


@pytest.fixture(scope="module")
def gain(spec, plant):
    """K, P from the LMIs at zeta = 0.85 on a 7 x 7 grid, checked on a 15 x 15 grid."""
    sp = spec.design.setpoints
    return design_gain(
        plant,
        region_grid(sp.region_min, sp.region_max, 7),
        region_grid(sp.region_min, sp.region_max, 15),
        0.85,
    )


def _vertices(spec, plant, k: int):
    sp = spec.design.setpoints
    ys = region_grid(sp.region_min, sp.region_max, k)
    ss = steady_state(plant, ys)
    ok = ss.ok & ((ss.x >= spec.x_min) & (ss.x <= spec.x_max)).all(1)
    ok &= ((ss.u >= spec.u_min) & (ss.u <= spec.u_max)).all(1)
    return plant.linearise(ss.x[ok], ss.u[ok])


def test_lmi_solution_satisfies_its_inequalities_at_every_vertex(spec, plant, gain) -> None:
    A, B = _vertices(spec, plant, 7)
    assert len(A) == gain.n_vertices
    K, P, Q, R = gain.K, gain.P, spec.Q, spec.R
    assert np.linalg.eigvalsh(P).min() > 0
    for Aj, Bj in zip(A, B, strict=True):
        AK = Aj + Bj @ K
        # independent of the solver's Schur form: the eigenvalues of the original matrices
        assert np.linalg.eigvalsh(AK.T @ P @ AK - gain.zeta * P).max() <= 1e-7
        assert np.linalg.eigvalsh(AK.T @ P @ AK - P + Q + K.T @ R @ K).max() <= 1e-7
    assert gain.residual_decrease_vertices <= 1e-8
    assert gain.residual_contraction_vertices <= 1e-8


def test_residual_at_the_denser_check_set_is_reported(spec, plant, gain) -> None:
    A, B = _vertices(spec, plant, 15)
    assert gain.n_check == len(A) > gain.n_vertices
    K, P = gain.K, gain.P
    worst = max(
        np.linalg.eigvalsh(
            (Aj + Bj @ K).T @ P @ (Aj + Bj @ K) - P + spec.Q + K.T @ spec.R @ K
        ).max()
        for Aj, Bj in zip(A, B, strict=True)
    )
    assert gain.residual_decrease_check == pytest.approx(
        worst / np.linalg.eigvalsh(P).max(), rel=1e-6, abs=1e-12
    )


def test_the_ellipsoid_fits_the_design_margins(spec, gain) -> None:
    sig_x, sig_u = support_widths(gain.K, gain.P)
    assert np.all(sig_x <= 0.5 * (spec.x_max - spec.x_min) * (1 + 1e-6))
    assert np.all(sig_u <= 0.5 * (spec.u_max - spec.u_min) * (1 + 1e-6))


def test_paper_P_fails_the_lyapunov_inequality(spec, plant) -> None:
    sp = spec.design.setpoints
    P = 0.5 * (PAPER_P + PAPER_P.T)
    g = design_gain(
        plant,
        region_grid(sp.region_min, sp.region_max, 5),
        region_grid(sp.region_min, sp.region_max, 9),
        0.95,
        PAPER_K,
        P,
    )
    assert g.source == "spec"
    assert g.residual_decrease_vertices > 0.01  # fails, and clearly


def test_steady_linearisations_are_those_inside_the_boxes(spec, plant) -> None:
    ys = region_grid(spec.design.setpoints.region_min, spec.design.setpoints.region_max, 7)
    inside, A, B = steady_linearisations(plant, ys)
    A_ref, B_ref = _vertices(spec, plant, 7)
    assert inside.shape == (len(ys),) and A.shape == A_ref.shape
    np.testing.assert_array_equal(A, A_ref)
    np.testing.assert_array_equal(B, B_ref)
    none, A0, B0 = steady_linearisations(plant, np.array([[10.0, 10.0]]))  # outside X
    assert not none.any() and A0.shape == (0, 4, 4) and B0.shape == (0, 4, 2)


def test_slack_rule_is_the_one_of_the_design(spec, plant) -> None:
    """solve_design_lmi is solve_gain_lmi with (1+s) Q, (1+s) R, zeta (1 - s/5)."""
    A, B = _vertices(spec, plant, 5)
    s = 0.1
    K1, P1, g1, _ = solve_design_lmi(spec, A, B, 0.85, s)
    K2, P2, g2, _ = solve_gain_lmi(
        A,
        B,
        (1 + s) * spec.Q,
        (1 + s) * spec.R,
        0.85,
        0.5 * (spec.x_max - spec.x_min),
        0.5 * (spec.u_max - spec.u_min),
        s / 5,
    )
    np.testing.assert_array_equal(K1, K2)
    np.testing.assert_array_equal(P1, P2)
    assert g1 == g2
    # the slack makes the nominal LMIs hold strictly at the vertices
    c, d = lmi_residuals(K1, P1, A, B, spec.Q, spec.R, 0.85)
    assert c.max() < 0 and d.max() < 0


def test_power_slack_rule_imposes_zeta_to_the_power(spec, plant) -> None:
    """design.terminal.slack_rule: power imposes ζ^(1 + s/5): the same LMIs as
    solve_gain_lmi with the relative slack 1 − ζ^(s/5); its P then contracts by ζ^(1.02)
    at the vertices (exact residuals), and that differs from the linear rule's ζ (1 − s/5)."""
    from dataclasses import replace

    from rnmpct_cli.model.spec import SlackRule

    term = replace(spec.design.terminal, slack_rule=SlackRule.POWER)
    pspec = replace(spec, design=replace(spec.design, terminal=term))
    A, B = _vertices(spec, plant, 5)
    s, z = 0.1, 0.85
    K1, P1, g1, _ = solve_design_lmi(pspec, A, B, z, s)
    assert np.isfinite(g1)
    K2, P2, g2, _ = solve_gain_lmi(
        A,
        B,
        (1 + s) * spec.Q,
        (1 + s) * spec.R,
        z,
        0.5 * (spec.x_max - spec.x_min),
        0.5 * (spec.u_max - spec.u_min),
        1 - z ** (s / 5),
    )
    np.testing.assert_array_equal(K1, K2)
    np.testing.assert_array_equal(P1, P2)
    assert g1 == g2
    c, _ = lmi_residuals(K1, P1, A, B, spec.Q, spec.R, z ** (1 + s / 5))
    assert c.max() < 1e-6
    assert z * (1 - SlackRule.POWER.contraction_slack(z, s)) == pytest.approx(z**1.02)
    assert z**1.02 != pytest.approx(z * (1 - s / 5), rel=1e-4)


def test_power_slack_rule_is_invariant_under_the_sampling_time() -> None:
    """Sampled k times faster, a contraction ζ per sample becomes ζ^(1/k): the power rule's
    contraction over k samples is its contraction at ζ; the linear rule's is not."""
    from rnmpct_cli.model.spec import SlackRule

    z, s, k = 0.8, 0.1, 10
    for rule, invariant in ((SlackRule.POWER, True), (SlackRule.LINEAR, False)):
        slow = z * (1 - rule.contraction_slack(z, s))
        zk = z ** (1 / k)
        fast = (zk * (1 - rule.contraction_slack(zk, s))) ** k
        assert (fast == pytest.approx(slow, rel=1e-12)) is invariant, rule
    assert SlackRule.LINEAR.contraction_slack(0.3, 0.1) == pytest.approx(0.02)


def test_lmi_failures_carry_a_typed_reason(spec, plant) -> None:
    A, B = _vertices(spec, plant, 5)
    for formulation in ("full", "active"):
        with pytest.raises(DesignError) as info:
            solve_design_lmi(spec, A, B, 0.05, 0.1, formulation=formulation)
        # zeta = 0.05 is far below the threshold (about 0.6): the solver's certificate
        assert info.value.reason is DesignFailure.LMI_INFEASIBLE
        assert info.value.reason.is_lmi
    assert not DesignFailure.TUBES_EMPTY.is_lmi


def test_a_solver_that_gives_up_is_ill_conditioned_not_infeasible(spec, plant, monkeypatch):
    """Clarabel's NumericalError / InsufficientProgress (cvxpy's SolverError): both chordal
    settings are tried, in the box-scaled and then in the balanced coordinates, then
    LMI_SOLVER_FAILURE, never LMI_INFEASIBLE; no other solver."""
    import cvxpy as cp

    calls = []

    def gives_up(self, *args, **kwargs):
        calls.append(kwargs)
        raise cp.error.SolverError("Solver 'CLARABEL' failed.")

    monkeypatch.setattr(cp.Problem, "solve", gives_up)
    A, B = _vertices(spec, plant, 5)
    with pytest.raises(DesignError) as info:
        solve_design_lmi(spec, A, B, 0.85, 0.1, formulation="full")
    assert info.value.reason is DesignFailure.LMI_SOLVER_FAILURE
    assert "ill-conditioned" in str(info.value) and "balanced by the Riccati" in str(info.value)
    assert [c["solver"] for c in calls] == [cp.CLARABEL] * 4
    assert [c["chordal_decomposition_enable"] for c in calls] == [True, False] * 2


def test_lmi_rows_count_the_psd_triangles() -> None:
    # the four-tank: 21 linearisations of an 8 x 8 and a 14 x 14 block
    assert lmi_rows(4, 2, 21) == 21 * (36 + 105) == 2961
    assert lmi_rows(4, 2, 21) <= gain_module.FULL_ROWS_LIMIT < lmi_rows(4, 2, 81)


def _exact_residuals(K, P, A, B, Q, R, zeta):
    """Largest eigenvalues of the un-Schur'd LMIs, matrix by matrix (no vectorisation)."""
    c, d = [], []
    for Aj, Bj in zip(A, B, strict=True):
        AK = Aj + Bj @ K
        c.append(np.linalg.eigvalsh(AK.T @ P @ AK - zeta * P).max())
        d.append(np.linalg.eigvalsh(AK.T @ P @ AK - P + Q + K.T @ R @ K).max())
    return np.array(c), np.array(d)


@pytest.fixture(scope="module")
def cascade4():
    spec = load_spec(Path(__file__).resolve().parents[2] / "configs/cascade/cascade_n4.yaml")
    plant = build_plant(spec)
    sp = spec.design.setpoints
    _, A, B = steady_linearisations(plant, region_grid(sp.region_min, sp.region_max, 9))
    return spec, A, B


def test_active_set_solution_satisfies_the_lmis_at_all_linearisations(cascade4) -> None:
    """The reduced LMI (a few linearisations in the solver) holds at all 81 of them, by an
    exact eigenvalue check of the inequalities asked for, whatever the solver said."""
    spec, A, B = cascade4
    s, zeta = 0.1, 0.85
    K, P, _, status = solve_design_lmi(spec, A, B, zeta, s, formulation="active")
    k = int(status.split("active set ")[1].split("/")[0])
    assert k < len(A) == 81  # the solver saw fewer linearisations than are checked
    c, d = _exact_residuals(K, P, A, B, (1 + s) * spec.Q, (1 + s) * spec.R, zeta * (1 - s / 5))
    scale = np.linalg.eigvalsh(P).max()
    assert c.max() <= LMI_RTOL * scale and d.max() <= LMI_RTOL * scale
    # and the nominal LMIs strictly
    cn, dn = _exact_residuals(K, P, A, B, spec.Q, spec.R, zeta)
    assert cn.max() < 0 and dn.max() < 0


def test_active_set_has_the_optimum_of_the_full_lmi(spec, plant) -> None:
    """Same log det W (unique optimum) and, on the four-tank, the same K, P to 1e-4."""
    A, B = _vertices(spec, plant, 9)
    K1, P1, g1, st1 = solve_design_lmi(spec, A, B, 0.8, 0.1, formulation="full")
    K2, P2, g2, st2 = solve_design_lmi(spec, A, B, 0.8, 0.1, formulation="active")
    assert "active set" in st2 and "active set" not in st1
    assert g2 == pytest.approx(g1, abs=1e-6)
    np.testing.assert_allclose(K2, K1, rtol=1e-4, atol=1e-9 * np.abs(K1).max())
    np.testing.assert_allclose(P2, P1, rtol=1e-4, atol=1e-9 * np.abs(P1).max())


def test_auto_keeps_the_full_formulation_on_the_four_tank(spec, plant) -> None:
    A, B = _vertices(spec, plant, 9)
    got = solve_design_lmi(spec, A, B, 0.8, 0.1)
    want = solve_design_lmi(spec, A, B, 0.8, 0.1, formulation="full")
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    assert got[3] == want[3] == "optimal"


def test_a_margin_moves_the_residuals_as_stated(spec, plant) -> None:
    """With M_j ⪰ μ I on the Schur blocks, the residuals are <= −μ λ_min(P)² / λ_max(P)
    (the bound behind the margin re-solve)."""
    A, B = _vertices(spec, plant, 5)
    lmi = gain_module._ScaledLMI(A, B, spec.Q, spec.R, 0.85, 0.85)
    idx = np.arange(len(A))
    W0, _, _ = lmi._solve(idx, 0.0)
    mu = 1e-3 * np.linalg.eigvalsh(W0).min()
    W, Y, _ = lmi._solve(idx, mu)
    P = np.linalg.inv(W)
    ev = np.linalg.eigvalsh(P)
    bound = -mu * ev[0] ** 2 / ev[-1]
    assert lmi.residuals(W, Y).max() <= bound + LMI_RTOL


def test_no_steady_state_in_the_region_is_typed(plant) -> None:
    far = np.array([[10.0, 10.0], [12.0, 12.0]])
    with pytest.raises(DesignError) as info:
        design_gain(plant, far, far, 0.85)
    assert info.value.reason is DesignFailure.NO_STEADY_STATE


def test_an_optimum_on_the_slackened_boundary_is_accepted_on_the_nominal_lmis() -> None:
    """Kothare's antenna (configs/corpus): the solver's optimum of the slackened LMIs misses
    them by about 1e-6 (it lies on their boundary); it satisfies the nominal LMIs, which are
    what the design needs, so it is accepted, and the recorded nominal residuals (exact
    eigenvalues at every LMI point) hold."""
    from conftest import CONFIGS

    from rnmpct_cli.design.pipeline import step_gain
    from rnmpct_cli.design.types import Design
    from rnmpct_cli.model.plant import build_plant
    from rnmpct_cli.model.spec import load_spec

    spec = load_spec(CONFIGS / "corpus" / "kothare_antenna.yaml")
    g = step_gain(Design(spec), build_plant(spec)).gain
    assert g.residual_contraction_vertices <= 1e-7 and g.residual_decrease_vertices <= 1e-7


# ------------------------------------------------ contraction factors from the plant

DI_TS = 0.01
DOUBLE_INTEGRATOR = f"""
name: double_integrator
description: a double integrator sampled at 10 ms, no design.terminal.zeta
states:
  - {{name: p, unit: m}}
  - {{name: v, unit: m/s}}
inputs:
  - {{name: a, unit: m/s2}}
perturbations:
  - {{name: w, unit: m/s2, bound: 0.01}}
outputs:
  - {{name: y, unit: m, expr: p}}
parameters:
  dt: {DI_TS}
dynamics:
  type: discrete
  next:
    p: p + dt*v + dt**2/2*(a + w)
    v: v + dt*(a + w)
constraints:
  x: {{min: [-1.0, -1.0], max: [1.0, 1.0]}}
  u: {{min: [-1.0], max: [1.0]}}
mpc:
  horizon: 3
  Q: [1.0, 1.0]
  R: [1.0]
  T: [100.0]
steady_state:
  x: {{p: y, v: "0"}}
  u: {{a: "0"}}
design:
  terminal: {{lmi_grid: 3, check_grid: 5}}
  setpoints:
    region: {{min: [-0.5], max: [0.5]}}
"""


def _lqr_radius(A, B, Q, R) -> float:
    """max_j rho(A_j + B_j K_j), K_j from scipy's Riccati solution (independent of gain.py)."""
    from scipy.linalg import solve_discrete_are

    out = 0.0
    for a, b in zip(A, B, strict=True):
        P = solve_discrete_are(a, b, Q, R)
        K = -np.linalg.inv(R + b.T @ P @ b) @ b.T @ P @ a
        out = max(out, max(abs(np.linalg.eigvals(a + b @ K))))
    return out


def test_zeta_candidates_come_from_the_lqr_closed_loops() -> None:
    """zeta_k = rho_K^(2 theta_k) with rho_K the LQR closed loops' largest spectral radius (a
    hand-written two-vertex plant); in (rho_K^2, 1); sampled k times faster (rho_K^(1/k))
    each candidate is the k-th root; no stabilising LQR: the fixed list."""
    A = np.array([[[1.1, 0.2], [0.0, 0.9]], [[1.0, 0.3], [-0.1, 0.95]]])
    B = np.array([[[0.0], [0.5]], [[0.1], [0.4]]])
    Q, R = np.diag([1.0, 0.5]), np.array([[2.0]])
    rho = _lqr_radius(A, B, Q, R)
    assert gain_module.lqr_spectral_radius(A, B, Q, R) == pytest.approx(rho, rel=1e-9)
    zetas = gain_module.zeta_candidates(rho)
    assert zetas == pytest.approx([rho ** (2 * t) for t in (0.5, 0.7, 0.9, 0.35, 0.2)])
    assert all(rho**2 < z < 1 for z in zetas)
    k = 4
    faster = gain_module.zeta_candidates(rho ** (1 / k))
    assert faster == pytest.approx([z ** (1 / k) for z in zetas], rel=1e-12)
    B0 = np.zeros_like(B)  # unstable and not stabilisable: no reference
    assert np.isnan(gain_module.lqr_spectral_radius(A, B0, Q, R))
    assert gain_module.zeta_candidates(float("nan")) == gain_module.FALLBACK_ZETAS


def test_a_plant_sampled_at_10_ms_designs_its_lmi_on_defaults() -> None:
    """A double integrator at Ts = 10 ms with no design.terminal.zeta: the first candidate is
    rho_K of the exact discretisation's LQR (theta = 0.5), the power slack rule applies, and
    the LMI is solved: A_K^T P A_K <= zeta P and the decrease hold at the nominal Q, R."""
    from rnmpct_cli.design.pipeline import spec_zetas, step_gain
    from rnmpct_cli.design.types import Design
    from rnmpct_cli.model.spec import SlackRule, parse_spec

    spec = parse_spec(DOUBLE_INTEGRATOR)
    assert spec.design.terminal.zeta is None
    assert spec.design.terminal.contraction_rule is SlackRule.POWER
    A = np.array([[[1.0, DI_TS], [0.0, 1.0]]])
    B = np.array([[[DI_TS**2 / 2], [DI_TS]]])
    rho = _lqr_radius(A, B, spec.Q, spec.R)
    assert 0.99 < rho < 1  # 0.8 per sample would be a decay of 0.8^100 per second
    plant = build_plant(spec)
    zetas, rho_K = spec_zetas(spec, plant)
    assert zetas[0] == pytest.approx(rho, rel=1e-6)
    assert rho_K == pytest.approx(rho, rel=1e-6)
    d = step_gain(Design(spec), plant)
    g = d.gain
    assert g.zeta == pytest.approx(rho, rel=1e-6) and g.source == "lmi"
    AK = A[0] + B[0] @ g.K
    assert np.linalg.eigvalsh(AK.T @ g.P @ AK - g.zeta * g.P).max() <= LMI_RTOL * np.abs(g.P).max()
    dec = AK.T @ g.P @ AK - g.P + spec.Q + g.K.T @ spec.R @ g.K
    assert np.linalg.eigvalsh(dec).max() <= LMI_RTOL * np.abs(g.P).max()
    assert max(abs(np.linalg.eigvals(AK))) ** 2 <= g.zeta


def test_a_numerical_failure_is_solved_again_in_balanced_coordinates(spec, plant, monkeypatch):
    """When the box-scaled solve fails numerically, the LMIs in the Riccati-balanced
    coordinates (an exact change of variables) give the same optimum: log det W and K of
    the undisturbed solve, and the status says where it was solved."""
    A, B = _vertices(spec, plant, 5)
    K0, P0, g0, st0 = solve_design_lmi(spec, A, B, 0.85, 0.1, formulation="full")
    assert "balanced" not in st0
    real = gain_module._ScaledLMI.solve_full

    def inaccurate_unless_balanced(self):
        if self.T is None:
            raise DesignError("terminal LMI: test", DesignFailure.LMI_INACCURATE)
        return real(self)

    monkeypatch.setattr(gain_module._ScaledLMI, "solve_full", inaccurate_unless_balanced)
    K1, P1, g1, st1 = solve_design_lmi(spec, A, B, 0.85, 0.1, formulation="full")
    assert st1.endswith(", in balanced coordinates")
    assert g1 == pytest.approx(g0, abs=1e-4)
    np.testing.assert_allclose(K1, K0, rtol=1e-2, atol=1e-3 * np.abs(K0).max())
    np.testing.assert_allclose(P1, P0, rtol=1e-2, atol=1e-3 * np.abs(P0).max())
    c, d = lmi_residuals(K1, P1, A, B, spec.Q, spec.R, 0.85)
    assert max(c.max(), d.max()) <= LMI_RTOL
