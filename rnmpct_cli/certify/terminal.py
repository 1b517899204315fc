"""Directional certificate of Assumption 7.5 (``f(Ω) ⊆ X_f``) and eq. (rnmpct_lyap_ineq)
(``V_f(φ) − V_f(δ) ≤ −δᵀQδ``) at one level ρ, for all ``y ∈ Y_t`` and ``x ∈ Ω(y)``.

The analytic certificate (:mod:`.remainder`) uses the triangle inequality
``‖φ‖_P ≤ ‖A_Kδ‖_P + ‖e‖_P``, which ignores that ``e`` is nearly orthogonal to ``A_Kδ``
where ``‖A_Kδ‖_P`` is largest; on the reference four-tank design it cannot hold at any ρ.
With ``δ = sGξ`` (``s = √ρ_Ω``, ``G = P^{-1/2}``, ``‖ξ‖ ≤ 1``), ``v = P^{1/2}φ/s = Mξ + ê``
and ``h = ‖v‖² − ‖Mξ‖²``: ``V_f(φ) = s²‖v‖²`` and
``(V_f(φ) − V_f(δ) + δᵀQδ)/s² = −ξᵀSξ + h``. A branch and bound over boxes
``Y_b × Ξ_b`` (:func:`~.directional.box_bounds`) bounds ``max ‖v‖²`` (invariance needs
``≤ ρ/ρ_Ω``) and ``max(−ξᵀSξ + h)`` on the shell ``r₀ ≤ ‖ξ‖ ≤ 1`` (the decrease needs it
negative); the inner ball ``‖δ‖_P ≤ r₀ s`` is covered by the analytic decrease certificate
with the remainder bound recomputed for radius ``r₀ s``. Box centres inside Y_t × ball are
checked too: a violation there refutes the condition.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..design.types import Design, terminal_inflation
from ..executor import Executor, LocalExecutor, Recipe
from ..model.plant import Plant
from ..sets.ellipsoid import rho_omega as omega_level
from ..sets.ellipsoid import support_widths
from ..sets.polytope import Polytope
from .bnb import (
    Batch,
    Budget,
    Search,
    SearchResult,
    bisect,
    branch_and_bound,
    budget_note,
    cover_boxes,
    outside_polytope,
)
from .directional import (
    _THREADS,
    Level,
    ball_beta,
    parallel_box_bounds,
    split_vertices,
    vertex_values,
)
from .functions import MEMO_BYTES, TerminalFunctions, TerminalRecipe
from .implicit import TerminalIngredients, design_terminal_functions
from .linear import LinearCertificate, certify_linear
from .remainder import certify_remainder, decrease_margin
from .rounding import INF, REL_SAFETY, BoolArray, FloatArray, IntArray, sqnorm_dn, sqnorm_up, up
from .ybox import (
    DIRECTIONAL_MAX_VERTICES,
    YBOX_MAX_BOXES,
    TerminalMethod,
    YBoxResult,
    directional_affordable,
    ybox_memory_bytes,
    ybox_search,
)


@dataclass(frozen=True, eq=False)
class DirectionalCertificate:
    """Certificate of Ass. 7.5 and eq. (rnmpct_lyap_ineq) at one level ρ: the y-box
    certificate alone, or with the B&B over (y, ξ) on the y-boxes it left open (``kind``).

    Attributes
    ----------
    rho, rho_omega : float
        The level and ``ρ_Ω = (√ρ + c)²``.
    invariance_certified : bool
        ``‖φ(δ)‖_P² ≤ ρ`` proven for all ``y ∈ Y_t``, ``‖δ‖_P ≤ √ρ_Ω``.
    invariance_bound : float
        Certified ``max ‖φ(δ)‖_P`` over the leaves (≤ √ρ when certified; ``inf`` when a box
        left the domain).
    invariance_margin : float
        ``√ρ − invariance_bound``.
    decrease_certified : bool
        ``V_f(φ) − V_f(δ) + δᵀQδ < 0`` proven on Ω \\ {0}.
    decrease_margin : float
        Certified ``m`` with ``V_f(φ) − V_f(δ) + δᵀQδ ≤ −m ‖δ‖²_P`` (min over the shell leaves
        and the inner ball).
    inner_radius : float
        ``r₀``: on ``‖δ‖_P ≤ r₀ √ρ_Ω`` the decrease comes from the analytic certificate.
    inner_margin : float
        Its analytic margin ``μ − (√λ̄ η' s' + ¼ η'² s'²)``, ``s' = r₀ √ρ_Ω``.
    refuted : str
        Empty, or which condition a point of Y_t × Ω was shown to violate (the condition is
        then false, not merely uncertified).
    n_boxes : int
        Boxes bounded.
    converged : bool
        The search ended with every leaf settled.
    max_boxes : int
        Its box budget.
    unsettled : int
        Leaves left unsettled because the box budget was spent (0 when it was not).
    seconds : float
        Wall-clock time (measured, never used to decide).
    method : str
        How it was certified (for reports).
    kind : TerminalMethod
        Which certificate decided: the y-box certificate alone (:mod:`.ybox`; then
        ``inner_radius`` is 1, the whole ball) or the y-box certificate and the directional
        branch and bound on the y-boxes it left open.
    ybox_boxes : int
        y-boxes bounded by the y-box certificate (included in ``n_boxes``).
    memory_bytes : int
        Bound of the memory the searches may hold (their box budgets times the bytes per
        box, plus one batch of work arrays, plus the per-box memo's limit
        :data:`~.functions.MEMO_BYTES` where the directional search ran).
    open_boxes : int
        y-boxes the y-box certificate left open (to the directional search when it ran).
    directional_root_bytes : int
        Memory the directional search would need for its root boxes alone on those
        (``open_boxes · 2^n`` boxes of :func:`directional_item_bytes`); reported when the
        rule did not run it.
    """

    rho: float
    rho_omega: float
    invariance_certified: bool
    invariance_bound: float
    invariance_margin: float
    decrease_certified: bool
    decrease_margin: float
    inner_radius: float
    inner_margin: float
    refuted: str
    n_boxes: int
    converged: bool
    max_boxes: int
    unsettled: int
    seconds: float
    method: str = (
        "branch and bound over (y, ξ) boxes, δ = s P^{-1/2} ξ: ‖Mξ‖² ≤ λ̄_b‖ξ‖² (corner "
        "bound), h = ‖v‖² − ‖Mξ‖² by vertex + diagonal-curvature and second-order Taylor "
        "forms with cancellation-free second derivatives of ê = P^{1/2}e/s; ξᵀSξ ≥ μ_b‖ξ‖² "
        "or a centred form; inner ball ‖δ‖_P ≤ r₀√ρ_Ω by the analytic decrease certificate"
    )
    kind: TerminalMethod = TerminalMethod.DIRECTIONAL
    ybox_boxes: int = 0
    memory_bytes: int = 0
    open_boxes: int = 0
    directional_root_bytes: int = 0

    @property
    def budget_note(self) -> str:
        """``""``, or the box budget that ran out and the leaves it left unsettled."""
        return budget_note(self.max_boxes, self.unsettled)

    @property
    def fallback_note(self) -> str:
        """``""``, or (y-box certificate alone, not certified) what the directional search
        it did not run would have needed to start."""
        certified = self.invariance_certified and self.decrease_certified
        if self.kind is not TerminalMethod.YBOX or certified or not self.open_boxes:
            return ""
        gib = self.directional_root_bytes / 2**30
        return (
            f"{self.open_boxes} y-boxes left open; the directional search (not run: more "
            f"than {DIRECTIONAL_MAX_VERTICES} vertices per (y, xi) box) would need "
            f"{gib:.3g} GiB for its root boxes alone"
        )


#: box budget of one directional branch and bound (the reference four-tank design needs
#: about 125 000 boxes at its ρ); capped so that its boxes fit in :data:`DIRECTIONAL_MEMORY`
MAX_BOXES = 5_000_000

#: bytes the boxes of one directional branch and bound may hold (its box budget is capped
#: to :func:`directional_budget`)
DIRECTIONAL_MEMORY = 2 * 2**30

_YBOX_METHOD = (
    "y-box interval matrices, ξ never split: ‖v‖ ≤ √λ̄_b + ½β_b, V_f(φ) − V_f(δ) + δᵀQδ ≤ "
    "−(μ_b − √λ̄_b β_b − ¼β_b²)‖δ‖²_P with λ̄_b, μ_b of [M](Y_b), [S](Y_b) (midpoint + "
    "radius norm, Weyl) and ‖ê‖ ≤ ½β_b‖ξ‖² from interval Hessians, or the sign-keeping "
    "bound −ξᵀWξ + 2ξᵀMᵀê + ‖ê‖² ≤ −(γν² − 2νb − ¼β_b²)‖ξ‖² (W = S, κ²I − MᵀM) with "
    "‖ZMᵀê‖ ≤ b‖ξ‖²; branch and bound in y only"
)


def directional_item_bytes(n: int, p: int) -> int:
    """Bytes of one (y, ξ) box of the directional branch and bound: its bounds, the
    ``2 · 2^(p+n)`` vertex values and a few scalars, twice (the work list is copied when
    boxes are added).

    Parameters
    ----------
    n, p : int
        State and output dimensions.

    Returns
    -------
    int
    """
    return 2 * 8 * (2 * 2 ** (p + n) + 3 * (p + n) + 8)


def directional_budget(n: int, p: int, max_boxes: int = MAX_BOXES) -> int:
    """The box budget of a directional branch and bound: ``max_boxes``, capped so that
    its boxes fit in :data:`DIRECTIONAL_MEMORY` (:func:`directional_item_bytes`).

    Parameters
    ----------
    n, p : int
        State and output dimensions.
    max_boxes : int
        The requested budget.

    Returns
    -------
    int
    """
    return int(max(1, min(max_boxes, DIRECTIONAL_MEMORY // directional_item_bytes(n, p))))


_R = float(up(1.0 + 1e-9))  # the ξ-boxes cover the ball of radius R ≥ 1
_R2 = float(up(_R * _R))


@dataclass(frozen=True, eq=False)
class _Fresh(Batch):
    """(y, ξ) boxes (N, p+n) to bound, with the bounds of their parents (N,) and the bounds
    of c and h at their vertices (N, 2^(p+n))."""

    lo: FloatArray
    hi: FloatArray
    parent_c: FloatArray
    parent_d: FloatArray
    vc: FloatArray
    vh: FloatArray


@dataclass(frozen=True, eq=False)
class _Item(Batch):
    """Bounded (y, ξ) boxes: ``best_c``, ``best_d`` the smallest invariance / decrease bounds
    of the box and its ancestors, ``dim`` the coordinate to bisect next, ``gap`` the
    priority (how far from settled), ``ok`` both conditions settled, ``settled`` (``ok``
    or not bisectable), ``refute_c`` / ``refute_d`` the centre violates Ass. 7.5 /
    eq. (rnmpct_lyap_ineq)."""

    lo: FloatArray
    hi: FloatArray
    best_c: FloatArray
    best_d: FloatArray
    dim: IntArray
    gap: FloatArray
    vc: FloatArray
    vh: FloatArray
    ok: BoolArray
    settled: BoolArray
    refute_c: BoolArray
    refute_d: BoolArray


@dataclass(frozen=True)
class _Folded:
    """What the leaves give: ``worst_c`` (max invariance bound), ``worst_d`` (min decrease
    margin on the shell), ``refuted`` and ``stuck`` (a leaf that cannot be bisected any
    more stayed unsettled)."""

    worst_c: float = 0.0
    worst_d: float = INF
    refuted: str = ""
    stuck: bool = False


@dataclass(frozen=True, eq=False)
class _Directional:
    """The callbacks of the directional branch and bound at one level (see
    :func:`_directional_bnb`)."""

    lv: Level
    batch: int
    yscale: FloatArray  # (p,) widths of the bounding box of Y_t
    executor: Executor | None = None  # where the boxes are bounded (None: here)
    recipe: Recipe[TerminalFunctions] | None = None  # lv.fns for a remote executor

    @property
    def thr_c(self) -> float:
        return self.lv.kappa2 * (1.0 - REL_SAFETY)

    def prune(self, f: _Fresh) -> BoolArray:
        p = self.lv.fns.p
        out = outside_polytope(f.lo[:, :p], f.hi[:, :p], self.lv.poly.A, self.lv.poly.b)
        return out | (sqnorm_dn(f.lo[:, p:], f.hi[:, p:]) > self.lv.R2)

    def bound(self, f: _Fresh) -> _Item:
        p = self.lv.fns.p
        lo, hi = f.lo, f.hi
        ylo, yhi, zlo, zhi = lo[:, :p], hi[:, :p], lo[:, p:], hi[:, p:]
        vm = (f.vc.max(axis=1), f.vh.max(axis=1))
        bb = parallel_box_bounds(self.lv, ylo, yhi, zlo, zhi, vm, self.executor, self.recipe)
        best_c = np.minimum(f.parent_c, bb.ub_c)
        best_d = np.minimum(f.parent_d, np.where(bb.inner, -INF, bb.ub_d))
        ok_c = best_c <= self.thr_c
        ok_d = best_d <= -REL_SAFETY * bb.nmin_eff
        mid = 0.5 * (lo + hi)
        width = np.hstack([(yhi - ylo) / self.yscale, (zhi - zlo) / 2.0])
        splittable = (mid > lo) & (mid < hi) & (width > 1e-12)
        ok = ok_c & ok_d
        cont = np.where(~ok_c[:, None], bb.cont_c, 0.0) + np.where(~ok_d[:, None], bb.cont_d, 0.0)
        # no finite score (an enclosure left the domain): bisect the widest coordinate
        bad = ~np.isfinite(cont).all(axis=1) | (cont >= 1e300).any(axis=1)
        cont = np.where(bad[:, None], width, cont)
        dim = np.argmax(np.where(splittable, cont, -1.0), axis=1)
        gap = np.maximum(np.where(ok_c, -INF, best_c - self.thr_c), np.where(ok_d, -INF, best_d))
        settled = ok | ~splittable.any(axis=1)
        return _Item(
            lo, hi, best_c, best_d, dim, gap, f.vc, f.vh, ok, settled, bb.refute_c, bb.refute_d
        )

    def settle(self, it: _Item) -> BoolArray:
        return it.settled

    def stop(self, it: _Item) -> bool:
        return bool(it.refute_c.any() or it.refute_d.any())

    def fold(self, acc: _Folded, it: _Item) -> _Folded:
        p = self.lv.fns.p
        worst_c, worst_d = max(acc.worst_c, float(it.best_c.max())), acc.worst_d
        nmax = sqnorm_up(it.lo[:, p:], it.hi[:, p:])
        shell = nmax > self.lv.r0 * self.lv.r0
        if shell.any():
            md = -it.best_d[shell] / np.minimum(self.lv.R2, nmax[shell])
            worst_d = min(worst_d, float(md.min()))
        refuted = acc.refuted or (
            "invariance" if it.refute_c.any() else "decrease" if it.refute_d.any() else ""
        )
        stuck = acc.stuck or bool((it.settled & ~it.ok).any())
        return _Folded(worst_c, worst_d, refuted, stuck)

    def _split_vertices(self, ch: _Item) -> tuple[FloatArray, FloatArray]:
        ex = self.executor
        local = ex is None or not ex.remote
        return _split_on(self, _LOCAL if local else ex, ch)

    def split(self, pool: _Item, _n: int) -> tuple[_Fresh, IntArray]:
        k = min(self.batch, len(pool))
        order = np.argsort(-pool.gap, kind="stable")
        ch = pool.take(order[:k])
        vc, vh = self._split_vertices(ch)
        lo, hi = bisect(ch.lo, ch.hi, ch.dim)
        two = (np.concatenate([ch.best_c, ch.best_c]), np.concatenate([ch.best_d, ch.best_d]))
        return _Fresh(lo, hi, *two, vc, vh), order[k:]


#: In this process the children's vertices are split in the threads of the box bounds.
_LOCAL = LocalExecutor(threads=_THREADS)

_SplitItem = tuple[FloatArray, FloatArray, IntArray, FloatArray, FloatArray, float]


def _split_piece(fns: TerminalIngredients, item: _SplitItem) -> tuple[FloatArray, FloatArray]:
    """:func:`split_vertices` of one span of boxes (a piece for an executor)."""
    lo, hi, dim, vc, vh, s = item
    return split_vertices(fns, lo, hi, dim, vc, vh, s)


def _split_on(d: _Directional, executor: Executor, ch: _Item) -> tuple[FloatArray, FloatArray]:
    """:func:`split_vertices` of the boxes ``ch`` in ``executor.pieces`` spans on
    ``executor``, put back in its order (all lower halves, then all upper halves); each box
    is evaluated on its own, so the result does not depend on the spans or the executor."""
    N = len(ch)
    cuts = np.linspace(0, N, executor.pieces(N) + 1).astype(int)
    spans = list(itertools.pairwise(int(c) for c in cuts))
    items = [
        (ch.lo[a:b], ch.hi[a:b], ch.dim[a:b], ch.vc[a:b], ch.vh[a:b], d.lv.s) for a, b in spans
    ]
    res = executor.map(_split_piece, d.lv.fns, d.recipe, items)
    halves = [(b - a, r) for (a, b), r in zip(spans, res, strict=True)]
    out = []
    for j in range(2):  # c, h
        low = [r[j][:m] for m, r in halves]
        high = [r[j][m:] for m, r in halves]
        out.append(np.vstack(low + high))
    return out[0], out[1]


def _directional_bnb(
    fns: TerminalIngredients,
    poly: Polytope,
    s: float,
    kappa2: float,
    r0: float,
    budget: Budget,
    y_boxes: tuple[FloatArray, FloatArray] | None = None,
    batch: int = 8192,
    executor: Executor | None = None,
    recipe: Recipe[TerminalFunctions] | None = None,
) -> tuple[SearchResult[_Folded], bool]:
    """Branch and bound of the directional bounds at one level (``s = √ρ_Ω``,
    ``κ² = ρ/ρ_Ω``, inner radius ``r₀``).

    Items are boxes ``Y_b × Ξ_b`` covering ``(Y_t ∩ box) × unit ball`` (the y-boxes times
    the ``2^n`` orthants of the ξ-box ``[−R, R]^n``, ``R = 1 + 1e-9``), bounded by
    :func:`~rnmpct_cli.certify.directional.box_bounds`. An item is settled when its
    invariance bound is ``≤ κ²(1 − 1e-9)`` and its decrease bound is negative (or its
    ξ-box lies in the inner ball); a bound on a box also holds on its sub-boxes, so each
    item keeps the best bound of its ancestors. Unsettled items are bisected (up to
    ``batch`` per round, the farthest from settled first, stable order) along the
    coordinate that contributes most to the bound. The search stops early when a box
    centre in Y_t × ball violates a condition. With a remote ``executor`` each round's
    fresh boxes are bounded, and the vertices of the children evaluated, in pieces on its
    workers (which build ``fns`` from ``recipe``); the pieces come back in order and every
    decision stays here, so the result is the same.

    Returns
    -------
    result : SearchResult of _Folded
        Its value: ``worst_c``, the certified ``max ‖v‖² = max V_f(φ)/ρ_Ω`` (the maximum of
        the bounds of all leaves, settled or not: a sound bound even when the budget ran
        out); ``worst_d``, the certified ``min −(bound)/max‖ξ‖²`` over all shell leaves
        (``inf`` if none; ``> 0`` certifies the decrease on the shell); ``refuted``,
        ``""``, ``"invariance"`` or ``"decrease"`` (a centre point violates it).
    converged : bool
        Every leaf settled: both conditions certified.
    """
    n = fns.n
    R = _R
    ylo, yhi = y_boxes if y_boxes is not None else cover_boxes(poly, 2)
    orth = np.array(list(itertools.product([0.0, 1.0], repeat=n)))
    zlo0 = np.where(orth == 0, -R, 0.0)
    zhi0 = np.where(orth == 0, 0.0, R)
    B, O = ylo.shape[0], orth.shape[0]
    lo = np.hstack([np.repeat(ylo, O, axis=0), np.tile(zlo0, (B, 1))])
    hi = np.hstack([np.repeat(yhi, O, axis=0), np.tile(zhi0, (B, 1))])
    vc, vh = vertex_values(fns, lo, hi, s)
    parent = np.full(lo.shape[0], INF)
    roots = _Fresh(lo, hi, parent, parent.copy(), vc, vh)
    V = poly.vertices
    yscale = np.maximum(V.max(axis=0) - V.min(axis=0), 1e-300)
    d = _Directional(Level(fns, poly, s, kappa2, r0, _R2), batch, yscale, executor, recipe)
    search = Search(d.bound, d.settle, d.fold, d.split, prune=d.prune, stop=d.stop)
    res = branch_and_bound(roots, search, _Folded(), budget)
    f = res.value
    return res, res.converged and not f.refuted and not f.stuck


def _inner_radius(
    fns: TerminalIngredients,
    linear: LinearCertificate,
    s: float,
    candidates: Sequence[float] = (0.6, 0.5, 0.4, 0.35, 0.3, 0.25, 0.2, 0.15, 0.1, 0.06, 0.03),
) -> tuple[float, float, str]:
    """Largest ``r₀`` (fraction of ``s = √ρ_Ω``) on whose ball the analytic decrease holds.

    For ``‖δ‖_P ≤ r₀ s`` the analytic certificate with the remainder bound of that ball
    reads ``μ − (√λ̄ η' s' + ¼ η'² s'²) ≥ 0`` (``s' = r₀ s``, :func:`decrease_margin`);
    ``η' s'`` is bounded both by the Hessian / vertex bound η of the remainder
    (:func:`certify_remainder`) and by ``β r₀`` from :func:`ball_beta` (the Hessian in the
    P-metric directly). Returns ``(r₀, margin, which bound)``; ``r₀ = 0`` if none holds.
    """
    sig_x, sig_u = support_widths(fns.K, fns.P)
    lam, mu = linear.lambda_bar, linear.mu
    for r in candidates:
        beta = ball_beta(fns, linear.box_lo, linear.box_hi, s, r)
        m_beta = mu - (math.sqrt(lam) * beta * r + 0.25 * beta * beta * r * r)
        rem = certify_remainder(
            fns, linear.box_lo, linear.box_hi, r * s, sig_x, sig_u, subdivisions=1
        )
        m_eta = decrease_margin(lam, mu, rem.eta, (r * s) ** 2)
        best = max(m_beta, m_eta)
        if math.isfinite(best) and best > REL_SAFETY:
            which = "P-metric Hessian bound β" if m_beta >= m_eta else "η (Hessian, vertices)"
            return float(r), float(best), which
    return 0.0, -INF, "none"


def certify_terminal(
    design: Design,
    plant: Plant,
    rho: float,
    *,
    linear: LinearCertificate | None = None,
    max_boxes: int = MAX_BOXES,
    functions: TerminalIngredients | None = None,
    method: TerminalMethod | None = None,
    executor: Executor | None = None,
) -> DirectionalCertificate | None:
    """Certificate of Ass. 7.5 and eq. (rnmpct_lyap_ineq) at level ρ, for all ``y ∈ Y_t``
    and ``‖δ‖_P ≤ √ρ_Ω``.

    First the y-box certificate (:func:`~.ybox.ybox_search`, polynomial in n); where it
    leaves y-boxes open, the directional branch and bound over ``(y, ξ)`` boxes on those
    y-boxes only, if the rule allows it: by default when ``2^(p+n) ≤``
    :data:`~.ybox.DIRECTIONAL_MAX_VERTICES` (:func:`~.ybox.directional_affordable`, fixed
    by the dimensions before any search). Without the fallback the y-box search bisects
    its failing y-boxes (up to :data:`~.ybox.YBOX_MAX_BOXES`); with it, it only bounds
    the start boxes. A condition is certified when it holds on every leaf of either.

    Parameters
    ----------
    design : Design
        Needs ``gain``, ``tubes`` (for ``c = omega_inflation(P, F(N_p−1))``) and
        ``setpoints``.
    plant : Plant
        A closed form, or a square steady-state system (``p = m``): then the steady states
        of each y-box come from their Krawczyk enclosures, and the y-derivatives the
        directional bounds need from the chain rule (:mod:`.implicit_forms`).
    rho : float
        The level ρ (``ρ_Ω = (√ρ + c)²``).
    linear : LinearCertificate, optional
        Reused (its y-boxes start the search); computed if absent.
    max_boxes : int
        Box budget of the directional branch and bound (capped by
        :func:`directional_budget` to bound its memory); when spent, the certificate says
        not certified (the bounds found so far are reported, they are sound) and how many
        boxes it left unsettled.
    functions : TerminalFunctions or ImplicitMatrices, optional
        Reused (its enclosure caches too); built from the design if absent
        (:func:`~.implicit.design_terminal_functions`).
    method : TerminalMethod, optional
        Force the y-box certificate alone (``YBOX``) or allow the directional fallback
        whatever the dimensions (``DIRECTIONAL``); ``None``: the rule above.
    executor : Executor, optional
        Where the y-box search and the directional branch and bound bound their boxes
        (:mod:`rnmpct_cli.executor`; default: in this process). A remote one (a dask
        cluster) gets each round's boxes in pieces, its workers building the functions
        from ``design.gain`` and ``design.spec`` (so ``functions`` must be those of the
        design, as built by :meth:`TerminalFunctions.for_design` from
        ``build_plant(design.spec)``); the certificate is the same (only ``seconds``
        differs).

    Returns
    -------
    DirectionalCertificate or None
        ``None`` without a closed-form steady state when ``p != m``.
    """
    t0 = time.perf_counter()
    fns = functions or design_terminal_functions(design, plant)
    if fns is None:
        return None
    if linear is None:
        linear = certify_linear(design, plant, functions=fns)
        assert linear is not None
    c = terminal_inflation(design)
    rho_omega = omega_level(rho, c)
    s = math.sqrt(rho_omega)
    kappa2 = rho / rho_omega
    n, p, poly = fns.n, fns.p, design.setpoints.polytope
    if method is None:
        fallback = directional_affordable(n, p)
    else:
        fallback = method is TerminalMethod.DIRECTIONAL
    # a remote executor rebuilds closed-form ingredients from the spec; the Krawczyk
    # ingredients keep their solves here, so their searches stay in this process
    remote = executor is not None and executor.remote and isinstance(fns, TerminalFunctions)
    ex = executor if remote else None
    recipe = TerminalRecipe.for_design(design) if remote else None
    yb = ybox_search(
        fns,
        poly,
        s,
        kappa2,
        (linear.box_lo, linear.box_hi),
        bisect_boxes=not fallback,
        executor=ex,
        recipe=recipe,
    )
    ymem = ybox_memory_bytes(n, p, fns.m)
    if not fallback or yb.open_lo.shape[0] == 0:
        roots = yb.open_lo.shape[0] * 2**n * directional_item_bytes(n, p)
        return _ybox_certificate(rho, rho_omega, kappa2, yb, ymem, roots, t0)
    budget = directional_budget(n, p, max_boxes)
    r0, inner_margin, _ = _inner_radius(fns, linear, s)
    # without an inner ball the decrease near δ = 0 cannot be settled: certify Ass. 7.5 only
    r_eff = r0 if r0 > 0 else 2.0
    res, converged = _directional_bnb(
        fns,
        poly,
        s,
        kappa2,
        r_eff,
        Budget(budget),
        y_boxes=(yb.open_lo, yb.open_hi),
        executor=ex,
        recipe=recipe,
    )
    ub_c = max(res.value.worst_c, yb.worst_c_ok)
    m_d, refuted = min(res.value.worst_d, yb.worst_d_ok), res.value.refuted
    thr = kappa2 * (1.0 - REL_SAFETY)
    # the bounds folded over all leaves (settled or not) decide, each condition on its own
    inv_ok = bool((ub_c <= thr and refuted != "invariance") or yb.worst_c <= thr)
    dec_ok = bool((r0 > 0 and m_d > 0 and refuted != "decrease") or yb.worst_d >= REL_SAFETY)
    if yb.worst_c <= thr:
        ub_c = min(ub_c, yb.worst_c)
    dec_margin = min(m_d, inner_margin) if r0 > 0 else -INF
    if yb.worst_d >= REL_SAFETY:
        dec_margin = max(dec_margin, yb.worst_d)
    bound = float(up(s * math.sqrt(ub_c))) if math.isfinite(ub_c) else INF
    return DirectionalCertificate(
        rho=float(rho),
        rho_omega=float(rho_omega),
        invariance_certified=inv_ok,
        invariance_bound=bound,
        invariance_margin=float(math.sqrt(rho) - bound),
        decrease_certified=dec_ok,
        decrease_margin=float(dec_margin),
        inner_radius=float(r0),
        inner_margin=float(inner_margin),
        refuted=refuted,
        n_boxes=int(res.n_boxes + yb.n_boxes),
        converged=bool(converged),
        max_boxes=int(budget),
        unsettled=int(res.unsettled),
        seconds=time.perf_counter() - t0,
        kind=TerminalMethod.DIRECTIONAL,
        ybox_boxes=int(yb.n_boxes),
        memory_bytes=int(ymem + budget * directional_item_bytes(n, p) + MEMO_BYTES),
        open_boxes=int(yb.open_lo.shape[0]),
        directional_root_bytes=int(yb.open_lo.shape[0] * 2**n * directional_item_bytes(n, p)),
    )


def _ybox_certificate(
    rho: float,
    rho_omega: float,
    kappa2: float,
    yb: YBoxResult,
    memory: int,
    root_bytes: int,
    t0: float,
) -> DirectionalCertificate:
    """The certificate from the y-box search alone (the whole ball is its "inner ball")."""
    ub_c, m_d = yb.worst_c, yb.worst_d
    s = math.sqrt(rho_omega)
    bound = float(up(s * math.sqrt(ub_c))) if math.isfinite(ub_c) else INF
    return DirectionalCertificate(
        rho=float(rho),
        rho_omega=float(rho_omega),
        invariance_certified=bool(ub_c <= kappa2 * (1.0 - REL_SAFETY)),
        invariance_bound=bound,
        invariance_margin=float(math.sqrt(rho) - bound),
        decrease_certified=bool(m_d >= REL_SAFETY),
        decrease_margin=float(m_d),
        inner_radius=1.0,
        inner_margin=float(m_d),
        refuted="",
        n_boxes=int(yb.n_boxes),
        converged=bool(yb.converged),
        max_boxes=int(YBOX_MAX_BOXES),
        unsettled=int(yb.unsettled),
        seconds=time.perf_counter() - t0,
        method=_YBOX_METHOD,
        kind=TerminalMethod.YBOX,
        ybox_boxes=int(yb.n_boxes),
        memory_bytes=int(memory),
        open_boxes=int(yb.open_lo.shape[0]),
        directional_root_bytes=int(root_bytes),
    )
