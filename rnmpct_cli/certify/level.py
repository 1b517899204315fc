"""The largest certified level ρ of the terminal set (Assumptions 7.2, 7.3, 7.5 and
eq. (rnmpct_lyap_ineq) for every ``y_s ∈ Y_t``).

The room conditions cap ρ at ``min(s_f², (s_Ω − c)²)`` (:func:`~.admissibility.room_cap`);
below the cap, ρ is found by a downward scan and a bisection in log ρ, each trial a
:func:`~.terminal.certify_terminal` run. The set of certified ρ need not be an interval
(on the four-tank design Ass. 7.5 fails below ≈ 0.78 ρ_design, because the inflation c of Ω
does not shrink with ρ), hence the scan. Its length is counted in trials and each trial in
boxes (never in seconds), so the level found is the same on any machine.
"""

from __future__ import annotations

import math

from ..design.types import Design, terminal_inflation
from ..executor import Executor
from ..model.plant import Plant
from .admissibility import AdmissibilityCertificate, certify_admissibility, room_cap
from .implicit import ImplicitSteadyState, TerminalIngredients, design_terminal_functions
from .linear import LinearCertificate, certify_linear
from .steady_state import premise_failure
from .terminal import MAX_BOXES, DirectionalCertificate, certify_terminal

#: trials of one level search: room for a scan of nine levels (the room cap down to 0.9^8 of
#: it) and its three bisection steps (the reference four-tank design certifies at the cap,
#: in one trial)
MAX_TRIALS = 12


def level_search(
    design: Design,
    plant: Plant,
    adm: AdmissibilityCertificate,
    linear: LinearCertificate,
    fns: TerminalIngredients,
    max_boxes: int = MAX_BOXES,
    max_trials: int = MAX_TRIALS,
    factor: float = 0.9,
    bisections: int = 3,
    executor: Executor | None = None,
) -> tuple[float, list[DirectionalCertificate]]:
    """Scan ρ down from the room cap by ``factor`` until Ass. 7.5 and eq. (rnmpct_lyap_ineq)
    are certified, then bisect (in log ρ) towards the last failure; at most ``max_trials``
    trials in all.

    Parameters
    ----------
    design : Design
        Needs ``gain``, ``tubes`` and ``setpoints``.
    plant : Plant
        A closed form, or a square steady-state system (Krawczyk enclosures).
    adm : AdmissibilityCertificate
        Gives the room cap (:func:`~.admissibility.room_cap`).
    linear : LinearCertificate
        λ̄, μ and the y-boxes, reused by every trial.
    fns : TerminalFunctions or ImplicitMatrices
        Reused by every trial (with its caches).
    max_boxes : int
        Box budget of each trial (:func:`~.terminal.certify_terminal`).
    max_trials : int
        Trials of the scan and the bisection together.
    factor : float
        Ratio of two levels of the scan.
    bisections : int
        Bisection steps after the scan.
    executor : Executor, optional
        Where the directional branch and bound bounds its boxes
        (:mod:`rnmpct_cli.executor`; default: in this process); the result is the same.

    Returns
    -------
    rho : float
        The largest certified ρ (0.0 if none).
    runs : list of DirectionalCertificate
        The certificates computed.
    """
    runs: list[DirectionalCertificate] = []
    top = room_cap(adm, terminal_inflation(design))
    if top <= 0:
        return 0.0, runs

    def attempt(level: float) -> bool:
        cert = certify_terminal(
            design,
            plant,
            level,
            linear=linear,
            max_boxes=max_boxes,
            functions=fns,
            executor=executor,
        )
        assert cert is not None
        runs.append(cert)
        return cert.invariance_certified and cert.decrease_certified

    level, failed = top, None
    while len(runs) < max_trials and level > top * 1e-3:
        if attempt(level):
            break
        if runs and runs[-1].refuted == "invariance" and level < top * factor**2:
            return 0.0, runs  # Ass. 7.5 fails below some level: smaller levels fail too
        failed, level = level, level * factor
    else:
        return 0.0, runs
    best = level
    if failed is None:
        return best, runs
    lo, hi = best, failed
    for _ in range(bisections):
        if len(runs) >= max_trials:
            break
        mid = math.sqrt(lo * hi)
        if attempt(mid):
            lo = best = mid
        else:
            hi = mid
    return float(best), runs


def certified_level(
    design: Design,
    plant: Plant,
    *,
    max_boxes: int = MAX_BOXES,
    max_trials: int = MAX_TRIALS,
    tol: float = 1e-3,
    executor: Executor | None = None,
    steady: ImplicitSteadyState | None = None,
) -> float:
    """The largest ρ at which Ass. 7.2, 7.3 (certified room over Y_t), 7.5 and
    eq. (rnmpct_lyap_ineq) are all certified for every ``y_s ∈ Y_t``; ``0.0`` if none.

    The room conditions cap ρ at ``min(s_f², (s_Ω − c)²)``
    (:func:`~.admissibility.room_cap`); below the cap the level is found by a downward scan
    (factor 0.9) and bisection, each trial a :func:`certify_terminal` run (the certified set
    of ρ need not be an interval: on the four-tank design Ass. 7.5 itself fails below
    ≈ 0.78 ρ_design, because the inflation c of Ω does not shrink with ρ).

    Parameters
    ----------
    design : Design
        Needs ``gain``, ``tubes`` and ``setpoints``.
    plant : Plant
        A closed form, or a square steady-state system (``p = m``: Krawczyk enclosures).
    max_boxes : int
        Box budget of each directional trial (the admissibility and λ̄, μ keep their own).
    max_trials : int
        Trials of the level search (scan and bisection).
    tol : float
        Relative tolerance of the admissibility bounds against their sampled values.
    executor : Executor, optional
        Where the directional branch and bound bounds its boxes
        (:mod:`rnmpct_cli.executor`; default: in this process); the result is the same.
    steady : ImplicitSteadyState, optional
        Without a closed form: the Krawczyk enclosures of the steady states, shared with
        the caller's other certificates.

    Returns
    -------
    float
        The largest certified ρ, ``0.0`` if none (or without a closed-form steady state
        when ``p != m``).
    """
    if plant.closed_form is not None and premise_failure(design, plant):
        return 0.0
    if plant.closed_form is None and steady is None and plant.p == plant.m:
        steady = ImplicitSteadyState(plant)
    adm = certify_admissibility(design, plant, tol=tol, steady=steady)
    if adm is None or not adm.admissible:
        return 0.0
    fns = design_terminal_functions(design, plant, steady)
    assert fns is not None
    linear = certify_linear(design, plant, functions=fns)
    assert linear is not None
    rho, _ = level_search(design, plant, adm, linear, fns, max_boxes, max_trials, executor=executor)
    return rho
