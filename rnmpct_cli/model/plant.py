"""The plant of a spec as CasADi functions: ``x+ = f(x, u, w)``, ``y = h(x, u)``.

The model of eq. (rnmpct_system_equations). A continuous-time spec ``dx/dt = f_c(x, u, w)``
is discretised over ``Ts`` with ``substeps`` steps of an integrator of
:mod:`~rnmpct_cli.model.integrators` (classic RK4 or explicit Euler), ``u`` and ``w`` held
over the sample. The same discrete map is the prediction model (``w = 0``) and the true
plant in simulation. The steady-state maps ``x_s = g_x(y_s)``, ``u_s = g_u(y_s)``
(eq. (rnmpct_gx_gu), Assumption 3) of the equilibria of eq. (rnmpct_state_input_equilibria)
come from the spec's closed form or from a damped, vectorised Newton method on
``x_s = f(x_s, u_s, 0)``, ``y_s = h(x_s, u_s)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from .expr import parse_expression
from .integrators import INTEGRATORS
from .spec import PlantSpec

#: How many results of :func:`steady_state` a :class:`Plant` keeps (its ``steady_cache``).
STEADY_CACHE_SIZE = 16


@dataclass(frozen=True, eq=False)
class Plant:
    """CasADi functions of one plant (eq. (rnmpct_system_equations)).

    Attributes
    ----------
    spec : PlantSpec
        The spec it was built from.
    x, u, w : casadi.SX
        The symbols (n,), (m,), (r,).
    f_expr : casadi.SX
        ``f(x, u, w)`` (n,), the discrete map as an expression.
    h_expr : casadi.SX
        ``h(x, u)`` (p,).
    f : casadi.Function
        ``(x (n,), u (m,), w (r,)) -> x+ (n,)``, the discrete map.
    h : casadi.Function
        ``(x, u) -> y (p,)``.
    jac : casadi.Function
        ``(x, u, w) -> (f_x (n,n), f_u (n,m), f_w (n,r))``.
    closed_form : casadi.Function or None
        ``y_s -> (x_s, u_s)`` from the spec, when it gives one.
    steady_cache : dict
        The last :data:`STEADY_CACHE_SIZE` results of :func:`steady_state` by their
        query (the bytes of ``y_s`` and the tolerance): a design asks for the equilibria
        of the same grids at every try, and the Newton method is deterministic, so a
        repeated query returns copies of the first answer (the same bits).
    """

    spec: PlantSpec
    x: ca.SX
    u: ca.SX
    w: ca.SX
    f_expr: ca.SX
    h_expr: ca.SX
    f: ca.Function
    h: ca.Function
    jac: ca.Function
    closed_form: ca.Function | None
    steady_cache: dict[tuple[bytes, tuple[int, ...], float], SteadyStates] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    @property
    def n(self) -> int:
        return self.spec.n

    @property
    def m(self) -> int:
        return self.spec.m

    @property
    def r(self) -> int:
        return self.spec.r

    @property
    def p(self) -> int:
        return self.spec.p

    def step(self, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        """One step of the discrete map at one point.

        Parameters
        ----------
        x : (n,) array
            State.
        u : (m,) array
            Input.
        w : (r,) array
            Perturbation.

        Returns
        -------
        (n,) array
            ``x+ = f(x, u, w)``.
        """
        return np.asarray(self.f(x, u, w), dtype=float).reshape(-1)

    def step_many(self, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The discrete map at N points.

        Parameters
        ----------
        x : (N, n) array
            States.
        u : (N, m) array
            Inputs.
        w : (N, r) array
            Perturbations.

        Returns
        -------
        (N, n) array
        """
        N = x.shape[0]
        out = self.f.map(N)(x.T, u.T, w.T)
        return np.asarray(out, dtype=float).T

    def output_many(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The output ``y = h(x, u)`` at N points.

        Parameters
        ----------
        x : (N, n) array
            States.
        u : (N, m) array
            Inputs.

        Returns
        -------
        (N, p) array
        """
        out = self.h.map(x.shape[0])(x.T, u.T)
        return np.asarray(out, dtype=float).T.reshape(x.shape[0], self.p)

    def linearise(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nominal linearisations ``A = f_x``, ``B = f_u`` at N points (w = 0).

        Parameters
        ----------
        x : (N, n) array
            States.
        u : (N, m) array
            Inputs.

        Returns
        -------
        A : (N, n, n) array
        B : (N, n, m) array
        """
        N = x.shape[0]
        if N == 0:  # CasADi refuses a map of size 0
            return np.zeros((0, self.n, self.n)), np.zeros((0, self.n, self.m))
        fx, fu, _ = self.jac.map(N)(x.T, u.T, np.zeros((self.r, N)))
        A = np.asarray(fx, dtype=float).reshape(self.n, N, self.n).transpose(1, 0, 2)
        B = np.asarray(fu, dtype=float).reshape(self.n, N, self.m).transpose(1, 0, 2)
        return A, B

    def steady_state_jacobian_expr(self) -> ca.SX:
        """The Jacobian of the steady-state equations in ``(x, u)`` at ``w = 0``.

        The steady state of ``y_s`` solves ``f(x, u, 0) − x = 0``, ``h(x, u) − y_s = 0``
        (Assumption 3); its Jacobian is the ``(n+p) × (n+m)`` matrix

            J(x, u) = [[∂f/∂x − I, ∂f/∂u], [∂h/∂x, ∂h/∂u]],

        whose regularity on Y_t makes ``g_x, g_u`` unique and differentiable there.
        Returns a CasADi expression in ``self.x``, ``self.u`` (``w`` set to 0).
        """
        J = ca.vertcat(
            ca.horzcat(
                ca.jacobian(self.f_expr, self.x) - ca.DM.eye(self.n),
                ca.jacobian(self.f_expr, self.u),
            ),
            ca.horzcat(ca.jacobian(self.h_expr, self.x), ca.jacobian(self.h_expr, self.u)),
        )
        return ca.substitute([J], [self.w], [ca.DM.zeros(self.r)])[0]


def _symbols(spec: PlantSpec) -> tuple[ca.SX, ca.SX, ca.SX, dict[str, object]]:
    x = ca.SX.sym("x", spec.n)
    u = ca.SX.sym("u", spec.m)
    w = ca.SX.sym("w", spec.r)
    symbols: dict[str, object] = {}
    for i, v in enumerate(spec.states):
        symbols[v.name] = x[i]
    for i, v in enumerate(spec.inputs):
        symbols[v.name] = u[i]
    for i, v in enumerate(spec.perturbations):
        symbols[v.name] = w[i]
    symbols.update(spec.parameters)
    for name, text in spec.definitions:
        symbols[name] = parse_expression(text, symbols)
    return x, u, w, symbols


def discretise(
    rhs: ca.Function, x: ca.SX, u: ca.SX, w: ca.SX, Ts: float, substeps: int, integrator: str
) -> ca.SX:
    """``x+``: ``substeps`` steps of length ``Ts / substeps`` of ``dx/dt = rhs(x, u, w)``.

    Parameters
    ----------
    rhs : casadi.Function
        ``f_c(x (n,), u (m,), w (r,)) -> dx/dt (n,)``.
    x, u, w : casadi.SX
        Symbols (n,), (m,), (r,); ``u`` and ``w`` are held over the sample.
    Ts : float
        Sampling time.
    substeps : int
        Integrator steps per sample.
    integrator : str
        A name of :data:`~rnmpct_cli.model.integrators.INTEGRATORS` (``"rk4"``, ``"euler"``).

    Returns
    -------
    casadi.SX
        The state (n,) one sample later.
    """
    step = INTEGRATORS[integrator]
    h = Ts / substeps
    xk = x
    for _ in range(substeps):
        xk = step(rhs, xk, u, w, h)
    return xk


def build_plant(spec: PlantSpec) -> Plant:
    """Build the CasADi functions of ``spec`` (no numerical work).

    Parameters
    ----------
    spec : PlantSpec
        A validated spec.

    Returns
    -------
    Plant
    """
    x, u, w, symbols = _symbols(spec)
    body = ca.vertcat(*[parse_expression(e, symbols) for e in spec.dynamics.rhs])
    if spec.dynamics.kind == "continuous":
        rhs = ca.Function("f_c", [x, u, w], [body])
        d = spec.dynamics
        f_expr = discretise(rhs, x, u, w, d.Ts, d.substeps, d.integrator)
    else:
        f_expr = body
    h_expr = ca.vertcat(*[parse_expression(e, symbols) for e in spec.output_exprs])
    f = ca.Function("f", [x, u, w], [f_expr], ["x", "u", "w"], ["x_next"])
    h = ca.Function("h", [x, u], [h_expr], ["x", "u"], ["y"])
    jac = ca.Function(
        "jac_f",
        [x, u, w],
        [ca.jacobian(f_expr, x), ca.jacobian(f_expr, u), ca.jacobian(f_expr, w)],
        ["x", "u", "w"],
        ["f_x", "f_u", "f_w"],
    )
    closed = None
    ss = spec.steady_state
    if ss is not None and ss.x is not None and ss.u is not None:
        y = ca.SX.sym("y", spec.p)
        ysyms: dict[str, object] = {v.name: y[i] for i, v in enumerate(spec.outputs)}
        ysyms.update(spec.parameters)
        for name, text in ss.definitions:
            ysyms[name] = parse_expression(text, ysyms)
        xs = ca.vertcat(*[parse_expression(e, ysyms) for e in ss.x])
        us = ca.vertcat(*[parse_expression(e, ysyms) for e in ss.u])
        closed = ca.Function("g", [y], [xs, us], ["y_s"], ["x_s", "u_s"])
    return Plant(spec, x, u, w, f_expr, h_expr, f, h, jac, closed)


@dataclass(frozen=True, eq=False)
class SteadyStates:
    """Equilibria for N steady outputs (eq. (rnmpct_state_input_equilibria)).

    ``x`` (N,n), ``u`` (N,m), ``residual`` (N,) the max-norm of
    ``(f(x,u,0) - x, h(x,u) - y)``, ``ok`` (N,) bool, ``method`` ``"closed form"`` or
    ``"newton"``.
    """

    x: np.ndarray
    u: np.ndarray
    residual: np.ndarray
    ok: np.ndarray
    method: str


def steady_state_residual(
    plant: Plant, ys: np.ndarray, xs: np.ndarray, us: np.ndarray
) -> np.ndarray:
    """``max |(f(x_s, u_s, 0) - x_s, h(x_s, u_s) - y_s)|`` per point, shape (N,)."""
    N = ys.shape[0]
    xn = plant.step_many(xs, us, np.zeros((N, plant.r)))
    yn = plant.output_many(xs, us)
    res = np.concatenate([np.abs(xn - xs), np.abs(yn - ys)], axis=1)
    return np.where(np.isfinite(res).all(axis=1), res.max(axis=1), np.inf)


def steady_state(plant: Plant, ys: np.ndarray, *, tol: float = 1e-10) -> SteadyStates:
    """``x_s = g_x(y_s)``, ``u_s = g_u(y_s)`` (eq. (rnmpct_gx_gu), Assumption 3).

    Uses the spec's closed form when present (and checks its residual), otherwise a
    damped Newton method on ``(f(x,u,0) - x, h(x,u) - y) = 0``, scaled by the half-widths
    of X and of the candidate setpoint region, from several starts
    (:func:`newton_starts`) and with continuation from neighbours whose equilibrium lies
    inside X × U: where several equilibrium branches exist, the one inside X × U is
    returned (:func:`equilibrium_branches` lists them all).

    Parameters
    ----------
    plant : Plant
        The plant.
    ys : (N, p) array
        Steady outputs.
    tol : float
        Residual tolerance of the Newton method on the scaled equations (relative to the
        half-widths of X and of the setpoint region); ``ok`` is False where none was met.

    Returns
    -------
    SteadyStates
    """
    ys = np.atleast_2d(np.asarray(ys, dtype=float))
    N = ys.shape[0]
    if plant.closed_form is not None:
        scale = max(1.0, float(np.abs(plant.spec.x_max).max()))
        xs, us = plant.closed_form.map(N)(ys.T)
        xs = np.asarray(xs, dtype=float).T.reshape(N, plant.n)
        us = np.asarray(us, dtype=float).T.reshape(N, plant.m)
        res = steady_state_residual(plant, ys, xs, us)
        return SteadyStates(xs, us, res, res <= 1e-8 * scale, "closed form")
    key = (ys.tobytes(), ys.shape, float(tol))
    hit = plant.steady_cache.get(key)
    if hit is None:
        hit = _newton_steady_state(plant, ys, tol=tol)
        while len(plant.steady_cache) >= STEADY_CACHE_SIZE:
            plant.steady_cache.pop(next(iter(plant.steady_cache)))
        plant.steady_cache[key] = hit
    return _copy_steady(hit)


def _copy_steady(s: SteadyStates) -> SteadyStates:
    """A copy of ``s`` whose arrays the caller may change (the cache keeps its own)."""
    return SteadyStates(s.x.copy(), s.u.copy(), s.residual.copy(), s.ok.copy(), s.method)


def steady_state_equations(plant: Plant) -> ca.Function:
    """``(z, y) ↦ (F, ∂F/∂z)`` of the scaled steady-state equations.

    ``z = (x, u)``; ``F = ((f(x,u,0) − x) / d_x, (h(x,u) − y) / d_y)`` with ``d_x`` the
    half-widths of X and ``d_y`` those of the candidate setpoint region (at least 1e-12 of
    its magnitude): every equation is O(1) on the box, so the residual tolerance and the
    line search are relative, whatever the units (Newton's step itself is invariant). The
    Krawczyk enclosures of :mod:`rnmpct_cli.certify.implicit` use the same equations.

    Parameters
    ----------
    plant : Plant
        The plant.

    Returns
    -------
    casadi.Function
        ``(z (n+m,), y (p,)) ↦ (F (n+p,), ∂F/∂z (n+p, n+m))``.
    """
    spec = plant.spec
    z = ca.vertcat(plant.x, plant.u)
    y = ca.SX.sym("y", plant.p)
    fz = ca.Function("f0", [plant.x, plant.u, plant.w], [plant.f_expr])
    dx = 0.5 * (spec.x_max - spec.x_min)
    sp = spec.design.setpoints
    dy = np.maximum(
        0.5 * (sp.region_max - sp.region_min),
        1e-12 * np.maximum(np.abs(sp.region_max), np.abs(sp.region_min)) + 1e-300,
    )
    F = ca.vertcat(
        (fz(plant.x, plant.u, ca.DM.zeros(plant.r)) - plant.x) / ca.DM(dx),
        (plant.h_expr - y) / ca.DM(dy),
    )
    return ca.Function("ss_newton", [z, y], [F, ca.jacobian(F, z)])


def newton_starts(spec: PlantSpec, count: int = 16, spread: float = 1.0) -> np.ndarray:
    """Deterministic starting points of the steady-state Newton method, (S, n+m).

    The spec's ``steady_state.guess`` (when given), the centre of X × U, and a Halton
    sequence over X × U (bases the first primes), so that every equilibrium branch through
    the box has starts near it.

    Parameters
    ----------
    spec : PlantSpec
        Its boxes and guess.
    count : int
        Number of Halton points.
    spread : float
        1: the Halton points fill X × U; > 1: the box about the centre ``c`` of X × U
        with half-widths ``spread · max(half-width, |c|)`` (branches outside X × U too).

    Returns
    -------
    (S, n+m) array
    """
    c = 0.5 * np.concatenate([spec.x_min + spec.x_max, spec.u_min + spec.u_max])
    half = 0.5 * np.concatenate([spec.x_max - spec.x_min, spec.u_max - spec.u_min])
    if spread > 1.0:  # reach the origin's side too: branches often lie across zero
        half = spread * np.maximum(half, np.abs(c))
    lo, hi = c - half, c + half
    rows = []
    ss = spec.steady_state
    if ss is not None and (ss.guess_x is not None or ss.guess_u is not None):
        gx = ss.guess_x if ss.guess_x is not None else 0.5 * (spec.x_min + spec.x_max)
        gu = ss.guess_u if ss.guess_u is not None else 0.5 * (spec.u_min + spec.u_max)
        rows.append(np.concatenate([gx, gu]))
    rows.append(c)
    primes = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53, 59, 61, 67, 71]
    d = lo.size
    for k in range(1, count + 1):
        t = np.array([_radical_inverse(k, primes[i % len(primes)]) for i in range(d)])
        rows.append(lo + t * (hi - lo))
    return np.array(rows)


def _radical_inverse(k: int, base: int) -> float:
    out, f = 0.0, 1.0 / base
    while k > 0:
        k, digit = divmod(k, base)
        out += digit * f
        f /= base
    return out


def _box_violation(spec: PlantSpec, Z: np.ndarray) -> np.ndarray:
    """(N,) the largest violation of X × U by ``Z = (x, u)``, relative to the half-widths."""
    lo = np.concatenate([spec.x_min, spec.u_min])
    hi = np.concatenate([spec.x_max, spec.u_max])
    half = 0.5 * (hi - lo)
    v = np.maximum(lo - Z, Z - hi) / half
    return np.maximum(v.max(axis=1), 0.0)


def _newton_steady_state(plant: Plant, ys: np.ndarray, *, tol: float) -> SteadyStates:
    """Newton on the scaled equations with continuation and multiple starts.

    1. From the first start of :func:`newton_starts` at every point.
    2. Where that fails or lands outside X × U: from every start (the branch inside
       X × U is taken when one is found, else the least violating one).
    3. Continuation: points still outside X × U (or unsolved) restart from the solution of
       the nearest point whose solution lies inside, until nothing improves.
    """
    spec = plant.spec
    n, m, N = plant.n, plant.m, ys.shape[0]
    fun = steady_state_equations(plant)
    starts = newton_starts(spec)
    nz = n + m
    Zs = np.tile(starts[0], (N, 1))
    solved = np.zeros(N, dtype=bool)
    z1, ok1 = _damped_newton(fun, Zs, ys, nz, tol)
    Zs[ok1], solved[ok1] = z1[ok1], True
    viol = np.where(solved, _box_violation(spec, Zs), np.inf)
    redo = np.flatnonzero(viol > 0)
    if redo.size:
        S = starts.shape[0]
        Zm = np.repeat(starts[None], redo.size, axis=0).reshape(-1, nz)
        Ym = np.repeat(ys[redo], S, axis=0)
        zm, okm = _damped_newton(fun, Zm, Ym, nz, tol)
        vm = np.where(okm, _box_violation(spec, zm), np.inf).reshape(redo.size, S)
        best = vm.argmin(axis=1)
        better = vm[np.arange(redo.size), best] < viol[redo]
        pick = redo[better]
        Zs[pick] = zm.reshape(redo.size, S, nz)[better, best[better]]
        solved[pick] = True
        viol[pick] = vm[better, best[better]]
    for _pass in range(6):  # continuation from admissible neighbours
        inside = solved & (viol == 0)
        todo = np.flatnonzero(viol > 0)
        if todo.size == 0 or not inside.any():
            break
        done = np.flatnonzero(inside)
        d = ((ys[todo, None, :] - ys[None, done, :]) ** 2).sum(axis=2)
        zc, okc = _damped_newton(fun, Zs[done[d.argmin(axis=1)]], ys[todo], nz, tol)
        vc = np.where(okc, _box_violation(spec, zc), np.inf)
        better = vc < viol[todo]
        if not better.any():
            break
        Zs[todo[better]] = zc[better]
        solved[todo[better]] = True
        viol[todo[better]] = vc[better]
    xs, us = Zs[:, :n], Zs[:, n:]
    res = steady_state_residual(plant, ys, xs, us)
    return SteadyStates(xs, us, res, solved, "newton")


def equilibrium_branches(plant: Plant, y: np.ndarray, count: int = 64) -> np.ndarray:
    """Every distinct equilibrium for one steady output that Newton finds from many starts.

    Parameters
    ----------
    plant : Plant
        The plant.
    y : (p,) array
        The steady output.
    count : int
        Halton starts over X × U and as many over the box of ``spread = 3`` (plus the guess
        and the centre, :func:`newton_starts`).

    Returns
    -------
    (B, n+m) array
        The distinct solutions ``(x_s, u_s)`` (those inside X × U first), at most one per
        branch (scaled distance above 1e-6).
    """
    spec = plant.spec
    starts = np.vstack([newton_starts(spec, count), newton_starts(spec, count, spread=3.0)])
    nz = plant.n + plant.m
    Y = np.tile(np.asarray(y, dtype=float), (starts.shape[0], 1))
    z, ok = _damped_newton(steady_state_equations(plant), starts, Y, nz, 1e-10)
    z = z[ok]
    half = 0.5 * np.concatenate([spec.x_max - spec.x_min, spec.u_max - spec.u_min])
    out: list[np.ndarray] = []
    for row in z[np.argsort(_box_violation(spec, z), kind="stable")]:
        if all(np.max(np.abs(row - o) / half) > 1e-6 for o in out):
            out.append(row)
    return np.array(out).reshape(-1, nz)


def _mapped(fun: ca.Function, Z: np.ndarray, Y: np.ndarray) -> list[np.ndarray]:
    """``fun`` at the rows of ``Z`` (M, nz), ``Y`` (M, p): its outputs with M leading."""
    M = Z.shape[0]
    outs = fun.map(M)(Z.T, Y.T)
    outs = outs if isinstance(outs, (list, tuple)) else [outs]
    return [np.asarray(o) for o in outs]


def _damped_newton(
    fun: ca.Function, Z: np.ndarray, Y: np.ndarray, nz: int, tol: float, iters: int = 50
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised Newton with backtracking on the max-norm residual.

    Only the rows still iterating are evaluated (converged and failed rows drop out), the
    line search evaluates the residual alone and only on the rows it still halves; rows
    whose residual or Jacobian is not finite (e.g. sqrt of a negative level) fail. A
    singular Jacobian takes the least-squares step (batched pseudo-inverse)."""
    M = Z.shape[0]
    res_fun = fun.slice("F", [0, 1], [0])

    def norms(Zt: np.ndarray, Yt: np.ndarray) -> np.ndarray:
        F = _mapped(res_fun, Zt, Yt)[0].T
        good = np.isfinite(F).all(axis=1)
        return np.where(good, np.abs(np.where(good[:, None], F, 0.0)).max(axis=1), np.inf)

    Z = Z.copy()
    alive = np.ones(M, dtype=bool)
    conv = np.zeros(M, dtype=bool)
    for _ in range(iters):
        act = np.flatnonzero(alive & ~conv)
        if act.size == 0:
            break
        F, J = _mapped(fun, Z[act], Y[act])
        F = F.T
        J = J.reshape(nz, act.size, nz).transpose(1, 0, 2)
        finite = np.isfinite(F).all(axis=1) & np.isfinite(J).all(axis=(1, 2))
        alive[act[~finite]] = False
        norm = np.where(finite, np.abs(np.where(finite[:, None], F, 0.0)).max(axis=1), np.inf)
        conv[act[finite & (norm < tol)]] = True
        keep = finite & (norm >= tol)
        act, F, J, norm = act[keep], F[keep], J[keep], norm[keep]
        if act.size == 0:
            break
        try:
            dz = np.linalg.solve(J, -F[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:  # a singular row: least squares (batched SVD)
            dz = -(np.linalg.pinv(J) @ F[:, :, None])[:, :, 0]
        step = np.ones(act.size)
        search = np.arange(act.size)
        for _ls in range(20):  # backtracking line search on the rows not yet accepted
            nt = norms(Z[act[search]] + step[search, None] * dz[search], Y[act[search]])
            worse = nt > (1 - 1e-4 * step[search]) * norm[search]
            if not worse.any():
                break
            step[search[worse]] /= 2
            search = search[worse]
        Z[act] = Z[act] + step[:, None] * dz
    last = np.flatnonzero(alive & ~conv)
    if last.size:
        conv[last] = norms(Z[last], Y[last]) < tol
    return Z, alive & conv


@dataclass(frozen=True, eq=False)
class DiscretisationCheck:
    """How far ``substeps`` integrator steps over ``Ts`` are from twice as many.

    Attributes
    ----------
    error : float
        ``max |x⁺(substeps) − x⁺(2 substeps)| / half-width of X`` over the samples (the
        Richardson estimate of the discretisation error, relative to the state box); ``inf``
        when one map is not finite at a sample where the other is.
    x, u, w : (n,), (m,), (r,) arrays
        The sample where it is largest.
    state : int
        The state component where it is largest.
    substeps : int
        The spec's ``dynamics.substeps``.
    suggested : int
        The smallest ``substeps · 2^k`` (k ≤ 6) whose error is below ``tolerance`` (``0`` if
        none is).
    """

    error: float
    x: np.ndarray
    u: np.ndarray
    w: np.ndarray
    state: int
    substeps: int
    suggested: int


def _with_substeps(spec: PlantSpec, substeps: int) -> PlantSpec:
    return replace(spec, dynamics=replace(spec.dynamics, substeps=substeps))


def _refinement_error(step: dict[int, np.ndarray], substeps: int, half: np.ndarray) -> np.ndarray:
    """(N, n) ``|x⁺(substeps) − x⁺(2 substeps)| / half-width of X`` (inf if not finite),
    from the successors ``step[s]`` (N, n) of each number of substeps."""
    d = np.abs(step[substeps] - step[2 * substeps]) / half
    return np.where(np.isfinite(d), d, np.inf)


def discretisation_error(
    spec: PlantSpec, samples: int = 4000, seed: int = 0, tolerance: float = 0.01
) -> DiscretisationCheck | None:
    """The discretisation error of a continuous-time spec over X × U × W.

    The design takes the sampled map ``x⁺ = f(x, u, w)`` as the plant; an integrator step
    that is too coarse for the right-hand side over the box (a stage of RK4 that leaves the
    domain, the pole of a rational rate law) makes ``f`` and its Lipschitz constants
    meaningless long before it shows up as a wrong answer. This compares ``substeps`` steps
    with ``2·substeps`` at ``samples`` uniform random points of X × U × W.

    Parameters
    ----------
    spec : PlantSpec
        The spec.
    samples : int
        Number of random points.
    seed : int
        Seed of the points.
    tolerance : float
        Relative error up to which a number of substeps counts as enough (``suggested``).

    Returns
    -------
    DiscretisationCheck or None
        None for a discrete-time spec.
    """
    if spec.dynamics.kind != "continuous":
        return None
    rng = np.random.default_rng(seed)
    X = rng.uniform(spec.x_min, spec.x_max, (samples, spec.n))
    U = rng.uniform(spec.u_min, spec.u_max, (samples, spec.m))
    W = rng.uniform(-spec.w_bar, spec.w_bar, (samples, spec.r))
    s0 = spec.dynamics.substeps
    half = 0.5 * (spec.x_max - spec.x_min)
    step: dict[int, np.ndarray] = {}  # successors for s0 · 2^k substeps, each computed once

    def error(s: int) -> np.ndarray:
        for q in (s, 2 * s):
            if q not in step:
                step[q] = build_plant(_with_substeps(spec, q)).step_many(X, U, W)
        return _refinement_error(step, s, half)

    d = error(s0)
    k, state = np.unravel_index(int(np.argmax(d)), d.shape)
    suggested = s0 if d.max() <= tolerance else 0
    s = s0
    for _ in range(6 if suggested == 0 else 0):
        s *= 2
        if error(s).max() <= tolerance:
            suggested = s
            break
    return DiscretisationCheck(float(d[k, state]), X[k], U[k], W[k], int(state), s0, suggested)
