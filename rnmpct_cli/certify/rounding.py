"""Outward-rounded array operations on interval bounds (numpy arrays of lower / upper
bounds), shared by the interval evaluator and every certificate.

Every result contains the exact real result of the operation on the intervals given: sums
and products are rounded outward (``nextafter``), sums of ``k`` terms are widened by their
worst-case rounding error ``2(k+1)u·Σ|x|`` (``u = 2⁻⁵³``), and NaN bounds (``inf − inf``,
``0·inf``) become infinite. Dense small linear algebra (spectral norm, symmetric
eigenvalues, ``P^{±1/2}``) is backward stable with errors ``≲ p(n)·u·‖A‖``; its results
are widened by ``LINALG_SAFETY·‖A‖_F``, far above these errors, and every certified
inequality keeps a relative slack ``REL_SAFETY``.

Conventions: an interval array is a pair ``(lo, hi)`` of float arrays of one shape; each
function returns arrays of the shape of its (broadcast) operands, reduced along the axis
it names; matrix shapes are given in each docstring.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = [
    "INF",
    "LINALG_SAFETY",
    "REL_SAFETY",
    "UNIT_ROUNDOFF",
    "clean",
    "cmatmul",
    "cmatvec_point",
    "down",
    "idot",
    "imatvec",
    "imatvec_point",
    "imul",
    "isum",
    "lam_min_dn",
    "mag",
    "mid_rad",
    "mig",
    "norm2_up",
    "sqnorm_dn",
    "sqnorm_up",
    "sqrt_factors",
    "sum_up",
    "up",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]

INF = math.inf
UNIT_ROUNDOFF = 2.0**-53
LINALG_SAFETY = 1e-10  # relative widening of LAPACK results (backward error ≪ this)
REL_SAFETY = 1e-9  # relative slack every certified inequality must keep


# 0-d arrays, not scalars: numpy combines an array with a 0-d array of its dtype much faster
# than with a Python or numpy scalar (no value-based promotion)
_MAX_FLOAT = np.array(np.finfo(np.float64).max)
_ZERO = np.array(0.0)
_SIGN_BIT = np.array(-(2**63), dtype=np.int64)
_SIXTY_THREE = np.array(63, dtype=np.int64)
_ONE = np.array(1, dtype=np.int64)
_NINF = np.array(-INF)
_PINF = np.array(INF)
_SMALL = 512  # up to this size np.nextafter itself is faster (the same values)


def up(x: FloatArray) -> FloatArray:
    """The next float above each entry of ``x`` (rounds a correctly rounded result up).

    Bit for bit ``np.nextafter(x, inf)``; beyond ``_SMALL`` entries by integer arithmetic
    on the IEEE 754 bit patterns (several times faster than ``nextafter``):

    * ``y = min(x, MAX) + 0.0`` maps ``+inf`` to the largest float ``MAX`` (whose successor
      is ``+inf = nextafter(inf, inf)``), ``-0`` to ``+0`` (same successor ``2⁻¹⁰⁷⁴``) and
      leaves every other value unchanged; a NaN stays a NaN and comes out quiet.
    * The binary64 patterns of ``+0 ≤ y ≤ MAX``, read as int64 ``i ≥ 0``, increase with
      ``y`` one by one (subnormals included): the successor is ``i + 1``.
    * For ``y < 0`` (``i < 0``: sign bit set, magnitude bits ``i − INT64_MIN ≥ 1``, as
      ``y ≠ −0``) the successor has the magnitude one smaller: ``i − 1``, without
      wrap-around; ``−inf`` gives ``−MAX``.
    * ``(i >> 63) | 1`` is ``+1`` for ``i ≥ 0`` and ``−1`` for ``i < 0``.
    * A quiet NaN has mantissa bit 51 set, so ``±1`` keeps the exponent all ones and the
      mantissa nonzero: NaN in, NaN out.

    Parameters
    ----------
    x : numpy.ndarray or float
        Any float64 values (infinities, signed zeros, subnormals, NaN).

    Returns
    -------
    numpy.ndarray
        Same shape, a new array (a numpy scalar for a scalar ``x``).
    """
    if type(x) is not np.ndarray or x.size <= _SMALL:
        return np.nextafter(x, INF)
    y = np.minimum(x, _MAX_FLOAT)
    np.add(y, _ZERO, out=y)
    return _step_up_bits(y)


def down(x: FloatArray) -> FloatArray:
    """The next float below each entry of ``x`` (rounds a correctly rounded result down).

    Bit for bit ``np.nextafter(x, -inf)``: it is ``−up(−x)`` (negation is exact and
    ``nextafter`` is odd), computed as in :func:`up` with the final negation a flip of the
    sign bit.

    Parameters
    ----------
    x : numpy.ndarray or float
        Any float64 values.

    Returns
    -------
    numpy.ndarray
        Same shape, a new array (a numpy scalar for a scalar ``x``).
    """
    if type(x) is not np.ndarray or x.size <= _SMALL:
        return np.nextafter(x, -INF)
    y = np.negative(x)
    np.minimum(y, _MAX_FLOAT, out=y)
    np.add(y, _ZERO, out=y)
    i = y.view(np.int64)
    s = np.right_shift(i, _SIXTY_THREE)
    np.bitwise_or(s, _ONE, out=s)
    np.add(i, s, out=i)
    np.bitwise_xor(i, _SIGN_BIT, out=i)
    return y


def _step_up_bits(y: FloatArray) -> FloatArray:
    """``nextafter(y, inf)`` in place for a float64 array ``y`` (more than ``_SMALL``
    entries) without ``+inf`` and ``−0`` (see :func:`up`); returns ``y``."""
    i = y.view(np.int64)
    s = np.right_shift(i, _SIXTY_THREE)
    np.bitwise_or(s, _ONE, out=s)
    np.add(i, s, out=i)
    return y


def clean(lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """NaN bounds (inf − inf, 0·inf) become infinite: always sound."""
    return np.where(np.isnan(lo), _NINF, lo), np.where(np.isnan(hi), _PINF, hi)


def mag(lo: FloatArray, hi: FloatArray) -> FloatArray:
    """``max |x|`` over ``[lo, hi]``."""
    return np.maximum(-lo, hi)


def mig(lo: FloatArray, hi: FloatArray) -> FloatArray:
    """``min |x|`` over ``[lo, hi]``."""
    return np.where(lo > _ZERO, lo, np.where(hi < _ZERO, -hi, _ZERO))


def sum_up(x: FloatArray, axis: int) -> FloatArray:
    """Upper bound of the exact sum of nonnegative terms along ``axis``.

    Floating-point summation of ``k`` terms errs by at most ``(k−1)·u·Σ|x|``."""
    k = x.shape[axis]
    with np.errstate(invalid="ignore"):
        s = np.sum(x, axis=axis)
        return up(up(s * (1.0 + 2.0 * (k + 1) * UNIT_ROUNDOFF)))


def isum(lo: FloatArray, hi: FloatArray, axis: int) -> tuple[FloatArray, FloatArray]:
    """Enclosure of the sum of intervals along ``axis`` (rounding error included)."""
    k = lo.shape[axis]
    g = 2.0 * (k + 1) * UNIT_ROUNDOFF
    with np.errstate(invalid="ignore"):
        slo = np.sum(lo, axis=axis) - g * np.sum(np.abs(lo), axis=axis)
        shi = np.sum(hi, axis=axis) + g * np.sum(np.abs(hi), axis=axis)
    return clean(down(slo), up(shi))


def imul(
    al: FloatArray, ah: FloatArray, bl: FloatArray, bh: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Enclosure of ``[al, ah] · [bl, bh]`` (broadcasting).

    The four products are combined by ``numpy.minimum`` / ``numpy.maximum`` (NaN
    propagates, as a reduction over the stacked products would; the two differ at most in
    the sign of a zero, which the outward rounding erases: ``nextafter(±0, ·)`` agree)."""
    with np.errstate(invalid="ignore"):
        p1, p2, p3, p4 = al * bl, al * bh, ah * bl, ah * bh
        lo = np.minimum(np.minimum(p1, p2), np.minimum(p3, p4))
        hi = np.maximum(np.maximum(p1, p2), np.maximum(p3, p4))
    return clean(down(lo), up(hi))


def imatvec(
    Alo: FloatArray, Ahi: FloatArray, xlo: FloatArray, xhi: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``[A] [x]`` for ``A`` (N, a, b) and ``x`` (N, b) (or broadcastable); returns (N, a)."""
    plo, phi = imul(Alo, Ahi, xlo[..., None, :], xhi[..., None, :])
    return isum(plo, phi, axis=-1)


def cmatvec_point(C: FloatArray, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Enclosure of ``C x`` for a constant matrix C (a, b) and points x (N, b)."""
    y = x @ C.T
    err = (np.abs(x) @ np.abs(C).T) * (2.0 * (C.shape[1] + 2) * UNIT_ROUNDOFF) + 1e-300
    return down(y - err), up(y + err)


def imatvec_point(Alo: FloatArray, Ahi: FloatArray, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Enclosure of ``[A] x`` for interval matrices (N, a, b) and points x (N, b)."""
    pos = (x >= 0.0)[:, None, :]
    lo = np.einsum("nab,nb->na", np.where(pos, Alo, Ahi), x)
    hi = np.einsum("nab,nb->na", np.where(pos, Ahi, Alo), x)
    with np.errstate(invalid="ignore"):
        mag = np.einsum("nab,nb->na", np.maximum(np.abs(Alo), np.abs(Ahi)), np.abs(x))
    err = mag * (2.0 * (x.shape[1] + 2) * UNIT_ROUNDOFF) + 1e-300
    return clean(down(lo - err), up(hi + err))


def idot(
    alo: FloatArray, ahi: FloatArray, blo: FloatArray, bhi: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``Σ_i [a_i][b_i]`` along the last axis."""
    plo, phi = imul(alo, ahi, blo, bhi)
    return isum(plo, phi, axis=-1)


def sqnorm_up(lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Upper bound of ``max ‖v‖²`` over the box ``[lo, hi]`` (last axis)."""
    m = mag(lo, hi)
    return sum_up(up(m * m), axis=-1)


def sqnorm_dn(lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Lower bound of ``min ‖v‖²`` over the box ``[lo, hi]`` (last axis)."""
    m = mig(lo, hi)
    return np.maximum(
        down(np.sum(down(m * m), axis=-1) * (1.0 - 2.0 * (lo.shape[-1] + 1) * UNIT_ROUNDOFF)), 0
    )


def norm2_up(A: FloatArray) -> FloatArray:
    """Upper bounds of the spectral norms of ``A`` (N, a, b)."""
    if A.shape[0] == 0:
        return np.zeros(0)
    finite = np.isfinite(A).all(axis=(1, 2))
    A0 = np.where(finite[:, None, None], A, 0.0)
    sig = np.linalg.norm(A0, 2, axis=(1, 2))
    fro = np.sqrt(np.sum(A0 * A0, axis=(1, 2)))
    out = up(sig + LINALG_SAFETY * fro + 1e-300)
    return np.where(finite, out, INF)


def lam_min_dn(S: FloatArray) -> FloatArray:
    """Lower bounds of ``λ_min`` of the symmetric matrices ``S`` (N, a, a)."""
    if S.shape[0] == 0:
        return np.zeros(0)
    finite = np.isfinite(S).all(axis=(1, 2))
    S0 = np.where(finite[:, None, None], S, 0.0)
    lam = np.linalg.eigvalsh(0.5 * (S0 + np.transpose(S0, (0, 2, 1))))[:, 0]
    asym = np.abs(S0 - np.transpose(S0, (0, 2, 1))).max(axis=(1, 2))
    fro = np.sqrt(np.sum(S0 * S0, axis=(1, 2)))
    out = down(lam - LINALG_SAFETY * fro - asym - 1e-300)
    return np.where(finite, out, -INF)


def mid_rad(lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Midpoint ``c`` and a radius ``r`` with ``[lo, hi] ⊆ [c − r, c + r]``."""
    with np.errstate(invalid="ignore"):
        c = np.clip(0.5 * lo + 0.5 * hi, lo, hi)
        r = up(np.maximum(c - lo, hi - c))
    c = np.where(np.isfinite(c), c, 0.0)
    return c, np.where(np.isnan(r), INF, r)


def cmatmul(C: FloatArray, lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``C [X]`` for point matrices ``C`` (..., a, c) and intervals ``[X]`` (..., c, b)
    (leading axes broadcast: one constant ``C`` (a, c) or one per box (N, a, c))."""
    Cp, Cn = np.maximum(C, 0.0), np.minimum(C, 0.0)
    sub = "ac,...cb->...ab" if C.ndim == 2 else "...ac,...cb->...ab"
    with np.errstate(invalid="ignore"):
        rlo = np.einsum(sub, Cp, lo) + np.einsum(sub, Cn, hi)
        rhi = np.einsum(sub, Cp, hi) + np.einsum(sub, Cn, lo)
        err = np.einsum(sub, np.abs(C), np.maximum(np.abs(lo), np.abs(hi)))
    g = 2.0 * (C.shape[-1] + 2) * UNIT_ROUNDOFF
    return clean(down(rlo - g * err), up(rhi + g * err))


def sqrt_factors(P: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``P^{1/2}`` and ``P^{-1/2}`` (symmetric), from the eigendecomposition."""
    e, V = np.linalg.eigh(0.5 * (P + P.T))
    if e.min() <= 0:
        raise ValueError("P must be positive definite")
    return (V * np.sqrt(e)) @ V.T, (V / np.sqrt(e)) @ V.T
