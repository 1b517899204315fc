"""The y-box certificate of Assumption 7.5 and eq. (rnmpct_lyap_ineq): interval matrices on
boxes of ``y`` only, the direction ``ξ`` never split, so its cost is polynomial in n.

Notation of :mod:`.terminal`: ``δ = sGξ`` (``s = √ρ_Ω``, ``G = P^{-1/2}``, ``‖ξ‖ ≤ 1``),
``v = P^{1/2}φ/s = M(y)ξ + ê(y, ξ)``, ``V_f(φ) = s²‖v‖²`` and
``(V_f(φ) − V_f(δ) + δᵀQδ)/s² = −ξᵀS(y)ξ + 2(Mξ)ᵀê + ‖ê‖²``. On a y-box ``Y_b``:

* ``‖M(y)‖₂ ≤ √λ̄_b`` and ``λ_min(S(y)) ≥ μ_b`` from the interval matrices ``[M](Y_b)``,
  ``[S](Y_b)`` (midpoint norm plus radius norm, Weyl; or the corner form) of
  :meth:`~.functions.TerminalFunctions.matrices`;
* ``‖ê(y, ξ)‖ ≤ ½ β_b ‖ξ‖²`` for ``‖ξ‖ ≤ 1`` (:func:`box_betas`): ``ê(y, 0) = 0`` and
  ``∇_ξ ê(y, 0) = 0``, so ``ê_i = ∫₀¹ (1 − t) ξᵀ A_i(tξ) ξ dt`` with
  ``A_i = s P^{1/2}[G ∇²φ_j G]_j`` bounded entrywise in magnitude over the box hulls of
  ``x_s(Y_b) + {‖δ‖_P ≤ t s}`` for the pieces of ``t ∈ [0, 1]``.

With ``r = ‖ξ‖ ≤ 1``:

* invariance ``‖v‖ ≤ √λ̄_b r + ½ β_b r² ≤ √λ̄_b + ½ β_b``, so ``f(Ω) ⊆ X_f`` on ``Y_b`` when
  ``(√λ̄_b + ½ β_b)² ≤ κ² = ρ/ρ_Ω`` (:func:`invariance_bound`);
* decrease ``−ξᵀSξ + h ≤ −μ_b r² + √λ̄_b β_b r³ + ¼ β_b² r⁴ ≤ −m_b r²`` with
  ``m_b = μ_b − √λ̄_b β_b − ¼ β_b²`` (the bracket grows with r), i.e.
  ``V_f(φ) − V_f(δ) + δᵀQδ ≤ −m_b ‖δ‖²_P`` (:func:`decrease_bound`).

Both are the analytic margins of :mod:`.remainder`, but local in y: λ̄_b, μ_b and β_b are
those of the box, not the worst over Y_t. A branch and bound over y-boxes only bisects
the boxes whose bounds fail; a box whose bounds fail at its centre point too (the limit
of y-bisection) is left open at once (only a split of ξ, the directional certificate,
could settle it). Every operation is outward rounded (:mod:`.rounding`).

Cost per y-box: :data:`SEGMENTS` interval evaluations of the ``n³`` Hessian entries over an
``(n+m)``-box, as many times ``n`` symmetric eigenvalue problems of size n, and the interval
matrices of ``M``, ``S`` (``2n²`` entries, ``2^p`` corners): ``O(n⁴ + 2^p n³)`` flops and
``O(n³)`` memory per box, in batches of at most :data:`BATCH_BYTES`; the search keeps
``O(p)`` numbers per box (:func:`ybox_memory_bytes`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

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
    outside_polytope,
)
from .directional import _beta, _xi_hessian_mag
from .implicit import TerminalIngredients
from .rounding import (
    INF,
    REL_SAFETY,
    BoolArray,
    FloatArray,
    IntArray,
    down,
    up,
)


class TerminalMethod(enum.Enum):
    """How Assumption 7.5 and eq. (rnmpct_lyap_ineq) were certified at one level."""

    #: interval matrices on y-boxes, ξ never split (:mod:`.ybox`): polynomial in n
    YBOX = "y-box interval matrices"
    #: y-box certificate, then branch and bound over (y, ξ) boxes on the y-boxes it left
    #: open (:mod:`.terminal`): ``2^(p+n)`` vertex bounds per box
    DIRECTIONAL = "directional branch and bound"


#: the directional fallback is tried only when its (y, ξ) boxes have at most this many
#: vertices ``2^(p+n)`` (p + n ≤ 6: the four-tank and the cascades up to n = 4); beyond,
#: its work and memory per box (and the number of its root boxes, ``2^n`` per y-box) grow
#: exponentially and the y-box certificate alone decides
DIRECTIONAL_MAX_VERTICES = 64

#: y-boxes bounded by one y-box search at most (its memory: :func:`ybox_memory_bytes`)
YBOX_MAX_BOXES = 2048

#: pieces of the segment [0, ξ] in the remainder bound (:func:`box_betas`)
SEGMENTS = 4

#: bytes of the work arrays of one batch of :func:`box_betas` at most
BATCH_BYTES = 256 * 2**20


def directional_affordable(n: int, p: int) -> bool:
    """Whether the directional fallback is tried: ``2^(p+n) ≤``
    :data:`DIRECTIONAL_MAX_VERTICES` (a typed rule on the dimensions, fixed before any
    search, never on elapsed time).

    Parameters
    ----------
    n : int
        State dimension.
    p : int
        Output (setpoint) dimension.

    Returns
    -------
    bool
    """
    return p + n <= 62 and 2 ** (p + n) <= DIRECTIONAL_MAX_VERTICES


def ybox_memory_bytes(n: int, p: int, m: int, max_boxes: int = YBOX_MAX_BOXES) -> int:
    """Bound of the memory a y-box search holds: its kept boxes (``2p + 8`` floats each,
    twice for the concatenations) plus one batch of work arrays (:func:`_batch_size`).

    Parameters
    ----------
    n, p, m : int
        State, output and input dimensions.
    max_boxes : int
        The box budget.

    Returns
    -------
    int
    """
    kept = 2 * 8 * (2 * p + 8) * max_boxes
    return int(kept + _batch_size(n, m) * _bytes_per_box(n, m))


def _bytes_per_box(n: int, m: int) -> int:
    """Work bytes of one y-box in :func:`box_betas` (about 12 arrays of ``n³`` floats and
    the interval evaluation of the Hessian over ``n + m`` inputs)."""
    return 8 * (12 * n**3 + 4 * (n + m))


def _batch_size(n: int, m: int) -> int:
    """Boxes per batch of :func:`box_betas` (so that a batch stays within
    :data:`BATCH_BYTES`)."""
    return max(1, min(4096, BATCH_BYTES // _bytes_per_box(n, m)))


def box_betas(
    fns: TerminalIngredients,
    ylo: FloatArray,
    yhi: FloatArray,
    s: float,
    r: float = 1.0,
    segments: int = SEGMENTS,
) -> FloatArray:
    """``β_b`` (N,) with ``‖ê(y, ξ)‖ ≤ ½ β_b ‖ξ‖²`` for ``y ∈ Y_b`` and ``‖ξ‖ ≤ r``.

    ``ê(y, 0) = 0`` and ``∇_ξ ê(y, 0) = 0``, so (Taylor, integral remainder)
    ``ê_i(ξ) = ∫₀¹ (1 − t) ξᵀ A_i(tξ) ξ dt`` with ``A_i = ∂²_ξ ê_i = s P^{1/2}[G ∇²φ_j G]_j``.
    The segment ``t ∈ [0, 1]`` is cut at ``t_k = k/K`` (``K = segments``); on piece k,
    ``A_i(tξ)`` lies in its enclosure over the box hull of ``x_s(Y_b) ± t_{k+1} r s σ_x``,
    ``u_s(Y_b) ± t_{k+1} r s σ_u`` (which contains every ``tδ``, ``‖δ‖_P ≤ rs``), where
    ``|ξᵀA_iξ| ≤ λ_max(Ā_i)‖ξ‖²`` (``Ā_i ≥ |A_i|`` entrywise) and
    ``β^{(k)} = ‖(λ_max(Ā_i))_i‖``; with ``∫_{t_k}^{t_{k+1}} 2(1 − t) dt = w_k``,
    ``β_b = Σ_k w_k β^{(k)}`` (the large Hessians near the rim of Ω weigh little). Each
    step rounded up; ``inf`` where an enclosure leaves the plant's domain. Evaluated in
    batches of bounded memory (:data:`BATCH_BYTES`).

    Parameters
    ----------
    fns : TerminalFunctions or ImplicitMatrices
        The ingredients (``hess``, ``P``, ``K`` and the steady-state enclosure ``steady``,
        closed form or Krawczyk).
    ylo, yhi : numpy.ndarray
        Shape (N, p): the y-boxes.
    s : float
        ``√ρ_Ω``.
    r : float
        Radius (fraction of s) of the ball of ξ.
    segments : int
        Pieces K of the segment ``[0, ξ]`` (K Hessian enclosures per box).

    Returns
    -------
    numpy.ndarray
        Shape (N,).
    """
    n, m = fns.n, fns.m
    N = ylo.shape[0]
    K = max(int(segments), 1)
    out = np.zeros(N)
    sig_x, sig_u = support_widths(fns.K, fns.P)
    step = _batch_size(n, m)
    for k in range(K):
        t0, t1 = k / K, (k + 1) / K
        w = float(up(np.array((1.0 - t0) ** 2 - (1.0 - t1) ** 2)))
        rt = t1 * r * s
        rad = np.concatenate([up(rt * sig_x * (1 + 1e-12)), up(rt * sig_u * (1 + 1e-12))])
        for a in range(0, N, step):
            b = min(a + step, N)
            wlo, whi = fns.steady.box(ylo[a:b], yhi[a:b])
            res = fns.hess.evaluate_flat_detailed(down(wlo - rad), up(whi + rad))
            nb = b - a
            hlo = np.where(res.domain, -INF, res.lo).reshape(nb, n, n, n)
            hhi = np.where(res.domain, INF, res.hi).reshape(nb, n, n, n)
            bk = _beta(_xi_hessian_mag(fns, hlo, hhi, s))
            out[a:b] = up(out[a:b] + up(w * bk))
    return np.where(np.isnan(out), INF, out)


def invariance_bound(lam: FloatArray, beta: FloatArray) -> FloatArray:
    """``(√λ̄_b + ½ β_b)²`` rounded up: ``≥ max ‖v‖² = max V_f(φ)/ρ_Ω`` on ``Y_b × Ω``.

    Parameters
    ----------
    lam : numpy.ndarray
        Shape (N,): ``λ̄_b ≥ max ‖M‖₂²`` on each box.
    beta : numpy.ndarray
        Shape (N,): ``β_b`` of :func:`box_betas`.

    Returns
    -------
    numpy.ndarray
        Shape (N,); ``inf`` where unknown.
    """
    with np.errstate(invalid="ignore"):
        t = up(up(np.sqrt(np.maximum(lam, 0.0))) + up(0.5 * beta))
        out = up(t * t)
    return np.where(np.isnan(out), INF, out)


def decrease_bound(lam: FloatArray, mu: FloatArray, beta: FloatArray) -> FloatArray:
    """``m_b = μ_b − √λ̄_b β_b − ¼ β_b²`` rounded down: on ``Y_b × Ω``,
    ``V_f(φ) − V_f(δ) + δᵀQδ ≤ −m_b ‖δ‖²_P``.

    Parameters
    ----------
    lam : numpy.ndarray
        Shape (N,): ``λ̄_b``.
    mu : numpy.ndarray
        Shape (N,): ``μ_b ≤ min λ_min(S)`` on each box.
    beta : numpy.ndarray
        Shape (N,): ``β_b``.

    Returns
    -------
    numpy.ndarray
        Shape (N,); ``-inf`` where unknown.
    """
    with np.errstate(invalid="ignore"):
        cross = up(up(np.sqrt(np.maximum(lam, 0.0))) * beta)
        quad = up(0.25 * up(beta * beta))
        out = down(mu - up(cross + quad))
    return np.where(np.isnan(out), -INF, out)


@dataclass(frozen=True, eq=False)
class _YItem(Batch):
    """Bounded y-boxes (N, p): ``c`` ≥ max ‖v‖², ``d`` ≤ the decrease margin, ``ok`` both
    settled, ``open_`` left to a split of ξ (fails at its centre point too, or cannot be
    bisected any more), ``open_c`` / ``open_d`` so for the invariance / the decrease."""

    lo: FloatArray
    hi: FloatArray
    c: FloatArray
    d: FloatArray
    ok: BoolArray
    open_: BoolArray
    open_c: BoolArray
    open_d: BoolArray


@dataclass(frozen=True)
class YBoxResult:
    """What a y-box search gives.

    Attributes
    ----------
    worst_c : float
        ``max`` over all leaves of the bound of ``max ‖v‖²`` (``κ²`` certifies Ass. 7.5).
    worst_d : float
        ``min`` over all leaves of ``m_b`` (``> 0`` certifies the decrease).
    worst_c_ok, worst_d_ok : float
        The same over the leaves where both conditions settled (``0`` / ``inf`` if none).
    open_lo, open_hi : numpy.ndarray
        Shape (K, p): the leaves where a condition did not settle (to the directional
        certificate).
    n_boxes : int
        y-boxes bounded.
    converged : bool
        Every leaf settled (both conditions on all of Y_t).
    unsettled : int
        Leaves left because the box budget was spent.
    """

    worst_c: float
    worst_d: float
    worst_c_ok: float
    worst_d_ok: float
    open_lo: FloatArray
    open_hi: FloatArray
    n_boxes: int
    converged: bool
    unsettled: int


@dataclass(frozen=True)
class _Acc:
    worst_c: float = 0.0
    worst_d: float = INF
    worst_c_ok: float = 0.0
    worst_d_ok: float = INF
    open_lo: tuple[FloatArray, ...] = ()
    open_hi: tuple[FloatArray, ...] = ()


def ybox_search(
    fns: TerminalIngredients,
    poly: Polytope,
    s: float,
    kappa2: float,
    y_boxes: tuple[FloatArray, FloatArray],
    *,
    max_boxes: int = YBOX_MAX_BOXES,
    bisect_boxes: bool = True,
) -> YBoxResult:
    """Branch and bound of the y-box bounds at one level (``s = √ρ_Ω``, ``κ² = ρ/ρ_Ω``).

    A box is settled when ``(√λ̄_b + ½β_b)² ≤ κ²(1 − 1e-9)`` and ``m_b ≥ 1e-9``; a failing box
    is bisected along its widest coordinate (relative to Y_t) unless its centre point fails
    the same condition (then y-bisection cannot settle it: it is left open). The search
    stops when both conditions have such an open box (neither can be certified any more;
    the bounds folded so far stay sound).

    Parameters
    ----------
    fns : TerminalFunctions or ImplicitMatrices
        The ingredients (closed form or Krawczyk enclosures of the steady states).
    poly : Polytope
        ``Y_t`` (boxes outside it are dropped).
    s : float
        ``√ρ_Ω``.
    kappa2 : float
        ``ρ/ρ_Ω``.
    y_boxes : tuple of numpy.ndarray
        Shapes (B, p) each: the start boxes covering Y_t.
    max_boxes : int
        Box budget (the start boxes count).
    bisect_boxes : bool
        Bisect failing boxes; ``False``: bound the start boxes only (their failing ones
        are left open).

    Returns
    -------
    YBoxResult
    """
    p = fns.p
    thr_c = kappa2 * (1.0 - REL_SAFETY)
    V = poly.vertices
    scale = np.maximum(V.max(axis=0) - V.min(axis=0), 1e-300)

    def evaluate(lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, FloatArray]:
        mat = fns.lambda_mu(lo, hi)
        beta = box_betas(fns, lo, hi, s)
        return invariance_bound(mat.lam, beta), decrease_bound(mat.lam, mat.mu, beta)

    def bound(bx: Boxes) -> _YItem:
        c, d = evaluate(bx.lo, bx.hi)
        ok_c, ok_d = c <= thr_c, d >= REL_SAFETY
        ok = ok_c & ok_d
        width = (bx.hi - bx.lo) / scale
        can_split = (width.max(axis=1) > 1e-9) & (0.5 * (bx.lo + bx.hi) > bx.lo).any(axis=1)
        if not bisect_boxes:
            can_split = np.zeros_like(ok)
        open_c, open_d = ~ok_c & ~can_split, ~ok_d & ~can_split
        bad = ~ok & can_split
        if bad.any():
            yc = 0.5 * (bx.lo[bad] + bx.hi[bad])
            cc, dc = evaluate(yc, yc)
            idx = np.flatnonzero(bad)
            open_c[idx] |= ~ok_c[bad] & (cc > thr_c)
            open_d[idx] |= ~ok_d[bad] & (dc < REL_SAFETY)
        return _YItem(bx.lo, bx.hi, c, d, ok, open_c | open_d, open_c, open_d)

    def stop(it: _YItem) -> bool:
        # neither condition can be certified any more: bisecting the rest is of no use
        return bool(it.open_c.any() and it.open_d.any())

    def settle(it: _YItem) -> BoolArray:
        return it.ok | it.open_

    def fold(acc: _Acc, it: _YItem) -> _Acc:
        okc, okd = it.c[it.ok], it.d[it.ok]
        return _Acc(
            max(acc.worst_c, float(it.c.max())),
            min(acc.worst_d, float(it.d.min())),
            max(acc.worst_c_ok, float(okc.max()) if okc.size else 0.0),
            min(acc.worst_d_ok, float(okd.min()) if okd.size else INF),
            (*acc.open_lo, it.lo[~it.ok]),
            (*acc.open_hi, it.hi[~it.ok]),
        )

    def split(it: _YItem, _n: int) -> tuple[Boxes, IntArray]:
        return bisect_widest(it.lo, it.hi, scale), np.zeros(0, dtype=np.intp)

    def prune(bx: Boxes) -> BoolArray:
        return outside_polytope(bx.lo, bx.hi, poly.A, poly.b)

    ylo, yhi = y_boxes
    budget = Budget(max_boxes if bisect_boxes else ylo.shape[0], reserve=2)
    search = Search(bound, settle, fold, split, prune=prune, stop=stop)
    res: SearchResult[_Acc] = branch_and_bound(Boxes(ylo, yhi), search, _Acc(), budget)
    a = res.value
    olo = np.vstack(a.open_lo) if a.open_lo else np.zeros((0, p))
    ohi = np.vstack(a.open_hi) if a.open_hi else np.zeros((0, p))
    return YBoxResult(
        worst_c=a.worst_c,
        worst_d=a.worst_d,
        worst_c_ok=a.worst_c_ok,
        worst_d_ok=a.worst_d_ok,
        open_lo=olo,
        open_hi=ohi,
        n_boxes=res.n_boxes,
        converged=bool(res.converged and olo.shape[0] == 0),
        unsettled=res.unsettled,
    )
