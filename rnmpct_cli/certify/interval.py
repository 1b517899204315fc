"""Sound, vectorised interval arithmetic over CasADi SX expression graphs.

An :class:`IntervalEvaluator` is built once from a :class:`casadi.Function`. Its
algorithm (the "tape" of elementary SX instructions) is read with
``n_instructions``/``instruction_id``/``instruction_input``/``instruction_output``/
``instruction_constant`` and stored as plain Python lists.  :meth:`IntervalEvaluator.evaluate`
then propagates ``N`` boxes at once through the tape with numpy, producing for every
output nonzero a lower and an upper bound that encloses the function value for every
point of the box.

Soundness in floating point
---------------------------
Every operation is rounded outward:

* ``+ - * /`` and ``sqrt`` are correctly rounded in IEEE 754, so one ``nextafter`` step
  on each side is enough.
* libm/SIMD transcendental functions (``exp``, ``log``, ``sin``, ...) are not correctly
  rounded.  Their results are widened by a relative ``2**-49`` (at least 8 ulps) plus an
  absolute ``2**-1021`` (covers flush-to-zero of subnormal results), then by one more ulp.
* Constants and inputs are used exactly.

Because rounding is monotone, the enclosures contain both the exact real value of the
expression and (up to the libm accuracy assumed above) the value CasADi computes in
floating point at any point of the box.

Domain violations
-----------------
If an interval reaches an operation partly outside its real domain (``sqrt`` or ``log``
of a possibly negative number, ``asin`` of something that may exceed 1, ...) the
enclosure is computed on the part of the interval inside the domain and the box is
flagged.  Flags propagate through the tape (an ``if_else`` whose condition is certainly
false clears the flag of the discarded branch).  By default :meth:`IntervalEvaluator.evaluate`
raises :class:`IntervalDomainError` if any box is flagged; ``return_domain=True`` returns
the flags instead.
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, overload

import casadi as ca
import numpy as np
import numpy.typing as npt

from .native import NativeTape, native_library
from .rounding import BoolArray, FloatArray
from .rounding import clean as _clean
from .rounding import down as _dn
from .rounding import mag as _mag
from .rounding import mig as _mig
from .rounding import up as _up

__all__ = [
    "DISCONTINUOUS_OPERATIONS",
    "OP_NAMES",
    "SUPPORTED_OPERATIONS",
    "Interval",
    "IntervalDomainError",
    "IntervalEvaluator",
    "IntervalResult",
    "UnsupportedOperationError",
]

# Values held in a work slot: (N,) arrays, or numpy scalars for constants (broadcast).
_Val = FloatArray | np.float64
_Flag = BoolArray | None

#: Map CasADi operation id -> ``"OP_..."`` name.
OP_NAMES: dict[int, str] = {
    int(getattr(ca, _n)): _n for _n in dir(ca) if _n.startswith("OP_") and _n[3:].isupper()
}

_INF = math.inf
_REL = 2.0**-49  # relative widening for non correctly rounded library functions
_TINY = 2.0**-1021  # absolute widening (subnormal results / flush to zero)
_PI_UP = float(np.nextafter(math.pi, _INF))  # > true pi
_HALF_PI_UP = float(np.nextafter(math.pi / 2.0, _INF))  # > true pi/2
_HALF_PI = math.pi / 2.0
_TWO_PI_DN = float(np.nextafter(2.0 * math.pi, -_INF))
_TRIG_MAX_ARG = 2.0**20  # beyond this |x| sin/cos/tan use the trivial enclosure
_MAX_FLOAT = float(np.finfo(np.float64).max)
# 0-d arrays for the constants of the hot rules: numpy combines an array with a 0-d array
# faster than with a Python float (the values are the same)
_Z = np.array(0.0)
_ONE = np.array(1.0)
_TWO = np.array(2.0)
_NINF = np.array(-_INF)
_PINF = np.array(_INF)
_any = np.logical_or.reduce


class UnsupportedOperationError(NotImplementedError):
    """The CasADi function contains an operation without an interval rule.

    Parameters
    ----------
    op_name : str
        Name of the CasADi operation (``"OP_FLOOR"``, ``"OP_CALL"``, ...) or a reason.
    """

    def __init__(self, op_name: str) -> None:
        super().__init__(f"no interval enclosure for CasADi operation {op_name}")
        self.op_name = op_name


class IntervalDomainError(ArithmeticError):
    """Some box reached an operation outside its domain (e.g. ``sqrt`` of a negative).

    Attributes
    ----------
    mask : numpy.ndarray
        Shape (N,), bool: which boxes were flagged.
    """

    def __init__(self, mask: BoolArray) -> None:
        idx = np.flatnonzero(mask)
        super().__init__(
            f"{idx.size} of {mask.size} boxes leave the domain of an operation "
            f"(first: {idx[:5].tolist()}); use return_domain=True to get the flags"
        )
        self.mask = mask


@dataclass(frozen=True)
class Interval:
    """A closed scalar interval ``[lo, hi]`` (convenience type for single boxes/tests).

    Attributes
    ----------
    lo, hi : float
        The bounds, ``lo ≤ hi``.
    """

    lo: float
    hi: float

    def __post_init__(self) -> None:
        if not (self.lo <= self.hi):
            raise ValueError(f"invalid interval [{self.lo}, {self.hi}]")

    def __contains__(self, x: float) -> bool:
        return bool(self.lo <= x <= self.hi)

    def contains(self, other: Interval) -> bool:
        """Whether ``other`` is a subset of this interval.

        Parameters
        ----------
        other : Interval
            The interval to test.
        """
        return self.lo <= other.lo and other.hi <= self.hi

    @property
    def width(self) -> float:
        """``hi - lo``."""
        return self.hi - self.lo

    @property
    def mid(self) -> float:
        """Midpoint (finite intervals)."""
        return 0.5 * (self.lo + self.hi)

    @property
    def mag(self) -> float:
        """``max |x|`` over the interval."""
        return max(-self.lo, self.hi)


# --------------------------------------------------------------------------------------
# Rounding helpers
# --------------------------------------------------------------------------------------


def _dn_lib(x: _Val) -> _Val:
    """Round down a result of a not correctly rounded library function."""
    return _dn(x * (1.0 - _REL * np.sign(x)) - _TINY)


def _up_lib(x: _Val) -> _Val:
    return _up(x * (1.0 + _REL * np.sign(x)) + _TINY)


def _dn_rel(x: _Val, rel: float) -> _Val:
    return _dn(x * (1.0 - rel * np.sign(x)) - _TINY)


def _up_rel(x: _Val, rel: float) -> _Val:
    return _up(x * (1.0 + rel * np.sign(x)) + _TINY)


def _or(a: _Flag, b: _Flag) -> _Flag:
    if a is None:
        return b
    if b is None:
        return a
    return a | b


def _flag(mask: BoolArray | np.bool_) -> _Flag:
    """Normalise a violation mask: ``None`` if nothing is violated."""
    m = np.asarray(mask)
    if not _any(m, axis=None):
        return None
    return m


# --------------------------------------------------------------------------------------
# Interval rules. Each returns (lo, hi, violation flag or None).
# --------------------------------------------------------------------------------------

_R = tuple[_Val, _Val, _Flag]


def _add(al: _Val, ah: _Val, bl: _Val, bh: _Val) -> _R:
    return _dn(al + bl), _up(ah + bh), None


def _sub(al: _Val, ah: _Val, bl: _Val, bh: _Val) -> _R:
    return _dn(al - bh), _up(ah - bl), None


def _mul(al: _Val, ah: _Val, bl: _Val, bh: _Val) -> _R:
    p1 = al * bl
    p2 = al * bh
    p3 = ah * bl
    p4 = ah * bh
    # fmin/fmax ignore NaN, which only arises as 0*inf; 0 is then in the true range.
    lo = np.fmin(np.fmin(p1, p2), np.fmin(p3, p4))
    hi = np.fmax(np.fmax(p1, p2), np.fmax(p3, p4))
    bad = np.isnan(lo)
    if _any(bad, axis=None):  # every product was 0*inf: the operand that is [0, 0] wins
        lo = np.where(bad, _Z, lo)
        hi = np.where(bad, _Z, hi)
    return _dn(lo), _up(hi), None


def _mulc(al: _Val, ah: _Val, c: float) -> _R:
    if c == 0.0:
        z = np.zeros_like(al)
        return z, z.copy(), None  # 0 * finite x; inputs never contain inf values
    if c > 0.0:
        return _dn(al * c), _up(ah * c), None
    return _dn(ah * c), _up(al * c), None


def _div(al: _Val, ah: _Val, bl: _Val, bh: _Val) -> _R:
    return _div_zero(al, ah, bl, bh, (bl <= _Z) & (bh >= _Z))


def _div_zero(al: _Val, ah: _Val, bl: _Val, bh: _Val, zero: _Val) -> _R:
    """:func:`_div` given ``zero``, the mask of denominators containing 0."""
    q1 = al / bl
    q2 = al / bh
    q3 = ah / bl
    q4 = ah / bh
    lo = np.minimum(np.minimum(q1, q2), np.minimum(q3, q4))
    hi = np.maximum(np.maximum(q1, q2), np.maximum(q3, q4))
    lo, hi = _clean(lo, hi)
    lo = np.where(zero, _NINF, _dn(lo))
    hi = np.where(zero, _PINF, _up(hi))
    return lo, hi, None


def _divc(al: _Val, ah: _Val, c: float) -> _R:
    """x / c for a nonzero constant c."""
    if c > 0.0:
        return _dn(al / c), _up(ah / c), None
    return _dn(ah / c), _up(al / c), None


def _inv(al: _Val, ah: _Val) -> _R:
    zero = (al <= _Z) & (ah >= _Z)
    lo = np.where(zero, _NINF, _dn(_ONE / ah))
    hi = np.where(zero, _PINF, _up(_ONE / al))
    return lo, hi, None


def _rdivc(c: float, bl: _Val, bh: _Val) -> _R:
    """c / x for a constant c."""
    zero = (bl <= 0.0) & (bh >= 0.0)
    if c >= 0.0:
        lo, hi = c / bh, c / bl
    else:
        lo, hi = c / bl, c / bh
    lo = np.where(zero, -_INF, _dn(lo))
    hi = np.where(zero, _INF, _up(hi))
    if c == 0.0:  # 0/x is 0 unless x == 0 (NaN, not enclosable anyway)
        lo = np.where(zero, -_INF, 0.0)
        hi = np.where(zero, _INF, 0.0)
    return lo, hi, None


def _sq(al: _Val, ah: _Val) -> _R:
    mi = _mig(al, ah)
    ma = _mag(al, ah)
    return np.maximum(_dn(mi * mi), _Z), _up(ma * ma), None


def _sqrt(al: _Val, ah: _Val) -> _R:
    viol = _flag(al < _Z)
    lo = np.maximum(_dn(np.sqrt(np.maximum(al, _Z))), _Z)
    hi = _up(np.sqrt(np.maximum(ah, _Z)))
    return lo, hi, viol


def _mono_lib(f: Callable[[_Val], _Val]) -> Callable[[_Val, _Val], _R]:
    def rule(al: _Val, ah: _Val) -> _R:
        return _dn_lib(f(al)), _up_lib(f(ah)), None

    return rule


def _exp(al: _Val, ah: _Val) -> _R:
    return np.maximum(_dn_lib(np.exp(al)), 0.0), _up_lib(np.exp(ah)), None


def _expm1(al: _Val, ah: _Val) -> _R:
    return np.maximum(_dn_lib(np.expm1(al)), -1.0), _up_lib(np.expm1(ah)), None


def _log(al: _Val, ah: _Val) -> _R:
    viol = _flag(al <= 0.0)
    lo = _dn_lib(np.log(np.maximum(al, 0.0)))
    hi = _up_lib(np.log(np.maximum(ah, 0.0)))
    return lo, np.maximum(hi, lo), viol


def _log1p(al: _Val, ah: _Val) -> _R:
    viol = _flag(al <= -1.0)
    lo = _dn_lib(np.log1p(np.maximum(al, -1.0)))
    hi = _up_lib(np.log1p(np.maximum(ah, -1.0)))
    return lo, np.maximum(hi, lo), viol


def _clip_unit(lo: _Val, hi: _Val) -> tuple[_Val, _Val]:
    return np.maximum(lo, -1.0), np.minimum(hi, 1.0)


def _tanh(al: _Val, ah: _Val) -> _R:
    lo, hi = _clip_unit(_dn_lib(np.tanh(al)), _up_lib(np.tanh(ah)))
    return lo, hi, None


def _erf(al: _Val, ah: _Val) -> _R:
    from scipy import special as _special

    lo, hi = _clip_unit(_dn_lib(_special.erf(al)), _up_lib(_special.erf(ah)))
    return lo, hi, None


def _atan(al: _Val, ah: _Val) -> _R:
    lo = np.maximum(_dn_lib(np.arctan(al)), -_HALF_PI_UP)
    hi = np.minimum(_up_lib(np.arctan(ah)), _HALF_PI_UP)
    return lo, hi, None


def _asin(al: _Val, ah: _Val) -> _R:
    viol = _flag((al < -1.0) | (ah > 1.0))
    cl = np.clip(al, -1.0, 1.0)
    ch = np.clip(ah, -1.0, 1.0)
    lo = np.maximum(_dn_lib(np.arcsin(cl)), -_HALF_PI_UP)
    hi = np.minimum(_up_lib(np.arcsin(ch)), _HALF_PI_UP)
    return lo, np.maximum(hi, lo), viol


def _acos(al: _Val, ah: _Val) -> _R:
    viol = _flag((al < -1.0) | (ah > 1.0))
    cl = np.clip(al, -1.0, 1.0)
    ch = np.clip(ah, -1.0, 1.0)
    lo = np.maximum(_dn_lib(np.arccos(ch)), 0.0)
    hi = np.minimum(_up_lib(np.arccos(cl)), _PI_UP)
    return lo, np.maximum(hi, lo), viol


def _acosh(al: _Val, ah: _Val) -> _R:
    viol = _flag(al < 1.0)
    lo = np.maximum(_dn_lib(np.arccosh(np.maximum(al, 1.0))), 0.0)
    hi = _up_lib(np.arccosh(np.maximum(ah, 1.0)))
    return lo, np.maximum(hi, lo), viol


def _atanh(al: _Val, ah: _Val) -> _R:
    viol = _flag((al < -1.0) | (ah > 1.0))
    lo = _dn_lib(np.arctanh(np.clip(al, -1.0, 1.0)))
    hi = _up_lib(np.arctanh(np.clip(ah, -1.0, 1.0)))
    return lo, np.maximum(hi, lo), viol


def _cosh(al: _Val, ah: _Val) -> _R:
    lo = np.maximum(_dn_lib(np.cosh(_mig(al, ah))), 1.0)
    hi = _up_lib(np.cosh(_mag(al, ah)))
    return lo, hi, None


def _fabs(al: _Val, ah: _Val) -> _R:
    return _mig(al, ah), _mag(al, ah), None


def _neg(al: _Val, ah: _Val) -> _R:
    return -ah, -al, None


def _twice(al: _Val, ah: _Val) -> _R:
    # exact except for overflow; one ulp keeps lo < inf and hi > -inf
    return _dn(_TWO * al), _up(_TWO * ah), None


def _sign(al: _Val, ah: _Val) -> _R:
    return np.sign(al), np.sign(ah), None


def _floor(al: _Val, ah: _Val) -> _R:
    return np.floor(al), np.floor(ah), None


def _ceil(al: _Val, ah: _Val) -> _R:
    return np.ceil(al), np.ceil(ah), None


def _fmin(al: _Val, ah: _Val, bl: _Val, bh: _Val) -> _R:
    return np.minimum(al, bl), np.minimum(ah, bh), None


def _fmax(al: _Val, ah: _Val, bl: _Val, bh: _Val) -> _R:
    return np.maximum(al, bl), np.maximum(ah, bh), None


def _trig_setup(al: _Val, ah: _Val) -> tuple[_Val, _Val, _Val]:
    """Integer range [a, b] of multiples of pi/2 (conservatively enlarged) and a
    mask of boxes for which only the trivial enclosure is used."""
    tl = al / _HALF_PI
    th = ah / _HALF_PI
    eps = 1e-12 * (1.0 + np.maximum(np.abs(tl), np.abs(th)))
    a = np.ceil(tl - eps)
    b = np.floor(th + eps)
    trivial = (
        ~np.isfinite(al)
        | ~np.isfinite(ah)
        | (np.maximum(np.abs(al), np.abs(ah)) > _TRIG_MAX_ARG)
        | ((ah - al) >= _TWO_PI_DN)
    )
    return a, b, trivial


def _has_residue(a: _Val, b: _Val, r: float, m: float) -> _Val:
    """Whether an integer congruent to r modulo m lies in [a, b]."""
    return (b - np.mod(b - r, m)) >= a


def _sincos(f: Callable[[_Val], _Val], r_max: float, r_min: float) -> Callable[..., _R]:
    def rule(al: _Val, ah: _Val) -> _R:
        fl = f(al)
        fh = f(ah)
        lo = _dn_lib(np.minimum(fl, fh))
        hi = _up_lib(np.maximum(fl, fh))
        a, b, trivial = _trig_setup(al, ah)
        has_max = _has_residue(a, b, r_max, 4.0) | trivial
        has_min = _has_residue(a, b, r_min, 4.0) | trivial
        hi = np.where(has_max, 1.0, np.minimum(hi, 1.0))
        lo = np.where(has_min, -1.0, np.maximum(lo, -1.0))
        lo, hi = _clean(lo, hi)
        return lo, hi, None

    return rule


_sin = _sincos(np.sin, 1.0, 3.0)
_cos = _sincos(np.cos, 0.0, 2.0)


def _tan(al: _Val, ah: _Val) -> _R:
    a, b, trivial = _trig_setup(al, ah)
    pole = _has_residue(a, b, 1.0, 2.0) | trivial | ((ah - al) >= math.pi)
    lo = np.where(pole, -_INF, _dn_lib(np.tan(al)))
    hi = np.where(pole, _INF, _up_lib(np.tan(ah)))
    lo, hi = _clean(lo, hi)
    return lo, hi, None


def _atan2(yl: _Val, yh: _Val, xl: _Val, xh: _Val) -> _R:
    # Inside an open half plane avoiding the branch cut (negative x axis) atan2 is
    # continuous without critical points, so extremes are at the corners.
    half = (xl > 0.0) | (yl > 0.0) | (yh < 0.0)
    c1 = np.arctan2(yl, xl)
    c2 = np.arctan2(yl, xh)
    c3 = np.arctan2(yh, xl)
    c4 = np.arctan2(yh, xh)
    lo = np.minimum(np.minimum(c1, c2), np.minimum(c3, c4))
    hi = np.maximum(np.maximum(c1, c2), np.maximum(c3, c4))
    lo, hi = _clean(lo, hi)
    lo = np.where(half, np.maximum(_dn_lib(lo), -_PI_UP), -_PI_UP)
    hi = np.where(half, np.minimum(_up_lib(hi), _PI_UP), _PI_UP)
    return lo, hi, None


def _hypot(al: _Val, ah: _Val, bl: _Val, bh: _Val) -> _R:
    lo = np.maximum(_dn_lib(np.hypot(_mig(al, ah), _mig(bl, bh))), 0.0)
    hi = _up_lib(np.hypot(_mag(al, ah), _mag(bl, bh)))
    return lo, hi, None


def _copysign(al: _Val, ah: _Val, bl: _Val, bh: _Val) -> _R:
    mi = _mig(al, ah)
    ma = _mag(al, ah)
    pos = bl > 0.0
    neg = bh < 0.0  # a zero of either sign in [bl, bh] makes the sign undecided
    lo = np.where(pos, mi, -ma)
    hi = np.where(neg, -mi, ma)
    return lo, hi, None


def _powi(al: _Val, ah: _Val, n: int) -> _R:
    """x**n for an integer n >= 1 (exact range; widened for the error of CasADi's
    repeated-squaring evaluation and of ``pow``)."""
    rel = (n + 8) * 2.0**-52
    if n % 2 == 0:
        lo = np.maximum(_dn_rel(np.power(_mig(al, ah), n), rel), 0.0)
        hi = _up_rel(np.power(_mag(al, ah), n), rel)
    else:
        lo = _dn_rel(np.power(al, n), rel)
        hi = _up_rel(np.power(ah, n), rel)
    return lo, hi, None


def _powc(al: _Val, ah: _Val, c: float) -> _R:
    """x**c for a constant real exponent c."""
    if c == 0.0:
        one = np.ones_like(al)
        return one, one.copy(), None
    if c == 1.0:
        return al, ah, None
    if c == 2.0:
        return _sq(al, ah)
    if float(c).is_integer() and abs(c) < 2.0**53:
        n = int(c)
        if n > 0:
            return _powi(al, ah, n)
        lo, hi, _ = _powi(al, ah, -n)
        return _inv(lo, hi)
    # non-integer exponent: real only for x >= 0
    if c > 0.0:
        viol = _flag(al < 0.0)
        bl = np.maximum(al, 0.0)
        bh = np.maximum(ah, 0.0)
        lo = np.maximum(_dn_lib(np.power(bl, c)), 0.0)
        hi = _up_lib(np.power(bh, c))
    else:
        viol = _flag(al <= 0.0)
        bl = np.maximum(al, 0.0)
        bh = np.maximum(ah, 0.0)
        lo = np.maximum(_dn_lib(np.power(bh, c)), 0.0)
        hi = _up_lib(np.power(bl, c))
    return lo, np.maximum(hi, lo), viol


def _pow(al: _Val, ah: _Val, bl: _Val, bh: _Val) -> _R:
    """x**y with an interval exponent, via exp(y*log(x)); requires x >= 0."""
    viol = _flag(al < 0.0)
    ll, lh, _ = _log(np.maximum(al, 0.0), np.maximum(ah, 0.0))
    # log(0) = -inf is fine here: 0**y is 0, 1 or inf, all covered by exp(y*log x)
    ml, mh, _ = _mul(bl, bh, ll, lh)
    lo, hi, _ = _exp(ml, mh)
    lo, hi = _clean(lo, hi)
    return lo, hi, viol


# ---- logic -----------------------------------------------------------------------


def _tf(true: _Val, false: _Val) -> tuple[_Val, _Val]:
    """Boolean interval from 'certainly true' and 'certainly false' masks."""
    return np.where(true, 1.0, 0.0), np.where(false, 0.0, 1.0)


def _truth(lo: _Val, hi: _Val) -> tuple[_Val, _Val]:
    nonzero = (lo > 0.0) | (hi < 0.0)
    zero = (lo == 0.0) & (hi == 0.0)
    return nonzero, zero


def _lt(al: _Val, ah: _Val, bl: _Val, bh: _Val) -> _R:
    lo, hi = _tf(ah < bl, al >= bh)
    return lo, hi, None


def _le(al: _Val, ah: _Val, bl: _Val, bh: _Val) -> _R:
    lo, hi = _tf(ah <= bl, al > bh)
    return lo, hi, None


def _eq(al: _Val, ah: _Val, bl: _Val, bh: _Val) -> _R:
    lo, hi = _tf((al == ah) & (bl == bh) & (al == bl), (ah < bl) | (bh < al))
    return lo, hi, None


def _ne(al: _Val, ah: _Val, bl: _Val, bh: _Val) -> _R:
    lo, hi = _tf((ah < bl) | (bh < al), (al == ah) & (bl == bh) & (al == bl))
    return lo, hi, None


def _not(al: _Val, ah: _Val) -> _R:
    nz, z = _truth(al, ah)
    lo, hi = _tf(z, nz)
    return lo, hi, None


def _and(al: _Val, ah: _Val, bl: _Val, bh: _Val) -> _R:
    anz, az = _truth(al, ah)
    bnz, bz = _truth(bl, bh)
    lo, hi = _tf(anz & bnz, az | bz)
    return lo, hi, None


def _or_op(al: _Val, ah: _Val, bl: _Val, bh: _Val) -> _R:
    anz, az = _truth(al, ah)
    bnz, bz = _truth(bl, bh)
    lo, hi = _tf(anz | bnz, az & bz)
    return lo, hi, None


# ---- singularities (poles / branch cuts): value may jump or be unbounded ------------


def _contains_zero(al: _Val, ah: _Val) -> _Val:
    return (al <= _Z) & (ah >= _Z)


def _sing_tan(al: _Val, ah: _Val) -> _Val:
    a, b, trivial = _trig_setup(al, ah)
    return _has_residue(a, b, 1.0, 2.0) | trivial | ((ah - al) >= math.pi)


def _sing_atan2(yl: _Val, yh: _Val, xl: _Val, xh: _Val) -> _Val:
    return ~((xl > 0.0) | (yl > 0.0) | (yh < 0.0))


# --------------------------------------------------------------------------------------
# Tape
# --------------------------------------------------------------------------------------

# internal opcodes for specialised instructions (beyond the CasADi op ids)
_K_ADDC = 1001  # x + c
_K_SUBC = 1002  # x - c
_K_RSUBC = 1003  # c - x
_K_MULC = 1004  # x * c
_K_DIVC = 1005  # x / c
_K_RDIVC = 1006  # c / x
_K_POWC = 1007  # x ** c
_K_POWI = 1008  # base ** n (integer monomial recognised from x*sq(x) chains)

# step kinds of the decoded tape (:meth:`IntervalEvaluator._steps`): one-operand kinds first,
# then two-operand kinds, then the rest
(
    _S_ADDC,
    _S_MULC,
    _S_TWICE,
    _S_SUBC,
    _S_RSUBC,
    _S_DIVC,
    _S_RDIVC,
    _S_POWI,
    _S_POWC,
    _S_ASSIGN,
    _S_UNARY,
    _S_ADD,
    _S_SUB,
    _S_DIV,
    _S_BINARY,
    _S_INPUT,
    _S_CONST,
    _S_OUTPUT,
    _S_IFZ,
) = range(19)
_S_LAST_ONE_OPERAND = _S_UNARY
_S_LAST_TWO_OPERANDS = _S_BINARY

_UNARY: dict[int, Callable[[_Val, _Val], _R]] = {
    ca.OP_NEG: _neg,
    ca.OP_SQ: _sq,
    ca.OP_SQRT: _sqrt,
    ca.OP_EXP: _exp,
    ca.OP_LOG: _log,
    ca.OP_INV: _inv,
    ca.OP_SIN: _sin,
    ca.OP_COS: _cos,
    ca.OP_TAN: _tan,
    ca.OP_TANH: _tanh,
    ca.OP_ATAN: _atan,
    ca.OP_ASIN: _asin,
    ca.OP_ACOS: _acos,
    ca.OP_SINH: _mono_lib(np.sinh),
    ca.OP_COSH: _cosh,
    ca.OP_ASINH: _mono_lib(np.arcsinh),
    ca.OP_ACOSH: _acosh,
    ca.OP_ATANH: _atanh,
    ca.OP_FABS: _fabs,
    ca.OP_SIGN: _sign,
    ca.OP_TWICE: _twice,
    ca.OP_LOG1P: _log1p,
    ca.OP_EXPM1: _expm1,
    ca.OP_ERF: _erf,
    ca.OP_FLOOR: _floor,
    ca.OP_CEIL: _ceil,
    ca.OP_NOT: _not,
}

_BINARY: dict[int, Callable[[_Val, _Val, _Val, _Val], _R]] = {
    ca.OP_ADD: _add,
    ca.OP_SUB: _sub,
    ca.OP_MUL: _mul,
    ca.OP_DIV: _div,
    ca.OP_POW: _pow,
    ca.OP_CONSTPOW: _pow,  # exponent not a literal constant: general rule
    ca.OP_FMIN: _fmin,
    ca.OP_FMAX: _fmax,
    ca.OP_ATAN2: _atan2,
    ca.OP_HYPOT: _hypot,
    ca.OP_COPYSIGN: _copysign,
    ca.OP_LT: _lt,
    ca.OP_LE: _le,
    ca.OP_EQ: _eq,
    ca.OP_NE: _ne,
    ca.OP_AND: _and,
    ca.OP_OR: _or_op,
}

_SPECIAL = {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST, ca.OP_ASSIGN, ca.OP_IF_ELSE_ZERO}

_KIND_OF: dict[int, int] = {
    _K_ADDC: _S_ADDC,
    _K_MULC: _S_MULC,
    ca.OP_TWICE: _S_TWICE,
    _K_SUBC: _S_SUBC,
    _K_RSUBC: _S_RSUBC,
    _K_DIVC: _S_DIVC,
    _K_RDIVC: _S_RDIVC,
    _K_POWI: _S_POWI,
    _K_POWC: _S_POWC,
    ca.OP_ASSIGN: _S_ASSIGN,
    ca.OP_ADD: _S_ADD,
    ca.OP_SUB: _S_SUB,
    ca.OP_DIV: _S_DIV,
    ca.OP_INPUT: _S_INPUT,
    ca.OP_CONST: _S_CONST,
    ca.OP_OUTPUT: _S_OUTPUT,
    ca.OP_IF_ELSE_ZERO: _S_IFZ,
}

# the rules and step kinds the C interpreter of :mod:`.native` runs, by its names
_NATIVE_RULES: dict[Any, str] = {
    _neg: "neg",
    _sq: "sq",
    _sqrt: "sqrt",
    _fabs: "fabs",
    _sign: "sign",
    _inv: "inv",
    _exp: "exp",
    _log: "log",
    _pow: "pow",
    _sin: "sin",
    _cos: "cos",
    _mul: "mul",
    _fmin: "fmin",
    _fmax: "fmax",
}
_NATIVE_STEP_KINDS: dict[int, str] = {
    _S_ADDC: "addc",
    _S_MULC: "mulc",
    _S_TWICE: "twice",
    _S_SUBC: "subc",
    _S_RSUBC: "rsubc",
    _S_DIVC: "divc",
    _S_RDIVC: "rdivc",
    _S_POWI: "powi",
    _S_POWC: "powc",
    _S_ASSIGN: "assign",
    _S_ADD: "add",
    _S_SUB: "sub",
    _S_DIV: "div",
    _S_CONST: "const",
}

_SingRule = Callable[[_Val, _Val, _Val, _Val, float], _Val]
_SING_RULES: dict[int, _SingRule] = {
    ca.OP_DIV: lambda al, ah, bl, bh, c: _contains_zero(bl, bh),
    ca.OP_INV: lambda al, ah, bl, bh, c: _contains_zero(al, ah),
    _K_RDIVC: lambda al, ah, bl, bh, c: _contains_zero(al, ah),
    ca.OP_TAN: lambda al, ah, bl, bh, c: _sing_tan(al, ah),
    ca.OP_POW: lambda al, ah, bl, bh, c: al <= 0.0,
    ca.OP_CONSTPOW: lambda al, ah, bl, bh, c: al <= 0.0,
    _K_POWC: lambda al, ah, bl, bh, c: (
        _contains_zero(al, ah) if c < 0.0 else np.zeros(np.shape(al), dtype=bool)
    ),
    ca.OP_ATAN2: lambda al, ah, bl, bh, c: _sing_atan2(al, ah, bl, bh),
    ca.OP_LOG: lambda al, ah, bl, bh, c: al <= 0.0,
    ca.OP_LOG1P: lambda al, ah, bl, bh, c: al <= -1.0,
}

#: Names of the CasADi operations that have an interval rule.
SUPPORTED_OPERATIONS: frozenset[str] = frozenset(
    OP_NAMES[k] for k in (*_UNARY, *_BINARY, *_SPECIAL)
)

#: Operations whose result can jump (derivative-based bounds are invalid across them).
DISCONTINUOUS_OPERATIONS: frozenset[str] = frozenset(
    {
        "OP_SIGN",
        "OP_FLOOR",
        "OP_CEIL",
        "OP_COPYSIGN",
        "OP_LT",
        "OP_LE",
        "OP_EQ",
        "OP_NE",
        "OP_NOT",
        "OP_AND",
        "OP_OR",
        "OP_IF_ELSE_ZERO",
        "OP_TAN",
        "OP_DIV",
        "OP_INV",
        "OP_POW",
        "OP_CONSTPOW",
    }
)
"""``OP_TAN``, ``OP_DIV``, ``OP_INV`` and ``OP_POW`` are listed because of poles; they are
harmless wherever the enclosure stays finite, which is what callers should check."""


def _as_sx_function(fun: ca.Function) -> ca.Function:
    if fun.is_a("SXFunction"):
        return fun
    try:
        expanded = fun.expand()
    except Exception as exc:
        raise UnsupportedOperationError(
            f"<function {fun.name()!r} is not an SX function and cannot be expanded: {exc}>"
        ) from exc
    if not expanded.is_a("SXFunction"):
        raise UnsupportedOperationError(
            f"<function {fun.name()!r} did not expand to an SX function>"
        )
    return expanded


@dataclass(frozen=True)
class IntervalResult:
    """Detailed result of :meth:`IntervalEvaluator.evaluate_flat_detailed`.

    Attributes
    ----------
    lo, hi : numpy.ndarray
        Shape (N, total_out): enclosure of every output nonzero.
    domain : numpy.ndarray
        Shape (N, total_out), bool: the value depends on an operation that left its
        domain on this box (bounds then only hold where the function is defined).
    singular : numpy.ndarray
        Shape (N, total_out), bool: the value depends on an operation whose operand
        interval contains a pole or branch cut (division by an interval containing 0,
        ``1/x``, ``tan`` pole, ``pow`` at 0, ``atan2`` off a half plane). The bounds are
        still valid, but the function may be discontinuous on the box.
    """

    lo: FloatArray
    hi: FloatArray
    domain: BoolArray
    singular: BoolArray


class IntervalEvaluator:
    """Vectorised interval evaluation of a CasADi SX function.

    Parameters
    ----------
    fun : casadi.Function
        An SX function (an MX function is expanded with ``fun.expand()``). Inputs and
        outputs may be sparse; boxes are given and bounds returned per structural
        nonzero (column-major order, as ``casadi.DM.nonzeros()``).

    Raises
    ------
    UnsupportedOperationError
        If the algorithm contains an operation without interval rule (e.g. ``OP_CALL``,
        ``OP_FMOD``), or an MX function that cannot be expanded.

    Attributes
    ----------
    nnz_in : list[int]
        Number of nonzeros of each input.
    nnz_out : list[int]
        Number of nonzeros of each output.
    op_counts : dict[str, int]
        How many instructions of each CasADi operation the tape holds.
    """

    def __init__(self, fun: ca.Function) -> None:
        fun = _as_sx_function(fun)
        self.function: ca.Function = fun
        self.nnz_in: list[int] = [int(fun.nnz_in(i)) for i in range(fun.n_in())]
        self.nnz_out: list[int] = [int(fun.nnz_out(i)) for i in range(fun.n_out())]
        self.n_work: int = int(fun.sz_w())
        ops: list[int] = []
        outs: list[int] = []
        in_a: list[int] = []
        in_b: list[int] = []
        consts: list[float] = []
        counts: Counter[str] = Counter()

        n_instr = int(fun.n_instructions())
        const_of: list[float | None] = [None] * self.n_work
        version = [0] * self.n_work
        # power provenance: slot -> (base slot, base version, own version, exponent)
        powinfo: dict[int, tuple[int, int, int, int]] = {}

        for k in range(n_instr):
            op = int(fun.instruction_id(k))
            name = OP_NAMES.get(op, f"OP_<{op}>")
            if op not in _UNARY and op not in _BINARY and op not in _SPECIAL:
                raise UnsupportedOperationError(name)
            counts[name] += 1
            ins = [int(v) for v in fun.instruction_input(k)]
            outv = [int(v) for v in fun.instruction_output(k)]
            code = op
            a = b = -1
            c = 0.0
            if op == ca.OP_INPUT:
                o = outv[0]
                a, b = ins[0], ins[1]  # input index, nonzero index
            elif op == ca.OP_OUTPUT:
                a = ins[0]
                o = outv[0]  # output index
                b = outv[1]  # nonzero index
            elif op == ca.OP_CONST:
                o = outv[0]
                c = float(fun.instruction_constant(k))
            else:
                o = outv[0]
                a = ins[0]
                if op in _BINARY or op == ca.OP_IF_ELSE_ZERO:
                    b = ins[1]
                code, a, b, c = self._specialise(op, a, b, const_of, version, powinfo)

            if op != ca.OP_OUTPUT:
                # bookkeeping of what the written slot now holds (monomial provenance is
                # read before the slot's version changes: the write may be in place)
                pre: tuple[int, int, int] | None = None
                if op == ca.OP_SQ:
                    base = self._pow_of(a, version, powinfo)
                    pre = (base[0], base[1], 2 * base[3])
                elif code == _K_POWI:
                    pre = (a, version[a], int(c))
                version[o] += 1
                const_of[o] = c if op == ca.OP_CONST else None
                powinfo.pop(o, None)
                if pre is not None and pre[0] != o:
                    powinfo[o] = (pre[0], pre[1], version[o], pre[2])
            ops.append(code)
            outs.append(o)
            in_a.append(a)
            in_b.append(b)
            consts.append(c)

        self._ops = ops
        self._out = outs
        self._a = in_a
        self._b = in_b
        self._c = consts
        self.op_counts: dict[str, int] = dict(counts)
        self._steps = self._decode()

    # ---- construction helpers --------------------------------------------------------

    @staticmethod
    def _pow_of(
        slot: int, version: list[int], powinfo: dict[int, tuple[int, int, int, int]]
    ) -> tuple[int, int, int, int]:
        """(base, base version, version, exponent) of the value currently in ``slot``;
        a value that is not a recognised monomial is its own base with exponent 1."""
        info = powinfo.get(slot)
        if info is not None and info[2] == version[slot] and version[info[0]] == info[1]:
            return info
        return (slot, version[slot], version[slot], 1)

    def _specialise(
        self,
        op: int,
        a: int,
        b: int,
        const_of: list[float | None],
        version: list[int],
        powinfo: dict[int, tuple[int, int, int, int]],
    ) -> tuple[int, int, int, float]:
        ca_ = const_of[a] if a >= 0 else None
        cb = const_of[b] if b >= 0 else None
        if ca_ is not None and not math.isfinite(ca_):
            ca_ = None  # infinite/NaN literals take the general (NaN-safe) rules
        if cb is not None and not math.isfinite(cb):
            cb = None
        if op == ca.OP_ADD:
            if cb is not None:
                return _K_ADDC, a, -1, cb
            if ca_ is not None:
                return _K_ADDC, b, -1, ca_
        elif op == ca.OP_SUB:
            if cb is not None:
                return _K_SUBC, a, -1, cb
            if ca_ is not None:
                return _K_RSUBC, b, -1, ca_
        elif op == ca.OP_MUL:
            if cb is not None:
                return _K_MULC, a, -1, cb
            if ca_ is not None:
                return _K_MULC, b, -1, ca_
            pa = self._pow_of(a, version, powinfo)
            pb = self._pow_of(b, version, powinfo)
            if pa[0] == pb[0] and pa[1] == pb[1]:  # same base, still alive
                return _K_POWI, pa[0], -1, float(pa[3] + pb[3])
        elif op == ca.OP_DIV:
            if cb is not None and cb != 0.0:
                return _K_DIVC, a, -1, cb
            if ca_ is not None:
                return _K_RDIVC, b, -1, ca_
        elif op in (ca.OP_POW, ca.OP_CONSTPOW):
            if cb is not None:
                return _K_POWC, a, -1, cb
        return op, a, b, 0.0

    # ---- properties -------------------------------------------------------------------

    @property
    def n_in(self) -> int:
        """Number of function inputs."""
        return len(self.nnz_in)

    @property
    def n_out(self) -> int:
        """Number of function outputs."""
        return len(self.nnz_out)

    @property
    def total_in(self) -> int:
        """Total number of input nonzeros (columns of ``evaluate_flat`` boxes)."""
        return sum(self.nnz_in)

    @property
    def total_out(self) -> int:
        """Total number of output nonzeros."""
        return sum(self.nnz_out)

    @property
    def n_instructions(self) -> int:
        """Length of the stored tape."""
        return len(self._ops)

    def has_discontinuities(self) -> bool:
        """Whether the tape contains an operation of :data:`DISCONTINUOUS_OPERATIONS`
        other than the pole-type ones (division, inverse, tan, pow)."""
        jumps = DISCONTINUOUS_OPERATIONS - {
            "OP_TAN",
            "OP_DIV",
            "OP_INV",
            "OP_POW",
            "OP_CONSTPOW",
        }
        return any(name in jumps for name in self.op_counts)

    # ---- evaluation ---------------------------------------------------------------------

    def _check_inputs(
        self, lo_inputs: Sequence[npt.ArrayLike], hi_inputs: Sequence[npt.ArrayLike]
    ) -> tuple[list[FloatArray], list[FloatArray], int]:
        if len(lo_inputs) != self.n_in or len(hi_inputs) != self.n_in:
            raise ValueError(f"expected {self.n_in} inputs, got {len(lo_inputs)}/{len(hi_inputs)}")
        los: list[FloatArray] = []
        his: list[FloatArray] = []
        n_boxes: int | None = None
        for i, (lo_i, hi_i) in enumerate(zip(lo_inputs, hi_inputs, strict=True)):
            lo_a = np.asarray(lo_i, dtype=np.float64)
            hi_a = np.asarray(hi_i, dtype=np.float64)
            if lo_a.ndim == 1 and self.nnz_in[i] != 1:
                lo_a = lo_a[None, :]
            if hi_a.ndim == 1 and self.nnz_in[i] != 1:
                hi_a = hi_a[None, :]
            if lo_a.ndim == 1:
                lo_a = lo_a[:, None]
            if hi_a.ndim == 1:
                hi_a = hi_a[:, None]
            if lo_a.shape != hi_a.shape or lo_a.ndim != 2 or lo_a.shape[1] != self.nnz_in[i]:
                raise ValueError(
                    f"input {i}: expected shape (N, {self.nnz_in[i]}), "
                    f"got {lo_a.shape} and {hi_a.shape}"
                )
            if n_boxes is None:
                n_boxes = lo_a.shape[0]
            elif lo_a.shape[0] != n_boxes:
                raise ValueError("all inputs must have the same number of boxes N")
            if np.isnan(lo_a).any() or np.isnan(hi_a).any():
                raise ValueError(f"input {i}: NaN bound")
            if (lo_a > hi_a).any():
                raise ValueError(f"input {i}: lower bound above upper bound")
            if (lo_a == _INF).any() or (hi_a == -_INF).any():
                raise ValueError(f"input {i}: empty interval at infinity")
            los.append(lo_a)
            his.append(hi_a)
        return los, his, (n_boxes if n_boxes is not None else 0)

    def _decode(self) -> list[tuple[int, Any, int, int, int, float, Any, int, Any]]:
        """The tape decoded for :meth:`_run`: ``(kind, rule, out, a, b, c, c0, op, srule)``
        per instruction, ``c0`` the constant as a 0-d array (numpy combines arrays with 0-d
        arrays much faster than with Python floats; the values are the same), ``srule``
        its singularity rule (None for a division: :meth:`_run` flags it itself)."""
        steps = []
        for op, o, a, b, c in zip(self._ops, self._out, self._a, self._b, self._c, strict=True):
            kind = _KIND_OF.get(op)
            rule: Any = None
            if kind is None:
                if op in _UNARY:
                    kind, rule = _S_UNARY, _UNARY[op]
                elif op in _BINARY:
                    kind, rule = _S_BINARY, _BINARY[op]
                else:  # pragma: no cover - filtered at construction
                    raise UnsupportedOperationError(OP_NAMES.get(op, str(op)))
            srule = None if kind == _S_DIV else _SING_RULES.get(op)
            steps.append((kind, rule, o, a, b, c, np.array(c), op, srule))
        return steps

    def native_steps(self) -> list[tuple[str, int, int, int, float]] | None:
        """The decoded tape as the C interpreter of :mod:`.native` reads it, or ``None`` if
        it holds an instruction without a C rule (:data:`~.native.NATIVE_KINDS`).

        Returns
        -------
        list of (name, out, a, b, c) or None
            Per instruction: the rule's name, the destination slot (the output column for
            an output), the first operand slot (the input column for an input), the second
            operand slot (``-1`` for one operand) and the constant.
        """
        in_off = np.concatenate([[0], np.cumsum(self.nnz_in)]).astype(int)
        out_off = np.concatenate([[0], np.cumsum(self.nnz_out)]).astype(int)
        steps: list[tuple[str, int, int, int, float]] = []
        for kind, rule, o, a, b, c, _c0, _op, _srule in self._steps:
            if kind == _S_INPUT:
                steps.append(("input", o, int(in_off[a]) + b, -1, 0.0))
            elif kind == _S_OUTPUT:
                steps.append(("output", int(out_off[o]) + b, a, -1, 0.0))
            elif kind in (_S_UNARY, _S_BINARY):
                name = _NATIVE_RULES.get(rule)
                if name is None:
                    return None
                steps.append((name, o, a, b, c))
            else:
                name = _NATIVE_STEP_KINDS.get(kind)
                if name is None:
                    return None
                steps.append((name, o, a, b, c))
        return steps

    @functools.cached_property
    def _native(self) -> NativeTape | None:
        """The tape for the C interpreter, if it has one and the interpreter is there."""
        if native_library() is None:
            return None
        return NativeTape.of(self)

    def _evaluate(
        self,
        los: list[FloatArray],
        his: list[FloatArray],
        n: int,
        track: bool,
        native: bool,
    ) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray]:
        """Flat ``lo``, ``hi``, ``domain``, ``singular`` (N, total_out) of the checked
        inputs, by the C interpreter when allowed and available, else by :meth:`_run`
        (the same values bit for bit, or within a few ulps after library functions)."""
        tape = self._native if native else None
        if tape is not None:
            dll = native_library()
            if dll is not None:
                flo = los[0] if len(los) == 1 else self._cat(los, n, float)
                fhi = his[0] if len(his) == 1 else self._cat(his, n, float)
                got = tape.run(dll, flo, fhi, track)
                if got is not None:
                    return got
        sing = [np.zeros((n, m), dtype=bool) for m in self.nnz_out] if track else None
        out_lo, out_hi, out_dom = self._run(los, his, n, sing)
        return (
            self._cat(out_lo, n, float),
            self._cat(out_hi, n, float),
            self._cat(out_dom, n, bool),
            self._cat(sing, n, bool) if sing is not None else np.zeros((n, self.total_out), bool),
        )

    def _run(
        self,
        los: list[FloatArray],
        his: list[FloatArray],
        n: int,
        out_sing: list[BoolArray] | None = None,
    ) -> tuple[list[FloatArray], list[FloatArray], list[BoolArray]]:
        # the tape interpreter: one loop over the decoded instructions with the dispatch and
        # the flag bookkeeping inline, kept in one function on purpose (the hot loop of every
        # certificate; no call per step for + − · with constants)
        wl: list[_Val] = [np.float64(0.0)] * self.n_work
        wh: list[_Val] = [np.float64(0.0)] * self.n_work
        wf: list[_Flag] = [None] * self.n_work
        out_lo = [np.zeros((n, m)) for m in self.nnz_out]
        out_hi = [np.zeros((n, m)) for m in self.nnz_out]
        out_dom = [np.zeros((n, m), dtype=bool) for m in self.nnz_out]
        track = out_sing is not None
        ws: list[_Flag] = [None] * self.n_work
        dn, up = _dn, _up
        with np.errstate(all="ignore"):
            for kind, rule, o, a, b, c, c0, _op, srule in self._steps:
                if track and kind != _S_OUTPUT:
                    # singularity flags before the instruction overwrites its operands' slots
                    if kind == _S_INPUT or kind == _S_CONST:
                        sflag: _Flag = None
                    else:
                        sflag = ws[a]
                        if b >= 0:
                            sb = ws[b]
                            if sb is not None:
                                sflag = sb if sflag is None else sflag | sb
                        if srule is not None:
                            sv = _flag(srule(wl[a], wh[a], wl[b], wh[b], c))
                            if sv is not None:
                                sflag = sv if sflag is None else sflag | sv
                    ws[o] = sflag
                elif track:
                    fl_s = ws[a]
                    if fl_s is not None and out_sing is not None:
                        out_sing[o][:, b] = fl_s
                if kind <= _S_LAST_ONE_OPERAND:
                    al, ah, fa = wl[a], wh[a], wf[a]
                    if kind == _S_ADDC:
                        wl[o], wh[o] = dn(al + c0), up(ah + c0)
                    elif kind == _S_MULC:
                        if c > 0.0:
                            wl[o], wh[o] = dn(al * c0), up(ah * c0)
                        else:
                            wl[o], wh[o], _ = _mulc(al, ah, c)
                    elif kind == _S_TWICE:
                        wl[o], wh[o] = dn(_TWO * al), up(_TWO * ah)
                    elif kind == _S_SUBC:
                        wl[o], wh[o] = dn(al - c0), up(ah - c0)
                    elif kind == _S_RSUBC:
                        wl[o], wh[o] = dn(c0 - ah), up(c0 - al)
                    elif kind == _S_DIVC:
                        wl[o], wh[o], _ = _divc(al, ah, c)
                    elif kind == _S_RDIVC:
                        wl[o], wh[o], _ = _rdivc(c, al, ah)
                    elif kind == _S_POWI:
                        wl[o], wh[o], _ = _powi(al, ah, int(c))
                    elif kind == _S_POWC:
                        lo, hi, v = _powc(al, ah, c)
                        wl[o], wh[o] = lo, hi
                        if v is not None:
                            fa = v if fa is None else fa | v
                    elif kind == _S_ASSIGN:
                        wl[o], wh[o] = al, ah
                    else:  # _S_UNARY
                        lo, hi, v = rule(al, ah)
                        wl[o], wh[o] = lo, hi
                        if v is not None:
                            fa = v if fa is None else fa | v
                    wf[o] = fa
                elif kind <= _S_LAST_TWO_OPERANDS:
                    fa, fb = wf[a], wf[b]
                    if fb is not None:
                        fa = fb if fa is None else fa | fb
                    if kind == _S_ADD:
                        wl[o], wh[o] = dn(wl[a] + wl[b]), up(wh[a] + wh[b])
                    elif kind == _S_SUB:
                        wl[o], wh[o] = dn(wl[a] - wh[b]), up(wh[a] - wl[b])
                    elif kind == _S_DIV:
                        bl, bh = wl[b], wh[b]
                        zero = (bl <= _Z) & (bh >= _Z)
                        if track:  # the pole flag of a division (_SING_RULES), mask shared
                            sv = _flag(zero)
                            if sv is not None:
                                so = ws[o]
                                ws[o] = sv if so is None else so | sv
                        wl[o], wh[o], _ = _div_zero(wl[a], wh[a], bl, bh, zero)
                    else:  # _S_BINARY
                        lo, hi, v = rule(wl[a], wh[a], wl[b], wh[b])
                        wl[o], wh[o] = lo, hi
                        if v is not None:
                            fa = v if fa is None else fa | v
                    wf[o] = fa
                elif kind == _S_INPUT:
                    wl[o] = los[a][:, b]
                    wh[o] = his[a][:, b]
                    wf[o] = None
                elif kind == _S_CONST:
                    if math.isnan(c):
                        wl[o], wh[o] = np.float64(-_INF), np.float64(_INF)
                        wf[o] = np.ones(n, dtype=bool)
                    elif c == _INF:
                        wl[o], wh[o], wf[o] = np.float64(_MAX_FLOAT), np.float64(_INF), None
                    elif c == -_INF:
                        wl[o], wh[o], wf[o] = np.float64(-_INF), np.float64(-_MAX_FLOAT), None
                    else:
                        wl[o] = wh[o] = np.float64(c)
                        wf[o] = None
                elif kind == _S_OUTPUT:
                    out_lo[o][:, b] = wl[a]
                    out_hi[o][:, b] = wh[a]
                    fl = wf[a]
                    if fl is not None:
                        out_dom[o][:, b] = fl
                else:  # _S_IFZ
                    cl, ch = wl[a], wh[a]
                    vl, vh = wl[b], wh[b]
                    nonzero, zero = _truth(cl, ch)
                    lo = np.where(nonzero, vl, np.where(zero, 0.0, np.minimum(vl, 0.0)))
                    hi = np.where(nonzero, vh, np.where(zero, 0.0, np.maximum(vh, 0.0)))
                    fv = wf[b]
                    if fv is not None:
                        fv = _flag(fv & ~zero)
                    wl[o], wh[o], wf[o] = lo, hi, _or(wf[a], fv)
        return out_lo, out_hi, out_dom

    @overload
    def evaluate(
        self,
        lo_inputs: Sequence[npt.ArrayLike],
        hi_inputs: Sequence[npt.ArrayLike],
        *,
        return_domain: Literal[False] = ...,
        native: bool = ...,
    ) -> tuple[list[FloatArray], list[FloatArray]]: ...

    @overload
    def evaluate(
        self,
        lo_inputs: Sequence[npt.ArrayLike],
        hi_inputs: Sequence[npt.ArrayLike],
        *,
        return_domain: Literal[True],
        native: bool = ...,
    ) -> tuple[list[FloatArray], list[FloatArray], BoolArray]: ...

    def evaluate(
        self,
        lo_inputs: Sequence[npt.ArrayLike],
        hi_inputs: Sequence[npt.ArrayLike],
        *,
        return_domain: bool = False,
        native: bool = True,
    ) -> (
        tuple[list[FloatArray], list[FloatArray]]
        | tuple[list[FloatArray], list[FloatArray], BoolArray]
    ):
        """Enclose all outputs over ``N`` boxes.

        Parameters
        ----------
        lo_inputs, hi_inputs : list of numpy.ndarray
            One array per function input, shape (N, nnz_i): lower/upper bounds of the
            input nonzeros for each of the ``N`` boxes. Infinite bounds are allowed.
        return_domain : bool, optional
            If False (default), raise :class:`IntervalDomainError` when a box leaves the
            domain of an operation. If True, return the per-box flags instead.
        native : bool, optional
            Use the compiled interpreter of :mod:`.native` where it is available and
            runs every instruction of the tape (default); False: the numpy interpreter.
            Both give the same values, bit for bit except after library functions
            (``exp``, ``log``, powers: within a few ulps, both sound).

        Returns
        -------
        lo_outputs, hi_outputs : list of numpy.ndarray
            One array per output, shape (N, nnz_out_j).
        domain_violation : numpy.ndarray
            Only if ``return_domain``: shape (N,), bool. Where True the bounds are only
            valid on the part of the box where the function is defined.
        """
        los, his, n = self._check_inputs(lo_inputs, hi_inputs)
        flo, fhi, fdom, _ = self._evaluate(los, his, n, False, native)
        cuts = np.cumsum(self.nnz_out)[:-1]
        out_lo, out_hi = np.split(flo, cuts, axis=1), np.split(fhi, cuts, axis=1)
        dom = fdom.any(axis=1)
        if return_domain:
            return out_lo, out_hi, dom
        if dom.any():
            raise IntervalDomainError(dom)
        return out_lo, out_hi

    @overload
    def evaluate_flat(
        self,
        lo: npt.ArrayLike,
        hi: npt.ArrayLike,
        *,
        return_domain: Literal[False] = ...,
        native: bool = ...,
    ) -> tuple[FloatArray, FloatArray]: ...

    @overload
    def evaluate_flat(
        self,
        lo: npt.ArrayLike,
        hi: npt.ArrayLike,
        *,
        return_domain: Literal[True, "elementwise"],
        native: bool = ...,
    ) -> tuple[FloatArray, FloatArray, BoolArray]: ...

    def evaluate_flat(
        self,
        lo: npt.ArrayLike,
        hi: npt.ArrayLike,
        *,
        return_domain: bool | Literal["elementwise"] = False,
        native: bool = True,
    ) -> tuple[FloatArray, FloatArray] | tuple[FloatArray, FloatArray, BoolArray]:
        """Like :meth:`evaluate` with all inputs/outputs concatenated in order.

        Parameters
        ----------
        lo, hi : numpy.ndarray
            Shape (N, total_in) (a 1-D array of length total_in means N = 1).
        return_domain : bool or "elementwise", optional
            False: raise :class:`IntervalDomainError` on a domain violation. True: also
            return the (N,) per-box flags. ``"elementwise"``: also return flags of shape
            (N, total_out), one per output nonzero.
        native : bool, optional
            Use the compiled interpreter of :mod:`.native` where it is available and
            runs every instruction of the tape (default); False: the numpy interpreter.
            Both give the same values, bit for bit except after library functions
            (``exp``, ``log``, powers: within a few ulps, both sound).

        Returns
        -------
        lo_out, hi_out : numpy.ndarray
            Shape (N, total_out).
        domain_violation : numpy.ndarray
            Only if ``return_domain``: shape (N,) or (N, total_out), bool.
        """
        los_c, his_c, n = self._split_flat(lo, hi)
        lo_out, hi_out, dom_el, _ = self._evaluate(los_c, his_c, n, False, native)
        if return_domain == "elementwise":
            return lo_out, hi_out, dom_el
        dom = dom_el.any(axis=1)
        if return_domain:
            return lo_out, hi_out, dom
        if dom.any():
            raise IntervalDomainError(dom)
        return lo_out, hi_out

    def evaluate_flat_detailed(
        self, lo: npt.ArrayLike, hi: npt.ArrayLike, *, native: bool = True
    ) -> IntervalResult:
        """Enclosure with per-output-nonzero domain and singularity flags (never raises
        :class:`IntervalDomainError`).

        Parameters
        ----------
        lo, hi : numpy.ndarray
            Shape (N, total_in).
        native : bool, optional
            Use the compiled interpreter of :mod:`.native` where it is available and
            runs every instruction of the tape (default); False: the numpy interpreter.
            Both give the same values, bit for bit except after library functions
            (``exp``, ``log``, powers: within a few ulps, both sound).

        Returns
        -------
        IntervalResult
            ``lo``, ``hi``, ``domain``, ``singular``, each of shape (N, total_out).
        """
        los_c, his_c, n = self._split_flat(lo, hi)
        lo_out, hi_out, dom, sing = self._evaluate(los_c, his_c, n, True, native)
        return IntervalResult(lo=lo_out, hi=hi_out, domain=dom, singular=sing)

    @staticmethod
    def _cat(parts: list[npt.NDArray[np.generic]], n: int, dtype: type) -> npt.NDArray[Any]:
        if not parts:
            return np.zeros((n, 0), dtype=dtype)
        return np.concatenate(parts, axis=1)

    def _split_flat(
        self, lo: npt.ArrayLike, hi: npt.ArrayLike
    ) -> tuple[list[FloatArray], list[FloatArray], int]:
        lo_a = np.atleast_2d(np.asarray(lo, dtype=np.float64))
        hi_a = np.atleast_2d(np.asarray(hi, dtype=np.float64))
        if lo_a.shape != hi_a.shape or lo_a.ndim != 2 or lo_a.shape[1] != self.total_in:
            raise ValueError(
                f"expected shape (N, {self.total_in}), got {lo_a.shape} and {hi_a.shape}"
            )
        splits = np.cumsum(self.nnz_in)[:-1]
        return self._check_inputs(np.split(lo_a, splits, axis=1), np.split(hi_a, splits, axis=1))

    def enclose(self, box: Sequence[Interval | tuple[float, float]]) -> list[Interval]:
        """Scalar convenience: enclose all output nonzeros over a single box.

        Parameters
        ----------
        box : sequence of Interval or (lo, hi)
            Length total_in: the interval of every input nonzero, inputs concatenated.

        Returns
        -------
        list of Interval
            Length total_out.

        Raises
        ------
        IntervalDomainError
            If the box leaves the domain of an operation.
        """
        lo = np.array([b.lo if isinstance(b, Interval) else b[0] for b in box], dtype=float)
        hi = np.array([b.hi if isinstance(b, Interval) else b[1] for b in box], dtype=float)
        lo_out, hi_out = self.evaluate_flat(lo[None, :], hi[None, :])
        return [Interval(float(a), float(b)) for a, b in zip(lo_out[0], hi_out[0], strict=True)]
