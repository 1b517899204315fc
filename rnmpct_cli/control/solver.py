"""The NLP solvers of P_Np(x, y_t) and the one wrapped call of a step.

By default ``sqpmethod`` with qpOASES and the exact Hessian of the Lagrangian;
``ipopt`` is the alternative and the rescue of failed SQP solves and cold starts. The
derivative functions both solvers evaluate every iteration (Hessian of the Lagrangian and
Jacobians) are generated once and compiled to C, of any size, in the background
(:class:`~.jit.BackgroundCompile`, used by the controller). The solver and
the independent check (:mod:`.check`) are wrapped in ONE CasADi function so that a step
costs a single call from Python, evaluated in place (:class:`~.jit.InPlace`).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ..model.plant import Plant
from . import jit
from .layout import OcpLayout
from .ocp import Nlp
from .types import ControllerOptions

#: The derivative functions of each solver, by their nlpsol option name.
Derivatives = dict[str, dict[str, ca.Function]]


def raw_derivatives(nlp: Nlp, options: ControllerOptions) -> tuple[ca.Function, ca.Function]:
    """The two derivative functions ``sqpmethod`` evaluates every iteration, uncompiled:
    the Hessian of the Lagrangian ``nlp_hess_l`` and ``nlp_jac_fg`` (f, ∇f, g, ∂g/∂z).

    Parameters
    ----------
    nlp : Nlp
        The problem.
    options : ControllerOptions
        The solver settings (the QP solver is irrelevant to the functions).
    """
    proto = make_solver("sqpmethod", nlp, options, {"sqpmethod": {}})
    return proto.get_function("nlp_hess_l"), proto.get_function("nlp_jac_fg")


def raw_objective(nlp: Nlp, options: ControllerOptions) -> ca.Function:
    """The function ``nlp_fg (x, p) -> (f, g)`` that ``sqpmethod`` builds from the problem
    and evaluates at every trial point of its line search, uncompiled (an SX function).

    Compiled (:mod:`.jit`) with its reverse derivative ``fg.reverse(1)`` in the same
    library (``sqpmethod`` builds the gradient of the Lagrangian from it at construction)
    and given to :func:`make_solver` as the problem itself (:func:`derivative_functions`),
    it gives the same values bit for bit; the virtual machine spends about 18 us a call on
    the four-tank's 1066 instructions.

    Parameters
    ----------
    nlp : Nlp
        The problem.
    options : ControllerOptions
        The solver settings (irrelevant to the function).
    """
    proto = make_solver("sqpmethod", nlp, options, {"sqpmethod": {}})
    return proto.get_function("nlp_fg")


def derivative_functions(
    hess: ca.Function, jac: ca.Function, layout: OcpLayout, fg: ca.Function | None = None
) -> Derivatives:
    """The derivative functions of both solvers from those of :func:`raw_derivatives`
    (compiled or not), and the problem function ``fg`` of ``sqpmethod`` (optional).

    ``sqpmethod`` evaluates ``hess`` and ``jac`` as they are. IPOPT is given thin wrappers
    of the same two functions (the upper triangle of the Hessian, ``(g, ∂g/∂z)`` and
    ``(f, ∇f)``), so one library serves both solvers and compiling costs one set of
    functions.

    Parameters
    ----------
    hess : casadi.Function
        ``nlp_hess_l (x, p, lam_f, lam_g) -> hess_gamma_x_x``.
    jac : casadi.Function
        ``nlp_jac_fg (x, p) -> (f, grad_f, g, jac_g)``.
    layout : OcpLayout
        The layout (sizes of z, g and the parameters).
    fg : casadi.Function, optional
        ``nlp_fg (x, p) -> (f, g)`` (:func:`raw_objective`, compiled): ``sqpmethod`` is
        then built on it instead of the problem's expressions (:func:`make_solver`).

    Returns
    -------
    dict
        ``{"sqpmethod": {...}, "ipopt": {...}}`` (nlpsol options), with
        ``"oracle": {"fg": fg}`` when ``fg`` is given.
    """
    z, p = ca.MX.sym("x", layout.z.size), ca.MX.sym("p", layout.n + layout.p)
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", layout.g.size)
    f, grad_f, g, jac_g = jac(z, p)
    ipopt = {
        "hess_lag": ca.Function(
            "nlp_hess_l",
            [z, p, lam_f, lam_g],
            [ca.triu(hess(z, p, lam_f, lam_g))],
            ["x", "p", "lam_f", "lam_g"],
            ["triu_hess_gamma_x_x"],
        ),
        "jac_g": ca.Function("nlp_jac_g", [z, p], [g, jac_g], ["x", "p"], ["g", "jac_g_x"]),
        "grad_f": ca.Function("nlp_grad_f", [z, p], [f, grad_f], ["x", "p"], ["f", "grad_f_x"]),
    }
    out = {"sqpmethod": {"hess_lag": hess, "jac_fg": jac}, "ipopt": ipopt}
    if fg is not None:
        out["oracle"] = {"fg": fg}
    return out


def solver_problem(nlp: Nlp) -> tuple[dict[str, ca.SX], tuple[np.ndarray, ...]]:
    """The problem and its bounds ``(lbx, ubx, lbg, ubg)`` in the solver's order
    (``nlp.order_z``, ``nlp.order_g``; the layout's order when they are None).

    Parameters
    ----------
    nlp : Nlp
        The problem in layout order.
    """
    bounds = (nlp.lbx, nlp.ubx, nlp.lbg, nlp.ubg)
    if nlp.order_z is None or nlp.order_g is None:
        return nlp.problem, bounds
    oz, og = nlp.order_z, nlp.order_g
    pr = nlp.problem
    problem = {"x": pr["x"][oz.tolist()], "p": pr["p"], "f": pr["f"], "g": pr["g"][og.tolist()]}
    return problem, (nlp.lbx[oz], nlp.ubx[oz], nlp.lbg[og], nlp.ubg[og])


def _ipopt_options(o: ControllerOptions) -> dict[str, Any]:
    return {
        "print_time": False,
        "error_on_fail": False,
        "show_eval_warnings": False,
        "ipopt": {
            "print_level": 0,
            "sb": "yes",
            "tol": o.tol,
            "max_iter": o.rescue_max_iter,
            # IPOPT's heuristics for a probably infeasible problem (an earlier and more
            # demanding restoration phase): a cold start outside the feasible region ends
            # with Infeasible_Problem_Detected after ~26 iterations instead of running out
            # of its 40 (four-tank x0: 14 -> 10 ms). On 1160 cold starts of two designs it
            # never changed a successful solve.
            "expect_infeasible_problem": "yes",
        },
    }


def _sqp_options(o: ControllerOptions, staged: bool) -> dict[str, Any]:
    qpsol = o.staged_qpsol if staged else o.qpsol
    qp_opts: dict[str, Any] = {"error_on_fail": False}
    if qpsol == "qpoases":
        qp_opts.update({"printLevel": "none", "sparse": False})
    elif qpsol == "qrqp":
        qp_opts.update({"print_iter": False, "print_header": False})
    qp_opts.update(o.staged_qpsol_options if staged else o.qpsol_options)
    opts: dict[str, Any] = {
        "qpsol": qpsol,
        "qpsol_options": qp_opts,
        "print_header": False,
        "print_iteration": False,
        "print_status": False,
        "print_time": False,
        "error_on_fail": False,
        "show_eval_warnings": False,  # NaN in a trial point (e.g. sqrt(h < 0)): a failed step
        "max_iter": o.max_iter,
        "tol_pr": o.tol if o.tol_pr is None else o.tol_pr,
        "tol_du": o.tol if o.tol_du is None else o.tol_du,
    }
    convexify = o.staged_convexify if staged else o.convexify
    if convexify != "none":
        opts["convexify_strategy"] = convexify
    return opts


def wrapped_problem(problem: dict[str, ca.SX]) -> dict[str, ca.MX]:
    """The problem ``{"x", "p", "f", "g"}`` (SX expressions) as MX calls of ONE SX function
    ``fg(x, p) -> (f, g)``, for solver instances built again and again for a few solves.

    ``nlpsol`` of SX expressions builds its SX functions (``nlp_fg``, the gradient of the
    Lagrangian by AD, ...) anew for every instance: about 4.5 ms for the four-tank's
    phase-1 sqpmethod. Of these MX calls it builds thin MX functions around ``fg``, whose
    derivatives CasADi caches while an instance that uses them lives: about 1.1 ms. Every
    value a solver evaluates is ``fg``'s, the same SX algorithm on the same inputs, so a
    solve gives the same numbers bit for bit (the derivative functions the solvers call
    every iteration are passed in anyway). The MX layer costs about 13 us a solve (the
    four-tank's online sqpmethod: 84 -> 97 us), so it pays for the phase-1 problem (a new
    instance a run, a few solves each: :meth:`Phase1.fresh`), not for the online solver
    (a new instance a run, hundreds of solves). Keep the result (and so ``fg``) for as long
    as instances are made from it.

    Parameters
    ----------
    problem : dict
        ``x``, ``p``, ``f``, ``g`` (SX), e.g. of :func:`solver_problem`.

    Returns
    -------
    dict
        ``x``, ``p`` (MX symbols of the same sizes), ``f``, ``g`` (MX calls of ``fg``).
    """
    fg = ca.Function("rnmpct_fg", [problem["x"], problem["p"]], [problem["f"], problem["g"]])
    x = ca.MX.sym("x", problem["x"].sparsity())
    p = ca.MX.sym("p", problem["p"].sparsity())
    f, g = fg(x, p)
    return {"x": x, "p": p, "f": f, "g": g}


def make_solver(
    which: str, nlp: Nlp, options: ControllerOptions, derivatives: Derivatives
) -> ca.Function:
    """A fresh ``casadi.nlpsol`` of P_Np.

    Parameters
    ----------
    which : str
        ``"sqpmethod"`` (named ``rnmpct_sqp``) or ``"ipopt"`` (``rnmpct_ipopt``).
    nlp : Nlp
        The problem.
    options : ControllerOptions
        Tolerances, iteration limits, QP solver.
    derivatives : dict
        The derivative functions of each solver (:func:`derivative_functions`; with
        ``"oracle"``, ``sqpmethod`` is built on its function ``fg``).
    """
    problem, _ = solver_problem(nlp)
    if which == "ipopt":
        opts = {**_ipopt_options(options), **derivatives["ipopt"]}
        return ca.nlpsol("rnmpct_ipopt", "ipopt", problem, opts)
    opts = {**_sqp_options(options, nlp.order_z is not None), **derivatives["sqpmethod"]}
    # the problem as a (compiled) function nlp_fg (x, p) -> (f, g) when there is one: the
    # same values as the expressions' (raw_objective), evaluated without the SX machine
    oracle: dict[str, ca.SX] | ca.Function = derivatives.get("oracle", {}).get("fg", problem)
    with jit.quiet_stdout():
        return ca.nlpsol("rnmpct_sqp", "sqpmethod", oracle, opts)


class Phase1:
    """The phase-1 problem of P_Np, solved from a guess, as one in-place function.

    ``min_{z, s} s`` s.t. ``lbg − s ≤ g(z, x, y_t) ≤ ubg + s`` (finite bounds only),
    ``lbx ≤ z ≤ ubx``, ``s ≥ 0``: the least largest constraint violation s* reachable
    from the guess (a local minimum: the problem is not convex). ``sqpmethod`` + qpOASES,
    exact Hessian, tolerances 1e-9; started at ``s`` = the guess's largest violation, so
    the start is feasible. Its derivative functions are generated once here;
    :meth:`fresh` makes a new solver instance from them (qpOASES hot-starts from its
    previous QP, so a fresh instance makes a solve a function of its input only). The
    function's input is ``(z0 (z.size), x (n), y_t (p))``, its output ``(z, s)``
    (z.size + 1). With ``options.compile`` the two derivative functions are compiled to C
    as the controller's are (:class:`~.jit.BackgroundCompile`: loaded from the cache at
    once, else built in the background); :meth:`fresh` uses them once ready. They give the
    same values bit for bit (four-tank: a phase-1 solve 2.6 -> 1.7 ms).

    Parameters
    ----------
    nlp : Nlp
        The problem (layout order).
    layout : OcpLayout
        Its layout.
    options : ControllerOptions
        ``max_iter`` and ``compile`` are used.
    """

    def __init__(self, nlp: Nlp, layout: OcpLayout, options: ControllerOptions) -> None:
        pr = nlp.problem
        lo, hi = np.flatnonzero(np.isfinite(nlp.lbg)), np.flatnonzero(np.isfinite(nlp.ubg))
        s = ca.SX.sym("s")
        g = pr["g"]
        g1 = ca.vertcat(g[lo.tolist()] + s, g[hi.tolist()] - s)
        self._problem = {"x": ca.vertcat(pr["x"], s), "p": pr["p"], "f": s, "g": g1}
        self._wrapped = wrapped_problem(self._problem)  # fresh(): cheaper instances
        self._lbg = np.concatenate([nlp.lbg[lo], np.full(hi.size, -np.inf)])
        self._ubg = np.concatenate([np.full(lo.size, np.inf), nlp.ubg[hi]])
        self._lbx = np.concatenate([nlp.lbx, [0.0]])
        self._ubx = np.concatenate([nlp.ubx, [np.inf]])
        opts = {
            **_sqp_options(options, staged=False),
            "qpsol": "qpoases",
            "qpsol_options": {"printLevel": "none", "sparse": False, "error_on_fail": False},
            "tol_pr": 1e-9,
            "tol_du": 1e-9,
        }
        opts.pop("convexify_strategy", None)
        self._opts = opts
        with jit.quiet_stdout():
            proto = ca.nlpsol("rnmpct_phase1", "sqpmethod", self._problem, opts)
        self._derivatives = {
            "hess_lag": proto.get_function("nlp_hess_l"),
            "jac_fg": proto.get_function("nlp_jac_fg"),
        }
        self._compile = (
            jit.BackgroundCompile([self._derivatives["hess_lag"], self._derivatives["jac_fg"]])
            if options.compile
            else None
        )
        # the starting s: the guess's largest violation of the finite bounds
        inp = ca.MX.sym("in", layout.z.size + layout.n + layout.p)
        self._inp = inp
        self._z0, self._par = inp[: layout.z.size], inp[layout.z.size :]
        g0 = ca.Function("g", [pr["x"], pr["p"]], [g])(self._z0, self._par)
        excess = ca.vertcat(nlp.lbg[lo] - g0[lo.tolist()], g0[hi.tolist()] - nlp.ubg[hi])
        self._s0 = ca.fmax(0.0, ca.mmax(excess))

    def fresh(self) -> jit.InPlace:
        """A new solver instance (no memory of earlier solves), wrapped in place."""
        if self._compile is not None and self._compile.state is not jit.CompileState.FAILED:
            fast = self._compile.result()
            if fast is not None:  # ready: the compiled functions from now on
                self._derivatives = {"hess_lag": fast[0], "jac_fg": fast[1]}
                self._compile = None
        with jit.quiet_stdout():
            solver = ca.nlpsol(
                "rnmpct_phase1", "sqpmethod", self._wrapped, {**self._opts, **self._derivatives}
            )
        sol = solver(
            x0=ca.vertcat(self._z0, self._s0),
            p=self._par,
            lbx=self._lbx,
            ubx=self._ubx,
            lbg=self._lbg,
            ubg=self._ubg,
        )
        return jit.InPlace(ca.Function("rnmpct_phase1_step", [self._inp], [sol["x"]]))


def wrap_step(
    solver: ca.Function, nlp: Nlp, layout: OcpLayout, check: ca.Function, plant: Plant
) -> jit.InPlace:
    """One function ``arg -> out`` (layouts ``layout.arg``, ``layout.out``): the solve from
    the guess ``(z0, lam_x0, lam_g0)`` at ``(x, y_t)``, then the check of its point.

    Parameters
    ----------
    solver : casadi.Function
        The nlpsol of :func:`make_solver`.
    nlp : Nlp
        Its bounds.
    layout : OcpLayout
        The layouts of the argument and of the output.
    check : casadi.Function
        The check of :func:`rnmpct_cli.control.check.build_check`.
    plant : Plant
        Its ``closed_form`` gives x_s, u_s when they are not decision variables.

    Returns
    -------
    InPlace
        The function with its evaluation buffer.
    """
    inp = ca.MX.sym("in", layout.arg.size)
    a = layout.arg.split(inp)
    _, (lbx, ubx, lbg, ubg) = solver_problem(nlp)
    z0, lam_x0, lam_g0 = a["z"], a["lam_x"], a["lam_g"]
    if nlp.order_z is not None and nlp.order_g is not None:  # into the solver's order
        oz, og = nlp.order_z.tolist(), nlp.order_g.tolist()
        z0, lam_x0, lam_g0 = z0[oz], lam_x0[oz], lam_g0[og]
    sol = solver(
        x0=z0,
        lam_x0=lam_x0,
        lam_g0=lam_g0,
        p=ca.vertcat(a["x"], a["y_t"]),
        lbx=lbx,
        ubx=ubx,
        lbg=lbg,
        ubg=ubg,
    )
    z, lam_x, lam_g = sol["x"], sol["lam_x"], sol["lam_g"]
    if nlp.order_z is not None and nlp.order_g is not None:  # back to the layout's order
        iz, ig = np.argsort(nlp.order_z).tolist(), np.argsort(nlp.order_g).tolist()
        z, lam_x, lam_g = z[iz], lam_x[iz], lam_g[ig]
    v = ca.reshape(z[layout.z["v"]], layout.m, layout.N)
    ys = z[layout.z["y_s"]]
    if layout.closed_form:
        xs, us = plant.closed_form(ys)
    else:
        xs, us = z[layout.z["x_s"]], z[layout.z["u_s"]]
    viol, cost, u0, xp = check(a["x"], v, ys, xs, us, a["y_t"])
    out = ca.vertcat(z, lam_x, lam_g, xs, us, viol, cost, u0, ca.vec(xp))
    return jit.InPlace(ca.Function(f"{solver.name()}_step", [inp], [out]))


__all__ = [
    "Derivatives",
    "Phase1",
    "derivative_functions",
    "make_solver",
    "raw_derivatives",
    "raw_objective",
    "solver_problem",
    "wrap_step",
    "wrapped_problem",
]
