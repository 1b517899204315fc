"""The whole certificate of a design: Y_t admissible (Assumption 9), room for Ω and X_f
(Assumptions 7.2, 7.3), invariance (Assumption 7.5) and the Lyapunov decrease
(eq. (rnmpct_lyap_ineq)) for every ``y_s ∈ Y_t``, each certified or not, with its margin.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from .._format import number_text as num
from ..design.types import Design, terminal_inflation
from ..executor import Executor
from ..model.plant import Plant
from ..sets.ellipsoid import rho_omega as omega_level
from ..sets.ellipsoid import support_widths
from .admissibility import AdmissibilityCertificate, certify_admissibility, room_cap
from .implicit import ImplicitSteadyState, TerminalIngredients, design_terminal_functions
from .level import MAX_TRIALS, level_search
from .linear import LinearCertificate, certify_linear
from .remainder import RemainderBound, certify_remainder, decrease_margin, invariance_margin
from .rounding import INF
from .steady_state import NO_CLOSED_FORM, premise_failure
from .terminal import MAX_BOXES, DirectionalCertificate, certify_terminal
from .ybox import TerminalMethod


@dataclass(frozen=True)
class ConditionResult:
    """One certified (or not) condition: ``margin ≥ 0`` and ``certified`` when it holds.

    Attributes
    ----------
    name : str
        Condition name (``"admissibility"``, ``"ass7.2_omega_in_Z"``, ...).
    reference : str
        The paper's label (``"Ass. 7.2"``, ``"eq. (rnmpct_lyap_ineq)"``, ...).
    certified : bool
        Whether the condition is certified.
    margin : float
        The certified margin (``≥ 0`` when certified).
    method : str
        How it was certified.
    detail : str
        What the margin measures, and the sampled or analytic comparison.
    """

    name: str
    reference: str
    certified: bool
    margin: float
    method: str
    detail: str


@dataclass(frozen=True, eq=False)
class TerminalCertificate:
    """Certified feasible setpoints and terminal ingredients of a design.

    Attributes
    ----------
    rho, rho_omega, inflation : float
        The level checked (the design's ρ unless given), ``ρ_Ω`` and ``c``.
    admissibility_margin, admissibility_sampled : float
        Certified lower bound / sampled minimum over Y_t of the stage-N_p ε-margins.
    room_omega_margin, room_xf_margin : float
        Certified margins of Ass. 7.2 (``s_Ω − √ρ_Ω``) and 7.3 (``s_f − √ρ``), units of
        √level.
    lambda_bar, mu, eta : float
        λ̄ (≥ ‖P^{1/2}A_K P^{-1/2}‖² on Y_t), μ (≤ λ_min of the linear decrease matrix),
        η (``‖e‖_P ≤ ½ η ‖δ‖²_P`` on Ω).
    invariance_margin_analytic, decrease_margin_analytic : float
        ``√ρ − (√λ̄ √ρ_Ω + ½ η ρ_Ω)`` and ``μ − (√λ̄ η √ρ_Ω + ¼ η² ρ_Ω)``.
    invariance_margin, decrease_margin : float
        The best certified margins (same units): the analytic ones or, when larger, those
        of the directional branch and bound (:class:`DirectionalCertificate`).
    rho_certified : float
        The largest certified ρ found (:func:`certified_level`); ``nan`` if not searched.
    certified_admissible, certified_omega_in_Z, certified_xf_in_Z, certified_invariance,
    certified_decrease : bool
        Each condition certified at ``rho``.
    conditions : tuple of ConditionResult
        The same, with method and detail, for reports.
    status : str
        Summary; ``"not certified: no closed-form steady state"`` when applicable.
    lambda_sampled, mu_sampled : float
        The sampled max of ``‖M‖₂²`` and min of ``λ_min(S)`` over Y_t (tightness).
    rho_design : float
        The design's own level (``nan`` without one).
    n_boxes : int
        Boxes bounded by all the searches together.
    admissibility : AdmissibilityCertificate or None
    linear : LinearCertificate or None
    remainder : RemainderBound or None
        The certificates behind the numbers (``None`` when not computed).
    directional : tuple of DirectionalCertificate
        The directional runs (at ``rho``, then those of the level search).
    seconds : float
        Wall-clock time.
    method : str
        How it was certified (for reports).
    """

    rho: float
    rho_omega: float
    inflation: float
    admissibility_margin: float
    admissibility_sampled: float
    room_omega_margin: float
    room_xf_margin: float
    lambda_bar: float
    lambda_sampled: float
    mu: float
    mu_sampled: float
    eta: float
    invariance_margin_analytic: float
    decrease_margin_analytic: float
    invariance_margin: float
    decrease_margin: float
    rho_certified: float
    rho_design: float
    certified_admissible: bool
    certified_omega_in_Z: bool
    certified_xf_in_Z: bool
    certified_invariance: bool
    certified_decrease: bool
    n_boxes: int
    seconds: float
    method: str
    status: str
    conditions: tuple[ConditionResult, ...] = field(default_factory=tuple)
    admissibility: AdmissibilityCertificate | None = None
    linear: LinearCertificate | None = None
    remainder: RemainderBound | None = None
    directional: tuple[DirectionalCertificate, ...] = field(default_factory=tuple)

    @property
    def all_certified(self) -> bool:
        """Every condition certified at ``rho``."""
        return bool(
            self.certified_admissible
            and self.certified_omega_in_Z
            and self.certified_xf_in_Z
            and self.certified_invariance
            and self.certified_decrease
        )


_METHOD = (
    "interval arithmetic (outward rounded) over partitions covering Y_t (and Y_t × Ω): "
    "admissibility/room by branch and bound in y; λ̄, μ from interval matrices; η from the "
    "interval Hessian; Ass. 7.5 / eq. (rnmpct_lyap_ineq) analytically (triangle inequality) "
    "and by a directional branch and bound in (y, ξ) with second-order/vertex forms"
)


def _not_certified(design: Design, rho: float, reason: str, t0: float) -> TerminalCertificate:
    nan = float("nan")
    names = [
        ("admissibility", "Ass. 9 / Y_t"),
        ("ass7.2_omega_in_Z", "Ass. 7.2"),
        ("ass7.3_xf_in_Z", "Ass. 7.3"),
        ("ass7.5_invariance", "Ass. 7.5"),
        ("lyap_decrease", "eq. (rnmpct_lyap_ineq)"),
    ]
    conds = tuple(ConditionResult(n, r, False, nan, "none", reason) for n, r in names)
    return TerminalCertificate(
        rho=float(rho),
        rho_omega=nan,
        inflation=nan,
        admissibility_margin=nan,
        admissibility_sampled=nan,
        room_omega_margin=nan,
        room_xf_margin=nan,
        lambda_bar=nan,
        lambda_sampled=nan,
        mu=nan,
        mu_sampled=nan,
        eta=nan,
        invariance_margin_analytic=nan,
        decrease_margin_analytic=nan,
        invariance_margin=nan,
        decrease_margin=nan,
        rho_certified=0.0,
        rho_design=float(design.level.rho) if design.level is not None else nan,
        certified_admissible=False,
        certified_omega_in_Z=False,
        certified_xf_in_Z=False,
        certified_invariance=False,
        certified_decrease=False,
        n_boxes=0,
        seconds=time.perf_counter() - t0,
        method="none",
        status=reason,
        conditions=conds,
    )


@dataclass(frozen=True, eq=False)
class _Analytic:
    """Admissibility, room and the analytic terminal certificate at level ``rho``: the room
    margins of Ass. 7.2 / 7.3 (``m72``, ``m73``) and the analytic margins of Ass. 7.5 /
    eq. (rnmpct_lyap_ineq) (``inv_a``, ``dec_a``)."""

    adm: AdmissibilityCertificate
    fns: TerminalIngredients
    linear: LinearCertificate
    rem: RemainderBound
    c: float
    rho_omega: float
    m72: float
    m73: float
    inv_a: float
    dec_a: float

    @property
    def room_ok(self) -> bool:
        """Y_t admissible and room for Ass. 7.2 and 7.3 certified."""
        return bool(self.adm.admissible and self.m72 >= 0 and self.m73 >= 0)


def _analytic(
    design: Design, plant: Plant, rho: float, tol: float, steady: ImplicitSteadyState | None
) -> _Analytic:
    """Admissibility and room, λ̄ and μ (each with its own box budget), η at ``√ρ_Ω`` and
    the analytic margins (:func:`invariance_margin`, :func:`decrease_margin`); without a
    closed form all over the Krawczyk enclosures of ``steady``."""
    c = terminal_inflation(design)
    rho_omega = omega_level(rho, c)
    adm = certify_admissibility(design, plant, tol=tol, steady=steady)
    fns = design_terminal_functions(design, plant, steady)
    assert fns is not None
    linear = certify_linear(design, plant, functions=fns)
    assert adm is not None and linear is not None
    sig_x, sig_u = support_widths(design.gain.K, design.gain.P)
    rem = certify_remainder(
        fns, linear.box_lo, linear.box_hi, math.sqrt(rho_omega), sig_x, sig_u, subdivisions=2
    )
    m72, m73 = adm.room_margins(rho, c)
    inv_a = invariance_margin(linear.lambda_bar, rem.eta, rho, rho_omega)
    dec_a = decrease_margin(linear.lambda_bar, linear.mu, rem.eta, rho_omega)
    return _Analytic(adm, fns, linear, rem, c, rho_omega, m72, m73, inv_a, dec_a)


def _conditions(
    an: _Analytic, here: DirectionalCertificate | None, inv_ok: bool, dec_ok: bool
) -> tuple[ConditionResult, ...]:
    """The five conditions with their margins, methods and details, for reports."""
    adm, inv_a, dec_a = an.adm, an.inv_a, an.dec_a
    inv_m = max(inv_a, here.invariance_margin if here is not None else -INF)
    dec_m = max(dec_a, here.decrease_margin if here is not None else -INF)
    why_dir = "analytic"
    if here is not None:
        mem = f"memory bound {here.memory_bytes / 2**20:.0f} MiB"
        if here.kind is TerminalMethod.YBOX:
            why_dir = f"y-box interval matrices ({here.n_boxes} y-boxes, {mem})"
        else:
            why_dir = (
                f"y-box interval matrices ({here.ybox_boxes} y-boxes) + directional B&B on "
                f"those left open ({here.n_boxes - here.ybox_boxes} boxes, inner ball "
                f"r0={num(here.inner_radius, '.2f')}, {mem})"
            )
    skipped = (
        ""
        if an.room_ok
        else "; not attempted: Y_t admissibility or the room of Ass. 7.2/7.3 is not certified"
    )
    if here is not None and here.budget_note:
        skipped += "; " + here.budget_note
    if here is not None and here.fallback_note:
        skipped += "; " + here.fallback_note
    room = "support function + certified room over Y_t"
    return (
        ConditionResult(
            "admissibility",
            "Ass. 9 / Y_t",
            adm.admissible,
            adm.margin_lower,
            adm.method,
            f"sampled min {num(adm.margin_sampled, '.6g')} over {adm.n_samples} samples",
        ),
        ConditionResult(
            "ass7.2_omega_in_Z",
            "Ass. 7.2",
            bool(adm.admissible and an.m72 >= 0),
            an.m72,
            room,
            "s_Omega - sqrt(rho_Omega), units of sqrt(level)",
        ),
        ConditionResult(
            "ass7.3_xf_in_Z",
            "Ass. 7.3",
            bool(adm.admissible and an.m73 >= 0),
            an.m73,
            room,
            "s_f - sqrt(rho), units of sqrt(level)",
        ),
        ConditionResult(
            "ass7.5_invariance",
            "Ass. 7.5",
            bool(inv_ok),
            inv_m,
            why_dir if inv_a < 0 else "analytic",
            f"analytic margin {num(inv_a)}; sqrt(rho) - max ||phi||_P" + skipped,
        ),
        ConditionResult(
            "lyap_decrease",
            "eq. (rnmpct_lyap_ineq)",
            bool(dec_ok),
            dec_m,
            why_dir if dec_a < 0 else "analytic",
            f"analytic margin {num(dec_a)}; -max (dV_f + l)/V_f" + skipped,
        ),
    )


def _certificate(
    design: Design,
    rho: float,
    an: _Analytic,
    conds: tuple[ConditionResult, ...],
    rho_cert: float,
    runs: list[DirectionalCertificate],
    t0: float,
) -> TerminalCertificate:
    """Bundle the results in a :class:`TerminalCertificate`."""
    adm, linear, rem = an.adm, an.linear, an.rem
    n_boxes = adm.n_boxes + linear.n_boxes + rem.n_boxes + sum(r.n_boxes for r in runs)
    ok = all(cd.certified for cd in conds)
    return TerminalCertificate(
        rho=float(rho),
        rho_omega=float(an.rho_omega),
        inflation=float(an.c),
        admissibility_margin=adm.margin_lower,
        admissibility_sampled=adm.margin_sampled,
        room_omega_margin=float(an.m72),
        room_xf_margin=float(an.m73),
        lambda_bar=linear.lambda_bar,
        lambda_sampled=linear.lambda_sampled,
        mu=linear.mu,
        mu_sampled=linear.mu_sampled,
        eta=rem.eta,
        invariance_margin_analytic=float(an.inv_a),
        decrease_margin_analytic=float(an.dec_a),
        invariance_margin=float(conds[3].margin),
        decrease_margin=float(conds[4].margin),
        rho_certified=float(rho_cert),
        rho_design=float(design.level.rho) if design.level is not None else float("nan"),
        certified_admissible=adm.admissible,
        certified_omega_in_Z=conds[1].certified,
        certified_xf_in_Z=conds[2].certified,
        certified_invariance=conds[3].certified,
        certified_decrease=conds[4].certified,
        n_boxes=int(n_boxes),
        seconds=time.perf_counter() - t0,
        method=_METHOD,
        status=(
            "certified"
            if ok
            else "not certified: " + ", ".join(cd.name for cd in conds if not cd.certified)
        ),
        conditions=conds,
        admissibility=adm,
        linear=linear,
        remainder=rem,
        directional=tuple(runs),
    )


def certify_design(
    design: Design,
    plant: Plant,
    *,
    rho: float | None = None,
    max_boxes: int = MAX_BOXES,
    max_trials: int = MAX_TRIALS,
    tol: float = 1e-3,
    search_level: bool = True,
    executor: Executor | None = None,
    steady: ImplicitSteadyState | None = None,
) -> TerminalCertificate:
    """Certify Y_t (Assumption 9) and the terminal ingredients (Assumptions 7.2, 7.3, 7.5
    and eq. (rnmpct_lyap_ineq)) of a design, for every ``y_s ∈ Y_t``.

    Steps: admissibility of Y_t and the room of Ass. 7.2 / 7.3
    (:func:`certify_admissibility`: ``s_Ω ≥ √ρ_Ω``, ``s_f ≥ √ρ``); λ̄, μ
    (:func:`certify_linear`) and η (:func:`certify_remainder`) giving the analytic margins
    ``√ρ − (√λ̄ √ρ_Ω + ½ η ρ_Ω)`` and ``μ − (√λ̄ η √ρ_Ω + ¼ η² ρ_Ω)``; when one of them is
    negative (and the room is certified), the directional branch and bound
    (:func:`certify_terminal`); optionally the largest certified ρ.

    Parameters
    ----------
    design : Design
        Needs ``gain``, ``tubes``, ``setpoints`` (and ``level`` unless ``rho`` is given).
    plant : Plant
        A closed form, or a square steady-state system (``p = m``): then the steady states
        of every y-box come from their Krawczyk enclosures and Ass. 7.5 / eq.
        (rnmpct_lyap_ineq) from the analytic and the y-box certificates (the directional
        one expands the closed form in y). Without either every condition is reported as
        ``"not certified: no closed-form steady state"`` (never a guess).
    rho : float, optional
        Level to check; the design's ``level.rho`` by default.
    max_boxes : int
        Box budget of each directional branch and bound (at ``rho`` and each trial of the
        level search); the admissibility and λ̄, μ keep their own. On the four-tank
        reference the directional certification at the design's ρ takes 124 450 boxes.
    max_trials : int
        Trials of the level search (:func:`~.level.level_search`).
    tol : float
        Relative tolerance of the admissibility / linear bounds against their sampled
        values.
    search_level : bool
        Also search the largest certified ρ (:func:`certified_level`); ``rho_certified``
        is ``nan`` otherwise.
    executor : Executor, optional
        Where the directional branch and bound bounds its boxes
        (:mod:`rnmpct_cli.executor`; default: in this process); the result is the same.
    steady : ImplicitSteadyState, optional
        Without a closed form: the Krawczyk enclosures of the steady states, shared by the
        searches (and with the caller's other certificates); a new one by default.

    Returns
    -------
    TerminalCertificate
    """
    t0 = time.perf_counter()
    if rho is None:
        rho = float(design.level.rho)
    if plant.closed_form is None:
        if plant.p != plant.m:
            return _not_certified(design, rho, NO_CLOSED_FORM, t0)
        if steady is None:
            steady = ImplicitSteadyState(plant)
    else:
        premise = premise_failure(design, plant)
        if premise:
            return _not_certified(design, rho, premise, t0)
    an = _analytic(design, plant, rho, tol, steady)
    runs: list[DirectionalCertificate] = []
    here: DirectionalCertificate | None = None
    if an.room_ok and not (an.inv_a >= 0 and an.dec_a >= 0):
        # the analytic certificate does not hold: the directional branch and bound
        here = certify_terminal(
            design,
            plant,
            rho,
            linear=an.linear,
            max_boxes=max_boxes,
            functions=an.fns,
            executor=executor,
        )
        assert here is not None
        runs.append(here)
    inv_ok = an.inv_a >= 0 or (here is not None and here.invariance_certified)
    dec_ok = an.dec_a >= 0 or (here is not None and here.decrease_certified)
    if not an.room_ok:
        inv_ok = dec_ok = False
    rho_cert = float("nan")
    if search_level:
        if an.room_ok and inv_ok and dec_ok and rho >= room_cap(an.adm, an.c) * (1 - 1e-6):
            rho_cert = rho
        else:
            rho_cert, more = level_search(
                design, plant, an.adm, an.linear, an.fns, max_boxes, max_trials, executor=executor
            )
            runs.extend(more)
            if an.room_ok and inv_ok and dec_ok:
                rho_cert = max(rho_cert, rho)
    conds = _conditions(an, here, bool(inv_ok), bool(dec_ok))
    return _certificate(design, rho, an, conds, rho_cert, runs, t0)
