"""The controller's options, the outcome of one step and its status code."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np


class SolveStatus(enum.IntEnum):
    """Outcome of one :meth:`~rnmpct_cli.control.controller.TrackingMPC.step`.

    An :class:`enum.IntEnum`: the integer value is the code stored in the results file
    (dataset ``status``), so the values are part of the file format and never change.
    """

    SOLVED = 0
    """P_Np(x, y_t) was solved and its solution passed the independent constraint check."""
    FALLBACK_SOLVER_FAILED = 1
    """The solver reported failure (or a failure was injected): shifted previous plan."""
    FALLBACK_CONSTRAINT_VIOLATION = 2
    """The solver claimed success but the point violates a constraint: shifted plan."""
    INFEASIBLE_START = 3
    """Failure with no previous plan: safe action ``clip_U(u_s(y_s*))``."""
    INVALID_INPUT = 4
    """The measured state or the target is not finite, not numeric or of the wrong length:
    safe action ``clip_U(u_s(y_s*))``, plan kept, no solve."""
    FALLBACK_DEADLINE = 5
    """The solve overran the time budget given to
    :meth:`~rnmpct_cli.control.controller.TrackingMPC.step` (``budget``): its point is
    discarded and the shifted plan applied. Without a previous plan there is no certified
    alternative, so a late point is applied (status SOLVED; its ``solve_time`` shows it)."""


#: Status codes that mean "the shifted previous plan (Lemma 1) was applied".
FALLBACK_STATUSES = (
    SolveStatus.FALLBACK_SOLVER_FAILED,
    SolveStatus.FALLBACK_CONSTRAINT_VIOLATION,
    SolveStatus.FALLBACK_DEADLINE,
)

#: The ways of writing the predictions of P_Np (``"staged"``: multiple shooting with y_s
#: copied to every stage, for a structure-exploiting QP; see :mod:`rnmpct_cli.control.ocp`),
#: and ``"rule"``: one of them chosen by :func:`choose_shooting`.
SHOOTING = ("single", "multiple", "staged", "rule")

#: :func:`choose_shooting` keeps single shooting while its dense Hessian of the
#: Lagrangian, (N_p·m + p)² entries, has at most this many.
DENSE_HESSIAN_LIMIT = 1600


def choose_shooting(N: int, m: int, p: int, closed_form: bool, staged_available: bool) -> str:
    """The formulation of P_Np chosen by a work estimate (deterministic: never by a timing).

    Single shooting eliminates the states: its Hessian of the Lagrangian is dense, with
    ``(N m + p)²`` entries, its derivative code grows as N² (four-tank, Hessian and
    Jacobian: 22k instructions at N_p = 4, 234k at 16, 860k at 32, 3.3M at 64; compiling
    860k takes 200 s) and the dense QP (qpOASES) as N³. The staged formulation is linear
    in N (14k, 56k, 112k, 224k instructions; HPIPM's Riccati recursion is linear in N) but
    its interior-point QP costs more per SQP iteration. Measured on the four-tank
    (``benchmarks/bench_controller.py``, median step, load average 6-8, derivatives
    compiled unless said): single vs staged N_p = 4 0.33 vs 0.50 ms, 8 0.46 vs 0.85 ms,
    16 0.70 vs 1.36 ms, 32 21.0 (not compiled) vs 5.6 ms, 64 108 (not compiled) vs 24 ms.
    Hence single shooting while ``(N m + p)² ≤ DENSE_HESSIAN_LIMIT`` (N_p ≤ 19 on the
    four-tank), staged beyond.

    Parameters
    ----------
    N : int
        The horizon N_p.
    m, p : int
        Numbers of inputs and outputs.
    closed_form : bool
        The plant gives g_x, g_u in closed form (the staged formulation needs it).
    staged_available : bool
        The staged QP solver is available (``casadi.has_conic("hpipm")``).

    Returns
    -------
    str
        ``"single"`` or ``"staged"``.
    """
    dense = (N * m + p) ** 2
    if dense <= DENSE_HESSIAN_LIMIT or not (closed_form and staged_available):
        return "single"
    return "staged"


@dataclass(frozen=True)
class ControllerOptions:
    """Solver settings of :class:`~rnmpct_cli.control.controller.TrackingMPC`.

    Attributes
    ----------
    solver : ``"sqpmethod"`` (default) or ``"ipopt"``.
    qpsol : QP solver of ``sqpmethod``; ``"qpoases"`` (default; it copes with the indefinite
        exact Hessian) or another CasADi conic plugin (e.g. ``"qrqp"``).
    qpsol_options : extra options of the QP solver.
    shooting : ``"rule"`` (default: :func:`choose_shooting` decides between ``"single"`` and
        ``"staged"`` by the problem's size; the controller's ``shooting`` attribute holds
        the choice), ``"single"`` (the predicted states x̂ are eliminated), ``"staged"``
        (multiple shooting with y_s carried as a state, solved with HPIPM,
        :mod:`rnmpct_cli.control.ocp`) or ``"multiple"`` (x̂_1..x̂_N are variables, with
        the dynamics as equalities, dense QP). The N·n
        extra variables of multiple shooting make the dense QP of qpOASES, the larger part
        of a step once the derivatives are compiled, slower at every N_p
        (``benchmarks/bench_controller.py``, median step: N_p = 4 0.24 vs 0.17 ms,
        N_p = 16 3.5 vs 1.1 ms); the staged form avoids that with HPIPM. Cold starts go
        to IPOPT, and single shooting lost none of them: on 1160 cold starts (random
        states in X, two designs) both formulations solved exactly the same ones.
    staged_qpsol : QP solver of ``sqpmethod`` in the staged formulation (``"hpipm"``, the
        Riccati-based interior point QP solver of the OCP structure).
    staged_qpsol_options : extra options of that QP solver.
    staged_convexify : ``convexify_strategy`` of ``sqpmethod`` in the staged formulation.
    max_iter : iteration limit of the solver.
    tol : ``tol`` of IPOPT, and of ``sqpmethod`` where ``tol_pr`` / ``tol_du`` is None.
    tol_pr : primal tolerance of ``sqpmethod`` (largest constraint violation at
        convergence). 1e-7, ten times below ``violation_tol``, so that a converged point
        passes the independent check; tighter only costs a second QP (four-tank: 2.24 QPs
        per step at 1e-9, 1.51 at 1e-7, closed loop changed by < 1e-7).
    tol_du : dual (stationarity) tolerance of ``sqpmethod``.
    violation_tol : largest accepted constraint violation of a returned point, in the
        units of each constraint (states, inputs, the V_f level, the rows of A y ≤ b).
    shift_warm_start : warm start from the shifted previous solution (True) or from the
        previous solution as it is (False).
    rescue_with_ipopt : when the SQP solve fails, retry once with IPOPT from the same guess
        (IPOPT backtracks on evaluation errors such as a NaN at a trial point) before
        falling back on the shifted plan or declaring :attr:`SolveStatus.INFEASIBLE_START`.
        A cold start (no previous plan) goes to IPOPT directly.
    rescue_max_iter : iteration limit of that IPOPT (a state outside the feasible region
        costs this many iterations per sample until it enters it).
    phase1_margin : before an IPOPT cold start (no previous plan) in single shooting,
        solve the phase-1 problem (:func:`rnmpct_cli.control.solver.make_phase1`: the
        least largest constraint violation s*, warm-started from the previous sample's
        phase-1 point while the start stays infeasible); when s* exceeds this margin (in
        the units of the constraints) the step is INFEASIBLE_START without IPOPT, else
        IPOPT runs exactly as without it. Like IPOPT's own infeasibility detection this is
        a local test. Four-tank, paper's x0: s* = 0.20, 0.16, …, 0.006 on the 7 infeasible
        samples and 0 on the first feasible one; 1.5-3.5 ms instead of 13-19 ms of IPOPT.
        ``None``: off (IPOPT on every cold start).
    convexify : ``convexify_strategy`` of ``sqpmethod``: ``"none"`` (default),
        ``"regularize"``, ``"eigen-clip"`` or ``"eigen-reflect"``.
    compile : compile the derivative functions the solvers evaluate every iteration
        (Hessian of the Lagrangian, Jacobians) to C, cached on disk per machine: bit-for-bit
        the same values, about 6 times faster. Any size is compiled: a library in the cache
        is loaded at construction; otherwise a background process compiles it (four-tank,
        gcc -O1: 22k instructions 2.4 s, staged N_p = 16 (56k) 15 s, N_p = 32 (112k) 32 s)
        while the uncompiled functions serve, and it is swapped in at the next
        :meth:`~rnmpct_cli.control.controller.TrackingMPC.reset` after it is ready
        (``compile_state``, ``wait_compiled``). Without a C compiler the uncompiled
        functions are used (the controller's ``compiled`` attribute says which).
    """

    solver: str = "sqpmethod"
    qpsol: str = "qpoases"
    qpsol_options: dict[str, Any] = field(default_factory=dict)
    shooting: str = "rule"
    staged_qpsol: str = "hpipm"
    staged_qpsol_options: dict[str, Any] = field(default_factory=dict)
    staged_convexify: str = "none"
    max_iter: int = 50
    tol: float = 1e-9
    tol_pr: float | None = 1e-7
    tol_du: float | None = 1e-6
    violation_tol: float = 1e-6
    shift_warm_start: bool = True
    rescue_with_ipopt: bool = True
    rescue_max_iter: int = 40
    phase1_margin: float | None = 1e-4
    convexify: str = "none"
    compile: bool = True

    def validate(self) -> None:
        """Raise ValueError on an unknown ``solver`` or ``shooting``."""
        if self.solver not in ("sqpmethod", "ipopt"):
            raise ValueError(f"unknown solver {self.solver!r} (sqpmethod or ipopt)")
        if self.shooting not in SHOOTING:
            raise ValueError(
                f"unknown shooting {self.shooting!r} (single, multiple, staged or rule)"
            )


@dataclass(frozen=True, eq=False)
class StepResult:
    """The outcome of one sample.

    Attributes
    ----------
    u : (m,) applied input ``u = K (x − x_s) + v_0`` (projected on U).
    y_s, x_s, u_s : (p,), (n,), (m,) artificial steady output, state and input.
    v : (N_p, m) the applied plan ``v_0 .. v_{N_p−1}``.
    x_pred : (N_p+1, n) its nominal prediction ``x̂_0 = x, …, x̂_N`` (re-simulated with
        ``f(·, ·, 0)``, not the solver's shooting states).
    status : :class:`SolveStatus`.
    iterations : solver iterations of this step (0 when no solve ran; a repeated IPOPT
        cold start, looked up rather than solved again, reports those of the solve it
        repeats).
    solve_time : wall-clock seconds of the solver call(s) of this step (incl. the check).
    max_violation : largest violation of the constraints of P_Np by the applied plan at
        this ``x`` (≤ 0: strictly feasible); ``inf`` for a safe action without a plan.
    cost : the objective of P_Np at the applied plan (``nan`` for a safe action).
    message : the solver's return status or the reason of a fallback.
    """

    u: np.ndarray
    y_s: np.ndarray
    x_s: np.ndarray
    u_s: np.ndarray
    v: np.ndarray
    x_pred: np.ndarray
    status: SolveStatus
    iterations: int
    solve_time: float
    max_violation: float
    cost: float
    message: str = ""


class StepBrief(NamedTuple):
    """What a closed loop records of one sample (:meth:`TrackingMPC.step_brief`): the
    fields of the same names of the :class:`StepResult` (a tuple: cheap to make per sample).

    Attributes
    ----------
    u : (m,) applied input (projected on U).
    y_s : (p,) artificial steady output of the applied plan.
    status : :class:`SolveStatus`.
    iterations : solver iterations of this step.
    solve_time : wall-clock seconds of the solver call(s) of this step.
    """

    u: np.ndarray
    y_s: np.ndarray
    status: SolveStatus
    iterations: int
    solve_time: float


__all__ = [
    "DENSE_HESSIAN_LIMIT",
    "FALLBACK_STATUSES",
    "SHOOTING",
    "ControllerOptions",
    "SolveStatus",
    "StepBrief",
    "StepResult",
    "choose_shooting",
]
