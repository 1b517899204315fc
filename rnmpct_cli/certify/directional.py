"""Bounds of the directional certificate on items ``Y_b × Ξ_b`` (y-boxes times ξ-boxes):
the point values at box vertices, the cancellation-free second derivatives of
``ê = P^{1/2}e/s`` and the combined forms of :func:`box_bounds`.

With ``δ = sGξ`` (``G = P^{-1/2}``), ``v = P^{1/2}φ/s = Mξ + ê`` and
``h = ‖v‖² − ‖Mξ‖² = 2(Mξ)ᵀê + ‖ê‖²``, the second derivatives of ``ê`` are enclosed
without cancellation: ``∂²_ξ ê = s P^{1/2}G∇²φG``, the y-derivatives from the third and
fourth derivatives of F along ``[I; K]`` with ``ê(y, 0) = 0``, ``∇_ξ ê(y, 0) = 0``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import TypeVar

import numpy as np

from ..executor import Executor, LocalExecutor, Recipe
from ..sets.ellipsoid import support_widths
from ..sets.polytope import Polytope
from .bnb import inside_polytope
from .functions import TerminalFunctions, YBoxData
from .interval import IntervalEvaluator
from .rounding import (
    INF,
    LINALG_SAFETY,
    UNIT_ROUNDOFF,
    BoolArray,
    FloatArray,
    IntArray,
    clean,
    cmatmul,
    cmatvec_point,
    down,
    idot,
    imatvec,
    imatvec_point,
    imul,
    isum,
    mag,
    mid_rad,
    mig,
    sqnorm_dn,
    sqnorm_up,
    sum_up,
    up,
)

_THREADS = 2  # threads of :func:`_threaded` (a constant: the results do not depend on it)
R = TypeVar("R")


@dataclass(frozen=True, eq=False)
class Level:
    """One level of the directional certificate.

    Attributes
    ----------
    fns : TerminalFunctions
    poly : Polytope
        ``Y_t`` (refutations only count at box centres inside it).
    s : float
        ``√ρ_Ω`` (``δ = sGξ``).
    kappa2 : float
        ``ρ/ρ_Ω``: invariance holds where ``‖v‖² ≤ κ²``.
    r0 : float
        Radius of the inner ball (``‖ξ‖ ≤ r₀``) left to the analytic certificate.
    R2 : float
        ``R²``, the squared radius (≥ 1) of the ball the ξ-boxes cover.
    """

    fns: TerminalFunctions
    poly: Polytope
    s: float
    kappa2: float
    r0: float
    R2: float


@dataclass(frozen=True, eq=False)
class BoxBounds:
    """Bounds of a batch of items ``Y_b × Ξ_b`` (N,)."""

    ub_c: FloatArray  # ≥ max ‖M(y)ξ + ê(y, ξ)‖² on the box ∩ ball
    ub_d: FloatArray  # ≥ max (‖M(y)ξ + ê(y, ξ)‖² − ξᵀCξ) on the box ∩ shell
    inner: BoolArray  # Ξ inside the inner ball ‖ξ‖ ≤ r₀
    nmin_eff: FloatArray  # ≤ min ‖ξ‖² on Ξ ∩ shell
    nmax: FloatArray  # ≥ max ‖ξ‖² on Ξ
    refute_c: BoolArray  # the centre point violates Ass. 7.5
    refute_d: BoolArray  # the centre point violates eq. (rnmpct_lyap_ineq)
    cont_c: FloatArray  # (N, p+n) split scores for the invariance bound
    cont_d: FloatArray  # (N, p+n) for the decrease bound


def unique_rows(a: FloatArray) -> tuple[FloatArray, IntArray]:
    """The distinct rows of ``a`` (N, k) in lexicographic order and, for every row, the
    index of its distinct row: ``numpy.unique(a, axis=0, return_inverse=True)``, the same
    arrays (rows compared as floats), by one ``lexsort`` of the columns (several times
    faster than numpy's sort of the rows as structured items).

    Parameters
    ----------
    a : numpy.ndarray
        Shape (N, k), without NaN.

    Returns
    -------
    rows : numpy.ndarray
        Shape (U, k).
    inverse : numpy.ndarray
        Shape (N,), ``rows[inverse] == a``.
    """
    a = np.ascontiguousarray(a)
    N = a.shape[0]
    if N == 0:
        return a.copy(), np.zeros(0, dtype=np.intp)
    order = np.lexsort(a.T[::-1])
    srt = a[order]
    new = np.ones(N, dtype=bool)
    new[1:] = (srt[1:] != srt[:-1]).any(axis=1)
    inverse = np.empty(N, dtype=np.intp)
    inverse[order] = np.cumsum(new) - 1
    return srt[new], inverse


def _row_cache(
    fns: TerminalFunctions,
    tag: bytes,
    keys: FloatArray,
    compute: Callable[[FloatArray], tuple[FloatArray, ...]],
) -> tuple[FloatArray, ...]:
    """Per-row results of ``compute`` (a function of key rows, returning arrays with one
    leading row each), each distinct row computed once per :class:`TerminalFunctions` while
    its memo (:class:`~.functions.BoxMemo`, bounded) keeps it."""
    uk, inv = unique_rows(keys)

    def fresh(missing: list[int]) -> list[tuple[FloatArray, ...]]:
        out = compute(uk[np.array(missing)])
        return [tuple(a[r] for a in out) for r in range(len(missing))]

    parts = fns.cache.lookup([tag + row.tobytes() for row in uk], fresh)
    return tuple(np.stack([pt[j] for pt in parts])[inv] for j in range(len(parts[0])))


def _quantize_out(lo: FloatArray, hi: FloatArray, step: float) -> tuple[FloatArray, FloatArray]:
    """Enlarge boxes to the grid of the given step (so that many share one region)."""
    return np.floor(lo / step) * step, np.ceil(hi / step) * step


def _cached_eval(
    fns: TerminalFunctions, ev: IntervalEvaluator, tag: bytes, lo: FloatArray, hi: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``ev`` on the boxes ``[lo, hi]`` (N, d), each distinct box evaluated once per
    :class:`TerminalFunctions` while its memo keeps it; ``±inf`` where a box leaves the
    domain."""
    d = lo.shape[1]
    uk, inv = unique_rows(np.hstack([lo, hi]))

    def fresh(missing: list[int]) -> list[tuple[FloatArray, ...]]:
        m = np.array(missing)
        res = ev.evaluate_flat_detailed(uk[m, :d], uk[m, d:])
        rlo = np.where(res.domain, -INF, res.lo)
        rhi = np.where(res.domain, INF, res.hi)
        return [(rlo[r], rhi[r]) for r in range(len(missing))]

    parts = fns.cache.lookup([tag + row.tobytes() for row in uk], fresh)
    out_lo, out_hi = np.stack([pt[0] for pt in parts]), np.stack([pt[1] for pt in parts])
    return out_lo[inv], out_hi[inv]


def _region(
    fns: TerminalFunctions,
    wlo: FloatArray,
    whi: FloatArray,
    qlo: FloatArray,
    qhi: FloatArray,
    s: float,
) -> tuple[FloatArray, FloatArray]:
    """Box of ``(x, u) = (x_s + sGξ, u_s + sKGξ)`` for ``(x_s, u_s) ∈ [w]``, ``ξ ∈ [q]``."""
    sG = s * fns.G
    sKG = s * (fns.K @ fns.G)
    dxlo, dxhi = imatvec(sG[None], sG[None], qlo, qhi)
    dulo, duhi = imatvec(sKG[None], sKG[None], qlo, qhi)
    dlo = np.hstack([dxlo, dulo])
    dhi = np.hstack([dxhi, duhi])
    # s G and s K G are rounded: widen by a relative 1e-12 of the magnitudes
    pad = 1e-12 * np.maximum(np.abs(dlo), np.abs(dhi)) + 1e-300
    return down(wlo + dlo - pad), up(whi + dhi + pad)


def _tri_to_full(
    fns: TerminalFunctions, tlo: FloatArray, thi: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Upper-triangle entries ``[..., t, rest]`` -> symmetric ``[..., j, c, d, rest]``."""
    n = fns.n
    lead = tlo.shape[0]
    rest = tlo.shape[2:]
    flo = np.empty((lead, n, n, n, *rest))
    fhi = np.empty((lead, n, n, n, *rest))
    for t, (j, a, b) in enumerate(fns.tri):
        flo[:, j, a, b], fhi[:, j, a, b] = tlo[:, t], thi[:, t]
        flo[:, j, b, a], fhi[:, j, b, a] = tlo[:, t], thi[:, t]
    return flo, fhi


def _cone_derivatives(
    fns: TerminalFunctions, ylo: FloatArray, yhi: FloatArray, s: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """y-derivatives of ``∇²_δ φ_j`` at ``(x_s(y) + θ, u_s(y) + Kθ)`` for the items.

    ``y ∈ Y_b`` and θ in the bounding box ``|θ_a| ≤ sσ_x,a``, ``|K_iθ| ≤ sσ_u,i`` of Ω
    (which contains every segment ``[0, δ]``, ``‖δ‖_P ≤ s``). With ``w_s = (x_s, u_s)``,
    ``D_k = Σ_m ∂(∇²φ_j)/∂w_m w'_mk`` and
    ``D2_kl = Σ_mo ∂²(∇²φ_j)/∂w_m∂w_o w'_mk w'_ol + Σ_m ∂(∇²φ_j)/∂w_m w''_mkl``, the
    interval Jacobian / Hessian of ``∇²φ`` over that region combined with those of ``w_s``
    over Y_b. Computed once per y-box.

    Returns
    -------
    Dlo, Dhi : numpy.ndarray
        Shape (N, n, n, n, p): ``[j, c, d, k]``.
    D2lo, D2hi : numpy.ndarray
        Shape (N, n, n, n, p, p).
    """
    p = fns.p

    def compute(uk: FloatArray) -> tuple[FloatArray, ...]:
        return _cone_derivatives_rows(fns, uk[:, :p], uk[:, p:], s)

    Dlo, Dhi, D2lo, D2hi = _row_cache(
        fns, b"cone" + np.array([s]).tobytes(), np.hstack([ylo, yhi]), compute
    )
    return Dlo, Dhi, D2lo, D2hi


def _cone_derivatives_rows(
    fns: TerminalFunctions, uylo: FloatArray, uyhi: FloatArray, s: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`_cone_derivatives` for distinct y-boxes (U, p)."""
    n, m = fns.n, fns.m
    nm = n + m
    U = uylo.shape[0]
    wlo, whi, wjlo, wjhi = fns.xu.enclose(uylo, uyhi)  # (U, nm), (U, nm, p)
    ex = fns.xu.expansion(uylo, uyhi)
    w2 = ex.hm  # (U, nm, p, p) ≥ |w''|
    sig_x, sig_u = support_widths(fns.K, fns.P)
    R = float(up(1.0 + 1e-9))
    rad = np.concatenate([up(s * R * sig_x * (1 + 1e-12)), up(s * R * sig_u * (1 + 1e-12))])
    rlo, rhi = down(wlo - rad), up(whi + rad)
    tag = np.array([s]).tobytes()
    T = len(fns.tri)
    d1lo, d1hi = _cached_eval(fns, fns.dhess, b"d1" + tag, rlo, rhi)
    d2lo, d2hi = _cached_eval(fns, fns.d2hess, b"d2" + tag, rlo, rhi)
    d1lo = d1lo.reshape(U, nm, T).transpose(0, 2, 1)  # [t, m]
    d1hi = d1hi.reshape(U, nm, T).transpose(0, 2, 1)
    d2lo = d2lo.reshape(U, nm, nm, T).transpose(0, 3, 2, 1)  # [t, m, o]
    d2hi = d2hi.reshape(U, nm, nm, T).transpose(0, 3, 2, 1)
    # D_t,k = Σ_m d1[t, m] w'[m, k]
    alo, ahi = imul(d1lo[:, :, :, None], d1hi[:, :, :, None], wjlo[:, None], wjhi[:, None])
    Dtlo, Dthi = isum(alo, ahi, axis=2)  # (U, T, p)
    # D2_t,k,l = Σ_m (Σ_o d2[t,m,o] w'[o,l]) w'[m,k] + Σ_m d1[t,m] w''[m,k,l]
    blo, bhi = imul(d2lo[..., None], d2hi[..., None], wjlo[:, None, None], wjhi[:, None, None])
    blo, bhi = isum(blo, bhi, axis=3)  # (U, T, m, l)
    clo, chi = imul(
        blo[:, :, :, None, :],
        bhi[:, :, :, None, :],
        wjlo[:, None, :, :, None],
        wjhi[:, None, :, :, None],
    )
    clo, chi = isum(clo, chi, axis=2)  # (U, T, k, l)
    elo, ehi = imul(d1lo[:, :, :, None, None], d1hi[:, :, :, None, None], -w2[:, None], w2[:, None])
    elo, ehi = isum(elo, ehi, axis=2)
    D2tlo, D2thi = clean(down(clo + elo), up(chi + ehi))
    Dlo, Dhi = _tri_to_full(fns, Dtlo, Dthi)
    D2lo, D2hi = _tri_to_full(fns, D2tlo, D2thi)
    return Dlo, Dhi, D2lo, D2hi


def _cone_beta(
    fns: TerminalFunctions,
    ylo: FloatArray,
    yhi: FloatArray,
    zlo: FloatArray,
    zhi: FloatArray,
    s: float,
) -> FloatArray:
    """``β`` (N,) with ``‖ê(y, ξ)‖ ≤ ½ β ‖ξ‖²`` for ``y ∈ Y_b`` and ξ in the cone
    ``{tξ' : t ∈ [0, 1], ξ' ∈ Ξ_b}``.

    ``ê(y, 0) = 0`` and ``∇_ξ ê(y, 0) = 0``, so ``ê_i(ξ) = ½ ξᵀ ∂²_ξ ê_i(θ) ξ`` with θ on
    ``[0, ξ]``: ``|ê_i| ≤ ½ λ_max(|A_i|) ‖ξ‖²`` with ``|A_i| ≥ |∂²_ξ ê_i|`` entrywise over the
    region of the cone (``∂²_ξ ê = s P^{1/2}[G ∇²φ_j G]_j``); ``β = ‖(λ_max(|A_i|))_i‖``.
    """
    qlo, qhi = _quantize_out(np.minimum(zlo, 0.0), np.maximum(zhi, 0.0), 0.125)
    uk, inv = _regions(fns, ylo, yhi, qlo, qhi)
    return _beta(_region_xi_hessian_mag(fns, uk, s))[inv]


def _regions(
    fns: TerminalFunctions, ylo: FloatArray, yhi: FloatArray, qlo: FloatArray, qhi: FloatArray
) -> tuple[FloatArray, IntArray]:
    """The distinct regions ``(Y_b, [q])`` of the items (U, 2p+2n) and each item's region
    (N,): the quantized regions repeat, and everything computed from a region alone is
    computed once per region (per item it is the same, row by row)."""
    return unique_rows(np.hstack([ylo, yhi, qlo, qhi]))


def _region_xi_hessian_mag(fns: TerminalFunctions, uk: FloatArray, s: float) -> FloatArray:
    """:func:`_xi_hessian_mag` of :func:`_region_hessians` on the regions ``uk``
    (U, 2p+2n) of :func:`_regions`: (U, n, n, n)."""
    n, p = fns.n, fns.p
    ylo, yhi = uk[:, :p], uk[:, p : 2 * p]
    qlo, qhi = uk[:, 2 * p : 2 * p + n], uk[:, 2 * p + n :]
    hlo, hhi = _region_hessians(fns, ylo, yhi, qlo, qhi, s)
    return _xi_hessian_mag(fns, hlo, hhi, s)


def _region_hessians(
    fns: TerminalFunctions,
    ylo: FloatArray,
    yhi: FloatArray,
    qlo: FloatArray,
    qhi: FloatArray,
    s: float,
) -> tuple[FloatArray, FloatArray]:
    """``[∇²_δ φ_j]`` (N, n, n, n) over the region of the points ``(x_s(y) + sGξ,
    u_s(y) + sKGξ)``, ``y ∈ Y_b`` (N, p), ``ξ ∈ [q]`` (N, n); each region once (cache)."""
    n, p = fns.n, fns.p
    N = ylo.shape[0]
    uy, inv = unique_rows(np.hstack([ylo, yhi]))
    wlo, whi, _, _ = fns.xu.enclose(uy[:, :p], uy[:, p:])
    rlo, rhi = _region(fns, wlo[inv], whi[inv], qlo, qhi, s)
    hlo, hhi = _cached_eval(fns, fns.hess, b"h" + np.array([s]).tobytes(), rlo, rhi)
    # symmetric Hessians: the vec order does not matter
    return hlo.reshape(N, n, n, n), hhi.reshape(N, n, n, n)


def _xi_hessian_mag(
    fns: TerminalFunctions, hlo: FloatArray, hhi: FloatArray, s: float
) -> FloatArray:
    """``|∂²_ξ ê_i| ≤ |s P^{1/2}[G ∇²φ_j G]_j|`` entrywise (N, n, n, n) from ``[∇²φ_j]``
    (N, n, n, n) (widened by a relative 1e-12 for the rounding of ``s P^{1/2}``)."""
    n = fns.n
    N = hlo.shape[0]
    glo, ghi = cmatmul(fns.G, hlo, hhi)  # G ∇²φ_j   [j, a, c]
    glo, ghi = cmatmul(fns.G, glo.transpose(0, 1, 3, 2), ghi.transpose(0, 1, 3, 2))
    xlo, xhi = cmatmul(s * fns.H, glo.reshape(N, n, n * n), ghi.reshape(N, n, n * n))
    return (mag(xlo, xhi) * (1 + 1e-12)).reshape(N, n, n, n)


def _beta(Am: FloatArray) -> FloatArray:
    """``β = ‖(λ_max(|A_i|))_i‖`` (N,) from ``|A_i| ≥ |∂²_ξ ê_i|`` (N, n, n, n): then
    ``‖ê‖ ≤ ½ β ‖ξ‖²`` where ``ê(0) = 0``, ``∇ê(0) = 0``; ``inf`` where unbounded."""
    N, n = Am.shape[0], Am.shape[1]
    Am = 0.5 * (Am + Am.transpose(0, 1, 3, 2))
    finite = np.isfinite(Am).all(axis=(1, 2, 3))
    A0 = np.where(finite[:, None, None, None], Am, 0.0)
    lm = np.linalg.eigvalsh(A0.reshape(-1, n, n))[:, -1].reshape(N, n)
    fro = np.sqrt(np.sum(A0 * A0, axis=(2, 3)))
    lm = up(np.maximum(lm, 0.0) + LINALG_SAFETY * fro)
    beta = up(np.sqrt(sum_up(up(lm * lm), axis=1)))
    return np.where(finite, beta, INF)


def _ehat_second_derivatives(
    fns: TerminalFunctions,
    ylo: FloatArray,
    yhi: FloatArray,
    zlo: FloatArray,
    zhi: FloatArray,
    s: float,
) -> FloatArray:
    """``|∂²ê_i/∂z_α∂z_β|`` on the items (N, n, p+n, p+n), without cancellation.

    With ``ê = P^{1/2}(φ(δ; y) − A_K δ)/s``, ``δ = sGξ``, ``v = Gξ``:

    * ``∂²ê/∂ξ_a∂ξ_b = s P^{1/2} [G ∇²_δφ_j G]_ab`` (∇²φ over the box of the points
      ``x_s(y) + δ``);
    * ``∂²ê_i/∂ξ_a∂y_k = Σ_j H_ij (G D_kj(θ) δ)_a``: ``∂_y J_φ(δ) − ∂_y J_φ(0)`` by the
      mean-value theorem along ``[0, δ]`` (``J_φ(0) = A_K``);
    * ``∂²ê_i/∂y_k∂y_l = ½ s Σ_j H_ij vᵀ D2_klj(θ) v``: ``ψ = φ − J_φ(0)δ`` has
      ``ψ(0; y) = 0`` and ``∇_δψ(0; y) = 0`` for every y, so ``∂²_yψ(δ) = ½ δᵀ ∂²_y∇²_δφ(θ) δ``.

    ``D``, ``D2`` come from :func:`_cone_derivatives`.
    """
    n, p = fns.n, fns.p
    N = ylo.shape[0]
    d = p + n
    out = np.empty((N, n, d, d))
    # ξξ block over the box region (quantized outward so that items share regions)
    qlo, qhi = _quantize_out(zlo, zhi, 0.125)
    uk, inv = _regions(fns, ylo, yhi, qlo, qhi)
    out[:, :, p:, p:] = _region_xi_hessian_mag(fns, uk, s)[inv]
    # mixed and yy blocks from the y-derivatives of ∇²φ on the cone
    Dlo, Dhi, D2lo, D2hi = _cone_derivatives(fns, ylo, yhi, s)
    vlo, vhi = imatvec(fns.G[None], fns.G[None], zlo, zhi)  # v = Gξ
    dlo, dhi = s * vlo, s * vhi  # δ = s v (s > 0)
    dlo, dhi = down(np.minimum(dlo, dhi)), up(np.maximum(dlo, dhi))
    # Σ_d D_k[j, c, d] δ_d  -> (N, j, c, k)
    a_lo, a_hi = imul(Dlo, Dhi, dlo[:, None, None, :, None], dhi[:, None, None, :, None])
    a_lo, a_hi = isum(a_lo, a_hi, axis=3)
    # Σ_c G_ca (...)_{j, c, k}  -> (N, j, a, k)
    b_lo, b_hi = cmatmul(fns.G.T, a_lo, a_hi)
    # Σ_j H_ij  -> (N, i, a, k)
    c_lo, c_hi = cmatmul(fns.H, b_lo.reshape(N, n, n * p), b_hi.reshape(N, n, n * p))
    mix = (mag(c_lo, c_hi) * (1 + 1e-12)).reshape(N, n, n, p)
    out[:, :, p:, :p] = mix
    out[:, :, :p, p:] = mix.transpose(0, 1, 3, 2)
    # ½ s Σ_j H_ij vᵀ D2_kl,j v  -> (N, i, k, l)
    e_lo, e_hi = imul(
        D2lo, D2hi, vlo[:, None, None, :, None, None], vhi[:, None, None, :, None, None]
    )
    e_lo, e_hi = isum(e_lo, e_hi, axis=3)  # (N, j, c, k, l)
    f_lo, f_hi = imul(e_lo, e_hi, vlo[:, None, :, None, None], vhi[:, None, :, None, None])
    f_lo, f_hi = isum(f_lo, f_hi, axis=2)  # (N, j, k, l)
    hs = 0.5 * s * fns.H
    g_lo, g_hi = cmatmul(hs, f_lo.reshape(N, n, p * p), f_hi.reshape(N, n, p * p))
    out[:, :, :p, :p] = (mag(g_lo, g_hi) * (1 + 1e-12)).reshape(N, n, p, p)
    return np.where(np.isnan(out), INF, out)


def _corners(d: int) -> FloatArray:
    """The ``2^d`` vertex patterns of a box, bit ``a`` of row ``j`` = coordinate a at hi."""
    return np.array(list(itertools.product([0.0, 1.0], repeat=d)))


def _point_values(
    fns: TerminalFunctions, pts: FloatArray, s: float, chunk: int = 200_000
) -> tuple[FloatArray, FloatArray]:
    """Upper bounds of ``c = ‖P^{1/2}φ(sGξ; y)‖²/s² = ‖M(y)ξ + ê‖²`` and of
    ``h = c − ‖M(y)ξ‖²`` at points ``(y, ξ)`` (M, p+n).

    Rigorous point enclosures, cheaply: ``x_s, u_s, M`` once per distinct y, then the tape
    of the nominal map ``F(x, u)`` alone at ``x = x_s + sGξ``, ``u = u_s + sKGξ``
    (``inf`` off the domain)."""
    n, p = fns.n, fns.p
    P = pts.shape[0]
    c_out = np.full(P, INF)
    h_out = np.full(P, INF)
    if P == 0:
        return c_out, h_out
    uy, inv = unique_rows(pts[:, :p])
    mlo, mhi = fns.ms.point(uy)
    wlo, whi = fns.xu.point(uy)
    nn = n * n
    sG = s * fns.G
    sKG = s * (fns.K @ fns.G)
    Hs = fns.H / s

    def run(a: int, b: int) -> None:
        z = pts[a:b, p:]
        ii = inv[a:b]
        dxlo, dxhi = cmatvec_point(sG, z)
        dulo, duhi = cmatvec_point(sKG, z)
        # s G and s K G are rounded: widen by a relative 1e-12 of the magnitudes
        dlo = np.hstack([dxlo, dulo])
        dhi = np.hstack([dxhi, duhi])
        pad = 1e-12 * np.maximum(np.abs(dlo), np.abs(dhi)) + 1e-300
        xlo = down(wlo[ii] + dlo - pad)
        xhi = up(whi[ii] + dhi + pad)
        res = fns.fnom.evaluate_flat_detailed(xlo, xhi)
        bad = (res.domain | res.singular).any(axis=1)
        flo = np.where(bad[:, None], -INF, res.lo)
        fhi = np.where(bad[:, None], INF, res.hi)
        philo, phihi = clean(down(flo - whi[ii, :n]), up(fhi - wlo[ii, :n]))
        # [v] = (H/s)[φ]: midpoint-radius form, H/s rounded (relative 1e-12)
        with np.errstate(invalid="ignore"):
            pc = 0.5 * (philo + phihi)
            pr = up(np.maximum(pc - philo, phihi - pc))
        pc = np.where(np.isfinite(pc), pc, 0.0)
        pr = np.where(np.isnan(pr), INF, pr)
        vc = pc @ Hs.T
        vr = pr @ np.abs(Hs).T + (np.abs(pc) @ np.abs(Hs).T) * (
            1e-12 + 2.0 * (n + 2) * UNIT_ROUNDOFF
        )
        vr = up(vr * (1 + 4 * (n + 2) * UNIT_ROUNDOFF)) + 1e-300
        vlo, vhi = clean(down(vc - vr), up(vc + vr))
        c = sqnorm_up(vlo, vhi)
        Mlo = mlo[ii, :nn].reshape(-1, n, n).transpose(0, 2, 1)
        Mhi = mhi[ii, :nn].reshape(-1, n, n).transpose(0, 2, 1)
        mxlo, mxhi = imatvec_point(Mlo, Mhi, z)
        c_out[a:b] = c
        h_out[a:b] = up(c - sqnorm_dn(mxlo, mxhi))

    step = max(1, min(chunk, -(-P // _THREADS)))
    _threaded(run, [(a, min(a + step, P)) for a in range(0, P, step)])
    return np.where(np.isnan(c_out), INF, c_out), np.where(np.isnan(h_out), INF, h_out)


def vertex_values(
    fns: TerminalFunctions, lo: FloatArray, hi: FloatArray, s: float
) -> tuple[FloatArray, FloatArray]:
    """:func:`_point_values` at all vertices of the boxes (N, p+n): two (N, 2^(p+n))."""
    N, d = lo.shape
    corners = _corners(d)
    pts = np.where(corners[None] == 0.0, lo[:, None, :], hi[:, None, :]).reshape(-1, d)
    c, h = _point_values(fns, pts, s)
    return c.reshape(N, -1), h.reshape(N, -1)


def split_vertices(
    fns: TerminalFunctions,
    lo: FloatArray,
    hi: FloatArray,
    dim: IntArray,
    vc: FloatArray,
    vh: FloatArray,
    s: float,
) -> tuple[FloatArray, FloatArray]:
    """Vertex values of both halves of each box bisected along ``dim`` (as :func:`bisect`,
    first all lower halves then all upper halves): the parent's vertices are reused, only
    the ``2^(d−1)`` vertices on the cutting plane are evaluated."""
    N, d = lo.shape
    corners = _corners(d).astype(bool)  # (V, d)
    V = corners.shape[0]
    rows = np.arange(N)
    mid = np.clip(0.5 * (lo[rows, dim] + hi[rows, dim]), lo[rows, dim], hi[rows, dim])
    pts = np.where(corners[None], hi[:, None, :], lo[:, None, :])  # (N, V, d)
    pts[rows[:, None], np.arange(V)[None, :], dim[:, None]] = mid[:, None]
    # evaluate the cutting-plane vertices once: those with bit dim = 0
    on = ~corners[np.arange(V)[None, :], dim[:, None]]  # (N, V)
    c_new = np.full((N, V), INF)
    h_new = np.full((N, V), INF)
    cp, hp = _point_values(fns, pts[on], s)
    c_new[on], h_new[on] = cp, hp
    # partner of vertex j across the cut: j with bit dim flipped
    flip = np.arange(V)[None, :] ^ (1 << (d - 1 - dim))[:, None]  # itertools order: MSB first
    c_plane = np.where(on, c_new, c_new[rows[:, None], flip])
    h_plane = np.where(on, h_new, h_new[rows[:, None], flip])
    lower_c = np.where(on, vc, c_plane)
    lower_h = np.where(on, vh, h_plane)
    upper_c = np.where(on, c_plane, vc)
    upper_h = np.where(on, h_plane, vh)
    return np.vstack([lower_c, upper_c]), np.vstack([lower_h, upper_h])


@dataclass(frozen=True, eq=False)
class _Centre:
    """Point enclosures at the centres ``z_c = (y_c, ξ_c)`` of N items: radii ``rad``
    (N, p+n), ``ê(z_c)`` (N, n), ``∂ê/∂z(z_c)`` (N, n, p+n), ``M(y_c)`` (N, n, n),
    ``∂M/∂y(y_c)`` (N, n, n, p), and the floating-point ``‖M(y_c)‖₂²``, ``λ_min(S(y_c))``
    (N,) (split scores only)."""

    yc: FloatArray
    zc: FloatArray
    yr: FloatArray
    zr: FloatArray
    rad: FloatArray
    eclo: FloatArray
    echi: FloatArray
    jclo: FloatArray
    jchi: FloatArray
    Mclo: FloatArray
    Mchi: FloatArray
    dMclo: FloatArray
    dMchi: FloatArray
    lam_c: FloatArray
    mu_c: FloatArray


@dataclass(frozen=True, eq=False)
class _OverBox:
    """Enclosures over the items: ``ê`` (N, n), ``∂ê`` (N, n, p+n), ``|∂²ê|`` ``A``
    (N, n, p+n, p+n), ``[Mξ]`` and ``[v] = [Mξ + ê]`` (N, n); ``M(y_c)ξ_c``, ``v(z_c)`` at
    the centres."""

    elo: FloatArray
    ehi: FloatArray
    jlo: FloatArray
    jhi: FloatArray
    A: FloatArray
    mxlo: FloatArray
    mxhi: FloatArray
    vlo: FloatArray
    vhi: FloatArray
    mclo: FloatArray
    mchi: FloatArray
    vclo: FloatArray
    vchi: FloatArray


@dataclass(frozen=True, eq=False)
class _HForms:
    """Bounds (N,) of ``max h`` over the items: ``h_tay`` (second-order Taylor form, already
    the smaller with ``h_vtx``), ``h_vtx`` (vertex form), ``h_nat`` (interval product);
    ``c_vtx`` the vertex form of ``max ‖v‖²``; and what the split scores need: ``ghc``
    (N, d) ``≥ |∇h(z_c)|``, ``hh`` (N, d, d) ``≥ |∇²h|``, ``neg_h`` (N, d)
    ``≥ −∂²_αα h``, ``r_sq`` (N, d), ``dMm`` (N, n, n, p) ``≥ |∂M/∂y|``."""

    h_tay: FloatArray
    h_vtx: FloatArray
    h_nat: FloatArray
    c_vtx: FloatArray
    ghc: FloatArray
    hh: FloatArray
    neg_h: FloatArray
    r_sq: FloatArray
    dMm: FloatArray


def _box_matrices(fns: TerminalFunctions, ylo: FloatArray, yhi: FloatArray) -> YBoxData:
    """:meth:`TerminalFunctions.matrices` of the items' y-boxes, each distinct box once."""
    p = fns.p

    def compute(uk: FloatArray) -> tuple[FloatArray, ...]:
        dat = fns.matrices(uk[:, :p], uk[:, p:])
        return (dat.Mlo, dat.Mhi, dat.Slo, dat.Shi, dat.dMlo, dat.dMhi, dat.lam, dat.mu, dat.d2M)

    return YBoxData(*_row_cache(fns, b"mat", np.hstack([ylo, yhi]), compute))


def _centre(
    fns: TerminalFunctions,
    ylo: FloatArray,
    yhi: FloatArray,
    zlo: FloatArray,
    zhi: FloatArray,
    s: float,
) -> _Centre:
    """The point enclosures of :class:`_Centre` (``±inf`` off the domain)."""
    n, p = fns.n, fns.p
    N = ylo.shape[0]
    d = p + n
    yc, yr = mid_rad(ylo, yhi)
    zc, zr = mid_rad(zlo, zhi)
    # ê and ∂ê/∂(y, ξ) at the centres (point enclosures)
    cen = np.hstack([yc, zc, np.full((N, 1), s)])
    res = fns.ehat.with_jac.evaluate_flat_detailed(cen, cen)
    bad = (res.domain | res.singular).any(axis=1)
    eclo = np.where(bad[:, None], -INF, res.lo[:, :n])
    echi = np.where(bad[:, None], INF, res.hi[:, :n])
    jclo = np.where(bad[:, None], -INF, res.lo[:, n:]).reshape(N, d, n).transpose(0, 2, 1)
    jchi = np.where(bad[:, None], INF, res.hi[:, n:]).reshape(N, d, n).transpose(0, 2, 1)

    # M and ∂M/∂y at the y-centres
    def compute_c(uk: FloatArray) -> tuple[FloatArray, ...]:
        r_ = fns.ms.grad.evaluate_flat_detailed(uk, uk)
        b_ = (r_.domain | r_.singular).any(axis=1)
        return r_.lo, r_.hi, b_

    pr_lo, pr_hi, pbad = _row_cache(fns, b"msg", yc, compute_c)
    nn = n * n
    k2n = 2 * nn
    Mclo = np.where(pbad[:, None, None], -INF, pr_lo[:, :nn].reshape(N, n, n).transpose(0, 2, 1))
    Mchi = np.where(pbad[:, None, None], INF, pr_hi[:, :nn].reshape(N, n, n).transpose(0, 2, 1))
    gj_lo = pr_lo[:, k2n:].reshape(N, p, k2n).transpose(0, 2, 1)[:, :nn]
    gj_hi = pr_hi[:, k2n:].reshape(N, p, k2n).transpose(0, 2, 1)[:, :nn]
    bad4 = pbad[:, None, None, None]
    dMclo = np.where(bad4, -INF, gj_lo.reshape(N, n, n, p).transpose(0, 2, 1, 3))
    dMchi = np.where(bad4, INF, gj_hi.reshape(N, n, n, p).transpose(0, 2, 1, 3))
    Mpt = np.where(np.isfinite(Mclo + Mchi), 0.5 * (Mclo + Mchi), 0.0)
    Spt = 0.5 * (pr_lo[:, nn:k2n] + pr_hi[:, nn:k2n]).reshape(N, n, n)
    Spt = np.where(np.isfinite(Spt), Spt, 0.0)
    lam_c = np.linalg.norm(Mpt, 2, axis=(1, 2)) ** 2
    mu_c = np.linalg.eigvalsh(0.5 * (Spt + np.transpose(Spt, (0, 2, 1))))[:, 0]
    rad = np.hstack([yr, zr])
    return _Centre(
        yc, zc, yr, zr, rad, eclo, echi, jclo, jchi, Mclo, Mchi, dMclo, dMchi, lam_c, mu_c
    )


def _over_box(
    fns: TerminalFunctions,
    mat: YBoxData,
    cen: _Centre,
    ylo: FloatArray,
    yhi: FloatArray,
    zlo: FloatArray,
    zhi: FloatArray,
    s: float,
) -> _OverBox:
    """``ê`` and ``∂ê`` over the items from their expansions at the centre with the
    second derivatives of :func:`_ehat_second_derivatives` (the tape's own enclosure where
    that is unusable); ``[Mξ]``, ``[v]`` over the items and at the centres."""
    rad = cen.rad
    A = _ehat_second_derivatives(fns, ylo, yhi, zlo, zhi, s)  # (N, n, d, d)
    jm_c = mag(cen.jclo, cen.jchi)
    arr = sum_up(up(A * rad[:, None, None, :]), axis=3)  # Σ_β |A_αβ| r_β  (N, n, d)
    jlo, jhi = clean(down(cen.jclo - arr), up(cen.jchi + arr))
    e_w = up(
        sum_up(up(jm_c * rad[:, None, :]), axis=2)
        + up(0.5 * sum_up(up(arr * rad[:, None, :]), axis=2))
    )
    elo, ehi = clean(down(cen.eclo - e_w), up(cen.echi + e_w))
    # where the expansion is unusable (a region left the domain), the tape's own enclosure
    fb = ~(np.isfinite(elo).all(axis=1) & np.isfinite(ehi).all(axis=1))
    if fb.any():
        flo, fhi, fjlo, fjhi = fns.ehat.enclose(
            np.hstack([ylo[fb], zlo[fb]]), np.hstack([yhi[fb], zhi[fb]]), np.array([s])
        )
        elo[fb], ehi[fb] = np.maximum(elo[fb], flo), np.minimum(ehi[fb], fhi)
        jlo[fb], jhi[fb] = np.maximum(jlo[fb], fjlo), np.minimum(jhi[fb], fjhi)
    # [Mξ], [v] over the box; M(y_c)ξ_c and v_c at the centre
    mxlo, mxhi = imatvec(mat.Mlo, mat.Mhi, zlo, zhi)
    vlo, vhi = clean(down(mxlo + elo), up(mxhi + ehi))
    mclo, mchi = imatvec(cen.Mclo, cen.Mchi, cen.zc, cen.zc)
    vclo, vchi = clean(down(mclo + cen.eclo), up(mchi + cen.echi))
    return _OverBox(elo, ehi, jlo, jhi, A, mxlo, mxhi, vlo, vhi, mclo, mchi, vclo, vchi)


def _u_magnitudes(
    mat: YBoxData, zlo: FloatArray, zhi: FloatArray, p: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Over the items: ``|u_α|`` (N, n, d) and ``|u_αβ|`` (N, n, d, d) for
    ``u_α = ∂(Mξ)/∂z_α`` (ξ_a -> ``M[:, a]``, y_k -> ``∂_kM ξ``), and ``|∂M/∂y|``."""
    N, n = mat.Mlo.shape[0], mat.Mlo.shape[1]
    d = p + n
    um = np.empty((N, n, d))
    um[:, :, p:] = mag(mat.Mlo, mat.Mhi)
    for k in range(p):
        um[:, :, k] = mag(*imatvec(mat.dMlo[..., k], mat.dMhi[..., k], zlo, zhi))
    uum = np.zeros((N, n, d, d))
    dMm = mag(mat.dMlo, mat.dMhi)  # (N, i, a, k)
    uum[:, :, p:, :p] = dMm
    uum[:, :, :p, p:] = dMm.transpose(0, 1, 3, 2)
    uum[:, :, :p, :p] = np.einsum("niakl,na->nikl", mat.d2M, mag(zlo, zhi))
    return um, uum, dMm


def _h_gradient_at_centre(cen: _Centre, box: _OverBox, p: int) -> tuple[FloatArray, FloatArray]:
    """``h(z_c)`` upper bound (N,) and ``|∂_α h(z_c)|`` (N, d), ``∂_α h = 2u_αᵀê + 2vᵀ∂_αê``."""
    N, n = cen.eclo.shape
    d = p + n
    _, a_hi = idot(box.mclo, box.mchi, cen.eclo, cen.echi)
    _, e2c_hi = idot(cen.eclo, cen.echi, cen.eclo, cen.echi)
    hc_hi = up(up(2.0 * a_hi) + e2c_hi)
    # u_α at the centre: ξ_a -> M_c[:, a]; y_k -> ∂_k M_c ξ_c
    uclo = np.empty((N, n, d))
    uchi = np.empty((N, n, d))
    uclo[:, :, p:], uchi[:, :, p:] = cen.Mclo, cen.Mchi
    for k in range(p):
        uclo[:, :, k], uchi[:, :, k] = imatvec(cen.dMclo[..., k], cen.dMchi[..., k], cen.zc, cen.zc)
    g1lo, g1hi = imul(uclo, uchi, cen.eclo[:, :, None], cen.echi[:, :, None])
    g1lo, g1hi = isum(g1lo, g1hi, axis=1)
    g2lo, g2hi = imul(cen.jclo, cen.jchi, box.vclo[:, :, None], box.vchi[:, :, None])
    g2lo, g2hi = isum(g2lo, g2hi, axis=1)
    return hc_hi, up(2.0 * mag(down(g1lo + g2lo), up(g1hi + g2hi)))


def _h_forms(
    mat: YBoxData,
    cen: _Centre,
    box: _OverBox,
    zlo: FloatArray,
    zhi: FloatArray,
    vmax: tuple[FloatArray, FloatArray],
) -> _HForms:
    """The Taylor, vertex and interval-product bounds of ``max h`` (and the vertex bound of
    ``max ‖v‖²``) over the items; see :func:`box_bounds`."""
    N, n = cen.eclo.shape
    p = cen.yc.shape[1]
    d = p + n
    rad = cen.rad
    hc_hi, ghc = _h_gradient_at_centre(cen, box, p)
    um, uum, dMm = _u_magnitudes(mat, zlo, zhi, p)
    em, jm, vm = mag(box.elo, box.ehi), mag(box.jlo, box.jhi), mag(box.vlo, box.vhi)
    with np.errstate(invalid="ignore"):
        uj = np.einsum("nia,nib->nab", um, jm)
        hh = np.einsum("niab,ni->nab", uum, em) + uj + uj.transpose(0, 2, 1)
        hh = hh + np.einsum("nia,nib->nab", jm, jm) + np.einsum("ni,niab->nab", vm, box.A)
        hh = up(2.0 * hh * (1 + 8 * (n + 2) * UNIT_ROUNDOFF))
        hh = np.where(np.isnan(hh), INF, hh)  # 0·inf: unknown
        quad = up(0.5 * np.einsum("nab,na,nb->n", hh, rad, rad) * (1 + 8 * d * UNIT_ROUNDOFF))
        quad = np.where(np.isnan(quad), INF, quad)
    lin = sum_up(up(ghc * rad), axis=1)
    h_tay = up(hc_hi + up(lin + quad))
    h_tay = np.where(np.isnan(h_tay), INF, h_tay)
    # vertex form (max over the box ≤ max over the vertices + Σ_a ½ r_a² sup(−∂²_aa f)⁺ for
    # f ∈ C²: error of multilinear interpolation, whose max is at a vertex)
    cv_max, hv_max = vmax
    with np.errstate(invalid="ignore"):
        # −∂²_αα h ≤ 2|u_αα|ᵀ|ê| + 4|u_α|ᵀ|∂_αê| + 2|v|ᵀ|∂²_αα ê|
        diag = np.arange(d)
        neg_h = 2.0 * np.einsum("nia,ni->na", uum[:, :, diag, diag], em)
        neg_h = neg_h + 4.0 * np.einsum("nia,nia->na", um, jm)
        neg_h = neg_h + 2.0 * np.einsum("ni,nia->na", vm, box.A[:, :, diag, diag])
        neg_h = up(neg_h * (1 + 8 * (n + 2) * UNIT_ROUNDOFF))
        neg_h = np.where(np.isnan(neg_h), INF, neg_h)
        r_sq = up(rad * rad)
        h_vtx = up(hv_max + up(0.5 * np.sum(neg_h * r_sq, axis=1) * (1 + 8 * d * UNIT_ROUNDOFF)))
        # −∂²_aa ‖Mξ‖² = −2‖M_:a‖² for ξ_a; ≤ 2|Mξ|ᵀ|∂²_kk M ξ| for y_k
        q_term = np.empty((N, d))
        mig2 = np.sum(down(mig(mat.Mlo, mat.Mhi) ** 2), axis=1)
        q_term[:, p:] = -2.0 * down(mig2 * (1 - 8 * n * UNIT_ROUNDOFF))
        q_term[:, :p] = up(
            2.0 * np.einsum("ni,nik->nk", mag(box.mxlo, box.mxhi), uum[:, :, diag[:p], diag[:p]])
        )
        neg_c = np.maximum(up(neg_h + q_term), 0.0)
        neg_c = np.where(np.isnan(neg_c), INF, neg_c)
        c_vtx = up(cv_max + up(0.5 * np.sum(neg_c * r_sq, axis=1) * (1 + 8 * d * UNIT_ROUNDOFF)))
        c_vtx = np.where(np.isnan(c_vtx), INF, c_vtx)
    h_tay = np.minimum(h_tay, np.where(np.isnan(h_vtx), INF, h_vtx))
    # fallback: interval product
    _, nat_hi = idot(box.mxlo, box.mxhi, box.elo, box.ehi)
    h_nat = up(up(2.0 * nat_hi) + sqnorm_up(box.elo, box.ehi))
    h_nat = np.where(np.isnan(h_nat), INF, h_nat)
    return _HForms(h_tay, h_vtx, h_nat, c_vtx, ghc, hh, neg_h, r_sq, dMm)


def _invariance_bounds(
    fns: TerminalFunctions,
    mat: YBoxData,
    cen: _Centre,
    box: _OverBox,
    c_vtx: FloatArray,
    rest: FloatArray,
    nmax: FloatArray,
    R2: float,
) -> tuple[FloatArray, BoolArray, FloatArray]:
    """``ub_c ≥ max ‖v‖²`` on the items (N,), whether the λ̄_b form was the smallest, and
    ``|[MᵀM]ξ_c|`` (N, n) for the split scores; ``rest ≥ max h``."""
    zc, zr = cen.zc, cen.zr
    r2 = sqnorm_up(-zr, zr)
    c_a = up(up(mat.lam * np.minimum(R2, nmax)) + rest)
    c_b = sqnorm_up(box.vlo, box.vhi)
    Tlo, Thi = down(fns.C[None] - mat.Shi), up(fns.C[None] - mat.Slo)  # MᵀM = C − S
    tclo, tchi = imatvec(Tlo, Thi, zc, zc)
    _, qt_hi = idot(zc, zc, tclo, tchi)
    qbox = up(qt_hi + sum_up(up(2.0 * mag(tclo, tchi) * zr), axis=1) + up(mat.lam * r2))
    c_c = up(qbox + rest)
    ub_c = np.minimum(np.minimum(np.minimum(c_a, c_b), c_c), c_vtx)
    ub_c = np.where(np.isnan(ub_c), INF, ub_c)
    return ub_c, c_a <= np.minimum(c_b, c_c), mag(tclo, tchi)


def _decrease_bounds(
    fns: TerminalFunctions,
    mat: YBoxData,
    cen: _Centre,
    items: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    rest: FloatArray,
    nmin_eff: FloatArray,
    nmax: FloatArray,
    R2: float,
    s: float,
) -> tuple[FloatArray, BoolArray, FloatArray]:
    """``ub_d ≥ max(‖v‖² − ξᵀCξ)`` on the shell part of the items (N,), whether the
    ``μ_b`` form beat the centred one, and ``|[S]ξ_c|`` (N, n) for the split scores."""
    ylo, yhi, zlo, zhi = items
    zc, zr, mu, lam = cen.zc, cen.zr, mat.mu, mat.lam
    r2 = sqnorm_up(-zr, zr)
    lb1 = np.where(mu >= 0, down(mu * nmin_eff), down(mu * np.minimum(R2, nmax)))
    sclo, schi = imatvec(mat.Slo, mat.Shi, zc, zc)
    qs_lo, _ = idot(zc, zc, sclo, schi)
    lb2 = down(qs_lo - sum_up(up(2.0 * mag(sclo, schi) * zr), axis=1) + np.minimum(mu, 0.0) * r2)
    ub_d = up(rest - np.maximum(lb1, lb2))
    # relative (cone) form: ‖v‖² − ξᵀCξ = −ξᵀSξ + h ≤ ‖ξ‖²(−μ_b + √λ̄_b β‖ξ‖ + ¼β²‖ξ‖²),
    # with ‖ê‖ ≤ ½β‖ξ‖² on the cone of the box (:func:`_cone_beta`); the bracket grows with ‖ξ‖
    beta = _cone_beta(fns, ylo, yhi, zlo, zhi, s)
    rn = np.sqrt(np.minimum(R2, nmax))
    with np.errstate(invalid="ignore"):
        br = up(up(np.sqrt(lam) * beta * rn) + up(0.25 * beta * beta * rn * rn) - mu)
        ub_d_cone = np.where(br < 0, up(br * nmin_eff), up(br * np.minimum(R2, nmax)))
    ub_d_cone = np.where(np.isnan(ub_d_cone), INF, ub_d_cone)
    ub_d = np.minimum(ub_d, ub_d_cone)
    ub_d = np.where(np.isnan(ub_d), INF, ub_d)
    return ub_d, lb1 >= lb2, mag(sclo, schi)


def _split_scores(
    mat: YBoxData,
    cen: _Centre,
    hf: _HForms,
    use_a: BoolArray,
    use_mu: BoolArray,
    tm: FloatArray,
    sm: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """What each coordinate adds to the invariance / decrease bound (N, p+n) each; ``1e300``
    where unknown."""
    p = cen.yc.shape[1]
    rad, ghc = cen.rad, hf.ghc
    use_tay = hf.h_tay <= hf.h_nat
    with np.errstate(invalid="ignore"):
        cont = ghc * rad + np.einsum("nab,na,nb->na", hf.hh, rad, rad)
        cont = np.where((hf.h_vtx <= hf.h_tay)[:, None], 0.5 * hf.neg_h * hf.r_sq + ghc * rad, cont)
    spread = hf.h_nat[:, None] * rad / np.maximum(rad.sum(1), 1e-300)[:, None]
    cont = np.where(use_tay[:, None], cont, spread)
    cont_c = cont.copy()
    cont_d = cont.copy()
    # the y-box widens λ̄_b / μ_b: their slack against the centre values, shared between
    # the y-coordinates in proportion to r_k ‖∂M/∂y_k‖
    # (a non-finite ‖∂M/∂y‖ makes the share nan: that box's scores are unknown, 1e300 below)
    with np.errstate(invalid="ignore", over="ignore"):
        share = np.sqrt(np.sum(hf.dMm * hf.dMm, axis=(1, 2))) * cen.yr + 1e-300
        share = share / share.sum(axis=1, keepdims=True)
    cont_c[:, :p] += np.where(use_a, np.maximum(mat.lam - cen.lam_c, 0.0), 0.0)[:, None] * share
    cont_d[:, :p] += np.where(use_mu, np.maximum(cen.mu_c - mat.mu, 0.0), 0.0)[:, None] * share
    cont_c[:, p:] += np.where(use_a, 0.0, 2.0)[:, None] * tm * cen.zr
    cont_d[:, p:] += np.where(use_mu, 0.0, 2.0)[:, None] * sm * cen.zr
    for c_ in (cont_c, cont_d):
        c_[~np.isfinite(c_)] = 1e300
    return cont_c, cont_d


def box_bounds(
    lv: Level,
    ylo: FloatArray,
    yhi: FloatArray,
    zlo: FloatArray,
    zhi: FloatArray,
    vmax: tuple[FloatArray, FloatArray] | None = None,
) -> BoxBounds:
    """Directional bounds on items ``Y_b × Ξ_b``: y-boxes (N, p), ξ-boxes (N, n).

    Parameters
    ----------
    lv : Level
        The level and its ingredients.
    ylo, yhi, zlo, zhi : numpy.ndarray
        The items: y-boxes (N, p) and ξ-boxes (N, n).
    vmax : tuple of numpy.ndarray, optional
        The maxima (N,) over the vertices of each box of c and h (:func:`vertex_values`),
        computed here if not given.

    Returns
    -------
    BoxBounds

    Notes
    -----
    With ``v = M(y)ξ + ê(y, ξ)`` (``V_f(φ) = s²‖v‖²``) and the nonlinear part
    ``h = ‖v‖² − ‖Mξ‖² = 2(Mξ)ᵀê + ‖ê‖²``:

    * ``‖v‖² ≤ min(λ̄_b min(R², max‖ξ‖²) + h̄, Σ mag([v])², q̄_T + h̄, vertex form)``
      with ``q̄_T`` a centred form of ``ξᵀMᵀMξ`` (``MᵀM = C − S``);
    * ``‖v‖² − ξᵀCξ = −ξᵀSξ + h ≤ −max(μ_b ‖ξ‖²_min, q_S) + h̄`` on the shell, or the
      cone form ``‖ξ‖²(−μ_b + √λ̄_b β‖ξ‖ + ¼β²‖ξ‖²)``.

    ``h̄`` is the second-order Taylor form of h at the box centre ``z_c = (y_c, ξ_c)``:
    ``h(z_c) + Σ_α |∂_α h(z_c)| r_α + ½ Σ_αβ |∂²_αβ h| r_α r_β``, with the value and
    gradient ``∂_α h = 2 u_αᵀ ê + 2 vᵀ ∂_α ê`` (``u_α = ∂(Mξ)/∂z_α``) enclosed at the point
    (tight), and ``∂²_αβ h = 2u_αβᵀê + 2u_αᵀ∂_βê + 2u_βᵀ∂_αê + 2∂_αêᵀ∂_βê + 2vᵀ∂²_αβ ê``
    bounded in magnitude over the box, with ``∂²ê`` from
    :func:`_ehat_second_derivatives` and ``ê``, ``∂ê`` over the box from their own
    second / first order expansions; or the vertex form (max at the vertices plus the
    multilinear interpolation error); the interval product ``2[Mξ]·[ê] + ‖[ê]‖²`` is the
    fallback. ``[M], [S], ∂M, ∂²M``, λ̄_b, μ_b come from
    :meth:`TerminalFunctions.matrices`.
    """
    fns, poly, s, kappa2, r0, R2 = lv.fns, lv.poly, lv.s, lv.kappa2, lv.r0, lv.R2
    mat = _box_matrices(fns, ylo, yhi)
    cen = _centre(fns, ylo, yhi, zlo, zhi, s)
    box = _over_box(fns, mat, cen, ylo, yhi, zlo, zhi, s)
    if vmax is None:
        vc_, vh_ = vertex_values(fns, np.hstack([ylo, zlo]), np.hstack([yhi, zhi]), s)
        vmax = (vc_.max(axis=1), vh_.max(axis=1))
    hf = _h_forms(mat, cen, box, zlo, zhi, vmax)
    rest = np.minimum(hf.h_tay, hf.h_nat)
    rest = np.where(np.isnan(rest), INF, rest)
    nmin = sqnorm_dn(zlo, zhi)
    nmax = sqnorm_up(zlo, zhi)
    ub_c, use_a, tm = _invariance_bounds(fns, mat, cen, box, hf.c_vtx, rest, nmax, R2)
    # decrease on the shell r₀ ≤ ‖ξ‖ ≤ 1
    r02 = r0 * r0
    inner = nmax <= r02
    nmin_eff = np.maximum(nmin, r02)
    items = (ylo, yhi, zlo, zhi)
    ub_d, use_mu, sm = _decrease_bounds(fns, mat, cen, items, rest, nmin_eff, nmax, R2, s)
    # refutation at the centres (points of Y_t × unit ball)
    zc = cen.zc
    inside = inside_polytope(cen.yc, poly.A, poly.b) & (np.sum(zc * zc, axis=1) <= 1.0)
    c_lo = sqnorm_dn(box.vclo, box.vchi)
    qc = np.einsum("ni,ij,nj->n", zc, fns.C, zc)
    zz = np.sum(zc * zc, axis=1)
    refute_c = inside & (c_lo > kappa2 * (1.0 + 1e-6))
    refute_d = inside & (zz > 0) & (c_lo - qc > 1e-6 * zz)
    cont_c, cont_d = _split_scores(mat, cen, hf, use_a, use_mu, tm, sm)
    return BoxBounds(ub_c, ub_d, inner, nmin_eff, nmax, refute_c, refute_d, cont_c, cont_d)


def _threaded(run: Callable[[int, int], R], spans: Sequence[tuple[int, int]]) -> list[R]:
    """``[run(a, b) for (a, b) in spans]``, in ``_THREADS`` threads when there is more than
    one span. numpy releases the GIL in its array loops, so on the two-core reference
    machine the halves of a large batch run concurrently (≈ 1.6× faster); the results do
    not depend on the threads (each span is computed on its own)."""
    return LocalExecutor(threads=_THREADS).map(lambda _, ab: run(*ab), None, None, spans)


@dataclass(frozen=True, eq=False)
class _Span:
    """One piece of :func:`parallel_box_bounds` for an executor: the level's scalars and
    polytope (its functions are the executor's object) and a span of the items."""

    poly: Polytope
    s: float
    kappa2: float
    r0: float
    R2: float
    ylo: FloatArray
    yhi: FloatArray
    zlo: FloatArray
    zhi: FloatArray
    vc_max: FloatArray
    vh_max: FloatArray


def _span_bounds(fns: TerminalFunctions, sp: _Span) -> BoxBounds:
    """:func:`box_bounds` of one :class:`_Span` with the functions ``fns``."""
    lv = Level(fns, sp.poly, sp.s, sp.kappa2, sp.r0, sp.R2)
    return box_bounds(lv, sp.ylo, sp.yhi, sp.zlo, sp.zhi, (sp.vc_max, sp.vh_max))


def parallel_box_bounds(
    lv: Level,
    ylo: FloatArray,
    yhi: FloatArray,
    zlo: FloatArray,
    zhi: FloatArray,
    vmax: tuple[FloatArray, FloatArray],
    executor: Executor | None = None,
    recipe: Recipe[TerminalFunctions] | None = None,
) -> BoxBounds:
    """:func:`box_bounds` on chunks of the items (N,), results concatenated in order: in
    threads of this process (from 2048 items on), or, with a remote ``executor``, as
    ``executor.pieces(N)`` tasks whose workers build ``lv.fns`` from ``recipe``. Each item is
    bounded on its own, so the bounds do not depend on the chunks nor where they ran."""
    N = ylo.shape[0]
    if executor is None or not executor.remote:
        if _THREADS <= 1 or N < 2048:
            return box_bounds(lv, ylo, yhi, zlo, zhi, vmax)
        executor, parts = LocalExecutor(_THREADS), _THREADS
    else:
        parts = executor.pieces(N)
    cuts = np.linspace(0, N, parts + 1).astype(int)
    head = (lv.poly, lv.s, lv.kappa2, lv.r0, lv.R2)
    spans = [
        _Span(*head, *(v[a:b] for v in (ylo, yhi, zlo, zhi, vmax[0], vmax[1])))
        for a, b in itertools.pairwise(cuts)
    ]
    res = executor.map(_span_bounds, lv.fns, recipe, spans)
    return BoxBounds(
        *(np.concatenate([getattr(r, f.name) for r in res]) for f in fields(BoxBounds))
    )


def ball_beta(
    fns: TerminalFunctions, ylo: FloatArray, yhi: FloatArray, s: float, r: float
) -> float:
    """``β`` with ``‖ê(y, ξ)‖ ≤ ½ β ‖ξ‖²`` for all y in the boxes and ``‖ξ‖ ≤ r``
    (``δ = sGξ``): as :func:`_cone_beta` over the bounding box of ``‖δ‖_P ≤ rs``."""
    n = fns.n
    wlo, whi, _, _ = fns.xu.enclose(ylo, yhi)
    sig_x, sig_u = support_widths(fns.K, fns.P)
    rad = np.concatenate([up(r * s * sig_x * (1 + 1e-12)), up(r * s * sig_u * (1 + 1e-12))])
    res = fns.hess.evaluate_flat_detailed(down(wlo - rad), up(whi + rad))
    N = ylo.shape[0]
    hlo = np.where(res.domain, -INF, res.lo).reshape(N, n, n, n)
    hhi = np.where(res.domain, INF, res.hi).reshape(N, n, n, n)
    Am = _xi_hessian_mag(fns, hlo, hhi, s)
    if not np.isfinite(Am).all():
        return INF
    return float(_beta(Am).max())
