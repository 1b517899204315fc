"""Certified replacements of the sampled checks: one function per certified condition.

Each function takes the sampled :class:`~rnmpct_cli.verify.evidence.Check` it replaces and
returns either a certified check (a sound bound over the whole set, from
:mod:`rnmpct_cli.certify`) or the sampled check flagged ``NOT CERTIFIED`` with the reason
(:func:`~rnmpct_cli.verify.evidence.not_certified`). :func:`certified_checks` runs them all;
every branch and bound stops by its box budget, never by the clock, so the same design gives
the same checks on any machine.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from .._format import number_text as num
from ..certify import (
    MAX_BOXES,
    NO_CLOSED_FORM,
    certified_abs_sup,
    certified_level,
    certified_steady_state_lipschitz,
    certify_design,
    certify_linear,
    certify_steady_state_jacobian,
)
from ..certify.implicit import ImplicitSteadyState, terminal_matrices
from ..design.lipschitz import domain_box, entry_table, jacobian_blocks
from ..design.types import Design
from ..executor import Executor
from ..model.plant import Plant
from .assumptions import lipschitz_slack, offset_vs_terminal_b1
from .evidence import Check, Evidence, index_text, not_certified

#: sampled check -> the condition of :func:`rnmpct_cli.certify.certify_design` replacing it
TERMINAL_CONDITIONS = {
    "ass9.setpoints_admissible": "admissibility",
    "ass7.2_omega_in_Z": "ass7.2_omega_in_Z",
    "ass7.3_xf_in_Z": "ass7.3_xf_in_Z",
    "ass7.5_invariance": "ass7.5_invariance",
    "ass7.lyapunov_decrease": "lyap_decrease",
}

#: the sampled checks whose certificate needs the steady states over Y_t: a closed form, or
#: (p = m) their Krawczyk enclosures; with neither they stay sampled, named not certified
NEEDS_CLOSED_FORM = (
    "ass3.steady_state_jacobian",
    "ass10.offset_vs_terminal",
    "lmi.contraction",
    "lmi.lyapunov_decrease",
    *TERMINAL_CONDITIONS,
)


#: without a closed form: the checks certified from Krawczyk enclosures of the steady
#: states (the same functions as with one; :class:`~rnmpct_cli.certify.ImplicitSteadyState`
#: shared by all, so each y-box is solved once); every check of :data:`NEEDS_CLOSED_FORM`
IMPLICIT_CONDITIONS = NEEDS_CLOSED_FORM

#: the conditions certified by the directional branch and bound, whose box budget is
#: ``max_boxes`` of :func:`certified_checks`
DIRECTIONAL_CONDITIONS = ("ass7.5_invariance", "lyap_decrease")


def _certified(old: Check, margin: float, method: str, detail: str, passed: bool = True) -> Check:
    """``old`` with a certified margin, method and detail."""
    m = float(margin) + 0.0
    return replace(
        old,
        passed=passed,
        margin=m,
        method=method,
        detail=detail,
        evidence=Evidence.CERTIFIED,
        not_certified="",
    )


def ass1_lipschitz_certified(design: Design, plant: Plant, old: Check) -> Check:
    """Assumption 1: the tables against a fresh certified branch and bound over ``X × U × W``.

    :func:`rnmpct_cli.certify.certified_abs_sup` bounds ``S_ij ≤ sup |∂f_i/∂z_j| ≤ U_ij``.
    The tables pass certified when ``L ≥ U`` entrywise (margin: the smallest relative
    slack), FAIL certified when an entry is below a value proven to be attained
    (``L_ij < S_ij``), and are not certified otherwise.

    Parameters
    ----------
    design : Design
        Its gain ``K`` and its tables ``lipschitz``.
    plant : Plant
        The model whose Jacobian entries are enclosed over ``X × U × W``.
    old : Check
        The sampled ``ass1.lipschitz_upper_bound`` (its method and margin are quoted).

    Returns
    -------
    Check
        A certified pass or failure, else ``old`` flagged not certified.
    """
    lt = design.lipschitz
    fun, _ = jacobian_blocks(plant, design.gain.K)
    lo, hi = domain_box(plant)
    rtol = lt.margin if lt.margin > 0 else 0.01
    res = certified_abs_sup(fun, lo, hi, rtol=rtol)
    upper, lower = entry_table(res.upper, plant.n), entry_table(res.lower, plant.n)
    table = np.hstack([lt.L_x, lt.L_v, lt.L_w])
    slack, worst = lipschitz_slack(table, upper)
    what = (
        f"certified upper bounds re-computed ({res.n_boxes} boxes, "
        f"{'converged' if res.all_converged else 'NOT converged'}) + {old.method}"
    )
    if slack >= 0:
        return _certified(
            old,
            slack,
            what,
            "min relative slack of L over its certified "
            f"bound, worst entry {index_text(worst)}; sampled: {num(old.margin, '.3g')}",
        )
    if (table < lower * (1 - 1e-12)).any():
        bad = np.unravel_index(np.argmin(table - lower), table.shape)
        margin = ((table - lower) / np.maximum(lower, 1e-300)).min()
        return _certified(
            old,
            margin,
            what,
            f"entry {index_text(bad)} is below a value "
            "attained at a proven point: not an upper bound",
            passed=False,
        )
    return not_certified(
        old, f"entry {index_text(worst)} exceeds the table by at most {num(-slack, '.3g')}"
    )


def ass3_steady_state_certified(
    design: Design, plant: Plant, old: Check, steady: ImplicitSteadyState | None = None
) -> Check:
    """Assumption 3: the steady-state Jacobian is regular on all of Y_t.

    :func:`rnmpct_cli.certify.certify_steady_state_jacobian`: ``‖I − R J‖ < 1`` over y-boxes
    covering Y_t, with ``R ≈ J_c⁻¹``; margin ``1 − max ‖I − R J‖``.

    Parameters
    ----------
    design : Design
        Gives Y_t, whose bounding box is partitioned into y-boxes.
    plant : Plant
        Its closed-form steady state is enclosed on each y-box; without one, the steady
        states of each y-box by the Krawczyk operator.
    old : Check
        The sampled ``ass3.steady_state_jacobian``, kept when certification fails.
    steady : ImplicitSteadyState, optional
        Without a closed form: the shared Krawczyk enclosures.

    Returns
    -------
    Check
        Certified when every y-box is settled, else ``old`` flagged not certified.
    """
    jc = certify_steady_state_jacobian(design, plant, steady=steady)
    if jc is not None and jc.certified:
        return _certified(
            old,
            jc.margin,
            f"certified: {jc.method} ({jc.n_boxes} boxes)",
            f"1 - max ||I - R J|| over Y_t; sampled min inverse condition "
            f"{num(jc.min_inverse_condition, '.3g')}",
        )
    return not_certified(
        old,
        "J not square" if jc is None else f"regularity margin {num(jc.margin, '.3g')} <= 0",
    )


def ass10_offset_certified(
    design: Design, plant: Plant, old: Check, steady: ImplicitSteadyState | None = None
) -> Check:
    """Assumption 10: ``b1`` (:func:`~rnmpct_cli.verify.assumptions.offset_vs_terminal_b1`,
    rounded outward) with a certified ``L_g ≥ sup_{Y_t} ‖∂g_x/∂y‖₂``
    (:func:`rnmpct_cli.certify.certified_steady_state_lipschitz`).

    Parameters
    ----------
    design : Design
        Gives T, P and Y_t.
    plant : Plant
        Its closed-form ``g_x`` is differentiated over the bounding box of Y_t; without
        one, ``∂x_s/∂y`` is enclosed over y-boxes covering Y_t from the Krawczyk
        enclosures.
    old : Check
        The sampled ``ass10.offset_vs_terminal``.
    steady : ImplicitSteadyState, optional
        Without a closed form: the shared Krawczyk enclosures.

    Returns
    -------
    Check
        Certified with a finite ``L_g``, else ``old`` flagged not certified.
    """
    L_g = certified_steady_state_lipschitz(design, plant, steady=steady)
    if L_g is None or not np.isfinite(L_g):
        return not_certified(old, "no finite certified bound of L_g")
    b1 = offset_vs_terminal_b1(design.spec.T, design.gain.P, L_g, outward=True)
    over = (
        "the bounding box of Y_t"
        if plant.closed_form is not None
        else "y-boxes covering Y_t, dx_s/dy = -J^-1 dG/dy over the Krawczyk enclosures"
    )
    return _certified(
        old,
        b1,
        f"certified: L_g >= ||[sup |dg_x/dy|]||_2 by interval branch and bound over {over}",
        f"lambda_min(T)/(4 lambda_max(P) L_g^2), L_g <= {num(L_g)}; sampled: {num(old.margin)}",
        passed=bool(b1 > 0),  # Assumption 10 asks b1 > 0
    )


def lmi_certified(
    design: Design,
    plant: Plant,
    old: tuple[Check, Check],
    steady: ImplicitSteadyState | None = None,
) -> list[Check]:
    """The linearised LMIs of Algorithm ``alg:terminal_ingredients`` over all of Y_t.

    :func:`rnmpct_cli.certify.certify_linear` gives ``λ̄ ≥ max_{Y_t} ‖P^{1/2} A_K P^{-1/2}‖²``
    (contraction margin ``ζ − λ̄``) and ``μ ≤ min_{Y_t} λ_min(P^{-1/2}(P − Q − KᵀRK −
    A_KᵀPA_K)P^{-1/2})`` (margin of the linearised eq. (rnmpct_lyap_ineq)).

    Parameters
    ----------
    design : Design
        Gives K, P, ζ, the weights Q, R and Y_t.
    plant : Plant
        Linearised over y-boxes covering Y_t (in closed form, or over the Krawczyk
        enclosures of the steady states).
    old : (Check, Check)
        The sampled ``lmi.contraction`` and ``lmi.lyapunov_decrease``.
    steady : ImplicitSteadyState, optional
        Without a closed form: the shared Krawczyk enclosures.

    Returns
    -------
    list of Check
        The two replacements, in the order of ``old``.
    """
    spec, g = design.spec, design.gain
    fns = terminal_matrices(plant, g.K, g.P, spec.Q + g.K.T @ spec.R @ g.K, steady)
    if fns is None:
        return [not_certified(c, "no closed-form steady state and p != m") for c in old]
    lin = certify_linear(design, plant, functions=fns)
    assert lin is not None
    margins = (
        (
            g.zeta - lin.lambda_bar,
            f"zeta - lambda_bar, lambda_bar = {num(lin.lambda_bar, '.6g')} "
            ">= max ||P^1/2 A_K P^-1/2||^2 "
            f"(sampled {num(lin.lambda_sampled, '.6g')}), zeta = {num(g.zeta, 'g')}",
        ),
        (
            lin.mu,
            f"mu <= min lambda_min(P^-1/2 (P - Q - K'RK - A_K'PA_K) P^-1/2) "
            f"(sampled {num(lin.mu_sampled, '.6g')})",
        ),
    )
    method = f"certified over Y_t: {lin.method} ({lin.n_boxes} boxes)"
    return [
        _certified(c, margin, method, text)
        if margin >= 0
        else not_certified(c, f"certified bound over Y_t gives {num(margin, '.3g')}: {text}")
        for c, (margin, text) in zip(old, margins, strict=True)
    ]


def terminal_certified(
    design: Design,
    plant: Plant,
    old: list[Check],
    max_boxes: int,
    progress: Callable[[str], None],
    executor: Executor | None = None,
    steady: ImplicitSteadyState | None = None,
) -> list[Check]:
    """Assumptions 9.1, 7.2, 7.3, 7.5 and eq. (rnmpct_lyap_ineq) at the design's ρ.

    :func:`rnmpct_cli.certify.certify_design` certifies the admissibility of Y_t (eq.
    (rnmpct_feasible_setpoints)), the room of Ω and X_f in the tightened constraints, the
    invariance ``f(Ω) ⊆ X_f`` and the decrease on Ω. When one is not certified, the largest
    certified ρ (:func:`rnmpct_cli.certify.certified_level`) is named in its detail, and
    when the directional branch and bound ran out of boxes, what it left unsettled.

    Parameters
    ----------
    design : Design
        Certified at its terminal level ρ.
    plant : Plant
        Its closed-form steady state gives the centres of Ω and X_f; without one, their
        Krawczyk enclosures over y-boxes.
    old : list of Check
        The sampled checks named in :data:`TERMINAL_CONDITIONS`, in its order.
    max_boxes : int
        Box budget of each directional branch and bound (at ρ and in the level search).
    progress : callable
        Receives a short message before each step.
    executor : Executor, optional
        Where the directional branch and bound bounds its boxes
        (:mod:`rnmpct_cli.executor`; default: in this process); the result is the same.
    steady : ImplicitSteadyState, optional
        Without a closed form: the shared Krawczyk enclosures.

    Returns
    -------
    list of Check
        The replacements, in the order of ``old``.
    """
    progress(f"certifying Y_t and the terminal conditions at rho = {num(design.level.rho)}")
    cert = certify_design(
        design, plant, max_boxes=max_boxes, search_level=False, executor=executor, steady=steady
    )
    conds = {c.name: c for c in cert.conditions}
    spent = any(r.budget_note for r in cert.directional)
    rho_note = ""
    if not cert.all_certified:
        progress("searching the largest certified rho")
        rho_c = certified_level(
            design, plant, max_boxes=max_boxes, executor=executor, steady=steady
        )
        rho_note = f"; largest certified rho = {num(rho_c)} (design rho {num(design.level.rho)})"
    out = []
    for c in old:
        cd = conds[TERMINAL_CONDITIONS[c.name]]
        if cd.certified:
            detail = f"{cd.detail}; sampled margin {num(c.margin)}"
            out.append(_certified(c, cd.margin, f"certified: {cd.method}", detail))
        else:
            advice = ": raise --max-boxes" if spent and cd.name in DIRECTIONAL_CONDITIONS else ""
            out.append(not_certified(c, f"{cd.method}: {cd.detail}{advice}{rho_note}"))
    return out


def certified_checks(
    design: Design,
    plant: Plant,
    checks: list[Check],
    *,
    max_boxes: int = MAX_BOXES,
    progress: Callable[[str], None] | None = None,
    executor: Executor | None = None,
) -> list[Check]:
    """Replace the sampled checks of ``checks`` by certified ones where possible.

    Runs :func:`ass1_lipschitz_certified`, then :func:`ass3_steady_state_certified`,
    :func:`ass10_offset_certified`, :func:`lmi_certified` and :func:`terminal_certified`:
    over the closed-form steady state, or without one over the Krawczyk enclosures of the
    steady states of y-boxes (one :class:`~rnmpct_cli.certify.ImplicitSteadyState` shared by
    all, so each box is solved once). With neither (no closed form and ``p != m``) the
    checks of :data:`NEEDS_CLOSED_FORM` stay sampled and are flagged not certified.

    Parameters
    ----------
    design : Design
        A complete design (an incomplete one is returned unchanged).
    plant : Plant
        Its closed form (or its absence) decides what can be certified.
    checks : list of Check
        The output of :func:`rnmpct_cli.verify.checks.sampled_checks`.
    max_boxes : int
        Box budget of each directional branch and bound of the terminal conditions (the
        other searches keep their own); bounds stay sound when it runs out: what is then
        left open is reported as not certified, with the boxes left unsettled.
    progress : callable, optional
        Receives a short message before each step.
    executor : Executor, optional
        Where the directional branch and bound bounds its boxes
        (:mod:`rnmpct_cli.executor`; default: in this process); the result is the same.

    Returns
    -------
    list of Check
        A new list in the same order; checks that need no certificate are unchanged.
    """
    by_name = {c.name: c for c in checks}
    if "design.complete" in by_name:
        return list(checks)
    say = progress or (lambda _msg: None)
    say("certifying the Lipschitz tables (interval branch and bound over X x U x W)")
    new = {
        "ass1.lipschitz_upper_bound": ass1_lipschitz_certified(
            design, plant, by_name["ass1.lipschitz_upper_bound"]
        )
    }
    # without a closed form: one set of Krawczyk enclosures for every certificate below
    steady = None
    if plant.closed_form is None and plant.p == plant.m:
        steady = ImplicitSteadyState(plant)
        say("enclosing the steady states of y-boxes of Y_t (Krawczyk; no closed form)")
    if plant.closed_form is None and steady is None:
        why = NO_CLOSED_FORM.removeprefix("not certified: ")
        new |= {
            n: not_certified(by_name[n], f"{why} and the steady-state system is not square")
            for n in NEEDS_CLOSED_FORM
        }
        return [new.get(c.name, c) for c in checks]
    say("certifying Ass. 3 (steady-state Jacobian) over Y_t")
    for name, fn in (
        ("ass3.steady_state_jacobian", ass3_steady_state_certified),
        ("ass10.offset_vs_terminal", ass10_offset_certified),
    ):
        new[name] = fn(design, plant, by_name[name], steady)
    say("certifying the linearised LMIs over Y_t")
    lmis = (by_name["lmi.contraction"], by_name["lmi.lyapunov_decrease"])
    new |= {c.name: c for c in lmi_certified(design, plant, lmis, steady)}
    terminal = [by_name[n] for n in TERMINAL_CONDITIONS]
    new |= {
        c.name: c
        for c in terminal_certified(
            design, plant, terminal, max_boxes, say, executor=executor, steady=steady
        )
    }
    return [new.get(c.name, c) for c in checks]
