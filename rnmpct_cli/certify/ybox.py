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
  ``A_i = s P^{1/2}[G ∇²φ_j G]_j`` bounded as symmetric interval matrices over the box
  hulls of ``x_s(Y_b) + {‖δ‖_P ≤ t s}`` for the pieces of ``t ∈ [0, 1]``
  (:func:`form_bounds`).

With ``r = ‖ξ‖ ≤ 1``:

* invariance ``‖v‖ ≤ √λ̄_b r + ½ β_b r² ≤ √λ̄_b + ½ β_b``, so ``f(Ω) ⊆ X_f`` on ``Y_b`` when
  ``(√λ̄_b + ½ β_b)² ≤ κ² = ρ/ρ_Ω`` (:func:`invariance_bound`);
* decrease ``−ξᵀSξ + h ≤ −μ_b r² + √λ̄_b β_b r³ + ¼ β_b² r⁴ ≤ −m_b r²`` with
  ``m_b = μ_b − √λ̄_b β_b − ¼ β_b²`` (the bracket grows with r), i.e.
  ``V_f(φ) − V_f(δ) + δᵀQδ ≤ −m_b ‖δ‖²_P`` (:func:`decrease_bound`).

Both are the analytic margins of :mod:`.remainder`, but local in y: λ̄_b, μ_b and β_b are
those of the box, not the worst over Y_t. They ignore that ``ê`` is nearly orthogonal to
``Mξ`` where ``‖Mξ‖`` is largest; the sign-keeping bound (:func:`ybox_bounds`) does not:
both conditions read ``−ξᵀWξ + 2ξᵀMᵀê + ‖ê‖² ≤ −m r²`` (``W = S`` for the decrease;
``W = κ²I − MᵀM = κ²I − C + S`` for the invariance, then ``‖v‖² ≤ r²(κ² − m)``), and with a
weight ``X`` (rows about ``λ_k^{-1/2} v_kᵀ`` for the eigenpairs of ``W_c``,
:func:`weight_frames`) and ``ζ = X^{-T}ξ``, ``2ξᵀMᵀê = 2ζᵀ(XMᵀê)`` is bounded either by
Cauchy–Schwarz, ``2‖ζ‖‖XMᵀê‖ ≤ 2‖ζ‖ b r²`` (:func:`weighted_margin`), or component by
component, ``2 r² Σ_k b_k |ζ_k|`` with the bound of a trust-region problem
(:func:`componentwise_margin`: the weak directions of W meet only their own components),
``b`` and ``b_k`` from the contraction of the interval Hessians with ``[XMᵀ]``
(:func:`box_remainders`), instead of ``‖M‖ ‖ê‖``. Each box takes the best bound for each
condition. A branch and bound over y-boxes only bisects the boxes whose bounds fail; a box
whose bounds fail at its centre point too (the limit of y-bisection) is left open at once
(only a split of ξ, the directional certificate, could settle it); the other failing boxes
are bounded once more with :data:`FINE_SEGMENTS` pieces of ``[0, ξ]`` before they are
bisected. Every operation is outward rounded (:mod:`.rounding`).

Cost per y-box: :data:`SEGMENTS` (:data:`FINE_SEGMENTS` more for a failing box whose centre
passes) interval evaluations of the ``n³`` Hessian entries over an ``(n+m)``-box, as many
times ``3n`` symmetric eigenvalue problems of size n and two ``O(n⁴)`` contractions, and the
interval matrices of ``M``, ``S`` (``2n²`` entries, ``2^p`` corners): ``O(n⁴ + 2^p n³)``
flops and ``O(n³)`` memory per box, in batches of at most :data:`BATCH_BYTES`; the search
keeps ``O(p)`` numbers per box (:func:`ybox_memory_bytes`).
"""

from __future__ import annotations

import enum
import itertools
from dataclasses import dataclass, fields, replace

import numpy as np

from ..executor import Executor, Recipe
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
from .functions import TerminalFunctions, YBoxData
from .implicit import TerminalIngredients
from .rounding import (
    INF,
    LINALG_SAFETY,
    REL_SAFETY,
    UNIT_ROUNDOFF,
    BoolArray,
    FloatArray,
    IntArray,
    cmatmul,
    down,
    lam_min_dn,
    mid_rad,
    norm2_up,
    sum_up,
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
SEGMENTS = 8

#: pieces of the segment for the y-boxes that fail with :data:`SEGMENTS` (bounded again,
#: before they are bisected: a fixed rule, the same on every machine)
FINE_SEGMENTS = 32

#: ... and only when both their bounds miss by at most this share of ``κ²`` (finer pieces
#: gain about 1 % of ``κ²`` on the cascades: a box further off is bisected at once)
FINE_GAP = 0.05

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
    """Work bytes of one y-box in :func:`box_remainders` (about 32 arrays of ``n³`` floats and
    the interval evaluation of the Hessian over ``n + m`` inputs)."""
    return 8 * (32 * n**3 + 4 * (n + m))


def _batch_size(n: int, m: int) -> int:
    """Boxes per batch of :func:`box_betas` (so that a batch stays within
    :data:`BATCH_BYTES`)."""
    return max(1, min(4096, BATCH_BYTES // _bytes_per_box(n, m)))


def _g_hessians(
    fns: TerminalIngredients, hlo: FloatArray, hhi: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Midpoints and radii (N, n, n, n) of ``B_j = G ∇²φ_j G`` (symmetrised) from the
    interval Hessians ``[∇²φ_j]`` (N, n, n, n)."""
    glo, ghi = cmatmul(fns.G, hlo, hhi)  # G ∇²φ_j   [j, a, c]
    glo, ghi = cmatmul(fns.G, np.swapaxes(glo, 2, 3), np.swapaxes(ghi, 2, 3))
    return _symmetrised(*mid_rad(glo, ghi))


def _xi_hessians(
    fns: TerminalIngredients, B: tuple[FloatArray, FloatArray], s: float
) -> tuple[FloatArray, FloatArray]:
    """Midpoints and radii (N, n, n, n) of ``A_i = ∂²_ξ ê_i = Σ_j s H_ij B_j``
    (``H = P^{1/2}``) from those of ``B_j`` (:func:`_g_hessians`); ``s H`` is rounded:
    its radius is a relative 1e-12."""
    N = B[0].shape[0]
    sH = s * fns.H
    Hc = np.broadcast_to(sH, (N, *sH.shape))
    Hr = np.broadcast_to(1e-12 * np.abs(sH) + 1e-300, (N, *sH.shape))
    return _contracted(Hc, Hr, *B)


def _symmetrised(c: FloatArray, r: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``½(A + Aᵀ)`` of midpoint-radius matrices (..., n, n): ``uᵀAu`` is unchanged; the
    midpoint's rounding goes into the radius."""
    cs = 0.5 * (c + np.swapaxes(c, -1, -2))
    rs = up(0.5 * (r + np.swapaxes(r, -1, -2)) + 2.0 * UNIT_ROUNDOFF * np.abs(cs))
    return cs, rs


def form_bounds(c: FloatArray, r: FloatArray) -> FloatArray:
    """``λ_k ≥ max_{‖u‖=1} |uᵀ A_k u|`` (N, k) over symmetric interval matrices
    ``A_k ∈ c_k ± r_k`` (N, k, n, n) (c symmetric, r ≥ 0 symmetric).

    The smaller of ``λ_max(|c| + r)`` (entrywise magnitudes: ``|uᵀAu| ≤ |u|ᵀ|A||u|``) and
    ``max|λ(c)| + λ_max(r)`` (Weyl; ``‖r‖₂ = λ_max(r)`` for a nonnegative symmetric r),
    each widened by :data:`LINALG_SAFETY` times a Frobenius norm and rounded up;
    ``inf`` where an entry is not finite.

    Parameters
    ----------
    c, r : numpy.ndarray
        Shape (N, k, n, n): midpoints and radii.

    Returns
    -------
    numpy.ndarray
        Shape (N, k).
    """
    N, k, n = c.shape[0], c.shape[1], c.shape[2]
    finite = np.isfinite(c).all(axis=(2, 3)) & np.isfinite(r).all(axis=(2, 3))
    ok = finite[:, :, None, None]
    c0, r0 = np.where(ok, c, 0.0), np.where(ok, r, 0.0)
    mag_ = up(np.abs(c0) + r0)

    def top(X: FloatArray, absolute: bool) -> FloatArray:
        ev = np.linalg.eigvalsh(X.reshape(-1, n, n)).reshape(N, k, n)
        e = np.abs(ev).max(axis=2) if absolute else np.maximum(ev[:, :, -1], 0.0)
        fro = np.sqrt(np.sum(X * X, axis=(2, 3)))
        return up(e + LINALG_SAFETY * fro + 1e-300)

    ent = top(mag_, False)
    weyl = up(top(c0, True) + top(r0, False))
    return np.where(finite, np.minimum(ent, weyl), INF)


def _contracted(
    Nc: FloatArray, Nr: FloatArray, Ac: FloatArray, Ar: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``T_k = Σ_i N_ki A_i`` (N, n, n, n) for ``N ∈ Nc ± Nr`` (N, n, n) and
    ``A_i ∈ Ac_i ± Ar_i`` (N, n, n, n), midpoint and radius: ``Σ Nc Ac ±
    (Σ |Nc| Ar + Nr (|Ac| + Ar) + γ Σ |Nc||Ac|)`` (γ the rounding of the n-term sums)."""
    n = Nc.shape[2]  # terms of each sum
    g = 2.0 * (n + 2) * UNIT_ROUNDOFF
    with np.errstate(invalid="ignore"):
        Tc = np.einsum("bki,biac->bkac", Nc, Ac)
        absN, absA = np.abs(Nc), np.abs(Ac)
        rad = (
            np.einsum("bki,biac->bkac", absN, Ar)
            + np.einsum("bki,biac->bkac", Nr, up(absA + Ar))
            + g * np.einsum("bki,biac->bkac", absN, absA)
        )
    rad = up(up(rad) * (1.0 + g) + 1e-300)
    return _symmetrised(Tc, np.where(np.isnan(rad), INF, rad))


@dataclass(frozen=True, eq=False)
class WeightFrames:
    """The weights of the sign-keeping bound of the cross term ``2(Mξ)ᵀê`` on N y-boxes,
    for F quadratic forms ``W`` (F = 2: the decrease, ``W = S(y)``; the invariance,
    ``W = κ²I − M(y)ᵀM(y) = κ²I − C + S(y)``).

    For a float matrix X (rows about ``λ_k^{-1/2} v_kᵀ`` for the eigenpairs of ``W_c``, the
    midpoint of ``[W]``) and ``ζ = X^{-T}ξ``: ``ξᵀW(y)ξ = ζᵀ(XWXᵀ)ζ ≥ γ‖ζ‖²`` on the box
    (``γ ≤ λ_min([X W Xᵀ])``), ``‖ζ‖ ≥ ν‖ξ‖`` (``ν ≤ 1/‖X‖₂``) and
    ``‖ξ‖² = ζᵀXXᵀζ ≤ Σ_k d_k ζ_k²`` (``diag(d) ⪰ XXᵀ``); then
    ``2ξᵀMᵀê = 2ζᵀ(X Mᵀ ê)``, bounded with ``b`` of :func:`box_remainders` as a whole
    (Cauchy–Schwarz, :func:`weighted_margin`) or component by component
    (:func:`componentwise_margin`).

    Attributes
    ----------
    Z : numpy.ndarray
        Shape (N, F, n, n): the weight matrices X.
    gamma : numpy.ndarray
        Shape (N, F): ``γ`` (``≤ 0``: the frame bounds nothing).
    nu : numpy.ndarray
        Shape (N, F): ``ν``.
    d : numpy.ndarray
        Shape (N, F, n): ``diag(d) ⪰ XXᵀ`` (``inf`` where unknown).
    """

    Z: FloatArray
    gamma: FloatArray
    nu: FloatArray
    d: FloatArray


def weight_frames(mat: YBoxData, C: FloatArray, kappa2: float) -> WeightFrames:
    """The frames of the decrease (``W = S``) and of the invariance at ``κ²``
    (``W = κ²I − C + S``, since ``MᵀM = C − S``) from the interval matrices ``[S]`` of the
    y-boxes; ``γ = λ_min(mid [XWXᵀ]) − ‖rad [XWXᵀ]‖₂`` (Weyl) rounded down, ``d`` from the
    enclosure of ``XXᵀ`` by diagonal dominance (``d_k ≥ (XXᵀ)_kk + Σ_{j≠k} |(XXᵀ)_kj|``).

    Parameters
    ----------
    mat : YBoxData
        ``Slo``, ``Shi`` (N, n, n) of :meth:`~.functions.TerminalFunctions.matrices`.
    C : numpy.ndarray
        Shape (n, n): ``I − G Q G`` (:attr:`~.functions.TerminalFunctions.C`).
    kappa2 : float
        ``κ² = ρ/ρ_Ω``.

    Returns
    -------
    WeightFrames
    """
    Slo, Shi = mat.Slo, mat.Shi
    N, n = Slo.shape[0], Slo.shape[1]
    E = kappa2 * np.eye(n) - C
    Elo = down(np.minimum(E, E.T))  # one rounding of κ²I − C (and its asymmetry) covered
    Ehi = up(np.maximum(E, E.T))
    Z = np.zeros((N, 2, n, n))
    gamma = np.full((N, 2), -INF)
    nu = np.zeros((N, 2))
    d = np.full((N, 2, n), INF)
    off = ~np.eye(n, dtype=bool)
    for f, (wlo, whi) in enumerate(((Slo, Shi), (down(Slo + Elo), up(Shi + Ehi)))):
        finite = np.isfinite(wlo).all(axis=(1, 2)) & np.isfinite(whi).all(axis=(1, 2))
        wc, _ = mid_rad(
            np.where(finite[:, None, None], wlo, 0.0), np.where(finite[:, None, None], whi, 0.0)
        )
        wc = 0.5 * (wc + np.swapaxes(wc, 1, 2))
        ev, V = np.linalg.eigh(wc)
        scale = np.maximum(np.abs(ev).max(axis=1, keepdims=True), 1e-300)
        ev = np.maximum(ev, 1e-6 * scale)
        x = np.swapaxes(V * ev[:, None, :] ** -0.5, 1, 2)  # rows λ_k^{-1/2} v_kᵀ
        xt = np.swapaxes(x, 1, 2)
        xlo, xhi = cmatmul(x, wlo, whi)  # X W
        ylo, yhi = cmatmul(x, np.swapaxes(xlo, 1, 2), np.swapaxes(xhi, 1, 2))  # X (W Xᵀ)
        yc, yr = mid_rad(ylo, yhi)
        g = down(lam_min_dn(yc) - norm2_up(yr))
        glo, ghi = cmatmul(x, xt, xt)  # X Xᵀ
        gmag = np.maximum(np.abs(glo), np.abs(ghi))
        dk = up(np.diagonal(ghi, axis1=1, axis2=2) + sum_up(np.where(off, gmag, 0.0), axis=2))
        Z[:, f] = x
        gamma[:, f] = np.where(finite & np.isfinite(g), g, -INF)
        nu[:, f] = np.where(finite, down(1.0 / norm2_up(x)), 0.0)
        d[:, f] = np.where((finite & np.isfinite(dk).all(axis=1))[:, None], dk, INF)
    return WeightFrames(Z, gamma, nu, d)


@dataclass(frozen=True, eq=False)
class Remainders:
    """Bounds of the linearisation remainder on N y-boxes (``‖ξ‖ ≤ r``).

    Attributes
    ----------
    beta : numpy.ndarray
        Shape (N,): ``‖ê(y, ξ)‖ ≤ ½ β ‖ξ‖²``.
    b : numpy.ndarray
        Shape (N, F): ``‖X_f M(y)ᵀ ê(y, ξ)‖ ≤ b_f ‖ξ‖²`` for the frames of
        :class:`WeightFrames` (F = 0 without frames).
    bvec : numpy.ndarray
        Shape (N, F, n): ``|(X_f M(y)ᵀ ê(y, ξ))_k| ≤ bvec_fk ‖ξ‖²`` (``‖bvec_f‖ ≤`` a
        rounding above ``b_f``).
    """

    beta: FloatArray
    b: FloatArray
    bvec: FloatArray


def box_remainders(
    fns: TerminalIngredients,
    ylo: FloatArray,
    yhi: FloatArray,
    s: float,
    r: float = 1.0,
    segments: int = SEGMENTS,
    mat: YBoxData | None = None,
    frames: WeightFrames | None = None,
) -> Remainders:
    """``β_b`` and the weighted remainders ``b_f`` of the y-boxes (``‖ξ‖ ≤ r``).

    ``ê(y, 0) = 0`` and ``∇_ξ ê(y, 0) = 0``, so (Taylor, integral remainder)
    ``ê_i(ξ) = ∫₀¹ (1 − t) ξᵀ A_i(tξ) ξ dt`` with ``A_i = ∂²_ξ ê_i = s P^{1/2}[G ∇²φ_j G]_j``.
    The segment ``t ∈ [0, 1]`` is cut at ``t_k = k/K`` (``K = segments``); on piece k,
    ``A_i(tξ)`` lies in its enclosure ``[A_i]^{(k)}`` over the box hull of
    ``x_s(Y_b) ± t_{k+1} r s σ_x``, ``u_s(Y_b) ± t_{k+1} r s σ_u`` (which contains every
    ``tδ``, ``‖δ‖_P ≤ rs``), where ``|ξᵀA_iξ| ≤ λ_i^{(k)}‖ξ‖²`` (:func:`form_bounds`) and
    ``β^{(k)} = ‖(λ_i^{(k)})_i‖``; with ``∫_{t_k}^{t_{k+1}} 2(1 − t) dt = w_k``,
    ``β_b = Σ_k w_k β^{(k)}`` (the large Hessians near the rim of Ω weigh little).

    With frames: ``Z Mᵀ ê = ∫₀¹ (1 − t) (ξᵀ T_k(tξ) ξ)_k dt``, ``T_k = Σ_i (Z Mᵀ)_ki A_i``,
    enclosed from ``[Z Mᵀ]`` (``[M]`` of ``mat``) and ``[A_i]^{(k)}`` (midpoint-radius
    products), and ``b_f = ½ Σ_k w_k ‖(λ(T_k))_k‖`` as above: the direction of ``ê``
    relative to ``Mξ`` is kept (no ``‖M‖ ‖ê‖``). Each step rounded up; ``inf`` where an
    enclosure leaves the plant's domain. Evaluated in batches of bounded memory
    (:data:`BATCH_BYTES`).

    Parameters
    ----------
    fns : TerminalFunctions or ImplicitMatrices
        The ingredients (``hess``, ``xu``, ``P``, ``K``).
    ylo, yhi : numpy.ndarray
        Shape (N, p): the y-boxes.
    s : float
        ``√ρ_Ω``.
    r : float
        Radius (fraction of s) of the ball of ξ.
    segments : int
        Pieces K of the segment ``[0, ξ]`` (K Hessian enclosures per box).
    mat : YBoxData, optional
        The interval matrices of the boxes (needed with ``frames``).
    frames : WeightFrames, optional
        The weights Z (N, F, n, n); without, ``b`` has F = 0 columns.

    Returns
    -------
    Remainders
    """
    n, m = fns.n, fns.m
    N = ylo.shape[0]
    K = max(int(segments), 1)
    F = 0 if frames is None else frames.Z.shape[1]
    beta = np.zeros(N)
    bw = np.zeros((N, F))
    bv = np.zeros((N, F, n))
    sig_x, sig_u = support_widths(fns.K, fns.P)
    step = _batch_size(n, m)
    NZ: list[tuple[FloatArray, FloatArray]] = []
    if frames is not None:
        if mat is None:
            raise ValueError("box_remainders: frames need the interval matrices mat")
        MTlo, MThi = np.swapaxes(mat.Mlo, 1, 2), np.swapaxes(mat.Mhi, 1, 2)
        sHt = (s * fns.H).T
        for f in range(F):
            zlo, zhi = cmatmul(frames.Z[:, f], MTlo, MThi)  # Z Mᵀ
            # (Z Mᵀ s H)ᵀ = (s H)ᵀ (Z Mᵀ)ᵀ; s H rounded: a relative 1e-12 more
            qlo, qhi = cmatmul(sHt, np.swapaxes(zlo, 1, 2), np.swapaxes(zhi, 1, 2))
            qc, qr = mid_rad(np.swapaxes(qlo, 1, 2), np.swapaxes(qhi, 1, 2))
            NZ.append((qc, up(qr + 1e-12 * np.abs(qc) + 1e-300)))
    for a in range(0, N, step):
        b = min(a + step, N)
        wlo, whi = fns.steady.box(ylo[a:b], yhi[a:b])
        for k in range(K):
            t0, t1 = k / K, (k + 1) / K
            w = float(up(np.array((1.0 - t0) ** 2 - (1.0 - t1) ** 2)))
            rt = t1 * r * s
            rad = np.concatenate([up(rt * sig_x * (1 + 1e-12)), up(rt * sig_u * (1 + 1e-12))])
            lo_k, hi_k = down(wlo - rad), up(whi + rad)
            Bv = _g_hessians(fns, *_hessian_enclosure(fns, lo_k, hi_k))
            lam = form_bounds(*_xi_hessians(fns, Bv, s))
            beta[a:b] = up(beta[a:b] + up(w * _norm_up(lam)))
            for f, (Nc, Nr) in enumerate(NZ):
                lam_t = form_bounds(*_contracted(Nc[a:b], Nr[a:b], *Bv))
                bw[a:b, f] = up(bw[a:b, f] + up(0.5 * w * _norm_up(lam_t)))
                bv[a:b, f] = up(bv[a:b, f] + up(0.5 * w * lam_t))
    beta = np.where(np.isnan(beta), INF, beta)
    return Remainders(beta, np.where(np.isnan(bw), INF, bw), np.where(np.isnan(bv), INF, bv))


def _hessian_enclosure(
    fns: TerminalIngredients, lo: FloatArray, hi: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Natural interval ``[∇²φ_j]`` (N, n, n, n) over the boxes of ``w = (x, u)`` (N, n+m);
    ``±inf`` where a box leaves the plant's domain."""
    n, N = fns.n, lo.shape[0]
    res = fns.hess.evaluate_flat_detailed(lo, hi)
    bad = res.domain | res.singular
    hlo = np.where(bad, -INF, res.lo).reshape(N, n, n, n)
    hhi = np.where(bad, INF, res.hi).reshape(N, n, n, n)
    return hlo, hhi


def _norm_up(lam: FloatArray) -> FloatArray:
    """``‖λ‖`` (N,) rounded up from bounds (N, k) ≥ 0; ``inf`` where one is."""
    with np.errstate(invalid="ignore"):
        out = up(np.sqrt(sum_up(up(lam * lam), axis=1)))
    return np.where(np.isfinite(lam).all(axis=1), out, INF)


def box_betas(
    fns: TerminalIngredients,
    ylo: FloatArray,
    yhi: FloatArray,
    s: float,
    r: float = 1.0,
    segments: int = SEGMENTS,
) -> FloatArray:
    """``β_b`` (N,) with ``‖ê(y, ξ)‖ ≤ ½ β_b ‖ξ‖²`` for ``y ∈ Y_b`` and ``‖ξ‖ ≤ r``
    (:func:`box_remainders` without frames).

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
    return box_remainders(fns, ylo, yhi, s, r, segments).beta


def weighted_margin(
    gamma: FloatArray, nu: FloatArray, b: FloatArray, beta: FloatArray
) -> FloatArray:
    """``m = γν² − 2νb − ¼β²`` rounded down (``−inf`` unless ``γ > 0`` and ``b ≤ γν``): with
    ``ξᵀWξ ≥ γτ²``, ``τ = ‖Z^{-1}ξ‖ ≥ ν‖ξ‖``, ``|2ξᵀMᵀê| ≤ 2τb‖ξ‖²`` and ``‖ê‖ ≤ ½β‖ξ‖²``
    (:class:`WeightFrames`), for ``r = ‖ξ‖ ≤ 1``
    ``−ξᵀWξ + 2ξᵀMᵀê + ‖ê‖² ≤ max_{τ ≥ νr} (−γτ² + 2τbr²) + ¼β²r⁴ = −r²(γν² − 2νbr − ¼β²r²)``
    (the concave quadratic in τ peaks at ``τ = br²/γ ≤ νr``), and the bracket is smallest
    at ``r = 1``: the form is ``≤ −m r²``.

    Parameters
    ----------
    gamma, nu, b : numpy.ndarray
        Shape (N,) each: of one frame.
    beta : numpy.ndarray
        Shape (N,): ``β_b``.

    Returns
    -------
    numpy.ndarray
        Shape (N,).
    """
    with np.errstate(invalid="ignore", over="ignore"):
        lead = down(down(gamma * down(nu * nu)))
        cross = up(2.0 * up(nu * b))
        quad = up(0.25 * up(beta * beta))
        out = down(lead - up(cross + quad))
        valid = (gamma > 0) & (b <= down(gamma * nu)) & np.isfinite(b) & np.isfinite(beta)
    return np.where(valid & ~np.isnan(out), out, -INF)


#: bisection steps of the Lagrange multiplier in :func:`componentwise_margin` (any
#: multiplier gives a sound bound; these only make it close to the best)
TRS_STEPS = 60


def componentwise_margin(
    gamma: FloatArray, d: FloatArray, bvec: FloatArray, beta: FloatArray
) -> FloatArray:
    """``m = −U − ¼β²`` rounded down, with the cross term bounded component by component.

    With ``ζ = X^{-T}ξ`` (:class:`WeightFrames`), ``ξᵀWξ ≥ γ‖ζ‖²``,
    ``|2ξᵀMᵀê| = |2ζᵀ(XMᵀê)| ≤ 2‖ξ‖² Σ_k bvec_k |ζ_k|`` and ``‖ê‖ ≤ ½β‖ξ‖²``; for
    ``r = ‖ξ‖ ≤ 1`` and ``ζ = r x`` (so ``xᵀXXᵀx = 1``, hence ``Σ_k d_k x_k² ≥ 1``)
    ``(−ξᵀWξ + 2ξᵀMᵀê + ‖ê‖²)/r² ≤ h(x) + ¼β²`` with ``h(x) = −γ‖x‖² + 2 bvecᵀ|x|``
    (``bvec ≥ 0``: r = 1 is the worst). With ``y_k = √d_k x_k``, ``a_k = γ/d_k`` and
    ``c_k = bvec_k/√d_k``: ``h = −Σ a_k y_k² + 2 Σ c_k |y_k|`` over ``‖y‖ ≥ 1``, and for any
    multiplier ``θ ∈ (−min a, 0]`` (``θ(‖y‖² − 1) ≥ 0`` there)
    ``h ≤ θ + Σ_k c_k²/(a_k + θ) = U`` (each term maximised on its own; the bound of a
    trust-region problem, exact at the best θ, found by bisection). With a single
    nonzero ``bvec_k`` this is :func:`weighted_margin`; otherwise it is tighter, since the
    weak directions of W (small ``ζ_k``) only meet their own components of ``XMᵀê``.

    Parameters
    ----------
    gamma : numpy.ndarray
        Shape (N,): ``γ`` of one frame.
    d : numpy.ndarray
        Shape (N, n): ``diag(d) ⪰ XXᵀ``.
    bvec : numpy.ndarray
        Shape (N, n): the component bounds of :class:`Remainders`.
    beta : numpy.ndarray
        Shape (N,): ``β_b``.

    Returns
    -------
    numpy.ndarray
        Shape (N,); ``-inf`` where unknown (``γ ≤ 0`` or a bound not finite).
    """
    N = gamma.shape[0]
    if N == 0:
        return np.zeros(0)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        valid = (
            (gamma > 0)
            & np.isfinite(gamma)
            & np.isfinite(d).all(axis=1)
            & (d > 0).all(axis=1)
            & np.isfinite(bvec).all(axis=1)
            & np.isfinite(beta)
        )
        g0 = np.where(valid, gamma, 1.0)[:, None]
        d0 = np.where(valid[:, None], d, 1.0)
        b0 = np.where(valid[:, None], bvec, 0.0)
        a = down(g0 / d0)  # ≤ γ/d_k
        c2 = up(up(b0 * b0) / d0)  # ≥ bvec_k²/d_k
        amin = a.min(axis=1)
        # the best θ: Σ c²/(a + θ)² = 1 on (−min a, 0] (decreasing in θ), by bisection
        lo, hi = -amin, np.zeros(N)
        at0 = np.sum(c2 / (a * a), axis=1) >= 1.0  # decreasing on all of it
        for _ in range(TRS_STEPS):
            th = 0.5 * (lo + hi)
            big = np.sum(c2 / (a + th[:, None]) ** 2, axis=1) > 1.0
            lo, hi = np.where(big, th, lo), np.where(big, hi, th)
        th = np.where(at0, 0.0, hi)
        den = down(a + th[:, None])
        ok = valid & (den > 0).all(axis=1)
        terms = up(c2 / np.where(den > 0, den, 1.0))
        U = up(th + sum_up(terms, axis=1))
        quad = up(0.25 * up(beta * beta))
        out = down(-U - quad)
    return np.where(ok & ~np.isnan(out), out, -INF)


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


def ybox_bounds(
    fns: TerminalIngredients,
    ylo: FloatArray,
    yhi: FloatArray,
    s: float,
    kappa2: float,
    segments: int = SEGMENTS,
) -> tuple[FloatArray, FloatArray]:
    """The bounds of one round of the y-box search: ``c_b ≥ max ‖v‖²`` and the decrease
    margin ``m_b`` on each box, each the best of the triangle-inequality bounds
    (:func:`invariance_bound`, :func:`decrease_bound`) and the sign-keeping ones of the
    frames (:func:`weight_frames`; :func:`weighted_margin`, :func:`componentwise_margin`).

    Invariance: with ``W = κ²I − MᵀM`` and ``m_inv`` its weighted margin,
    ``‖v‖² = κ²r² − ξᵀWξ + 2ξᵀMᵀê + ‖ê‖² ≤ r²(κ² − m_inv) ≤ max(κ² − m_inv, 0)``.
    Decrease: with ``W = S``, ``−ξᵀSξ + 2ξᵀMᵀê + ‖ê‖² ≤ −m_dec r²``.

    Parameters
    ----------
    fns : TerminalFunctions or ImplicitMatrices
        The ingredients.
    ylo, yhi : numpy.ndarray
        Shape (N, p): the y-boxes.
    s : float
        ``√ρ_Ω``.
    kappa2 : float
        ``κ² = ρ/ρ_Ω``.
    segments : int
        Pieces of the segment ``[0, ξ]`` (:func:`box_remainders`).

    Returns
    -------
    c, m : numpy.ndarray
        Shape (N,) each (``inf`` / ``-inf`` where unknown).
    """
    mat = fns.matrices(ylo, yhi)
    fr = weight_frames(mat, fns.C, kappa2)
    rem = box_remainders(fns, ylo, yhi, s, mat=mat, frames=fr, segments=segments)
    return _combine(mat, fr, rem, kappa2)


def _combine(
    mat: YBoxData, fr: WeightFrames, rem: Remainders, kappa2: float
) -> tuple[FloatArray, FloatArray]:
    """``c_b``, ``m_b`` (N,) each: the better of the triangle-inequality and the
    sign-keeping bounds (:func:`ybox_bounds`)."""
    c = invariance_bound(mat.lam, rem.beta)
    m_inv = np.maximum(
        weighted_margin(fr.gamma[:, 1], fr.nu[:, 1], rem.b[:, 1], rem.beta),
        componentwise_margin(fr.gamma[:, 1], fr.d[:, 1], rem.bvec[:, 1], rem.beta),
    )
    with np.errstate(invalid="ignore"):
        c_new = np.where(np.isfinite(m_inv), np.maximum(up(kappa2 - m_inv), 0.0), INF)
    d = decrease_bound(mat.lam, mat.mu, rem.beta)
    m_dec = np.maximum(
        weighted_margin(fr.gamma[:, 0], fr.nu[:, 0], rem.b[:, 0], rem.beta),
        componentwise_margin(fr.gamma[:, 0], fr.d[:, 0], rem.bvec[:, 0], rem.beta),
    )
    return np.minimum(c, c_new), np.maximum(d, m_dec)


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


#: What a y-box costs, in items of :data:`~rnmpct_cli.executor.MIN_PIECE`, when a remote
#: executor chooses how many pieces to cut: about 10 ms a y-box on the four-tank (measured
#: under load), some hundred times the natural enclosure of one entry over a box (0.05 ms),
#: so a piece holds ten y-boxes or more. Never changes a result.
_YBOX_COST = 100


@dataclass(frozen=True, eq=False)
class _YSpan:
    """One piece of a round of :func:`ybox_search` for an executor: y-boxes (N, p) and the
    level's scalars (its ingredients are the executor's object)."""

    lo: FloatArray
    hi: FloatArray
    s: float
    kappa2: float
    scale: FloatArray  # (p,) widths of the bounding box of Y_t
    bisect_boxes: bool


def _ybox_piece(fns: TerminalIngredients, sp: _YSpan) -> _YItem:
    """The bounded y-boxes of one :class:`_YSpan`, each box on its own (the ``bound`` of
    :func:`ybox_search`)."""
    thr_c = sp.kappa2 * (1.0 - REL_SAFETY)
    c, d = ybox_bounds(fns, sp.lo, sp.hi, sp.s, sp.kappa2)
    width = (sp.hi - sp.lo) / sp.scale
    can_split = (width.max(axis=1) > 1e-9) & (0.5 * (sp.lo + sp.hi) > sp.lo).any(axis=1)
    if not sp.bisect_boxes:
        can_split = np.zeros(c.shape, dtype=bool)
    fail_c, fail_d = c > thr_c, d < REL_SAFETY
    # a failing box whose centre point fails too is left open (y-bisection cannot
    # settle it); the other failing boxes are bounded once more with finer pieces
    cen_c, cen_d = np.zeros_like(fail_c), np.zeros_like(fail_d)
    bad = (fail_c | fail_d) & can_split
    if bad.any():
        yc = 0.5 * (sp.lo[bad] + sp.hi[bad])
        cc, dc = ybox_bounds(fns, yc, yc, sp.s, sp.kappa2)
        cen_c[bad], cen_d[bad] = fail_c[bad] & (cc > thr_c), fail_d[bad] & (dc < REL_SAFETY)
    near = (c <= sp.kappa2 * (1.0 + FINE_GAP)) & (d >= -FINE_GAP * sp.kappa2)
    again = ((fail_c & ~cen_c) | (fail_d & ~cen_d)) & near
    if again.any():  # both bounds are sound: each box keeps the better
        c2, d2 = ybox_bounds(fns, sp.lo[again], sp.hi[again], sp.s, sp.kappa2, FINE_SEGMENTS)
        c[again], d[again] = np.minimum(c[again], c2), np.maximum(d[again], d2)
    ok_c, ok_d = c <= thr_c, d >= REL_SAFETY
    ok = ok_c & ok_d
    open_c = ~ok_c & (~can_split | cen_c)
    open_d = ~ok_d & (~can_split | cen_d)
    return _YItem(sp.lo, sp.hi, c, d, ok, open_c | open_d, open_c, open_d)


def _ybox_round(
    fns: TerminalIngredients,
    sp: _YSpan,
    executor: Executor | None,
    recipe: Recipe[TerminalFunctions] | None,
) -> _YItem:
    """:func:`_ybox_piece` of the boxes of ``sp``: here as one piece, or on a remote
    ``executor`` in ``executor.pieces(N · _YBOX_COST)`` spans (at most N), put back in
    order (each box is bounded on its own, so the result does not depend on the spans)."""
    if executor is None or not executor.remote:
        return _ybox_piece(fns, sp)
    N = sp.lo.shape[0]
    n_pieces = max(1, min(N, executor.pieces(N * _YBOX_COST)))
    cuts = np.linspace(0, N, n_pieces + 1).astype(int)
    spans = [
        replace(sp, lo=sp.lo[a:b], hi=sp.hi[a:b]) for a, b in itertools.pairwise(cuts) if b > a
    ]
    res = executor.map(_ybox_piece, fns, recipe, spans)
    return _YItem(*(np.concatenate([getattr(r, f.name) for r in res]) for f in fields(_YItem)))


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
    executor: Executor | None = None,
    recipe: Recipe[TerminalFunctions] | None = None,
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
    executor : Executor, optional
        Where each round's boxes are bounded (:mod:`rnmpct_cli.executor`; default: in
        this process); every decision stays here, so the result is the same bit for bit.
    recipe : Recipe, optional
        Builds ``fns`` on a worker (needed with a remote ``executor``; closed-form
        ingredients only, :class:`~.functions.TerminalRecipe`).

    Returns
    -------
    YBoxResult
    """
    if executor is not None and executor.remote and recipe is None:
        raise ValueError("ybox_search: a remote executor needs the recipe of the ingredients")
    p = fns.p
    V = poly.vertices
    scale = np.maximum(V.max(axis=0) - V.min(axis=0), 1e-300)

    def bound(bx: Boxes) -> _YItem:
        return _ybox_round(
            fns, _YSpan(bx.lo, bx.hi, s, kappa2, scale, bisect_boxes), executor, recipe
        )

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
