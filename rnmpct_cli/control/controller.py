"""The robust MPC for tracking: P_Np(x, y_t) solved every sample, with its fallback.

The problem (:mod:`.ocp`) is built ONCE as a ``casadi.nlpsol`` with parameters
``(x, y_t)``; :meth:`TrackingMPC.step` only evaluates it. By default the solver is
``sqpmethod`` with qpOASES and the exact Hessian of the Lagrangian, warm-started from the
shifted previous solution, primal (``x0``) and dual (``lam_x0``, ``lam_g0``);
``solver="ipopt"`` is the documented alternative (primal warm start only). The solver and
the independent check (:mod:`.check`) are one CasADi function evaluated in place
(:mod:`.solver`, :class:`~.jit.InPlace`). A point is accepted only when
``solver.stats()['success']`` holds AND its largest violation is at most
``violation_tol``; the applied input ``u = K (x − x_s) + v_0`` is then projected on U,
which moves it by at most that tolerance.

Fallback (Lemma 1, :mod:`.fallback`): when the solve fails or is rejected, the controller
applies the shifted previous plan ``(v_1, …, v_{N_p−1}, u_s(y_s))`` with the SAME ``y_s``,
its prediction recomputed from the measured ``x``. With no previous plan (the first sample
after construction or :meth:`TrackingMPC.reset`) a failed cold start is retried once with
IPOPT (in single shooting, first a phase-1 problem: when the least largest constraint
violation it finds exceeds ``options.phase1_margin`` IPOPT is not run); if that fails too
the status is :attr:`SolveStatus.INFEASIBLE_START` and the safe action is
``u = clip_U(u_s(y_s*))``, the steady input of the best admissible output
``y_s* = argmin_{y ∈ Y_t} ‖y − y_t‖²_T``. :meth:`TrackingMPC.step` never raises on a
solver problem or a bad measurement (wrong length, not numeric, not finite: status
INVALID_INPUT) and never returns NaN. Given a time ``budget`` it discards a point found
too late and falls back as for a failed solve (FALLBACK_DEADLINE).
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import NamedTuple

import casadi as ca
import numpy as np

from ..design.types import Design, require
from ..model.plant import Plant, build_plant, steady_state
from .check import PlanChecker, build_check
from .fallback import Plan, SampleDeadline, shifted_corrections
from .jit import BackgroundCompile, CompileState, InPlace, quiet_stdout
from .layout import OcpLayout, shift_stages
from .ocp import OcpData, build_nlp
from .projection import project_to_polytope
from .solver import (
    Phase1,
    derivative_functions,
    make_solver,
    raw_derivatives,
    raw_objective,
    wrap_step,
)
from .types import ControllerOptions, SolveStatus, StepBrief, StepResult, choose_shooting

#: IPOPT cold starts remembered by :meth:`TrackingMPC._call` (the oldest is dropped).
_MEMO_SIZE = 16

_F64 = np.dtype(np.float64)
_SOLVED = int(SolveStatus.SOLVED)


class _Solve(NamedTuple):
    """The unpacked output of one wrapped solver call (a tuple: cheap to make per step)."""

    ok: bool
    success: bool
    z: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    plan: Plan | None
    violation: float
    cost: float
    u: np.ndarray
    iterations: int
    seconds: float
    message: str


@dataclass
class _Timing:
    """Wall-clock samples (seconds) of the solver calls and of the whole steps."""

    solve: list[float] = field(default_factory=list)
    step: list[float] = field(default_factory=list)


def _brief(res: StepResult) -> StepBrief:
    """What :meth:`TrackingMPC.step_brief` returns of a full result."""
    return StepBrief(res.u, res.y_s, res.status, res.iterations, res.solve_time)


def _failed_solve(seconds: float, message: str) -> _Solve:
    empty = np.zeros(0)
    return _Solve(False, False, empty, empty, empty, None, np.inf, np.nan, empty, 0, seconds,
                  message)  # fmt: skip


class TrackingMPC:
    """The robust MPC for tracking of a :class:`~rnmpct_cli.design.types.Design`.

    At every sample it solves the online problem P_Np(x, y_t) of the paper (section 3,
    :mod:`rnmpct_cli.control.ocp`), with ``x̂_0 = x``, ``u_j = K (x̂_j − x_s) + v_j``,
    ``x̂_{j+1} = f(x̂_j, u_j, 0)`` and ``(x_s, u_s) = (g_x(y_s), g_u(y_s))``::

        min_{v, y_s}  Σ_{j<N} ‖x̂_j − x_s‖²_Q + ‖v_j − u_s‖²_R + ‖x̂_N − x_s‖²_P + ‖y_s − y_t‖²_T
        s.t.          (x̂_j, u_j) ∈ Z_π(j),   ‖x̂_N − x_s‖²_P ≤ ρ,   A y_s ≤ b,

    and applies ``u = K (x − x_s) + v_0``; when the solve fails it applies the shifted plan
    of Lemma 1 (:mod:`rnmpct_cli.control.fallback`).

    Parameters
    ----------
    design : Design
        A design with ``gain`` (K (m,n), P (n,n)), ``tubes`` (x_lo, x_hi (N_p+1,n), u_lo,
        u_hi (N_p+1,m); the horizon N_p is ``tubes.horizon``), ``setpoints.polytope``
        (A (k,p), b (k,), vertices) and ``level.rho``.
    plant : Plant, optional
        The plant of ``design.spec`` (built when omitted).
    options : ControllerOptions, optional
        Solver settings.
    fail_at : iterable of int
        Step indices (0-based, counted since construction or :meth:`reset`) at which the
        solve is skipped and treated as failed, to test the fallback.

    Raises
    ------
    ValueError
        Unknown options, or ``shooting="staged"`` for a plant without a closed form of
        g_x, g_u.

    Notes
    -----
    The NLP is built once in the constructor; :meth:`step` only evaluates it. With the
    default ``shooting="rule"`` the formulation (single shooting + qpOASES, or the staged
    multiple shooting + HPIPM) is chosen by
    :func:`~rnmpct_cli.control.types.choose_shooting` from N_p, m and p; the attribute
    ``shooting`` holds the choice. The derivative functions are compiled in the background
    when they are not in the cache yet (``compile_state``, ``wait_compiled``). The
    controller is stateful (warm starts, the previous plan, the step counter): call
    :meth:`reset` before a new closed-loop run. Not thread-safe, and not even two
    instances in two threads of one process: CasADi's symbolic layer and IPOPT's MUMPS
    keep process-wide state, so concurrent construction or solves can crash the process.
    Run controllers in parallel in separate processes (as ``run_sweep`` does), or
    serialise their calls with one lock.
    """

    def __init__(
        self,
        design: Design,
        plant: Plant | None = None,
        options: ControllerOptions | None = None,
        *,
        fail_at: Iterable[int] = (),
    ) -> None:
        require(design, "gain", "tubes", "setpoints", "level")
        self.design = design
        self.plant = plant if plant is not None else build_plant(design.spec)
        self.options = options if options is not None else ControllerOptions()
        self.options.validate()
        spec = design.spec
        self.n, self.m, self.p = spec.n, spec.m, spec.p
        self.data = OcpData.from_design(design)
        self.N = self.data.N
        closed_form = self.plant.closed_form is not None
        self.shooting = self.options.shooting
        """The formulation in use: ``"single"``, ``"multiple"`` or ``"staged"``."""
        if self.shooting == "rule":
            self.shooting = choose_shooting(
                self.N, self.m, self.p, closed_form, ca.has_conic(self.options.staged_qpsol)
            )
        if self.shooting == "staged" and not closed_form:
            raise ValueError("shooting='staged' needs a closed form of g_x, g_u in the spec")
        self.layout = OcpLayout.build(
            self.n, self.m, self.p, self.N, self.data.A.shape[0],
            multiple=self.shooting == "multiple", closed_form=closed_form,
            staged=self.shooting == "staged",
        )  # fmt: skip
        o = self.layout.out.slices
        # where _run reads the blocks of the wrapped call's output (looked up once)
        zl, z0 = self.layout.z.slices, o["z"].start
        self._out_at = (o["z"], o["lam_x"], o["lam_g"], o["x_s"], o["u_s"],
                        o["violation"].start, o["cost"].start, o["u0"], o["x_pred"],
                        slice(z0 + zl["v"].start, z0 + zl["v"].stop),
                        slice(z0 + zl["y_s"].start, z0 + zl["y_s"].stop))  # fmt: skip
        self._fun_arg: dict[str, np.ndarray] = {}
        self.fail_at = {int(k) for k in fail_at}
        self.timing = _Timing()
        self._called: set[str] = set()
        self._memo: dict[bytes, tuple[np.ndarray, bool, int, str]] = {}
        self._checker = PlanChecker(build_check(self.data, self.plant), self.N, self.n)
        self.nlp = build_nlp(self.data, self.plant, self.layout)
        hess, jac = raw_derivatives(self.nlp, self.options)
        # the check is compiled with the derivatives (one library): every step evaluates it
        # inside the wrapped call (four-tank: 15 -> 3.4 us a call, the same values); so is
        # the problem function sqpmethod evaluates in its line search (18 -> 3 us a call),
        # with its reverse derivative (the library's adj1_nlp_fg: sqpmethod builds the
        # gradient of the Lagrangian from it, never evaluated in a solve)
        fg = raw_objective(self.nlp, self.options)
        funs = [hess, jac, self._checker.function, fg, fg.reverse(1)]
        self._compile = BackgroundCompile(funs) if self.options.compile else None
        fast = self._compile.result() if self._compile is not None else None
        self._derivatives = derivative_functions(*(fast or funs)[:2], self.layout)
        if fast is not None:
            self._derivatives = derivative_functions(*fast[:2], self.layout, fg=fast[3])
        if fast is not None:
            self._checker = PlanChecker(fast[2], self.N, self.n)
        self.compiled = fast is not None
        """True when the solvers evaluate compiled derivative functions (and check)."""
        self.solver: ca.Function
        self._fun: InPlace
        self._fun_ipopt: InPlace | None = None
        self._p1_memo: dict[bytes, tuple[np.ndarray, int]] = {}
        self._cold_memo: dict[bytes, np.ndarray] = {}
        # the safe action's steady state by target: a function of y_t and the design only,
        # kept across runs (bounded, as the memos above)
        self._safe_cache: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._p1: Phase1 | None = None  # the phase-1 problem, built on first use
        self.reset()

    # ------------------------------------------------------------------ state

    def _new_solver(self, which: str) -> InPlace:
        """A fresh solver instance (deterministic) and its wrapped call."""
        solver = make_solver(which, self.nlp, self.options, self._derivatives)
        fun = wrap_step(solver, self.nlp, self.layout, self._checker.function, self.plant)
        if which == self.options.solver:
            self.solver = solver
            self._fun_arg = self.layout.arg.split(fun.ins[0])  # views (_call_warm)
            self._warm_views = self._stage_views(self._fun_arg)
        self._called.discard(fun.name())
        return fun

    @property
    def compile_state(self) -> CompileState | None:
        """The state of the compilation of the derivative functions (None: ``compile`` off).

        The library is compiled by a background process when it is not in the cache yet
        (:class:`~rnmpct_cli.control.jit.BackgroundCompile`, any size); until it is READY
        the solvers evaluate the uncompiled functions, which give the same values bit for
        bit, only slower. It is swapped in by the first :meth:`reset` after it is ready (a
        run never changes solver instance on the way), or by :meth:`wait_compiled`.
        """
        return self._compile.state if self._compile is not None else None

    def _swap_compiled(self, wait: bool = False) -> bool:
        """Take the compiled derivative functions if they are ready; True when swapped."""
        if self.compiled or self._compile is None:
            return False
        fast = self._compile.result(wait=wait)
        if fast is None:
            return False
        self._derivatives = derivative_functions(*fast[:2], self.layout, fg=fast[3])
        self._checker = PlanChecker(fast[2], self.N, self.n)
        self.compiled = True
        self._fun_ipopt = None  # rebuilt on first use, from the compiled functions
        self._memo.clear()
        return True

    def wait_compiled(self) -> bool:
        """Block until the background compilation has finished, swap the compiled
        functions in and :meth:`reset`; returns :attr:`compiled`."""
        self._swap_compiled(wait=True)
        self.reset()
        return self.compiled

    def reset(self) -> None:
        """Start a new run: clear warm starts, the previous plan, injected failures and the
        step counter, and give the solver fresh memory (from the compiled derivative
        functions once their background compilation is ready, :attr:`compile_state`).

        qpOASES hot-starts every QP from the previous QP's working set, also across calls,
        so its round-off depends on everything solved before. A fresh ``sqpmethod``
        instance (from the derivative functions generated once in the constructor, a few
        ms) makes every run a function of its own data only: bit-for-bit reproducible
        whichever worker runs it and after what.
        """
        swapped = self._swap_compiled()
        if self.options.solver == "sqpmethod" or not hasattr(self, "solver") or swapped:
            self._fun = self._new_solver(self.options.solver)
            if self.options.solver == "ipopt":
                self._fun_ipopt = self._fun
                self._memo.clear()
        self._p1_z: np.ndarray | None = None  # the last phase-1 point of this run
        self._p1_fun: InPlace | None = None  # this run's phase-1 solver (fresh memory)
        self._plan: Plan | None = None
        self._z: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._k = 0
        self._force = 0

    def force_failure(self, count: int = 1) -> None:
        """Treat the next ``count`` solves as failed (to test the fallback).

        Parameters
        ----------
        count : int
            Number of solves to skip, from the next step on.
        """
        self._force += int(count)

    @property
    def step_index(self) -> int:
        """Index of the next step since construction / :meth:`reset`."""
        return self._k

    def timing_stats(self) -> dict[str, float]:
        """Count, median, 95th percentile and mean of the solver call and of the whole step
        (seconds), over every step since construction (``timing`` holds the samples)."""
        out: dict[str, float] = {"count": float(len(self.timing.step))}
        for key, vals in (("solve", self.timing.solve), ("step", self.timing.step)):
            a = np.asarray(vals, dtype=float)
            out[f"{key}_median"] = float(np.median(a)) if a.size else float("nan")
            out[f"{key}_p95"] = float(np.percentile(a, 95)) if a.size else float("nan")
            out[f"{key}_mean"] = float(a.mean()) if a.size else float("nan")
        return out

    # ------------------------------------------------------------------ evaluation helpers

    def steady(self, y_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The steady state of an output: ``(x_s, u_s) = (g_x(y_s), g_u(y_s))`` (Assumption 3).

        Parameters
        ----------
        y_s : (p,)
            A steady output.

        Returns
        -------
        ((n,), (m,)) arrays: the closed form of the spec, else the plant's Newton solution
        (NaN when none is found).
        """
        y_s = np.asarray(y_s, dtype=float).reshape(-1)
        if self.layout.closed_form:
            xs, us = self.plant.closed_form(y_s)
            return np.asarray(xs, float).reshape(-1), np.asarray(us, float).reshape(-1)
        ss = steady_state(self.plant, y_s[None, :])
        if not ss.ok[0]:
            return np.full(self.n, np.nan), np.full(self.m, np.nan)
        return ss.x[0], ss.u[0]

    def best_steady_output(self, y_t: np.ndarray) -> np.ndarray:
        """The best admissible steady output ``y_s* = argmin_{y ∈ Y_t} (y − y_t)ᵀ T (y − y_t)``.

        Parameters
        ----------
        y_t : (p,)
            The target.

        Returns
        -------
        (p,) array (:func:`~rnmpct_cli.control.projection.project_to_polytope`).
        """
        return project_to_polytope(self.data.A, self.data.b, self.data.T, y_t)

    # ------------------------------------------------------------------ warm starts

    def _ipopt(self) -> InPlace:
        """The wrapped IPOPT solver (built on first use)."""
        if self._fun_ipopt is None:
            self._fun_ipopt = self._new_solver("ipopt")
            self._memo.clear()
        return self._fun_ipopt

    def _guess(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Initial guess (primal, lam_x, lam_g) for this solve: the shifted previous
        solution (its last correction ``u_s``, the multipliers of v zeroed), or a cold one."""
        if self._plan is None or self._z is None:
            return self._cold_guess(x), np.zeros(self.layout.z.size), np.zeros(self.layout.g.size)
        z = self._z.copy()
        lx = self._lam_x.copy()
        lg = self._lam_g.copy()
        self._shift(z, lx, lg)
        return z, lx, lg

    def _shift(self, z: np.ndarray, lx: np.ndarray, lg: np.ndarray) -> None:
        """Shift a previous solution ``z`` and its duals ``lx``, ``lg`` one stage on, in place
        (with ``options.shift_warm_start``; else leave them)."""
        if not self.options.shift_warm_start:
            return
        assert self._plan is not None
        zl = self.layout.z
        shift_stages(z[zl["v"]], self.N, self._plan.u_s)
        lx[zl["v"]] = 0.0
        if self.layout.multiple:
            shift_stages(z[zl["x_hat"]], self.N)
        self.layout.shift_duals(lx, lg)

    def _stage_views(
        self, a: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
        """``(v (N, m), lam_x of v, the other stage-wise blocks as (N, ·))``: views of the
        solver's input blocks ``a`` that :meth:`_shift` moves, for :meth:`_call_warm`."""
        zl, gl, N = self.layout.z, self.layout.g, self.N
        z, lx, lg = a["z"], a["lam_x"], a["lam_g"]
        blocks = []
        if self.layout.multiple:
            blocks += [z[zl["x_hat"]], lx[zl["x_hat"]]]
        if self.layout.staged:
            blocks += [lx[zl["y_s_copies"]], lg[gl["copies"]]]
        blocks += [lg[self.layout.state_rows()], lg[gl["inputs"]]]

        def rows(a: np.ndarray) -> np.ndarray:
            view = a.view()
            view.shape = (N, -1)  # raises rather than copy: the views write into ``a``
            return view

        return rows(z[zl["v"]]), lx[zl["v"]], tuple(rows(b) for b in blocks)

    def _cold_guess(self, x: np.ndarray) -> np.ndarray:
        """y_s: the current output projected on Y_t (pulled 2 % toward its centre); v_j = u_s;
        x̂ by the prestabilised nominal rollout, clipped to X. A function of ``x`` and the
        design only, remembered by ``x`` (every run of a sweep starts at the same x0)."""
        key = x.tobytes()
        z = self._cold_memo.get(key)
        if z is None:
            z = self._cold_guess_at(x)
            if len(self._cold_memo) >= _MEMO_SIZE:  # bounded: drop the oldest entry
                del self._cold_memo[next(iter(self._cold_memo))]
            self._cold_memo[key] = z
        return z.copy()

    def _cold_guess_at(self, x: np.ndarray) -> np.ndarray:
        """The cold guess of :meth:`_cold_guess`, computed."""
        d = self.data
        u_mid = 0.5 * (d.u_min + d.u_max)
        y_now = np.asarray(self.plant.h(x, u_mid), float).reshape(-1)
        centre = d.vertices.mean(axis=0)
        ys = project_to_polytope(d.A, d.b, np.eye(self.p), y_now)
        ys = ys + 0.02 * (centre - ys)
        xs, us = self.steady(ys)
        if not (np.isfinite(xs).all() and np.isfinite(us).all()):
            ys = centre
            xs, us = self.steady(ys)
        v = np.tile(us, (self.N, 1))
        xp = self._checker.evaluate(x, v, ys, xs, us, ys).x_pred
        xp = np.where(np.isfinite(xp), xp, xs)
        return self.layout.pack(v, np.clip(xp[1:], d.x_min, d.x_max), ys, xs, us)

    # ------------------------------------------------------------------ the solve

    def _evaluate(self, fun: InPlace, key: bytes | None) -> tuple[np.ndarray, bool, int, str]:
        """``fun`` at its current input: ``(out, success, iterations, return status)``.

        IPOPT keeps nothing from one call to the next, so the same input gives the same
        output, bit for bit: a repeated cold start (every run of a sweep begins at the same
        x0 and y_t) is looked up by ``key`` instead of solved again. sqpmethod is not
        memoised (``key`` None: its qpOASES hot start depends on the previous QP)."""
        if key is not None and key in self._memo:
            out, success, iters, message = self._memo[key]
            return out.copy(), success, iters, message
        if fun.name() not in self._called:  # qpOASES prints its banner on its first QP
            self._called.add(fun.name())
            with quiet_stdout():
                fun()
        else:
            fun()
        out = fun.outs[0].copy()
        st = fun.stats()
        result = (out, bool(st.get("success", False)), int(st.get("iter_count", 0)),
                  str(st.get("return_status", "")))  # fmt: skip
        if key is not None:
            if len(self._memo) >= _MEMO_SIZE:  # bounded: drop the oldest entry
                del self._memo[next(iter(self._memo))]
            self._memo[key] = (out.copy(), *result[1:])
        return result

    def _call(
        self,
        fun: InPlace,
        guess: tuple[np.ndarray, np.ndarray, np.ndarray],
        x: np.ndarray,
        y_t: np.ndarray,
    ) -> _Solve:
        """One wrapped solver call from ``guess = (z0, lam_x0, lam_g0)``; never raises."""
        np.concatenate((*guess, x, y_t), out=fun.ins[0])  # the blocks of layout.arg, in order
        return self._run(fun)

    def _call_warm(self, x: np.ndarray, y_t: np.ndarray) -> _Solve:
        """``_call(self._fun, self._guess(x), x, y_t)`` with a previous solution: the same
        shifted guess, written straight into the solver's input (no copies)."""
        a = self._fun_arg
        a["z"][:] = self._z
        a["lam_x"][:] = self._lam_x
        a["lam_g"][:] = self._lam_g
        if self.options.shift_warm_start:  # _shift, on views prepared once per solver
            v, lam_v, blocks = self._warm_views
            v[:-1] = v[1:]
            v[-1] = self._plan.u_s
            lam_v[:] = 0.0
            for b in blocks:
                b[:-1] = b[1:]
        a["x"][:] = x
        a["y_t"][:] = y_t
        return self._run(self._fun)

    def _run(self, fun: InPlace) -> _Solve:
        """``fun`` at the input written in ``fun.ins[0]``, unpacked; never raises."""
        key = fun.ins[0].tobytes() if fun is self._fun_ipopt else None
        t0 = time.perf_counter()
        try:
            out, success, iters, message = self._evaluate(fun, key)
        except Exception as exc:  # a solver or CasADi error: a failed solve
            message = f"solver error: {str(exc).splitlines()[0][:200]}"
            return _failed_solve(time.perf_counter() - t0, message)
        dt = time.perf_counter() - t0
        o_z, o_lx, o_lg, o_xs, o_us, o_viol, o_cost, o_u0, o_xp, o_v, o_ys = self._out_at
        viol, cost = float(out[o_viol]), float(out[o_cost])
        finite = bool(np.isfinite(out).all())
        if not finite:
            viol = float("inf")
        z = out[o_z]
        v = out[o_v].reshape(self.N, self.m)  # out is this call's own copy: views suffice
        plan = Plan(v, out[o_ys], out[o_xs], out[o_us], out[o_xp].reshape(self.N + 1, self.n))
        ok = success and finite and viol <= self.options.violation_tol
        return _Solve(ok, success, z, out[o_lx], out[o_lg], plan, viol, cost, out[o_u0], iters,
                      dt, message)  # fmt: skip

    def _solve(self, x: np.ndarray, y_t: np.ndarray) -> tuple[_Solve, SolveStatus, int, float, str]:
        """Solve P_Np(x, y_t), with the IPOPT rescue: the solve, the status a failure would
        have, and the iterations, seconds and message of all the calls. Cold starts go to
        IPOPT directly: it copes with the poor initial guess far better than the SQP with
        an indefinite Hessian."""
        rescue = self.options.rescue_with_ipopt and self.options.solver != "ipopt"
        if self._plan is None and rescue:
            # the cold guess only where it is used: the run's first phase-1 start, IPOPT
            z0 = self._cold_guess(x) if self._p1_z is None else None
            infeasible, p_it, p_dt, p_msg = self._phase1(z0, x, y_t)
            if infeasible:
                reason = SolveStatus.FALLBACK_SOLVER_FAILED
                return _failed_solve(p_dt, p_msg), reason, p_it, p_dt, p_msg
            guess = self._guess(x)
            guess_z = guess[0]
            sol = self._call(self._ipopt(), guess, x, y_t)
            sol = sol._replace(seconds=sol.seconds + p_dt, iterations=sol.iterations + p_it)
            rescue = False
        elif self._plan is not None and self._z is not None:
            guess_z = self._fun_arg["z"]  # this call's z0 (a view: the buffer outlives a swap)
            sol = self._call_warm(x, y_t)
        else:
            guess = self._guess(x)
            guess_z = guess[0]
            sol = self._call(self._fun, guess, x, y_t)
        return self._settle(sol, guess_z, rescue, x, y_t)

    def _settle(
        self, sol: _Solve, guess_z: np.ndarray, rescue: bool, x: np.ndarray, y_t: np.ndarray
    ) -> tuple[_Solve, SolveStatus, int, float, str]:
        """The rest of :meth:`_solve` after its first call ``sol`` (from the guess whose
        primal part is ``guess_z``): the status a failure would have, the fresh SQP instance
        after an evaluation error and the IPOPT rescue (when ``rescue``)."""
        iters, dt, msg = sol.iterations, sol.seconds, sol.message
        reason = (
            SolveStatus.FALLBACK_CONSTRAINT_VIOLATION
            if sol.success
            else SolveStatus.FALLBACK_SOLVER_FAILED
        )
        if sol.success and not sol.ok:
            msg = f"{msg}; returned point violates a constraint by {sol.violation:.3g}"
        if sol.message.startswith("solver error") and self.options.solver == "sqpmethod":
            # an evaluation error (e.g. NaN at a trial point) may leave the SQP memory in a
            # bad state: give it a fresh instance (deterministic) for the next solve
            self._fun = self._new_solver("sqpmethod")
        if not sol.ok and rescue:  # IPOPT backtracks on evaluation errors; SQP does not
            cold = (guess_z.copy(), np.zeros(self.layout.z.size), np.zeros(self.layout.g.size))
            sol2 = self._call(self._ipopt(), cold, x, y_t)
            msg = f"{msg}; ipopt rescue: {sol2.message}"
            iters, dt = iters + sol2.iterations, dt + sol2.seconds
            if sol2.ok:
                sol = sol2
        return sol, reason, iters, dt, msg

    def _phase1(
        self, z0: np.ndarray | None, x: np.ndarray, y_t: np.ndarray
    ) -> tuple[bool, int, float, str]:
        """The phase-1 test of a cold start (``options.phase1_margin``): ``(infeasible,
        iterations, seconds, message)``. Started from ``z0`` (the cold guess; None when
        this run has a previous phase-1 point), else warm-started from this run's previous
        phase-1 point. The first call of a run (the same for every run of a sweep) is solved by a
        fresh instance and remembered by its input, as IPOPT's cold starts are; the second
        call gets a fresh instance whether the first was remembered or not, so every run's
        phase-1 solves depend on that run only."""
        margin = self.options.phase1_margin
        if margin is None or self.layout.multiple:
            return False, 0, 0.0, ""
        start = z0 if self._p1_z is None else self._p1_z
        t0 = time.perf_counter()
        inp = np.concatenate([start, x, y_t])
        key = inp.tobytes() if self._p1_z is None else None
        if key is not None and key in self._p1_memo:
            out, iters = self._p1_memo[key]
            out = out.copy()
        else:
            if self._p1 is None:
                self._p1 = Phase1(self.nlp, self.layout, self.options)
            if self._p1_fun is None or key is not None:
                self._p1_fun = self._p1.fresh()
            fun = self._p1_fun
            fun.ins[0][:] = inp
            try:
                with quiet_stdout():  # qpOASES prints its banner on an instance's first QP
                    fun()
            except RuntimeError:  # an evaluation error: no verdict, IPOPT decides
                return False, 0, time.perf_counter() - t0, ""
            st = fun.stats()
            iters = int(st.get("iter_count", 0))
            if not st.get("success", False):
                return False, iters, time.perf_counter() - t0, ""
            out = fun.outs[0].copy()
            if key is not None:
                self._p1_fun = None  # the second call of the run: fresh memory, as after a hit
                if len(self._p1_memo) >= _MEMO_SIZE:
                    del self._p1_memo[next(iter(self._p1_memo))]
                self._p1_memo[key] = (out.copy(), iters)
        dt = time.perf_counter() - t0
        s_star = float(out[-1])
        if not np.isfinite(out).all():
            return False, iters, dt, ""
        self._p1_z = out[:-1].copy()
        if s_star <= margin:
            return False, iters, dt, ""
        msg = (
            f"phase 1: least largest constraint violation {s_star:.3g} > {margin:g} "
            "(local): no feasible point, IPOPT not run"
        )
        return True, iters, dt, msg

    # ------------------------------------------------------------------ the step

    def fallback_input(self, x: np.ndarray, y_t: np.ndarray) -> np.ndarray | None:
        """The input the shifted plan of Lemma 1 would apply at ``x`` now, without changing
        the controller (None before the first plan or for an invalid ``x`` / ``y_t``).

        What a loop applies at once when a solve overruns its deadline
        (:class:`~rnmpct_cli.control.fallback.SampleDeadline`); the step then returns the
        same input with status FALLBACK_DEADLINE.

        Parameters
        ----------
        x : (n,) measured state.
        y_t : (p,) target.

        Returns
        -------
        (m,) array or None
        """
        if self._plan is None:
            return None
        x, y_t, problem = self._checked_input(x, y_t)
        if problem:
            return None
        return self._shifted(x, y_t)[1]

    def _shifted(self, x: np.ndarray, y_t: np.ndarray) -> tuple[np.ndarray, np.ndarray, object]:
        """``(v, u, check)`` of the shifted plan of Lemma 1 at ``x`` (pure)."""
        p = self._plan
        v = shifted_corrections(p)
        chk = self._checker.evaluate(x, v, p.y_s, p.x_s, p.u_s, y_t)
        u = chk.u0 if np.isfinite(chk.u0).all() else p.u_s  # prediction left the domain
        return v, np.clip(u, self.data.u_min, self.data.u_max), chk

    def step(
        self,
        x: np.ndarray,
        y_t: np.ndarray,
        *,
        budget: float | None = None,
        deadline: SampleDeadline | None = None,
    ) -> StepResult:
        """Solve P_Np(x, y_t) and return the input to apply (never raises on any ``x`` or
        ``y_t``, never returns NaN).

        Parameters
        ----------
        x : (n,) measured state. Anything else (not numeric, another length, a NaN or an
            infinity) is an invalid input: no solve, the safe action, status INVALID_INPUT,
            the plan kept for the next sample.
        y_t : (p,) target, any finite value (reachable or not, inside Y_t or not); not
            finite or of another length: INVALID_INPUT as for ``x``.
        budget : float, optional
            Seconds the solver call(s) of this step may take (a deadline monitor's share of
            the sample period); ``None`` or ``inf``: no limit. A point found later is
            discarded and the shifted plan of Lemma 1 applied (status FALLBACK_DEADLINE),
            exactly as for a failed solve. Without a previous plan (first sample after
            :meth:`reset`) a late point is applied as SOLVED: there is no certified
            alternative. A late step always has ``solve_time > budget``.
        deadline : SampleDeadline, optional
            Shared with a loop that applied :meth:`fallback_input` when the deadline
            passed before the solve returned (:meth:`SampleDeadline.expire`): the point is
            then discarded as late whatever its solve time.

        Returns
        -------
        StepResult
            ``u = clip_U(K (x − x_s) + v_0)`` of the optimal plan (status SOLVED), of the
            shifted plan of Lemma 1 (FALLBACK_*), or the safe action
            ``clip_U(u_s(y_s*))`` (INFEASIBLE_START, INVALID_INPUT; the components of an
            unusable target are taken from the centre of the vertices of Y_t).

        Raises
        ------
        ValueError
            A negative or NaN ``budget`` (a programming error, not a measurement).
        """
        if budget is not None and not budget >= 0.0:
            raise ValueError(f"budget must be >= 0 seconds or None, got {budget!r}")
        return self._step(x, y_t, budget, deadline, False)

    def step_brief(self, x: np.ndarray, y_t: np.ndarray) -> StepBrief:
        """:meth:`step` without a budget, returning only what a closed loop records.

        The same solve, the same state changes and the same values as ``step(x, y_t)``
        (``u``, ``y_s``, ``status``, ``iterations``, ``solve_time``), without building the
        :class:`StepResult` of an accepted solve (its copies of the plan): the per-sample
        call of :func:`rnmpct_cli.sim.simulate`.

        Parameters
        ----------
        x : (n,) measured state (anything else: INVALID_INPUT, as for :meth:`step`).
        y_t : (p,) target.

        Returns
        -------
        StepBrief
        """
        return self._step(x, y_t, None, None, True)

    def _step_into(
        self, x: np.ndarray, y_t: np.ndarray, u_out: np.ndarray, ys_out: np.ndarray
    ) -> tuple[int, int, float]:
        """:meth:`step_brief` writing ``u`` into ``u_out`` (m,) and ``y_s`` into ``ys_out``
        (p,); returns ``(status, iterations, solve_time)`` (the status as an int).

        The per-sample call of :func:`rnmpct_cli.sim.simulate`: the same solve, the same
        state changes and the same values as :meth:`step_brief`. The usual sample (a
        previous plan, finite float inputs, no injected failure, the warm-started solve
        accepted) goes straight from the solver's output to the arrays; any other goes
        through :meth:`_step` (after the solve: :meth:`_settle`, :meth:`_conclude`).
        """
        if (
            self._plan is None
            or self._z is None
            or self._force
            or self._k in self.fail_at
            or type(x) is not np.ndarray
            or type(y_t) is not np.ndarray
            or x.dtype != _F64
            or y_t.dtype != _F64
            or x.shape != (self.n,)
            or y_t.shape != (self.p,)
            or not np.isfinite(x).all()
            or not np.isfinite(y_t).all()
        ):
            res = self._step(x, y_t, None, None, True)
        else:
            t_step = time.perf_counter()
            self._k += 1
            sol = self._call_warm(x, y_t)
            if sol.ok:
                self.timing.solve.append(sol.seconds)
                plan = self._adopt(sol)
                np.maximum(sol.u, self.data.u_min, out=u_out)  # clip to U, as _conclude
                np.minimum(u_out, self.data.u_max, out=u_out)
                ys_out[:] = plan.y_s
                self.timing.step.append(time.perf_counter() - t_step)
                return _SOLVED, sol.iterations, sol.seconds
            rescue = self.options.rescue_with_ipopt and self.options.solver != "ipopt"
            sol, reason, iters, dt, msg = self._settle(sol, self._fun_arg["z"], rescue, x, y_t)
            res = self._conclude(sol, reason, iters, dt, msg, x, y_t, t_step, True)
        u_out[:] = res.u
        ys_out[:] = res.y_s
        return int(res.status), res.iterations, res.solve_time

    def _step(
        self,
        x: np.ndarray,
        y_t: np.ndarray,
        budget: float | None,
        deadline: SampleDeadline | None,
        brief: bool,
    ) -> StepResult | StepBrief:
        """The body of :meth:`step` (``brief``: a :class:`StepBrief` of its result)."""
        t_step = time.perf_counter()
        k = self._k
        self._k += 1
        x, y_t, problem = self._checked_input(x, y_t)
        if problem:
            res = self._safe(x, y_t, SolveStatus.INVALID_INPUT, 0, 0.0, problem)
            self.timing.solve.append(0.0)
            self.timing.step.append(time.perf_counter() - t_step)
            return _brief(res) if brief else res
        injected = k in self.fail_at or self._force > 0
        if self._force > 0:
            self._force -= 1
        if injected:
            sol, reason = None, SolveStatus.FALLBACK_SOLVER_FAILED
            iters, dt, msg = 0, 0.0, "injected failure"
        else:
            sol, reason, iters, dt, msg = self._solve(x, y_t)
            late = budget is not None and dt > budget
            if deadline is not None and deadline.settle():
                late = True
            if late and sol.ok and self._plan is not None:
                sol, reason = None, SolveStatus.FALLBACK_DEADLINE
                msg = (
                    f"{msg}; solve took {1e3 * dt:.3g} ms, over its budget of "
                    f"{1e3 * budget:.3g} ms: point discarded"
                )
        return self._conclude(sol, reason, iters, dt, msg, x, y_t, t_step, brief)

    def _conclude(
        self,
        sol: _Solve | None,
        reason: SolveStatus,
        iters: int,
        dt: float,
        msg: str,
        x: np.ndarray,
        y_t: np.ndarray,
        t_step: float,
        brief: bool,
    ) -> StepResult | StepBrief:
        """The end of :meth:`_step` once the solve (``sol``, None: discarded) is decided:
        adopt it, or fall back (status ``reason``), or the safe action."""
        self.timing.solve.append(dt)
        if sol is not None and sol.ok:
            plan = self._adopt(sol)
            u = np.minimum(np.maximum(sol.u, self.data.u_min), self.data.u_max)  # clip to U
            if brief:
                self.timing.step.append(time.perf_counter() - t_step)
                return StepBrief(u, plan.y_s.copy(), SolveStatus.SOLVED, iters, dt)
            res = self._accepted(sol, u, iters, dt, msg)
        elif self._plan is not None:
            res = self._fallback(x, y_t, reason, iters, dt, msg)
        else:
            res = self._safe(x, y_t, SolveStatus.INFEASIBLE_START, iters, dt, msg)
        self.timing.step.append(time.perf_counter() - t_step)
        return _brief(res) if brief else res

    def _checked_input(self, x: object, y_t: object) -> tuple[np.ndarray, np.ndarray, str]:
        """``(x (n,), y_t (p,), problem)``: the inputs as float vectors, each replaced by
        NaNs when it is not numeric or of the wrong length; ``problem`` is "" when both are
        finite vectors of the right length, else why not."""
        if (  # the usual case, checked first: finite float vectors of the right length
            type(x) is np.ndarray
            and type(y_t) is np.ndarray
            and x.dtype == _F64
            and y_t.dtype == _F64
            and x.shape == (self.n,)
            and y_t.shape == (self.p,)
            and np.isfinite(x).all()
            and np.isfinite(y_t).all()
        ):
            return x, y_t, ""
        problems = []
        out = []
        for name, val, size in (("x", x, self.n), ("y_t", y_t, self.p)):
            try:
                arr = np.asarray(val, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                problems.append(f"{name} is not numeric")
                arr = np.full(size, np.nan)
            if arr.size != size:
                problems.append(f"{name}: expected {size} numbers, got {arr.size}")
                arr = np.full(size, np.nan)
            elif not np.isfinite(arr).all():
                problems.append(f"non-finite {name}")
            out.append(arr)
        return out[0], out[1], "; ".join(problems)

    def _adopt(self, sol: _Solve) -> Plan:
        """An accepted solution becomes the plan and the next warm start; returns the plan."""
        self._plan = sol.plan
        self._z, self._lam_x, self._lam_g = sol.z, sol.lam_x, sol.lam_g
        return sol.plan

    def _accepted(self, sol: _Solve, u: np.ndarray, iters: int, dt: float, msg: str) -> StepResult:
        """The result of an adopted solution (:meth:`_adopt`) applying ``u`` (clipped)."""
        plan = sol.plan
        return StepResult(
            u=u,
            y_s=plan.y_s.copy(),
            x_s=plan.x_s.copy(),
            u_s=plan.u_s.copy(),
            v=plan.v.copy(),
            x_pred=plan.x_pred.copy(),
            status=SolveStatus.SOLVED,
            iterations=iters,
            solve_time=dt,
            max_violation=sol.violation,
            cost=sol.cost,
            message=msg,
        )

    def _fallback(
        self, x: np.ndarray, y_t: np.ndarray, status: SolveStatus, iters: int, dt: float, msg: str
    ) -> StepResult:
        """Lemma 1: ``(v_1, …, v_{N−1}, u_s(y_s))``, same ``y_s``, prediction from the new x."""
        p = self._plan
        v, u, chk = self._shifted(x, y_t)
        xp = chk.x_pred
        new = Plan(v, p.y_s.copy(), p.x_s.copy(), p.u_s.copy(), xp)
        self._plan = new
        if self._z is not None:  # the next warm start shifts this plan again
            self._z = self.layout.pack(v, xp[1:], new.y_s, new.x_s, new.u_s)
            if self.options.shift_warm_start:
                self.layout.shift_duals(self._lam_x, self._lam_g)
        return StepResult(
            u=u,
            y_s=new.y_s.copy(),
            x_s=new.x_s.copy(),
            u_s=new.u_s.copy(),
            v=v.copy(),
            x_pred=np.where(np.isfinite(xp), xp, p.x_s),
            status=status,
            iterations=iters,
            solve_time=dt,
            max_violation=chk.violation,
            cost=chk.cost if np.isfinite(chk.cost) else float("nan"),
            message=msg,
        )

    def _safe_steady(self, y_t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(y_s*, x_s, u_s)`` of the safe action (cached per target): the best admissible
        output, else the centre of Y_t, else the middle of the boxes X and U."""
        d = self.data
        key = y_t.tobytes()
        if key not in self._safe_cache:
            ys = self.best_steady_output(y_t)
            xs, us = self.steady(ys)
            if not (np.isfinite(xs).all() and np.isfinite(us).all()):
                ys = d.vertices.mean(axis=0)
                xs, us = self.steady(ys)
            if not (np.isfinite(xs).all() and np.isfinite(us).all()):
                xs = 0.5 * (d.x_min + d.x_max)
                us = 0.5 * (d.u_min + d.u_max)
            self._safe_cache[key] = (ys, xs, us)
        return self._safe_cache[key]

    def _safe(
        self, x: np.ndarray, y_t: np.ndarray, status: SolveStatus, iters: int, dt: float, msg: str
    ) -> StepResult:
        """No plan to fall back on: ``u = clip_U(u_s(y_s*))`` with ``v_j = u_s``."""
        yt = np.where(np.isfinite(y_t), y_t, self.data.vertices.mean(axis=0))
        ys, xs, us = self._safe_steady(yt)
        v = np.tile(us, (self.N, 1))
        if np.isfinite(x).all():
            xp = self._checker.evaluate(x, v, ys, xs, us, yt).x_pred
        else:
            xp = np.full((self.N + 1, self.n), np.nan)
        return StepResult(
            u=np.clip(us, self.data.u_min, self.data.u_max),
            y_s=ys.copy(),
            x_s=xs.copy(),
            u_s=us.copy(),
            v=v,
            x_pred=np.where(np.isfinite(xp), xp, xs),
            status=status,
            iterations=iters,
            solve_time=dt,
            max_violation=float("inf"),
            cost=float("nan"),
            message=msg,
        )


__all__ = ["TrackingMPC"]
