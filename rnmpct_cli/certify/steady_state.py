"""Steady-state expressions of the closed form, regularity of the steady-state Jacobian
over Y_t (Assumption 3) and a certified Lipschitz constant ``L_g`` of ``g_x`` (Assumption 10).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .._format import number_text as num
from ..design.types import Design
from ..model.plant import Plant
from ..sets.polytope import Polytope
from .bnb import (
    Batch,
    Boxes,
    Budget,
    Search,
    SearchResult,
    bisect_widest,
    branch_and_bound,
    polytope_root,
    pruner,
)
from .forms import Taylor2

if TYPE_CHECKING:
    from .implicit import ImplicitSteadyState
from .rounding import (
    INF,
    LINALG_SAFETY,
    UNIT_ROUNDOFF,
    BoolArray,
    FloatArray,
    IntArray,
    mid_rad,
    sum_up,
    up,
)

NO_CLOSED_FORM = "not certified: no closed-form steady state"


def steady_state_expressions(plant: Plant) -> tuple[ca.SX, ca.SX, ca.SX] | None:
    """``(y, x_s(y), u_s(y))`` as SX expressions from the spec's closed form.

    Parameters
    ----------
    plant : Plant
        Its ``closed_form`` ``g: y ↦ (x_s, u_s)`` (expanded to SX if needed).

    Returns
    -------
    tuple of casadi.SX or None
        ``y`` (p, 1) symbol, ``x_s`` (n, 1), ``u_s`` (m, 1); ``None`` when the plant has no
        closed form ``plant.closed_form``.
    """
    g = plant.closed_form
    if g is None:
        return None
    if not g.is_a("SXFunction"):
        g = g.expand()
    y = ca.SX.sym("y", plant.p)
    xs, us = g(y)
    return y, ca.SX(xs), ca.SX(us)


@dataclass(frozen=True, eq=False)
class JacobianCertificate:
    """Certified regularity of ``J(y) = [[f_x − I, f_u], [h_x, h_u]]`` at ``(x_s(y), u_s(y), 0)``
    for every ``y ∈ Y_t`` (Ass. 3, Remark: the steady-state map is locally unique).

    Attributes
    ----------
    margin : float
        ``1 − max_b ‖ |I − R_b J_c| + |R_b| ΔJ ‖_∞`` over the leaves ``b`` (``R_b ≈ J_c⁻¹``):
        ``> 0`` certifies that every matrix of every leaf's interval matrix is
        non-singular (``‖I − R J‖ < 1`` ⇒ ``R J`` invertible).
    min_inverse_condition : float
        Sampled ``min σ_min/σ_max`` of ``J`` (evidence, not part of the bound).
    certified : bool
        ``margin > 0``.
    n_boxes : int
        Boxes bounded.
    converged : bool
        Every leaf reached the target norm (the margin is sound either way).
    unsettled : int
        Leaves left unsettled because the box budget was spent (0 when it was not).
    seconds : float
        Wall-clock time (measured, never used to decide).
    method : str
        How it was certified (for reports).
    """

    margin: float
    min_inverse_condition: float
    certified: bool
    n_boxes: int
    converged: bool
    unsettled: int
    seconds: float
    method: str = (
        "interval matrix of J over y-boxes covering Y_t; ‖|I − R J_c| + |R| ΔJ‖_∞ < 1 "
        "with R ≈ J_c⁻¹ (rounding of R J_c bounded by γ_n |R||J_c|)"
    )


#: the method of :class:`JacobianCertificate` without a closed form
IMPLICIT_METHOD = (
    "Krawczyk operator of the steady-state equations over y-boxes covering Y_t (no closed "
    "form): K(Z) ⊂ int Z proves one steady state in Z and every J of Z non-singular; "
    "norm ‖I − C [J](Z)‖_∞, C ≈ J(z_c)⁻¹"
)


def _regularity_norms(jlo: FloatArray, jhi: FloatArray) -> FloatArray:
    """``‖ |I − R J_c| + |R| ΔJ ‖_∞`` (upper bound) per interval matrix (N, k, k); ``inf``
    where an entry is unbounded or ``J_c`` is numerically singular."""
    n, k = jlo.shape[0], jlo.shape[1]
    c, r = mid_rad(jlo.reshape(n, -1), jhi.reshape(n, -1))
    Jc, dJ = c.reshape(n, k, k), r.reshape(n, k, k)
    out = np.full(n, INF)
    finite = np.isfinite(dJ).all(axis=(1, 2))
    for i in np.flatnonzero(finite):
        try:
            R = np.linalg.inv(Jc[i])
        except np.linalg.LinAlgError:
            continue
        if not np.isfinite(R).all():
            continue
        absR = np.abs(R)
        # |fl(R J_c) − R J_c| ≤ γ_k |R| |J_c|, γ_k = k u / (1 − k u) (doubled for the
        # subtraction from I)
        gamma = 2.0 * (k + 2) * UNIT_ROUNDOFF / (1.0 - (k + 2) * UNIT_ROUNDOFF)
        E = up(np.abs(np.eye(k) - R @ Jc[i]) + gamma * (absR @ np.abs(Jc[i])))
        E = up(E + up(absR @ dJ[i]) * (1 + 4 * k * UNIT_ROUNDOFF))
        out[i] = float(sum_up(E, axis=1).max())
    return out


@dataclass(frozen=True, eq=False)
class _Bounded(Batch):
    """y-boxes (N, p) with their regularity norms (N,)."""

    lo: FloatArray
    hi: FloatArray
    norms: FloatArray


def _worst_regularity_norm(
    norms: Callable[[FloatArray, FloatArray], FloatArray],
    poly: Polytope,
    target: float,
    budget: Budget,
) -> SearchResult[float]:
    """``max`` of the regularity norms ``norms(lo, hi)`` (N,) over the leaves of a partition
    of Y_t, the number of boxes bounded and the leaves left unsettled.

    Branch and bound from the bounding box of Y_t (boxes outside dropped): a leaf is
    settled when its norm is ``≤ target`` or its relative width is ``≤ 1e-6``; the others
    are all bisected along their widest coordinate relative to Y_t.
    """
    root, scale = polytope_root(poly)

    def bound(bx: Boxes) -> _Bounded:
        return _Bounded(bx.lo, bx.hi, norms(bx.lo, bx.hi))

    def settle(it: _Bounded) -> BoolArray:
        return (it.norms <= target) | ~(((it.hi - it.lo) / scale).max(axis=1) > 1e-6)

    def fold(worst: float, it: _Bounded) -> float:
        return max(worst, float(it.norms.max()))

    def split(it: _Bounded, _n: int) -> tuple[Boxes, IntArray]:
        return bisect_widest(it.lo, it.hi, scale), np.zeros(0, dtype=np.intp)

    search = Search(bound, settle, fold, split, prune=pruner(poly))
    return branch_and_bound(root, search, 0.0, budget)


def _closed_form_norms(
    plant: Plant, sym: tuple[ca.SX, ca.SX, ca.SX]
) -> tuple[Callable[[FloatArray, FloatArray], FloatArray], Callable[[FloatArray], FloatArray]]:
    """Regularity norms of ``J(x_s(y), u_s(y))`` enclosed over y-boxes (second-order
    Taylor form of the closed form), and ``J`` at points (N, k, k)."""
    y, xs, us = sym
    J = plant.steady_state_jacobian_expr()
    Jy = ca.substitute([J], [plant.x, plant.u], [xs, us])[0]
    k = plant.n + plant.m
    enc = Taylor2(Jy, y)

    def norms(lo: FloatArray, hi: FloatArray) -> FloatArray:
        glo, ghi, _, _ = enc.enclose(lo, hi)
        # vec() is column-major: entry (i, j) at j*k + i
        jlo = glo.reshape(-1, k, k).transpose(0, 2, 1)
        jhi = ghi.reshape(-1, k, k).transpose(0, 2, 1)
        return _regularity_norms(jlo, jhi)

    def points(ys: FloatArray) -> FloatArray:
        vals = np.asarray(enc.numeric(ys.T), dtype=float).reshape(k, k, -1, order="F")
        return np.moveaxis(vals, 2, 0)

    return norms, points


def _implicit_norms(
    plant: Plant, steady: ImplicitSteadyState | None = None
) -> tuple[Callable[[FloatArray, FloatArray], FloatArray], Callable[[FloatArray], FloatArray]]:
    """Without a closed form: the Krawczyk contraction ``‖I − C [∂G/∂z](Z)‖_∞`` of each
    y-box (:class:`~.implicit.ImplicitSteadyState`; ``inf`` where the test fails), and
    ``J`` at the numerical steady states of points (N, k, k)."""
    from ..model.plant import steady_state
    from .implicit import ImplicitSteadyState

    imp = steady if steady is not None else ImplicitSteadyState(plant)
    k = plant.n + plant.m
    Jf = ca.Function("J_ss", [plant.x, plant.u], [ca.densify(plant.steady_state_jacobian_expr())])

    def norms(lo: FloatArray, hi: FloatArray) -> FloatArray:
        return imp.enclose(lo, hi).contraction

    def points(ys: FloatArray) -> FloatArray:
        ss = steady_state(plant, ys)
        vals = np.asarray(Jf.map(len(ys))(ss.x.T, ss.u.T), dtype=float)
        J = vals.reshape(k, len(ys), k).transpose(1, 0, 2)  # map: blocks side by side
        return np.where(ss.ok[:, None, None], J, np.nan)

    return norms, points


def certify_steady_state_jacobian(
    design: Design,
    plant: Plant,
    *,
    target: float = 0.5,
    max_boxes: int = 100_000,
    n_samples: int = 2000,
    steady: ImplicitSteadyState | None = None,
) -> JacobianCertificate | None:
    """Certify that ``J(y)`` is non-singular on all of ``Y_t`` (Ass. 3).

    Branch and bound over y-boxes (bounding box of Y_t, boxes outside dropped): a leaf is
    settled when its regularity norm (:func:`_regularity_norms`) is ``≤ target``; boxes
    above are bisected until the budget is spent. The margin is ``1 − max`` over all
    leaves, settled or not (sound whatever the budget).

    Parameters
    ----------
    design : Design
        Needs ``setpoints``.
    plant : Plant
        A closed form, or else the steady states are enclosed by the Krawczyk operator.
    target : float
        A leaf is settled when its norm is ``≤ target``.
    max_boxes : int
        Box budget of the branch and bound.
    n_samples : int
        Samples of Y_t for the reported inverse condition number.
    steady : ImplicitSteadyState, optional
        Without a closed form: the enclosures of the steady states, shared with the other
        certificates (and their cache).

    Returns
    -------
    JacobianCertificate or None
        ``None`` when ``J`` is not square (``p ≠ m``).
    """
    t0 = time.perf_counter()
    if plant.p != plant.m:
        return None
    sym = steady_state_expressions(plant)
    if sym is None:
        norms, points = _implicit_norms(plant, steady)
    else:
        norms, points = _closed_form_norms(plant, sym)
    poly = design.setpoints.polytope
    ys = poly.interior_samples(n_samples, seed=5)
    sv = np.linalg.svd(np.nan_to_num(points(ys)), compute_uv=False)
    with np.errstate(invalid="ignore", divide="ignore"):
        inv_cond = float(np.nanmin(sv[:, -1] / sv[:, 0]))
    budget = Budget(max_boxes)
    res = _worst_regularity_norm(norms, poly, target, budget)
    worst = res.value
    margin = 1.0 - worst
    return JacobianCertificate(
        margin=float(margin),
        min_inverse_condition=inv_cond,
        certified=bool(margin > 0),
        n_boxes=res.n_boxes,
        converged=bool(worst <= target),
        unsettled=res.unsettled,
        seconds=time.perf_counter() - t0,
        **({} if sym is not None else {"method": IMPLICIT_METHOD}),
    )


def certified_steady_state_lipschitz(
    design: Design,
    plant: Plant,
    *,
    max_boxes: int = 2_000_000,
    steady: ImplicitSteadyState | None = None,
) -> float | None:
    """A certified ``L_g ≥ sup_{y ∈ Y_t} ‖∂x_s/∂y‖₂`` (Ass. 10): the spectral norm of the
    matrix of certified ``sup |∂g_x,i/∂y_j|`` (``‖J‖₂ ≤ ‖ |J| ‖₂`` and the norm of a
    nonnegative matrix grows with its entries), widened by a relative 1e-10 for the SVD.

    With a closed form the entries are bounded over the bounding box of Y_t (convex, so a
    Lipschitz constant of g_x there); without one, over y-boxes covering Y_t (itself
    convex) from the Krawczyk enclosures of ``∂(x_s, u_s)/∂y = −J⁻¹ ∂G/∂y``
    (:func:`implicit_lipschitz_table`).

    Parameters
    ----------
    design : Design
        Needs ``setpoints``.
    plant : Plant
        A closed form, or a square steady-state system (``p = m``).
    max_boxes : int
        Box budget of :func:`~rnmpct_cli.certify.branch_and_bound.certified_abs_sup`
        (closed form) or of the search over y-boxes (at most :data:`IMPLICIT_LG_BOXES`).
    steady : ImplicitSteadyState, optional
        Without a closed form: the enclosures of the steady states, shared with the other
        certificates (and their cache).

    Returns
    -------
    float or None
        ``L_g``; ``None`` without a closed-form steady state when ``p != m``.
    """
    from .branch_and_bound import certified_abs_sup

    sym = steady_state_expressions(plant)
    if sym is None:
        if plant.p != plant.m:
            return None
        table = implicit_lipschitz_table(
            design, plant, max_boxes=min(max_boxes, IMPLICIT_LG_BOXES), steady=steady
        )
        J = table.upper
    else:
        y, xs, _ = sym
        fun = ca.Function("dgx_dy", [y], [ca.densify(ca.vec(ca.jacobian(xs, y)))])
        V = design.setpoints.polytope.vertices
        res = certified_abs_sup(fun, V.min(axis=0), V.max(axis=0), max_boxes=max_boxes)
        J = np.asarray(res.upper, dtype=float).reshape(plant.p, plant.n).T
    if not np.isfinite(J).all():
        return INF
    return float(up(np.linalg.norm(J, 2) * (1 + LINALG_SAFETY)))


#: box budget of the search of :func:`implicit_lipschitz_table` by default
IMPLICIT_LG_BOXES = 20_000


@dataclass(frozen=True, eq=False)
class SteadyStateDerivativeTable:
    """Certified entrywise bounds of ``|∂x_s/∂y|`` over Y_t without a closed form.

    Attributes
    ----------
    upper : numpy.ndarray
        Shape (n, p): ``sup_{y ∈ Y_t} |∂x_s,i/∂y_j| ≤ upper_ij`` (``inf`` where a box was
        not enclosed).
    sampled : numpy.ndarray
        Shape (n, p): the maximum of ``|∂x_s,i/∂y_j|`` at the numerical steady states of
        samples of Y_t (a lower bound of the supremum).
    n_boxes : int
        y-boxes bounded.
    converged : bool
        Every leaf within the tolerance of the sampled maxima.
    unsettled : int
        Leaves left because the box budget was spent (their bounds are folded in).
    """

    upper: FloatArray
    sampled: FloatArray
    n_boxes: int
    converged: bool
    unsettled: int


@dataclass(frozen=True, eq=False)
class _Derivative(Batch):
    """y-boxes (N, p) with their bounds of ``|∂x_s/∂y|`` (N, n, p)."""

    lo: FloatArray
    hi: FloatArray
    mag: FloatArray


def implicit_lipschitz_table(
    design: Design,
    plant: Plant,
    *,
    tol: float = 0.01,
    max_boxes: int = IMPLICIT_LG_BOXES,
    n_samples: int = 500,
    steady: ImplicitSteadyState | None = None,
) -> SteadyStateDerivativeTable:
    """Certified ``sup |∂x_s,i/∂y_j|`` over Y_t from Krawczyk enclosures (no closed form).

    Branch and bound over y-boxes from the bounding box of Y_t (boxes outside dropped;
    Y_t is convex, so a bound of the derivative on it is a Lipschitz constant there): on
    each box :meth:`~.implicit.ImplicitSteadyState.derivative` encloses
    ``∂(x_s, u_s)/∂y`` for the branch through the box's centre steady state; a leaf is
    settled when every entry is within ``tol`` of the sampled maximum (relative to the
    largest sampled entry) or its relative width is ``≤ 1e-6``. The table is the
    entrywise maximum over all leaves, settled or not (sound whatever the budget).

    Parameters
    ----------
    design : Design
        Needs ``setpoints``.
    plant : Plant
        A square steady-state system (``p = m``).
    tol : float
        Relative tolerance against the sampled maxima.
    max_boxes : int
        Box budget.
    n_samples : int
        Samples of Y_t for the targets.
    steady : ImplicitSteadyState, optional
        Shared enclosures of the steady states (a new one by default).

    Returns
    -------
    SteadyStateDerivativeTable
    """
    from .implicit import ImplicitSteadyState

    imp = steady if steady is not None else ImplicitSteadyState(plant)
    n = plant.n
    poly = design.setpoints.polytope
    ys = poly.interior_samples(n_samples, seed=7)
    pts = np.abs(imp.derivative_points(ys)[:, :n, :])
    sampled = np.nanmax(np.where(np.isfinite(pts), pts, np.nan), axis=0)
    sampled = np.where(np.isfinite(sampled), sampled, 0.0)
    target = sampled * (1.0 + tol) + tol * float(sampled.max(initial=0.0))
    root, scale = polytope_root(poly)

    def bound(bx: Boxes) -> _Derivative:
        lo, hi = imp.derivative(bx.lo, bx.hi)
        return _Derivative(bx.lo, bx.hi, np.maximum(np.abs(lo), np.abs(hi))[:, :n, :])

    def settle(it: _Derivative) -> BoolArray:
        ok = (it.mag <= target[None]).all(axis=(1, 2))
        return ok | ~(((it.hi - it.lo) / scale).max(axis=1) > 1e-6)

    def fold(acc: FloatArray, it: _Derivative) -> FloatArray:
        return np.maximum(acc, it.mag.max(axis=0))

    def split(it: _Derivative, _n: int) -> tuple[Boxes, IntArray]:
        return bisect_widest(it.lo, it.hi, scale), np.zeros(0, dtype=np.intp)

    search = Search(bound, settle, fold, split, prune=pruner(poly))
    res = branch_and_bound(root, search, np.zeros((n, plant.p)), Budget(max_boxes))
    upper = np.where(np.isnan(res.value), INF, res.value)
    return SteadyStateDerivativeTable(
        upper=upper,
        sampled=sampled,
        n_boxes=res.n_boxes,
        converged=bool(res.converged and (upper <= target).all()),
        unsettled=res.unsettled,
    )


def premise_failure(design: Design, plant: Plant, n_samples: int = 500) -> str:
    """``""`` if the closed form is an equilibrium of f at samples of Y_t (the premise
    ``φ(0) = 0``, checked to the residual tolerance of :func:`plant.steady_state`), else the
    reason. A numerical check of a premise, not part of the certificate.

    Parameters
    ----------
    design : Design
        Needs ``setpoints``.
    plant : Plant
        Needs ``closed_form``.
    n_samples : int
        Samples of Y_t checked.

    Returns
    -------
    str
    """
    from ..model.plant import steady_state

    ys = design.setpoints.polytope.interior_samples(n_samples, seed=3)
    ss = steady_state(plant, ys)
    if ss.ok.all():
        return ""
    return (
        "not certified: the closed-form steady state is not an equilibrium of f "
        f"(residual up to {num(float(np.max(ss.residual)), '.3g')})"
    )
