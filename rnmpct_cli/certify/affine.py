"""Affine-arithmetic enclosures of an SX tape: first-order forms that keep the dependency.

Natural interval extension forgets that the operands of an instruction depend on the same
box variables, so the enclosures of long tapes (a rate law evaluated through the four
stages of an RK4 step, and its derivatives) grow much faster than the ranges they enclose,
and a denominator or a square-root argument that stays well away from 0 on the box is
enclosed as reaching it. :class:`AffineEvaluator` runs the same tape on *affine forms*

    v(z) ∈ v0 + Σ_j a_j ε_j + [−e, e],    z_j = c_j + r_j ε_j,  ε ∈ [−1, 1]^d,

(``c``, ``r``: centre and radius of the box; ``v0``, ``a``, ``e`` per box), alongside the
natural interval of every instruction, and intersects the two at every instruction:

* ``+``, ``−``, multiplication by a constant: exact on the linear part;
* ``x · y``: ``x0 y0 + x0 Σ b ε + y0 Σ a ε``, the product of the two remainders into ``e``;
* a division is ``x · (1/y)``;
* a smooth unary operation ``f`` (``sqrt``, ``exp``, ``log``, ``1/x``, ``x²``, powers,
  ``sin``, ``cos``, ``tanh``, ``atan``): the linearisation at ``m = v0`` with the slope
  ``α`` = the midpoint of the interval derivative ``f'([l, h])`` on the operand's
  (tightened) interval ``[l, h]``; by the mean-value theorem
  ``|f(x) − f(m) − α (x − m)| ≤ max|f'([l, h]) − α| · max|x − m|``, which goes into ``e``
  (second order in the box width);
* every other operation, and any operation whose operand interval is not finite or leaves
  the domain: the natural interval rule, the result an affine form with no linear part.

Every floating-point result is accounted for: the rounding error of each computed centre
and coefficient is bounded by ``8u`` times the magnitudes involved (``u = 2⁻⁵³``; one to
three roundings per entry) plus an absolute ``2⁻¹⁰²¹`` for subnormals, and added to ``e``;
sums of nonnegative terms round upwards. The enclosures are therefore sound; on a box
where the tape is smooth their width exceeds that of the range by ``O(width²)``.
Domain and pole flags are those of the natural rules applied to the tightened operand
intervals (so an enclosure that the affine form keeps away from a pole is not flagged).
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from . import interval as iv
from .interval import IntervalEvaluator, IntervalResult
from .native_affine import AffineTape, affine_library
from .rounding import BoolArray, FloatArray, down, up

__all__ = ["AffineEvaluator"]

_U = 2.0**-53
_U4 = 4.0 * _U  # rounding allowance per computed entry (at most three roundings)
_F = 1.0 + 32.0 * _U  # inflation covering the roundings of a short nonnegative expression
_TINY = 2.0**-1021  # absolute allowance for underflow
_CHUNK = 4096  # boxes per pass (memory: work slots x boxes x (d + 1) coefficients)


def _linsum(v: FloatArray) -> FloatArray:
    """Upper bound of ``Σ_j |a_j|`` over the linear part ``v[:, 1:]`` of affine forms."""
    k = v.shape[1]
    return np.abs(v[:, 1:]).sum(axis=1) * (1.0 + 2.0 * (k + 1) * _U) + _TINY


def _deriv(op: int, c: float, l: FloatArray, h: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Interval derivative ``f'([l, h])`` of the unary operation ``op`` (``c``: exponent of a
    power); ``±inf`` where it is not bounded."""
    if op == ca.OP_SQRT:
        sl, sh, _ = iv._sqrt(l, h)
        lo, hi, _ = iv._rdivc(0.5, sl, sh)
    elif op == ca.OP_EXP:
        lo, hi, _ = iv._exp(l, h)
    elif op == ca.OP_LOG:
        lo, hi, _ = iv._inv(l, h)
    elif op == ca.OP_INV:
        ql, qh, _ = iv._sq(l, h)
        lo, hi, _ = iv._rdivc(-1.0, ql, qh)
    elif op == ca.OP_SQ:
        lo, hi = down(2.0 * l), up(2.0 * h)
    elif op == ca.OP_SIN:
        lo, hi, _ = iv._UNARY[ca.OP_COS](l, h)
    elif op == ca.OP_COS:
        sl, sh, _ = iv._UNARY[ca.OP_SIN](l, h)
        lo, hi = -sh, -sl
    elif op == ca.OP_TANH:
        tl, th, _ = iv._tanh(l, h)
        ql, qh, _ = iv._sq(tl, th)
        lo, hi = down(1.0 - qh), up(1.0 - ql)
    elif op == ca.OP_ATAN:
        ql, qh, _ = iv._sq(l, h)
        lo, hi, _ = iv._rdivc(1.0, down(1.0 + ql), up(1.0 + qh))
    else:  # a power x**c (POWI / POWC)
        pl, ph, v = iv._powc(l, h, c - 1.0)
        lo, hi, _ = iv._mulc(pl, ph, c)
        if v is not None:
            lo = np.where(v, -np.inf, lo)
            hi = np.where(v, np.inf, hi)
    lo = np.where(np.isnan(lo), -np.inf, lo)
    hi = np.where(np.isnan(hi), np.inf, hi)
    return np.broadcast_to(lo, l.shape), np.broadcast_to(hi, l.shape)


_LINEARISED = {
    ca.OP_SQRT,
    ca.OP_EXP,
    ca.OP_LOG,
    ca.OP_INV,
    ca.OP_SQ,
    ca.OP_SIN,
    ca.OP_COS,
    ca.OP_TANH,
    ca.OP_ATAN,
}


class _Slot:
    """One work slot: interval ``[lo, hi]``, affine form ``v[:, 0] + v[:, 1:]·ε ± e`` with
    ``lin ≥ Σ_j |v[:, j]|`` (j ≥ 1), domain and pole flags."""

    __slots__ = ("dom", "e", "hi", "lin", "lo", "sing", "v")

    def __init__(
        self,
        lo: FloatArray,
        hi: FloatArray,
        v: FloatArray,
        e: FloatArray,
        dom: BoolArray | None,
        sing: BoolArray | None,
        lin: FloatArray | None = None,
    ) -> None:
        self.lo, self.hi, self.v, self.e = lo, hi, v, e
        self.lin = _linsum(v) if lin is None else lin
        self.dom, self.sing = dom, sing


def _or(a: BoolArray | None, b: BoolArray | None) -> BoolArray | None:
    if a is None:
        return b
    if b is None:
        return a
    return a | b


def _centred(lo: FloatArray, hi: FloatArray, d: int) -> tuple[FloatArray, FloatArray]:
    """The affine form of an interval: centre only, radius in ``e`` (``inf`` if not finite)."""
    fin = np.isfinite(lo) & np.isfinite(hi)
    m = np.where(fin, 0.5 * lo + 0.5 * hi, 0.0)
    e = np.where(fin, np.maximum(hi - m, m - lo) * _F + _TINY, np.inf)
    v = np.zeros((lo.shape[0], d + 1))
    v[:, 0] = m
    return v, e


class AffineEvaluator:
    """Affine ∩ natural interval enclosures of an SX function of one dense input.

    Parameters
    ----------
    fun : casadi.Function or IntervalEvaluator
        An SX function (or one that expands to SX) with exactly one input, or the
        interval evaluator of one (its decoded tape is shared).
    """

    def __init__(self, fun: ca.Function | IntervalEvaluator) -> None:
        self.tape = fun if isinstance(fun, IntervalEvaluator) else IntervalEvaluator(fun)
        if self.tape.n_in != 1:
            raise ValueError("the affine evaluator takes functions of one input")
        self.d = self.tape.total_in

    @functools.cached_property
    def _native(self) -> AffineTape | None:
        """The tape for the compiled interpreter of :mod:`.native_affine`, if it has one and
        the interpreter is there."""
        if affine_library() is None:
            return None
        return AffineTape.of(self.tape)

    def evaluate_flat_detailed(
        self, lo: FloatArray, hi: FloatArray, *, native: bool = True
    ) -> IntervalResult:
        """Enclosures of every output nonzero over the boxes, with domain and pole flags.

        Parameters
        ----------
        lo, hi : numpy.ndarray
            Shape (N, d): the boxes (finite).
        native : bool, optional
            Use the compiled interpreter of :mod:`.native_affine` where it is available and
            runs every instruction of the tape (default); False: the numpy interpreter.
            Both give the same values, bit for bit except after library functions
            (``exp``, ``log``, powers, ``sin``, ``cos``: within a few ulps, both sound).

        Returns
        -------
        IntervalResult
            ``lo``, ``hi``, ``domain``, ``singular``, each of shape (N, total_out), as
            :meth:`IntervalEvaluator.evaluate_flat_detailed` (and at least as tight).
        """
        lo = np.atleast_2d(np.asarray(lo, dtype=float))
        hi = np.atleast_2d(np.asarray(hi, dtype=float))
        n = lo.shape[0]
        k = self.tape.total_out
        tape = self._native if native else None
        if tape is not None and lo.shape == hi.shape == (n, self.d):
            dll = affine_library()
            got = None if dll is None else tape.run(dll, lo, hi)
            if got is not None:
                return IntervalResult(lo=got[0], hi=got[1], domain=got[2], singular=got[3])
        out = IntervalResult(
            lo=np.zeros((n, k)),
            hi=np.zeros((n, k)),
            domain=np.zeros((n, k), dtype=bool),
            singular=np.zeros((n, k), dtype=bool),
        )
        for s in range(0, n, _CHUNK):
            r = self._run(lo[s : s + _CHUNK], hi[s : s + _CHUNK])
            out.lo[s : s + _CHUNK] = r[0]
            out.hi[s : s + _CHUNK] = r[1]
            out.domain[s : s + _CHUNK] = r[2]
            out.singular[s : s + _CHUNK] = r[3]
        return out

    # ---- the interpreter ----------------------------------------------------------------

    def _run(
        self, blo: FloatArray, bhi: FloatArray
    ) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray]:
        n, d = blo.shape[0], self.d
        c = np.minimum(np.maximum(0.5 * blo + 0.5 * bhi, blo), bhi)
        r = np.maximum(bhi - c, c - blo) * _F + _TINY
        offs = np.cumsum([0, *self.tape.nnz_out])
        k = int(offs[-1])
        o_lo, o_hi = np.zeros((n, k)), np.zeros((n, k))
        o_dom, o_sing = np.zeros((n, k), dtype=bool), np.zeros((n, k), dtype=bool)
        w: list[_Slot | None] = [None] * self.tape.n_work
        zero = np.zeros(n)
        with np.errstate(all="ignore"):
            for kind, rule, o, a, b, cc, _c0, op, srule in self.tape._steps:
                if kind == iv._S_INPUT:
                    v = np.zeros((n, d + 1))
                    v[:, 0] = c[:, b]
                    v[:, 1 + b] = r[:, b]
                    w[o] = _Slot(blo[:, b], bhi[:, b], v, zero, None, None, r[:, b])
                elif kind == iv._S_CONST:
                    w[o] = self._const(cc, n, d)
                elif kind == iv._S_OUTPUT:
                    x = w[a]
                    assert x is not None
                    col = int(offs[o]) + b
                    o_lo[:, col] = x.lo
                    o_hi[:, col] = x.hi
                    if x.dom is not None:
                        o_dom[:, col] = x.dom
                    if x.sing is not None:
                        o_sing[:, col] = x.sing
                else:
                    xa = w[a]
                    assert xa is not None
                    xb = w[b] if b >= 0 else None
                    w[o] = self._step(kind, rule, op, srule, cc, xa, xb, n)
        o_lo = np.where(np.isnan(o_lo), -np.inf, o_lo)
        o_hi = np.where(np.isnan(o_hi), np.inf, o_hi)
        return o_lo, o_hi, o_dom, o_sing

    @staticmethod
    def _const(cc: float, n: int, d: int) -> _Slot:
        v = np.zeros((n, d + 1))
        lin = np.zeros(n)
        if np.isnan(cc):
            lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
            return _Slot(lo, hi, v, np.full(n, np.inf), np.ones(n, bool), None, lin)
        if np.isinf(cc):
            lo = np.full(n, iv._MAX_FLOAT if cc > 0 else -np.inf)
            hi = np.full(n, np.inf if cc > 0 else -iv._MAX_FLOAT)
            return _Slot(lo, hi, v, np.full(n, np.inf), None, None, lin)
        v[:, 0] = cc
        x = np.full(n, cc)
        return _Slot(x, x, v, np.zeros(n), None, None, lin)

    def _step(
        self,
        kind: int,
        rule: object,
        op: int,
        srule: object,
        cc: float,
        xa: _Slot,
        xb: _Slot | None,
        n: int,
    ) -> _Slot:
        # natural interval of the instruction on the (tightened) operand intervals
        nlo, nhi, viol = self._natural(kind, rule, cc, xa, xb)
        if np.ndim(nlo) == 0 or np.ndim(nhi) == 0:
            nlo = np.broadcast_to(nlo, (n,))
            nhi = np.broadcast_to(nhi, (n,))
        dom = _or(xa.dom, xb.dom if xb is not None else None)
        if viol is not None:
            dom = _or(dom, np.asarray(viol, dtype=bool))
        sing = _or(xa.sing, xb.sing if xb is not None else None)
        if kind == iv._S_DIV:
            assert xb is not None
            sing = _or(sing, (xb.lo <= 0.0) & (xb.hi >= 0.0))
        elif srule is not None:
            bl = xb.lo if xb is not None else None
            bh = xb.hi if xb is not None else None
            sv = np.asarray(srule(xa.lo, xa.hi, bl, bh, cc), dtype=bool)  # type: ignore[operator]
            if sv.shape != (n,):
                sv = np.broadcast_to(sv, (n,))
            sing = _or(sing, sv)
        aff = self._affine(kind, op, cc, xa, xb)
        if aff is None:
            v, e = _centred(nlo, nhi, self.d)
            lin = np.zeros(n)
        else:
            v, e = aff
            lin = _linsum(v)
        # intersect the natural interval with the range of the affine form
        x0 = v[:, 0]
        rad = (lin + e) * _F
        alo, ahi = down(x0 - rad), up(x0 + rad)
        ok = np.isfinite(alo) & np.isfinite(ahi)
        lo = np.where(ok, np.maximum(nlo, alo), nlo)
        hi = np.where(ok, np.minimum(nhi, ahi), nhi)
        empty = lo > hi  # only where the operation is undefined somewhere on the box
        lo = np.where(empty, nlo, lo)
        hi = np.where(empty, nhi, hi)
        lo = np.where(np.isnan(lo), -np.inf, lo)
        hi = np.where(np.isnan(hi), np.inf, hi)
        bad = ~ok | empty
        if bad.any():
            v1, e1 = _centred(lo, hi, self.d)
            v = np.where(bad[:, None], v1, v)
            e = np.where(bad, e1, e)
            lin = np.where(bad, 0.0, lin)
        return _Slot(lo, hi, v, e, dom, sing, lin)

    @staticmethod
    def _natural(
        kind: int, rule: object, cc: float, xa: _Slot, xb: _Slot | None
    ) -> tuple[FloatArray, FloatArray, BoolArray | None]:
        al, ah = xa.lo, xa.hi
        if kind == iv._S_ADDC:
            return down(al + cc), up(ah + cc), None
        if kind == iv._S_SUBC:
            return down(al - cc), up(ah - cc), None
        if kind == iv._S_RSUBC:
            return down(cc - ah), up(cc - al), None
        if kind == iv._S_MULC:
            lo, hi, _ = iv._mulc(al, ah, cc)
            return lo, hi, None
        if kind == iv._S_TWICE:
            return down(2.0 * al), up(2.0 * ah), None
        if kind == iv._S_DIVC:
            lo, hi, _ = iv._divc(al, ah, cc)
            return lo, hi, None
        if kind == iv._S_RDIVC:
            lo, hi, _ = iv._rdivc(cc, al, ah)
            return lo, hi, None
        if kind == iv._S_POWI:
            lo, hi, _ = iv._powi(al, ah, int(cc))
            return lo, hi, None
        if kind == iv._S_POWC:
            return iv._powc(al, ah, cc)  # type: ignore[no-any-return]
        if kind == iv._S_ASSIGN:
            return al, ah, None
        if kind == iv._S_UNARY:
            return rule(al, ah)  # type: ignore[operator,no-any-return]
        assert xb is not None
        bl, bh = xb.lo, xb.hi
        if kind == iv._S_ADD:
            return down(al + bl), up(ah + bh), None
        if kind == iv._S_SUB:
            return down(al - bh), up(ah - bl), None
        if kind == iv._S_DIV:
            lo, hi, _ = iv._div(al, ah, bl, bh)
            return lo, hi, None
        if kind == iv._S_BINARY:
            return rule(al, ah, bl, bh)  # type: ignore[operator,no-any-return]
        # if_else_zero(cond, value)
        nonzero, zero = iv._truth(al, ah)
        lo = np.where(nonzero, bl, np.where(zero, 0.0, np.minimum(bl, 0.0)))
        hi = np.where(nonzero, bh, np.where(zero, 0.0, np.maximum(bh, 0.0)))
        return lo, hi, None

    # ---- affine rules -------------------------------------------------------------------

    def _affine(
        self, kind: int, op: int, cc: float, xa: _Slot, xb: _Slot | None
    ) -> tuple[FloatArray, FloatArray] | None:
        """The affine form ``(v, e)`` of the instruction's result, or None (use the
        interval). Error terms: sums and products of nonnegative terms times ``_F``."""
        if kind in (iv._S_ADDC, iv._S_SUBC, iv._S_RSUBC):
            if kind == iv._S_RSUBC:
                v = -xa.v
                v[:, 0] += cc
            else:
                v = xa.v.copy()
                v[:, 0] += cc if kind == iv._S_ADDC else -cc
            return v, (xa.e + _U4 * np.abs(v[:, 0])) * _F + _TINY
        if kind == iv._S_TWICE:
            return 2.0 * xa.v, 2.0 * xa.e
        if kind in (iv._S_MULC, iv._S_DIVC):
            v = xa.v / cc if kind == iv._S_DIVC else xa.v * cc
            f = 1.0 / abs(cc) if kind == iv._S_DIVC else abs(cc)
            m = np.abs(v[:, 0]) + _linsum(v)
            return v, (xa.e * f * _F + _U4 * m) * _F + _TINY
        if kind == iv._S_ASSIGN:
            return xa.v, xa.e
        if kind in (iv._S_ADD, iv._S_SUB):
            assert xb is not None
            v = xa.v + xb.v if kind == iv._S_ADD else xa.v - xb.v
            m = np.abs(v[:, 0]) + _linsum(v)
            return v, (xa.e + xb.e + _U4 * m) * _F + _TINY
        if kind == iv._S_BINARY and op == ca.OP_MUL:
            assert xb is not None
            return self._mul(xa, xb)
        if kind == iv._S_DIV:
            assert xb is not None
            inv = self._unary(ca.OP_INV, 0.0, xb, iv._inv)
            lo, hi, _ = iv._inv(xb.lo, xb.hi)
            return self._mul(xa, _Slot(lo, hi, inv[0], inv[1], None, None))
        if kind == iv._S_RDIVC:
            v, e = self._unary(ca.OP_INV, 0.0, xa, iv._inv)
            v = v * cc
            m = np.abs(v[:, 0]) + _linsum(v)
            return v, (e * abs(cc) * _F + _U4 * m) * _F + _TINY
        if kind == iv._S_UNARY and op == ca.OP_NEG:
            return -xa.v, xa.e
        if kind == iv._S_UNARY and op in _LINEARISED:
            return self._unary(op, 0.0, xa, iv._UNARY[op])
        if kind == iv._S_POWI:
            return self._unary(-1, float(cc), xa, lambda l, h: iv._powi(l, h, int(cc)))
        if kind == iv._S_POWC and float(cc).is_integer() and cc > 0:
            return self._unary(-1, float(cc), xa, lambda l, h: iv._powc(l, h, cc))
        return None

    @staticmethod
    def _mul(xa: _Slot, xb: _Slot) -> tuple[FloatArray, FloatArray]:
        a0, b0 = xa.v[:, 0], xb.v[:, 0]
        # |ξ| = |x − x0| ≤ lin + e, and also ≤ the distance of x0 to the tightened interval
        ra = np.minimum(xa.lin + xa.e, np.maximum(xa.hi - a0, a0 - xa.lo) * _F + _TINY)
        rb = np.minimum(xb.lin + xb.e, np.maximum(xb.hi - b0, b0 - xb.lo) * _F + _TINY)
        v = a0[:, None] * xb.v + b0[:, None] * xa.v
        v[:, 0] = a0 * b0
        # (x0 + ξ)(y0 + η) = x0 y0 + x0 η + y0 ξ + ξ η: the linear parts of x0 η and y0 ξ are
        # in v; their remainders x0 e_y, y0 e_x and ξ η (|ξ| ≤ ra, |η| ≤ rb) go into e
        aa, ab = np.abs(a0), np.abs(b0)
        m = np.abs(v[:, 0]) + aa * xb.lin + ab * xa.lin
        e = (aa * xb.e + ab * xa.e + ra * rb + _U4 * m) * _F + _TINY
        return v, e

    @staticmethod
    def _unary(op: int, cc: float, xa: _Slot, rule: object) -> tuple[FloatArray, FloatArray]:
        """Linearisation of ``f`` at ``m`` (the centre, clipped to the operand interval)
        with the mean-value remainder (see the module docstring)."""
        l, h = xa.lo, xa.hi
        x0 = xa.v[:, 0]
        m = np.minimum(np.maximum(x0, l), h)
        fl, fh, fv = rule(m, m)  # type: ignore[operator]
        dl, dh = _deriv(op, cc, l, h)
        alpha = 0.5 * dl + 0.5 * dh
        spread = np.maximum(np.abs(dh - alpha), np.abs(alpha - dl))
        dist = np.maximum(h - m, m - l)
        fc = 0.5 * fl + 0.5 * fh
        frad = np.maximum(fh - fc, fc - fl)
        shift = x0 - m
        aa = np.abs(alpha)
        v = alpha[:, None] * xa.v
        v[:, 0] = fc + alpha * shift
        m_r = np.abs(fc) + aa * (np.abs(shift) + np.abs(x0) + np.abs(m) + xa.lin)
        e = (frad + aa * xa.e + spread * dist * _F + _U4 * m_r) * _F + _TINY
        bad = ~(np.isfinite(e) & np.isfinite(v[:, 0]) & np.isfinite(alpha))
        if fv is not None:
            bad = bad | np.asarray(fv, dtype=bool)
        if bad.any():
            e = np.where(bad, np.inf, e)
            v = np.where(bad[:, None], 0.0, v)
        return v, e
