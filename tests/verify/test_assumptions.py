"""One function per assumption: each names the check that a wrong number breaks, and the
conditions that hold by construction are labelled so (and still catch an inconsistent design)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rnmpct_cli.verify import Evidence, verify_design
from rnmpct_cli.verify.assumptions import (
    ass4_feedback,
    ass8_costs,
    offset_vs_terminal_b1,
    tubes_nonempty,
)

BY_CONSTRUCTION = {
    "ass1.lipschitz_structural_zeros",
    "ass1.lipschitz_gain",
    "lemma.F_R_consistency",
    "ass4.feedback_law",
    "ass7.4_xf_plus_F_in_omega",
    "ass9.setpoints_bounded",
}
SAMPLED = {
    "ass1.lipschitz_upper_bound",
    "ass3.steady_state_jacobian",
    "lmi.contraction",
    "lmi.lyapunov_decrease",
    "ass7.2_omega_in_Z",
    "ass7.3_xf_in_Z",
    "ass7.5_invariance",
    "ass7.lyapunov_decrease",
    "ass9.setpoints_admissible",
    "ass10.offset_vs_terminal",
}


def _failed(design, plant) -> set[str]:
    return {c.name for c in verify_design(design, plant) if not c.passed}


def test_evidence_of_every_sampled_check(reference, plant) -> None:
    ev = {c.name: c.evidence for c in verify_design(reference, plant)}
    assert {n for n, e in ev.items() if e is Evidence.BY_CONSTRUCTION} == BY_CONSTRUCTION
    assert {n for n, e in ev.items() if e is Evidence.SAMPLED} == SAMPLED
    assert {n for n, e in ev.items() if e is Evidence.EXACT} == (
        set(ev) - BY_CONSTRUCTION - SAMPLED
    )


def test_margins_are_plain_floats_and_zero_is_not_negative(reference, plant) -> None:
    checks = verify_design(reference, plant)
    assert all(type(c.margin) is float for c in checks)
    zeros = [c for c in checks if c.margin == 0.0]
    assert zeros and all(np.copysign(1.0, c.margin) > 0 for c in zeros)
    assert not any("np." in c.detail for c in checks)


def test_lipschitz_table_scaled_by_0_9_is_caught(reference, plant) -> None:
    lt = reference.lipschitz
    bad = replace(lt, L_x=0.9 * lt.L_x, L_v=0.9 * lt.L_v, L_w=0.9 * lt.L_w)
    failed = _failed(replace(reference, lipschitz=bad), plant)
    assert "ass1.lipschitz_upper_bound" in failed
    # the stored tubes no longer follow from the tables either (by construction, re-evaluated)
    assert "lemma.F_R_consistency" in failed


def test_tables_for_another_gain_are_caught(reference, plant) -> None:
    lt = reference.lipschitz
    failed = _failed(replace(reference, lipschitz=replace(lt, K=1.01 * lt.K)), plant)
    assert failed == {"ass1.lipschitz_gain"}


def test_rho_too_large_is_caught(reference, plant) -> None:
    lv = reference.level
    big = 4.0 * lv.rho
    infl = lv.inflation
    level = replace(lv, rho=big, rho_omega=(np.sqrt(big) + infl) ** 2)
    failed = _failed(replace(reference, level=level), plant)
    assert {"ass7.2_omega_in_Z", "ass7.3_xf_in_Z"} <= failed


def test_a_violation_the_level_step_found_is_not_hidden(reference, plant) -> None:
    """The design's own level samples at ρ (its recorded margins) count in the check of
    7.5: a violation found while designing fails the check even where verify's samples
    miss it; the other condition is unchanged."""
    own = {c.name: c for c in verify_design(reference, plant)}
    assert own["ass7.5_invariance"].passed and reference.level.margin_invariance > 0
    bad = replace(reference.level, margin_invariance=-1e-3)
    checks = {c.name: c for c in verify_design(replace(reference, level=bad), plant)}
    c = checks["ass7.5_invariance"]
    assert not c.passed and c.margin == pytest.approx(-1e-3)
    assert "level samples" in c.method
    dec = "ass7.lyapunov_decrease"
    assert checks[dec].margin == own[dec].margin and checks[dec].passed


def test_rho_omega_too_small_is_caught(reference, plant) -> None:
    lv = reference.level
    failed = _failed(replace(reference, level=replace(lv, rho_omega=lv.rho)), plant)
    assert "ass7.4_xf_plus_F_in_omega" in failed


def test_P_failing_the_lyapunov_inequality_is_caught(reference, plant) -> None:
    g = reference.gain
    # halving P breaks A_K' P A_K - P <= -Q - K'RK (Q does not scale with P)
    failed = _failed(replace(reference, gain=replace(g, P=0.5 * g.P)), plant)
    assert "lmi.lyapunov_decrease" in failed


def test_empty_tubes_are_caught(reference) -> None:
    tb = reference.tubes
    (c,) = tubes_nonempty(replace(reference, tubes=replace(tb, x_hi=tb.x_lo - 0.1)))
    assert not c.passed and c.margin < 0


def test_indefinite_costs_are_caught(reference) -> None:
    spec = reference.spec
    bad = replace(reference, spec=replace(spec, Q=-spec.Q))
    assert [c.passed for c in ass8_costs(bad)] == [False, True]


def test_feedback_law_holds_by_construction() -> None:
    (c,) = ass4_feedback()
    assert c.passed and c.evidence is Evidence.BY_CONSTRUCTION


def test_b1_is_the_ratio_of_the_quadratic_bounds() -> None:
    T = np.diag([2.0, 3.0])
    P = np.diag([1.0, 5.0])
    assert offset_vs_terminal_b1(T, P, 2.0) == 2.0 / (4 * 5.0 * 4.0)
    lower = offset_vs_terminal_b1(T, P, 2.0, outward=True)
    assert lower < 2.0 / 80
    assert lower == pytest.approx(2.0 / 80, rel=1e-8)


def test_outward_b1_is_below_the_exact_value_of_random_weights() -> None:
    """The outward b1 is a lower bound of b1 computed with 50-digit eigenvalues (mpmath),
    also for an ill-conditioned T (smallest eigenvalue 1e-6 of the largest)."""
    import mpmath

    rng = np.random.default_rng(3)
    mpmath.mp.dps = 50
    for cond in (1.0, 1e3, 1e6):
        Q = np.linalg.qr(rng.standard_normal((3, 3)))[0]
        T = Q @ np.diag([1.0, 0.5, 1.0 / cond]) @ Q.T * 1e4
        B = rng.standard_normal((4, 4))
        P = B @ B.T + np.eye(4)
        L_g = float(rng.uniform(0.5, 5.0))
        lam_T = min(mpmath.eigsy(mpmath.matrix(T.tolist()))[0])
        lam_P = max(mpmath.eigsy(mpmath.matrix(P.tolist()))[0])
        exact = lam_T / (4 * lam_P * mpmath.mpf(L_g) ** 2)
        lower = offset_vs_terminal_b1(T, P, L_g, outward=True)
        assert mpmath.mpf(lower) <= exact
        # the price of an absolute eigenvalue error: a few LINALG_SAFETY * cond(T), relative
        assert lower == pytest.approx(float(exact), rel=1e-9 * cond)
    # a vanishing sampled L_g is floored: finite b1
    assert np.isfinite(offset_vs_terminal_b1(T, P, 0.0))
