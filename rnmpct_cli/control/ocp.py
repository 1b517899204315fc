"""The online problem P_Np(x, y_t) of the robust MPC for tracking as a CasADi NLP.

Decision variables are the corrections ``v_0 .. v_{N_p−1}`` of the prestabilised law
``u = π(y_s, x, v) = K (x − x_s) + v`` and the artificial steady output ``y_s``; for the
solver's sake the predicted states ``x̂_1 .. x̂_N`` can also be variables (multiple
shooting; single shooting eliminates them) and, when the spec gives no closed form of
``g_x, g_u``, so are ``x_s, u_s`` with the steady-state equalities. The NLP (problem P_Np of
the paper, section 3) is

    min   Σ_{j<N} ‖x̂_j − x_s‖²_Q + ‖v_j − u_s‖²_R + ‖x̂_N − x_s‖²_P + ‖y_s − y_t‖²_T
    s.t.  x̂_0 = x,   x̂_{j+1} = f(x̂_j, K (x̂_j − x_s) + v_j, 0),              j = 0..N−1
          x_lo[j] ≤ x̂_j ≤ x_hi[j]                (Z_π(j), state part),    j = 1..N−1
          u_lo[j] ≤ K (x̂_j − x_s) + v_j ≤ u_hi[j] (Z_π(j), input part),   j = 0..N−1
          (x̂_N − x_s)ᵀ P (x̂_N − x_s) ≤ ρ          (x̂_N ∈ X_f(y_s))
          A y_s ≤ b                               (y_s ∈ Y_t)
          (x_s, u_s) = (g_x(y_s), g_u(y_s))  or  x_s = f(x_s, u_s, 0), y_s = h(x_s, u_s)

with parameters ``(x, y_t)``. ``x_lo, x_hi, u_lo, u_hi`` are the stage-wise tightened bounds
of the design's tubes (``R(j)`` and ``|K| R(j)`` included). Stage 0 has ``R(0) = 0``: its
state bound concerns the measured ``x`` only (no decision) and its input bound is the plain
box U. ``x̂_N`` additionally carries the hard box X; it is implied by
``X_f(y_s) ⊆ Z_π(N_p) ⊆ X`` (Assumption 7.3) and keeps the solver in the model's domain
(e.g. ``sqrt`` of tank levels). ``y_s`` carries the bounding box of Y_t's vertices (implied
by ``A y_s ≤ b``), and ``x_s, u_s`` (when variables) the boxes X, U (implied by Y_t's
admissibility).

The staged formulation (``layout.staged``, closed form of g_x, g_u required) is the same
problem written for a structure-exploiting QP solver: multiple shooting with y_s copied to
every stage, ``y_s,0 = y_s``, ``y_s,j+1 = y_s,j``, stage j using ``(x_s, u_s)(y_s,j)`` and
the terminal terms ``(x_s, u_s)(y_s,N)``. Every copy equals y_s at a feasible point, so
its solutions are those of P_Np. Its variables and constraints are handed to the solver
stage by stage, ``[y_s,0, v_0, (x̂_1, y_s,1), v_1, …, (x̂_N, y_s,N)]`` and
``[gap_0, con_0, gap_1, con_1, …, con_N]`` (:func:`staged_order`): the OCP form HPIPM
detects (``gap_j`` the defect and copy rows of stage j+1, ``con_0`` the inputs of stage 0
and A y_s ≤ b, ``con_j`` the inputs of stage j, ``con_N`` the terminal level).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..design.types import Design
from ..model.plant import Plant
from .layout import OcpLayout


@dataclass(frozen=True, eq=False)
class OcpData:
    """The numbers of P_Np(x, y_t) taken from a design.

    Attributes
    ----------
    N, r : int
        Horizon N_p and number of perturbations.
    K : (m, n)
        Gain of the prestabilised law.
    P : (n, n)
        Terminal weight.
    Q, R, T : (n, n), (m, m), (p, p)
        Stage and offset weights.
    rho : float
        Level of the terminal set X_f(y_s) = {(x − x_s)ᵀ P (x − x_s) ≤ ρ}.
    x_lo, x_hi : (N+1, n)
        Tightened state bounds of Z_π(j).
    u_lo, u_hi : (N+1, m)
        Tightened input bounds of Z_π(j).
    x_min, x_max : (n,)
        The box X.
    u_min, u_max : (m,)
        The box U.
    A, b, vertices : (k, p), (k,), (q, p)
        The polytope Y_t = {A y ≤ b} and its vertices.
    """

    N: int
    r: int
    K: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    T: np.ndarray
    rho: float
    x_lo: np.ndarray
    x_hi: np.ndarray
    u_lo: np.ndarray
    u_hi: np.ndarray
    x_min: np.ndarray
    x_max: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    A: np.ndarray
    b: np.ndarray
    vertices: np.ndarray

    @classmethod
    def from_design(cls, design: Design) -> OcpData:
        """The data of a design.

        Parameters
        ----------
        design : Design
            With ``gain``, ``tubes``, ``setpoints`` and ``level``.
        """
        spec, tb, poly = design.spec, design.tubes, design.setpoints.polytope

        def arr(a: Any) -> np.ndarray:
            return np.asarray(a, dtype=float)

        return cls(
            int(tb.horizon), spec.r, arr(design.gain.K), arr(design.gain.P), arr(spec.Q),
            arr(spec.R), arr(spec.T), float(design.level.rho), arr(tb.x_lo), arr(tb.x_hi),
            arr(tb.u_lo), arr(tb.u_hi), arr(spec.x_min), arr(spec.x_max), arr(spec.u_min),
            arr(spec.u_max), arr(poly.A), arr(poly.b), arr(poly.vertices),
        )  # fmt: skip


@dataclass(frozen=True, eq=False)
class Nlp:
    """P_Np as handed to ``casadi.nlpsol``.

    Attributes
    ----------
    problem : dict
        ``{"x": z, "p": (x, y_t), "f": cost, "g": g}`` (CasADi SX).
    lbx, ubx : (z.size,)
        Bounds ``lbx ≤ z ≤ ubx`` (layout ``z``).
    lbg, ubg : (g.size,)
        Bounds ``lbg ≤ g ≤ ubg`` (layout ``g``).
    order_z, order_g : (z.size,), (g.size,) int arrays or None
        The solver's order of the variables and constraints: entry i of the solver's
        vector is entry ``order_z[i]`` of the layout's (staged formulation,
        :func:`staged_order`); ``problem``, ``lbx`` … ``ubg`` stay in layout order. None:
        the layout's order.
    """

    problem: dict[str, ca.SX]
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    order_z: np.ndarray | None = None
    order_g: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class Prediction:
    """A nominal prediction as CasADi expressions.

    Attributes
    ----------
    states : x̂_0 .. x̂_N (N+1 columns (n,)); x̂_j the shooting variables in multiple shooting.
    inputs : u_j = K (x̂_j − x_s) + v_j, j = 0..N−1.
    defects : x̂_{j+1} − f(x̂_j, u_j, 0) (multiple shooting; empty otherwise).
    """

    states: list[Any]
    inputs: list[Any]
    defects: list[Any]


def prestabilised_input(K: ca.DM, x: Any, x_s: Any, v: Any) -> Any:
    """The prestabilised law of Assumption 4: ``u = π(y_s, x, v) = K (x − x_s) + v``.

    Parameters
    ----------
    K : (m, n)
        The gain.
    x : (n,)
        The state.
    x_s : (n,)
        The steady state of y_s.
    v : (m,)
        The correction.
    """
    return K @ (x - x_s) + v


def _stage(a: Any, j: int) -> Any:
    """Entry j of a per-stage list, or ``a`` itself when it is one value for all stages."""
    return a[j] if isinstance(a, list) else a


def predict(
    f: ca.Function, K: ca.DM, x: Any, V: Any, x_s: Any, r: int, X_hat: Any = None
) -> Prediction:
    """The nominal prediction ``x̂_{j+1} = f(x̂_j, K (x̂_j − x_s) + v_j, 0)`` from ``x̂_0 = x``.

    Parameters
    ----------
    f : casadi.Function
        The discrete map ``(x (n,), u (m,), w (r,)) -> x+``.
    K : (m, n)
        The gain.
    x : (n,)
        The initial state x̂_0.
    V : (m, N)
        The corrections, one column per stage.
    x_s : (n,) or list of N (n,)
        The steady state (per stage in the staged formulation).
    r : int
        Number of perturbations (w = 0 here).
    X_hat : (n, N) or None
        Shooting states x̂_1..x̂_N (multiple shooting), or None (rollout).

    Returns
    -------
    Prediction
    """
    w0 = ca.DM.zeros(r)
    states, inputs, defects = [x], [], []
    for j in range(V.shape[1]):
        uj = prestabilised_input(K, states[j], _stage(x_s, j), V[:, j])
        inputs.append(uj)
        nxt = f(states[j], uj, w0)
        if X_hat is None:
            states.append(nxt)
        else:
            defects.append(X_hat[:, j] - nxt)
            states.append(X_hat[:, j])
    return Prediction(states, inputs, defects)


def terminal_value(P: ca.DM, d_N: Any) -> Any:
    """The terminal cost and level function ``V_f = (x̂_N − x_s)ᵀ P (x̂_N − x_s)``.

    Parameters
    ----------
    P : (n, n)
        The terminal weight.
    d_N : (n,)
        ``x̂_N − x_s``.
    """
    return ca.bilin(P, d_N, d_N)


def ocp_cost(
    data: OcpData, states: list[Any], V: Any, steady: tuple[Any, Any, Any], y_t: Any, d_N: Any
) -> Any:
    """The cost of P_Np(x, y_t).

    ``V_N = ‖y_s − y_t‖²_T + Σ_{j<N} (‖x̂_j − x_s‖²_Q + ‖v_j − u_s‖²_R) + ‖x̂_N − x_s‖²_P``,
    summed in this order.

    Parameters
    ----------
    data : OcpData
        The weights Q, R, P, T.
    states : list
        x̂_0 .. x̂_{N−1} (at least N columns (n,)).
    V : (m, N)
        The corrections v_j.
    steady : tuple
        ``(x_s (n,), u_s (m,), y_s (p,))`` the artificial steady state, input and output
        (x_s, u_s lists of N per-stage values in the staged formulation).
    y_t : (p,)
        The target.
    d_N : (n,)
        ``x̂_N − x_s`` (the expression the terminal constraint uses too).
    """
    Q, R, P, T = ca.DM(data.Q), ca.DM(data.R), ca.DM(data.P), ca.DM(data.T)
    x_s, u_s, y_s = steady
    cost = ca.bilin(T, y_s - y_t, y_s - y_t)
    for j in range(V.shape[1]):
        xj, xsj, usj = states[j], _stage(x_s, j), _stage(u_s, j)
        cost += ca.bilin(Q, xj - xsj, xj - xsj) + ca.bilin(R, V[:, j] - usj, V[:, j] - usj)
    return cost + terminal_value(P, d_N)


def steady_variables(plant: Plant, layout: OcpLayout, y_s: ca.SX) -> tuple[Any, Any, list[Any]]:
    """The steady state of y_s in P_Np.

    Parameters
    ----------
    plant : Plant
        Its ``closed_form`` gives ``(g_x, g_u)`` when the spec has one.
    layout : OcpLayout
        Says whether the closed form is used.
    y_s : (p,)
        The symbolic steady output.

    Returns
    -------
    (x_s, u_s, extra)
        ``(g_x(y_s), g_u(y_s), [])`` with a closed form, else two new decision variables
        ``extra = [x_s, u_s]`` (tied to y_s by the steady-state equalities of g).
    """
    if layout.closed_form:
        xs, us = plant.closed_form(y_s)
        return xs, us, []
    xs = ca.SX.sym("x_s", layout.n)
    us = ca.SX.sym("u_s", layout.m)
    return xs, us, [xs, us]


def constraints(
    data: OcpData,
    plant: Plant,
    layout: OcpLayout,
    pred: Prediction,
    steady: tuple[Any, Any, Any],
    d_N: Any,
) -> tuple[ca.SX, np.ndarray, np.ndarray]:
    """``(g, lbg, ubg)`` of P_Np in the order of ``layout.g``.

    Multiple shooting: the defects (= 0); the inputs of Z_π(j), j = 0..N−1; single shooting:
    x̂_1..x̂_{N−1} in Z_π(j) and x̂_N in the box X; ``V_f(x̂_N − x_s) ≤ ρ``; ``A y_s ≤ b``;
    without a closed form ``x_s − f(x_s, u_s, 0) = 0`` and ``y_s − h(x_s, u_s) = 0``.

    Parameters
    ----------
    data : OcpData
        The bounds, P, ρ, A and b.
    plant : Plant
        ``f`` and ``h`` of the steady-state equalities.
    layout : OcpLayout
        The order of the blocks.
    pred : Prediction
        The prediction's states, inputs and defects.
    steady : tuple
        ``(x_s, u_s, y_s)``; staged: y_s is the list y_s,0 .. y_s,N (x_s, u_s are not used).
    d_N : (n,)
        The expression ``x̂_N − x_s``.

    Returns
    -------
    (g, lbg, ubg)
    """
    n, N = layout.n, layout.N
    xs, us, ys = steady
    copies = ys[1:] if layout.staged else []
    ys = ys[0] if layout.staged else ys
    inf = np.inf
    g: list[Any] = [*pred.defects, *pred.inputs]
    lbg = [np.zeros(n * len(pred.defects)), data.u_lo[:N].reshape(-1)]
    ubg = [np.zeros(n * len(pred.defects)), data.u_hi[:N].reshape(-1)]
    if not layout.multiple:  # stage bounds j = 1..N−1 and the implied box X on x̂_N
        g += pred.states[1:]
        lbg += [data.x_lo[1:N].reshape(-1), data.x_min]
        ubg += [data.x_hi[1:N].reshape(-1), data.x_max]
    g += [terminal_value(ca.DM(data.P), d_N), ca.DM(data.A) @ ys]
    lbg += [np.array([-inf]), np.full(data.A.shape[0], -inf)]
    ubg += [np.array([data.rho]), data.b]
    if copies:
        g += [c - prev for prev, c in zip([ys, *copies[:-1]], copies, strict=True)]
        lbg += [np.zeros(N * layout.p)]
        ubg += [np.zeros(N * layout.p)]
    if not layout.closed_form:
        w0 = ca.DM.zeros(data.r)
        g += [xs - plant.f(xs, us, w0), ys - plant.h(xs, us)]
        lbg += [np.zeros(n + layout.p)]
        ubg += [np.zeros(n + layout.p)]
    return ca.vertcat(*g), np.concatenate(lbg), np.concatenate(ubg)


def variable_bounds(data: OcpData, layout: OcpLayout) -> tuple[np.ndarray, np.ndarray]:
    """``(lbx, ubx)`` in the order of ``layout.z``: x̂_1..x̂_{N−1} in Z_π(j) and x̂_N in X
    (multiple shooting), y_s (and its copies) in the bounding box of Y_t's vertices, x_s in
    X and u_s in U
    (when variables); the corrections v are free.

    Parameters
    ----------
    data : OcpData
        The bounds and the vertices of Y_t.
    layout : OcpLayout
        The order of the blocks of z.
    """
    z, N = layout.z, layout.N
    lbx = np.full(z.size, -np.inf)
    ubx = np.full(z.size, np.inf)
    if layout.multiple:
        lbx[z["x_hat"]] = np.vstack([data.x_lo[1:N], data.x_min]).reshape(-1)
        ubx[z["x_hat"]] = np.vstack([data.x_hi[1:N], data.x_max]).reshape(-1)
    lbx[z["y_s"]] = data.vertices.min(axis=0)
    ubx[z["y_s"]] = data.vertices.max(axis=0)
    if layout.staged:  # the same (implied) box on every copy
        lbx[z["y_s_copies"]] = np.tile(data.vertices.min(axis=0), N)
        ubx[z["y_s_copies"]] = np.tile(data.vertices.max(axis=0), N)
    if not layout.closed_form:
        lbx[z["x_s"]], ubx[z["x_s"]] = data.x_min, data.x_max
        lbx[z["u_s"]], ubx[z["u_s"]] = data.u_min, data.u_max
    return lbx, ubx


def build_nlp(data: OcpData, plant: Plant, layout: OcpLayout) -> Nlp:
    """P_Np(x, y_t) (module docstring) with decision vector and constraints of ``layout``.

    Parameters
    ----------
    data : OcpData
        The design's numbers.
    plant : Plant
        Its CasADi plant.
    layout : OcpLayout
        The layout (shooting and steady-state variables are decided there).

    Returns
    -------
    Nlp, with parameters ``p = (x (n,), y_t (p,))``.
    """
    n, m, p, N = layout.n, layout.m, layout.p, layout.N
    x0 = ca.SX.sym("x", n)
    yt = ca.SX.sym("y_t", p)
    V = ca.SX.sym("v", m, N)
    Xh = ca.SX.sym("xh", n, N) if layout.multiple else None
    ys = ca.SX.sym("y_s", p)
    xs, us, extra = steady_variables(plant, layout, ys)
    if layout.staged:  # y_s,j for stage j, y_s,N for the terminal terms
        Yc = ca.SX.sym("ysc", p, N)
        ys_stage = [ys] + [Yc[:, j] for j in range(N)]
        steady = [plant.closed_form(y) for y in ys_stage]
        xs_stage, us_stage = [s[0] for s in steady], [s[1] for s in steady]
        pred = predict(plant.f, ca.DM(data.K), x0, V, xs_stage[:N], data.r, Xh)
        dN = pred.states[N] - xs_stage[N]
        cost = ocp_cost(data, pred.states, V, (xs_stage[:N], us_stage[:N], ys), yt, dN)
        g, lbg, ubg = constraints(data, plant, layout, pred, (xs, us, ys_stage), dN)
        z = ca.vertcat(ca.vec(V), ca.vec(Xh), ys, ca.vec(Yc))
    else:
        pred = predict(plant.f, ca.DM(data.K), x0, V, xs, data.r, Xh)
        dN = pred.states[N] - xs  # one expression for the cost and the terminal constraint
        cost = ocp_cost(data, pred.states, V, (xs, us, ys), yt, dN)
        g, lbg, ubg = constraints(data, plant, layout, pred, (xs, us, ys), dN)
        z = ca.vertcat(ca.vec(V), *([ca.vec(Xh)] if layout.multiple else []), ys, *extra)
    lbx, ubx = variable_bounds(data, layout)
    problem = {"x": z, "p": ca.vertcat(x0, yt), "f": cost, "g": g}
    if not layout.staged:
        return Nlp(problem, lbx, ubx, lbg, ubg)
    order_z, order_g = staged_order(layout)
    return Nlp(problem, lbx, ubx, lbg, ubg, order_z, order_g)


def staged_order(layout: OcpLayout) -> tuple[np.ndarray, np.ndarray]:
    """The stage-by-stage order of the staged formulation (module docstring).

    Parameters
    ----------
    layout : OcpLayout
        A staged layout (closed form, no ``x_s, u_s`` variables).

    Returns
    -------
    (order_z, order_g)
        Index arrays (z.size,), (g.size,): entry i of the solver's vector is entry
        ``order[i]`` of the layout's.
    """
    n, m, p, N = layout.n, layout.m, layout.p, layout.N
    z, g = layout.z, layout.g

    def idx(sl: slice, j: int, width: int) -> list[int]:
        return list(range(sl.start + j * width, sl.start + (j + 1) * width))

    oz = list(range(z["y_s"].start, z["y_s"].stop)) + idx(z["v"], 0, m)
    og: list[int] = []
    for j in range(N):
        og += idx(g["defects"], j, n) + idx(g["copies"], j, p)  # gap_j: into stage j+1
        og += idx(g["inputs"], j, m)  # con_j
        if j == 0:
            og += list(range(g["setpoints"].start, g["setpoints"].stop))
        oz += idx(z["x_hat"], j, n) + idx(z["y_s_copies"], j, p)  # state of stage j+1
        if j + 1 < N:
            oz += idx(z["v"], j + 1, m)
    og += list(range(g["terminal"].start, g["terminal"].stop))  # con_N
    return np.array(oz, dtype=np.int64), np.array(og, dtype=np.int64)


__all__ = [
    "Nlp",
    "OcpData",
    "Prediction",
    "build_nlp",
    "constraints",
    "ocp_cost",
    "predict",
    "prestabilised_input",
    "staged_order",
    "steady_variables",
    "terminal_value",
    "variable_bounds",
]
