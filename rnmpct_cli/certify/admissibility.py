"""Certified admissibility of every ``y ∈ Y_t`` (Assumption 9) and the support-function
room of Assumptions 7.2 and 7.3.

Certified lower bounds over Y_t of the stage-N_p ε-margins ``x_s − (x_lo[N]+ε)``,
``(x_hi[N]−ε) − x_s``, ``u_s − (u_lo[N]+ε)``, ``(u_hi[N]−ε) − u_s`` and of the room
``s_Ω(y) = min_i(min(x_s,i − x_lo[N−1]_i, x_hi[N−1]_i − x_s,i)/σ_x,i, same for u with σ_u)``
(stage N−1) and ``s_f(y)`` (the same at stage N), ``σ_x = √diag(P⁻¹)``,
``σ_u = √diag(K P⁻¹ Kᵀ)``. Assumption 7.2 holds for all of Y_t when
``min s_Ω ≥ √ρ_Ω = √ρ + c``, Assumption 7.3 when ``min s_f ≥ √ρ`` (support function of the
ellipsoid: ``max_{δᵀPδ ≤ ρ} e_iᵀδ = √ρ σ_x,i``). Boxes straddling ∂Y_t are kept whole
(their bound also covers points outside Y_t: conservative, sound).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..design.types import Design
from ..model.plant import Plant, steady_state
from ..sets.ellipsoid import support_widths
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
from .forms import MeanValue
from .implicit import ImplicitSteadyState
from .interval import IntervalEvaluator
from .rounding import INF, REL_SAFETY, BoolArray, FloatArray, IntArray, down, up
from .steady_state import steady_state_expressions

_MAX_BATCH = 8192  # boxes split per round


@dataclass(frozen=True, eq=False)
class AdmissibilityCertificate:
    """Certified lower bounds over the whole polytope Y_t.

    Attributes
    ----------
    margin_lower : float
        Lower bound of ``min_{y∈Y_t} min_k m_k(y)``, ``m`` (2n+2m,) the stage-N_p margins
        ``x_s − (x_lo[N]+ε), (x_hi[N]−ε) − x_s, u_s − (u_lo[N]+ε), (u_hi[N]−ε) − u_s``;
        ``≥ 0`` certifies that every ``y ∈ Y_t`` is ε-admissible.
    margin_sampled : float
        The smallest sampled value (an upper bound of the true minimum).
    component_lower : numpy.ndarray
        Shape (2n+2m,): lower bound of ``min_{Y_t} m_k`` per component.
    s_omega_lower, s_omega_sampled : float
        Certified / sampled minimum over Y_t of ``s_Ω(y)`` (stage N_p−1 room, units of
        √level): Ass. 7.2 holds for all of Y_t when ``s_omega_lower ≥ √ρ_Ω``.
    s_xf_lower, s_xf_sampled : float
        The same at stage N_p: Ass. 7.3 holds when ``s_xf_lower ≥ √ρ``.
    converged : bool
        Every bound is within the tolerance of its sampled value.
    n_boxes, n_samples : int
        Boxes bounded and samples of Y_t used for the targets.
    unsettled : int
        Leaves left unsettled because the box budget was spent (0 when it was not).
    seconds : float
        Wall-clock time (measured, never used to decide).
    method : str
        How it was certified (for reports).
    """

    margin_lower: float
    margin_sampled: float
    component_lower: FloatArray
    s_omega_lower: float
    s_omega_sampled: float
    s_xf_lower: float
    s_xf_sampled: float
    n_boxes: int
    n_samples: int
    converged: bool
    unsettled: int
    seconds: float
    method: str

    @property
    def admissible(self) -> bool:
        """Whether every ``y ∈ Y_t`` is certified ε-admissible."""
        return bool(self.margin_lower >= 0.0)

    def room_margins(self, rho: float, inflation: float) -> tuple[float, float]:
        """Certified margins of Ass. 7.2 and 7.3 at level ρ (≥ 0 holds), units of √level:
        ``s_omega_lower − (√ρ + c)`` and ``s_xf_lower − √ρ``.

        Parameters
        ----------
        rho : float
            The level ρ of ``X_f``.
        inflation : float
            ``c``, so that ``√ρ_Ω = √ρ + c``.

        Returns
        -------
        tuple of float
            The margins of Ass. 7.2 and 7.3.
        """
        r = math.sqrt(max(rho, 0.0))
        return self.s_omega_lower - (r + inflation), self.s_xf_lower - r


def _stage_margins(
    xs: ca.SX,
    us: ca.SX,
    x_lo: FloatArray,
    x_hi: FloatArray,
    u_lo: FloatArray,
    u_hi: FloatArray,
    sig_x: FloatArray | None = None,
    sig_u: FloatArray | None = None,
) -> ca.SX:
    """``[x_s − x_lo, x_hi − x_s, u_s − u_lo, u_hi − u_s]`` (optionally divided by σ)."""
    parts = [xs - ca.DM(x_lo), ca.DM(x_hi) - xs, us - ca.DM(u_lo), ca.DM(u_hi) - us]
    if sig_x is None or sig_u is None:
        return ca.vertcat(*parts)
    # dividing by a slightly larger σ only lowers the room: sound
    sx = ca.DM(up(np.asarray(sig_x) * (1 + 1e-12)))
    su_arr = np.asarray(sig_u, dtype=float)
    keep = su_arr > 0
    su = ca.DM(up(np.where(keep, su_arr, 1.0) * (1 + 1e-12)))
    out = [parts[0] / sx, parts[1] / sx]
    for part in parts[2:]:
        idx = [i for i in range(su_arr.size) if keep[i]]
        if idx:
            out.append(part[idx] / su[idx])
    return ca.vertcat(*out)


def margin_expressions(design: Design, xs: ca.SX, us: ca.SX) -> tuple[ca.SX, list[IntArray]]:
    """The admissibility margins and the room of Ass. 7.2 / 7.3 as one SX vector in
    ``(x_s, u_s)``.

    Parameters
    ----------
    design : Design
        Needs ``gain``, ``tubes`` and ``setpoints``.
    xs, us : casadi.SX
        Shapes (n, 1), (m, 1): the steady state (symbols, or expressions of y).

    Returns
    -------
    tuple
        ``(g, groups)``: ``g`` the margins, ``groups`` the index sets ``[admissibility
        (2n+2m), room Ω (stage N_p−1), room X_f (stage N_p)]``.
    """
    tb = design.tubes
    N = design.N
    eps = float(design.setpoints.epsilon)
    sig_x, sig_u = support_widths(design.gain.K, design.gain.P)
    Nm1 = max(N - 1, 0)
    adm = _stage_margins(
        xs, us, tb.x_lo[N] + eps, tb.x_hi[N] - eps, tb.u_lo[N] + eps, tb.u_hi[N] - eps
    )
    om = _stage_margins(
        xs, us, tb.x_lo[Nm1], tb.x_hi[Nm1], tb.u_lo[Nm1], tb.u_hi[Nm1], sig_x, sig_u
    )
    xf = _stage_margins(xs, us, tb.x_lo[N], tb.x_hi[N], tb.u_lo[N], tb.u_hi[N], sig_x, sig_u)
    sizes = [int(adm.numel()), int(om.numel()), int(xf.numel())]
    starts = np.cumsum([0, *sizes])
    groups = [np.arange(starts[i], starts[i + 1]) for i in range(3)]
    return ca.vertcat(adm, om, xf), groups


def admissibility_expressions(
    design: Design, plant: Plant
) -> tuple[ca.SX, ca.SX, list[IntArray]] | None:
    """:func:`margin_expressions` of the closed-form steady state, an SX vector in y.

    Parameters
    ----------
    design : Design
        Needs ``gain``, ``tubes`` and ``setpoints``.
    plant : Plant
        Needs ``closed_form``.

    Returns
    -------
    tuple or None
        ``(y, g(y), groups)``: ``y`` (p, 1) symbol and :func:`margin_expressions` of
        ``(x_s(y), u_s(y))``; ``None`` without a closed-form steady state.
    """
    sym = steady_state_expressions(plant)
    if sym is None:
        return None
    y, xs, us = sym
    g, groups = margin_expressions(design, xs, us)
    return y, g, groups


class _ImplicitMargins:
    """Enclosures of the margins over y-boxes without a closed form: the steady states of
    a box enclosed by the Krawczyk operator (:mod:`.implicit`), the margins (affine in
    ``(x_s, u_s)``) by interval arithmetic over that enclosure; ``-inf`` on a box whose
    steady states are not enclosed (it is then bisected)."""

    def __init__(
        self, design: Design, plant: Plant, steady: ImplicitSteadyState | None = None
    ) -> None:
        z = ca.SX.sym("z", plant.n + plant.m)
        g, self.groups = margin_expressions(design, z[: plant.n], z[plant.n :])
        self.k = int(g.numel())
        self.plant = plant
        self.steady = steady if steady is not None else ImplicitSteadyState(plant)
        self.value = IntervalEvaluator(ca.Function("margins", [z], [ca.densify(g)]))
        self.numeric_z = ca.Function("margins_n", [z], [ca.densify(g)])

    def lower(self, lo: FloatArray, hi: FloatArray) -> FloatArray:
        ss = self.steady.enclose(lo, hi)
        zlo = np.where(ss.ok[:, None], ss.zlo, 0.0)
        zhi = np.where(ss.ok[:, None], ss.zhi, 0.0)
        (glo,), _ = self.value.evaluate([zlo], [zhi])
        return np.where(ss.ok[:, None], glo, -INF)

    def numeric(self, ys: FloatArray) -> FloatArray:
        st = steady_state(self.plant, ys)
        z = np.hstack([st.x, st.u])
        vals = np.asarray(self.numeric_z.map(len(ys))(z.T), dtype=float).T
        return np.where(st.ok[:, None], vals, -INF)


@dataclass(frozen=True, eq=False)
class _Bounded(Batch):
    """y-boxes (N, p) with the enclosure ``glo`` (N, K) and the group bounds ``glb`` (N, G)."""

    lo: FloatArray
    hi: FloatArray
    glo: FloatArray
    glb: FloatArray


def _polytope_min_bnb(
    lower: Callable[[FloatArray, FloatArray], FloatArray],
    k: int,
    groups: Sequence[IntArray],
    poly: Polytope,
    target: FloatArray,
    tol: FloatArray,
    budget: Budget,
) -> tuple[FloatArray, FloatArray, SearchResult[tuple[FloatArray, FloatArray]]]:
    """Certified lower bounds of ``min_{y ∈ Y_t} min_{k ∈ group} g_k(y)`` per group.

    Branch and bound (:func:`~rnmpct_cli.certify.bnb.branch_and_bound`) from the bounding
    box of Y_t, boxes outside Y_t dropped. A box is settled when its bound of every group
    is ``≥ target − tol`` (or it can no longer be bisected); at most ``_MAX_BATCH`` boxes
    are bisected per round (those farthest below their targets), the others are bounded
    again with the children; bisection along the widest coordinate relative to Y_t.

    Parameters
    ----------
    lower : callable
        ``(lo, hi) ↦ glo``: lower bounds (N, K) of ``g`` over the boxes in y (N, p).
    k : int
        K, the number of outputs of ``g``.
    groups : sequence of numpy.ndarray
        Index sets into the K outputs.
    poly : Polytope
        ``Y_t``.
    target, tol : numpy.ndarray
        Shape (G,): sampled minimum per group and the tolerance.
    budget : Budget
        Box budget; the bounds stay sound when it is spent.

    Returns
    -------
    lower : numpy.ndarray
        Shape (G,): sound lower bounds.
    comp_lower : numpy.ndarray
        Shape (K,): sound lower bounds per output (over the same partition).
    result : SearchResult
        Boxes bounded, convergence and the leaves left unsettled.
    """
    root, scale = polytope_root(poly)
    floor = target[None, :] - tol[None, :]

    def bound(bx: Boxes) -> _Bounded:
        glo = lower(bx.lo, bx.hi)
        glb = np.stack([glo[:, g].min(axis=1) for g in groups], axis=1)  # (N, G)
        return _Bounded(bx.lo, bx.hi, glo, glb)

    def settle(it: _Bounded) -> BoolArray:
        width = (it.hi - it.lo) / scale
        can_split = (width.max(axis=1) > 1e-9) & (0.5 * (it.lo + it.hi) > it.lo).any(axis=1)
        return (it.glb >= floor).all(axis=1) | ~can_split

    def fold(acc: tuple[FloatArray, FloatArray], it: _Bounded) -> tuple[FloatArray, FloatArray]:
        return np.minimum(acc[0], it.glb.min(axis=0)), np.minimum(acc[1], it.glo.min(axis=0))

    def split(it: _Bounded, _n: int) -> tuple[Boxes, IntArray]:
        lo, hi = it.lo, it.hi
        if lo.shape[0] > _MAX_BATCH:  # split the worst boxes first, bound the rest again
            order = np.argsort(-(floor - it.glb).max(axis=1))
            lo, hi = lo[order], hi[order]
            rest = Boxes(lo[_MAX_BATCH:], hi[_MAX_BATCH:])
            lo, hi = lo[:_MAX_BATCH], hi[:_MAX_BATCH]
        else:
            rest = Boxes(lo[:0], hi[:0])
        return rest.concat(bisect_widest(lo, hi, scale)), np.zeros(0, dtype=np.intp)

    search = Search(bound, settle, fold, split, prune=pruner(poly))
    init = (np.full(len(groups), INF), np.full(k, INF))
    res = branch_and_bound(root, search, init, budget)
    return res.value[0], res.value[1], res


def certify_admissibility(
    design: Design,
    plant: Plant,
    *,
    tol: float = 1e-3,
    max_boxes: int = 400_000,
    n_samples: int = 20_000,
    seed: int = 0,
    steady: ImplicitSteadyState | None = None,
) -> AdmissibilityCertificate | None:
    """Certified admissibility (Assumption 9) and the room of Assumptions 7.2 / 7.3 over Y_t.

    With a closed form the margins are enclosed as functions of y; without one, the
    steady states of every y-box are enclosed by the Krawczyk operator
    (:class:`~.implicit.ImplicitSteadyState`) and the margins over that enclosure.

    Parameters
    ----------
    design : Design
        Needs ``gain``, ``tubes`` and ``setpoints``.
    plant : Plant
        A closed form, or a square steady-state system (``p = m``).
    tol : float
        Relative tolerance: a bound is accepted within ``tol · max(|sampled min|, 1e-3)``
        of the sampled minimum.
    max_boxes : int
        Box budget of the branch and bound; when spent the bounds stay sound (the
        remaining boxes' enclosures are used), ``converged`` is False and ``unsettled``
        counts the boxes left.
    n_samples : int
        Samples of Y_t (plus vertices and edge midpoints) for the targets.
    seed : int
        Seed of the samples.
    steady : ImplicitSteadyState, optional
        Without a closed form: the enclosures of the steady states, shared with the other
        certificates (and their cache); a new one by default.

    Returns
    -------
    AdmissibilityCertificate or None
        ``None`` when the plant has no closed-form steady state and its steady-state
        system is not square (``p != m``), so that no enclosure can be built.
    """
    t0 = time.perf_counter()
    built = admissibility_expressions(design, plant)
    if built is None and plant.p != plant.m:
        return None
    poly = design.setpoints.polytope
    samples = poly.interior_samples(n_samples, seed=seed)
    if built is not None:
        y, g, groups = built
        enc = MeanValue(g, y)
        k = enc.k

        def lower_fn(lo: FloatArray, hi: FloatArray) -> FloatArray:
            return enc.enclose(lo, hi)[0]

        vals = np.asarray(enc.numeric(samples.T), dtype=float).reshape(k, -1).T
        how = "natural ∩ mean-value enclosures of the closed-form steady state"
    else:
        imp = _ImplicitMargins(design, plant, steady)
        groups, k, lower_fn = imp.groups, imp.k, imp.lower
        vals = imp.numeric(samples)
        how = (
            "the steady states of each box enclosed by the Krawczyk operator (no closed "
            "form), the margins over that enclosure"
        )
    vals = np.where(np.isfinite(vals), vals, -INF)
    target = np.array([vals[:, gr].min() for gr in groups])
    tol_abs = tol * np.maximum(np.abs(target), 1e-3)
    budget = Budget(max_boxes)
    lower, comp, res = _polytope_min_bnb(lower_fn, k, groups, poly, target, tol_abs, budget)
    converged = res.converged and bool((lower >= target - tol_abs).all())
    return AdmissibilityCertificate(
        margin_lower=float(lower[0]),
        margin_sampled=float(target[0]),
        component_lower=comp[groups[0]],
        s_omega_lower=float(lower[1]),
        s_omega_sampled=float(target[1]),
        s_xf_lower=float(lower[2]),
        s_xf_sampled=float(target[2]),
        n_boxes=res.n_boxes,
        n_samples=len(samples),
        converged=converged,
        unsettled=res.unsettled,
        seconds=time.perf_counter() - t0,
        method=f"interval branch and bound over y-boxes covering Y_t ({how}); boxes "
        "outside Y_t dropped",
    )


def room_cap(adm: AdmissibilityCertificate, c: float) -> float:
    """Largest ρ with certified room for Ass. 7.2 and 7.3: ``min(s_f², (s_Ω − c)²)``.

    Parameters
    ----------
    adm : AdmissibilityCertificate
        Certified ``s_Ω`` (``s_omega_lower``) and ``s_f`` (``s_xf_lower``).
    c : float
        The inflation of Ω (``√ρ_Ω = √ρ + c``).

    Returns
    -------
    float
        The cap (with the relative slack 1e-9), ``0.0`` when Y_t is not certified
        admissible or there is no room.
    """
    a = adm.s_omega_lower - c
    b = adm.s_xf_lower
    if not (adm.admissible and a > 0 and b > 0):
        return 0.0
    return float(down(min(a, b) ** 2 * (1.0 - REL_SAFETY)))
