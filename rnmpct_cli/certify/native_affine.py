"""A compiled interpreter for :class:`~.affine.AffineEvaluator`: the affine ∩ natural rules of
:mod:`.affine`, in C (bit for bit for the correctly rounded ones).

The numpy interpreter (``AffineEvaluator._run``) walks the tape in Python and runs a dozen
numpy operations per instruction over (N, d + 1) coefficient arrays; on the certified
Lipschitz bounds of the corpus plants that is most of the design's time. This module holds
the same interpreter in C (:data:`AFFINE_SOURCE`: the interval rules of
:data:`.native.C_SOURCE` and ``rnmpct_affine_run``): one call evaluates all N boxes, one
box at a time, its work vector (``n_work·(d + 5)`` floats) in cache.

The rules
---------
It runs the tapes the interval interpreter of :mod:`.native` runs (:data:`.native.NATIVE_KINDS`,
which has the rules of every corpus plant); other tapes keep the numpy interpreter. Each
rule performs the numpy rule's operations in the same order and with the same roundings:
the natural interval rule (the C rules of :mod:`.native`, on the tightened operand
intervals), the affine rule (``+ −``, constant multiples, ``x·y``, ``x/y = x·(1/y)``,
``c/x``, the linearised unary rules ``sqrt``, ``exp``, ``log``, ``1/x``, ``x²``, ``sin``,
``cos`` and integer powers with the derivative enclosures of ``affine._deriv``), the sums
``Σ_j |a_j|`` in numpy's pairwise order (``pairwise_sum``: eight accumulators above eight
terms, halves above 128), the intersection and the fallback to the centred interval form,
and the domain and singularity flags. Hence on tapes without library functions the result
is the numpy interpreter's bit for bit; after ``exp``, ``log``, powers, ``sin``, ``cos``
(libm's, not correctly rounded; the same widening as :mod:`.native`) it may differ by an
ulp of a library value where numpy does not call libm, both sound.

Checked on load
---------------
The library is compiled as :mod:`.native`'s (:data:`.native.CFLAGS`: no contraction, no
fast-math; cached per machine under the SHA-256 of the source, the compiler and the flags).
After loading, on random finite boxes (zeros, signed zeros, subnormals, points, sign
changes) it must reproduce the numpy interpreter bit for bit on a tape that uses every
correctly rounded rule (:func:`affine_check_function`: bounds, domain and singularity
flags), otherwise it is not used (:func:`affine_library`); on a tape that uses every
library-function rule (:func:`affine_libm_check_function`) its flags and infinite bounds
must be numpy's, its finite bounds within :data:`.native.LIBM_ULPS` floats of numpy's, and
it must contain CasADi's values at sampled points, otherwise tapes with library functions
keep the numpy interpreter (:func:`affine_libm_ok`).
"""

from __future__ import annotations

import ctypes
import functools

import casadi as ca
import numpy as np

from .._build import c_compiler
from . import native
from .rounding import BoolArray, FloatArray

__all__ = [
    "AFFINE_SOURCE",
    "AffineTape",
    "affine_check_function",
    "affine_libm_check_function",
    "affine_libm_ok",
    "affine_library",
    "check_boxes",
]

_AFFINE_C = r"""
/* ---- the affine ∩ natural interpreter (native_affine.AFFINE_SOURCE) ------------------ */

#define AU 0x1p-53
#define AU4 (4.0 * AU)
#define AF (1.0 + 32.0 * AU)

/* numpy's pairwise summation (pairwise_sum_DOUBLE) of |a[0..n)|, as np.abs(a).sum() */
static double pw_abs(const double *a, long n) {
    if (n < 8) {
        double r = 0.0;
        for (long i = 0; i < n; ++i) r += fabs(a[i]);
        return r;
    }
    if (n <= 128) {
        double r[8], res;
        long i;
        for (int j = 0; j < 8; ++j) r[j] = fabs(a[j]);
        for (i = 8; i < n - (n % 8); i += 8)
            for (int j = 0; j < 8; ++j) r[j] += fabs(a[i + j]);
        res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; ++i) res += fabs(a[i]);
        return res;
    }
    long n2 = n / 2;
    n2 -= n2 % 8;
    return pw_abs(a, n2) + pw_abs(a + n2, n - n2);
}

/* affine._linsum of v[0..d] (the linear part v[1..d]) */
static inline double a_linsum(const double *v, int d) {
    return pw_abs(v + 1, d) * (1.0 + (2.0 * (double)(d + 2)) * AU) + TINY;
}

/* interval._rdivc */
static inline void a_rdivc(double cc, double xl, double xh, double *lo, double *hi) {
    int z = (xl <= 0.0) && (xh >= 0.0);
    double q1, q2;
    if (cc >= 0.0) { q1 = cc / xh; q2 = cc / xl; }
    else { q1 = cc / xl; q2 = cc / xh; }
    if (cc == 0.0) { q1 = 0.0; q2 = 0.0; }
    else { q1 = ndn(q1); q2 = nup(q2); }
    *lo = z ? -INFINITY : q1;
    *hi = z ? INFINITY : q2;
}
static inline void a_inv(double xl, double xh, double *lo, double *hi) {
    int z = (xl <= 0.0) && (xh >= 0.0);
    *lo = z ? -INFINITY : ndn(1.0 / xh);
    *hi = z ? INFINITY : nup(1.0 / xl);
}
static inline void a_sq(double xl, double xh, double *lo, double *hi) {
    double mi = mig(xl, xh), ma = mag(xl, xh);
    *lo = mx(ndn(mi * mi), 0.0);
    *hi = nup(ma * ma);
}
static inline void a_sqrt(double xl, double xh, double *lo, double *hi, unsigned char *f) {
    *f |= (unsigned char)(xl < 0.0);
    *lo = mx(ndn(sqrt(mx(xl, 0.0))), 0.0);
    *hi = nup(sqrt(mx(xh, 0.0)));
}

/* the natural interval rule of an instruction (affine.AffineEvaluator._natural, the rules
 * of the interval interpreter above); *f: domain violation, *s: pole */
static void a_natural(int K, double cc, double xl, double xh, double yl, double yh,
                      double *plo, double *phi, unsigned char *f, unsigned char *s) {
    double lo, hi;
    switch (K) {
    case ADDC: lo = ndn(xl + cc); hi = nup(xh + cc); break;
    case SUBC: lo = ndn(xl - cc); hi = nup(xh - cc); break;
    case RSUBC: lo = ndn(cc - xh); hi = nup(cc - xl); break;
    case MULC:
        if (cc > 0.0) { lo = ndn(xl * cc); hi = nup(xh * cc); }
        else if (cc == 0.0) { lo = 0.0; hi = 0.0; }
        else { lo = ndn(xh * cc); hi = nup(xl * cc); }
        break;
    case TWICE: lo = ndn(2.0 * xl); hi = nup(2.0 * xh); break;
    case DIVC:
        if (cc > 0.0) { lo = ndn(xl / cc); hi = nup(xh / cc); }
        else { lo = ndn(xh / cc); hi = nup(xl / cc); }
        break;
    case RDIVC:
        a_rdivc(cc, xl, xh, &lo, &hi);
        *s |= (unsigned char)((xl <= 0.0) && (xh >= 0.0));
        break;
    case POWI: r_powi(xl, xh, (int64_t)cc, &lo, &hi); break;
    case POWC:
        r_powc(xl, xh, cc, &lo, &hi, f);
        if (cc < 0.0) *s |= (unsigned char)((xl <= 0.0) && (xh >= 0.0));
        break;
    case ASSIGN: lo = xl; hi = xh; break;
    case NEG: lo = -xh; hi = -xl; break;
    case SQ: a_sq(xl, xh, &lo, &hi); break;
    case SQRT: a_sqrt(xl, xh, &lo, &hi, f); break;
    case FABS: lo = mig(xl, xh); hi = mag(xl, xh); break;
    case SIGN: lo = sgn(xl); hi = sgn(xh); break;
    case INV:
        a_inv(xl, xh, &lo, &hi);
        *s |= (unsigned char)((xl <= 0.0) && (xh >= 0.0));
        break;
    case EXP: r_exp(xl, xh, &lo, &hi); break;
    case LOG:
        *f |= (unsigned char)(xl <= 0.0);
        *s |= (unsigned char)(xl <= 0.0);
        r_log(xl, xh, &lo, &hi);
        break;
    case SIN: r_sincos(xl, xh, 1, &lo, &hi); break;
    case COS: r_sincos(xl, xh, 0, &lo, &hi); break;
    case POW:
        *f |= (unsigned char)(xl < 0.0);
        *s |= (unsigned char)(xl <= 0.0);
        r_pow(xl, xh, yl, yh, &lo, &hi);
        break;
    case ADD: lo = ndn(xl + yl); hi = nup(xh + yh); break;
    case SUB: lo = ndn(xl - yh); hi = nup(xh - yl); break;
    case DIV: {
        int z = (yl <= 0.0) && (yh >= 0.0);
        double q1 = xl / yl, q2 = xl / yh, q3 = xh / yl, q4 = xh / yh;
        lo = mn(mn(q1, q2), mn(q3, q4));
        hi = mx(mx(q1, q2), mx(q3, q4));
        if (lo != lo) lo = -INFINITY;
        if (hi != hi) hi = INFINITY;
        lo = z ? -INFINITY : ndn(lo);
        hi = z ? INFINITY : nup(hi);
        *s |= (unsigned char)z;
        break;
    }
    case MUL: {
        double p1 = xl * yl, p2 = xl * yh, p3 = xh * yl, p4 = xh * yh;
        lo = fmn(fmn(p1, p2), fmn(p3, p4));
        hi = fmx(fmx(p1, p2), fmx(p3, p4));
        if (lo != lo) { lo = 0.0; hi = 0.0; }
        lo = ndn(lo);
        hi = nup(hi);
        break;
    }
    case FMIN: lo = mn(xl, yl); hi = mn(xh, yh); break;
    case FMAX: lo = mx(xl, yl); hi = mx(xh, yh); break;
    default: lo = -INFINITY; hi = INFINITY; *f = 1; break;
    }
    *plo = lo;
    *phi = hi;
}

/* an affine form: interval [lo, hi], centre and linear part v[0..d], remainder e,
 * lin >= sum_j |v[j]| (j >= 1) */
typedef struct {
    double lo, hi, e, lin;
    const double *v;
} AForm;

/* affine._deriv: f'([l, h]) of the linearised unary rule K (c: the exponent of a power) */
static void a_deriv(int K, double c, double l, double h, double *plo, double *phi) {
    double lo, hi;
    unsigned char f = 0;
    switch (K) {
    case SQRT: {
        double sl, sh;
        a_sqrt(l, h, &sl, &sh, &f);
        a_rdivc(0.5, sl, sh, &lo, &hi);
        break;
    }
    case EXP: r_exp(l, h, &lo, &hi); break;
    case LOG: a_inv(l, h, &lo, &hi); break;
    case INV: {
        double ql, qh;
        a_sq(l, h, &ql, &qh);
        a_rdivc(-1.0, ql, qh, &lo, &hi);
        break;
    }
    case SQ: lo = ndn(2.0 * l); hi = nup(2.0 * h); break;
    case SIN: r_sincos(l, h, 0, &lo, &hi); break;
    case COS: {
        double sl, sh;
        r_sincos(l, h, 1, &sl, &sh);
        lo = -sh;
        hi = -sl;
        break;
    }
    default: { /* x^c, c an integer >= 1: c x^(c-1) */
        double pl, ph;
        r_powc(l, h, c - 1.0, &pl, &ph, &f);
        lo = ndn(pl * c);
        hi = nup(ph * c);
        break;
    }
    }
    *plo = lo != lo ? -INFINITY : lo;
    *phi = hi != hi ? INFINITY : hi;
}

/* affine.AffineEvaluator._unary: the linearisation of the rule K at the clipped centre with
 * the mean-value remainder; tv[0..d], *te the result */
static void a_unary(int K, double cc, const AForm *x, int d, double *tv, double *te) {
    double l = x->lo, h = x->hi, x0 = x->v[0];
    double m = mn(mx(x0, l), h), fl, fh, dl, dh;
    unsigned char fv = 0;
    switch (K) {
    case SQRT: a_sqrt(m, m, &fl, &fh, &fv); break;
    case EXP: r_exp(m, m, &fl, &fh); break;
    case LOG:
        fv = (unsigned char)(m <= 0.0);
        r_log(m, m, &fl, &fh);
        break;
    case INV: a_inv(m, m, &fl, &fh); break;
    case SQ: a_sq(m, m, &fl, &fh); break;
    case SIN: r_sincos(m, m, 1, &fl, &fh); break;
    case COS: r_sincos(m, m, 0, &fl, &fh); break;
    case POWI: r_powi(m, m, (int64_t)cc, &fl, &fh); break;
    default: r_powc(m, m, cc, &fl, &fh, &fv); break; /* POWC */
    }
    a_deriv(K, cc, l, h, &dl, &dh);
    double alpha = 0.5 * dl + 0.5 * dh;
    double spread = mx(fabs(dh - alpha), fabs(alpha - dl));
    double dist = mx(h - m, m - l);
    double fc = 0.5 * fl + 0.5 * fh;
    double frad = mx(fh - fc, fc - fl);
    double shift = x0 - m;
    double aa = fabs(alpha);
    for (int j = 1; j <= d; ++j) tv[j] = alpha * x->v[j];
    tv[0] = fc + alpha * shift;
    double m_r = fabs(fc) + aa * (((fabs(shift) + fabs(x0)) + fabs(m)) + x->lin);
    double e = ((((frad + aa * x->e) + (spread * dist) * AF) + AU4 * m_r) * AF) + TINY;
    int bad = !(isfinite(e) && isfinite(tv[0]) && isfinite(alpha)) || fv;
    if (bad) {
        e = INFINITY;
        for (int j = 0; j <= d; ++j) tv[j] = 0.0;
    }
    *te = e;
}

/* affine.AffineEvaluator._mul */
static void a_mul(const AForm *x, const AForm *y, int d, double *tv, double *te) {
    double a0 = x->v[0], b0 = y->v[0];
    double ra = mn(x->lin + x->e, mx(x->hi - a0, a0 - x->lo) * AF + TINY);
    double rb = mn(y->lin + y->e, mx(y->hi - b0, b0 - y->lo) * AF + TINY);
    for (int j = 1; j <= d; ++j) tv[j] = a0 * y->v[j] + b0 * x->v[j];
    tv[0] = a0 * b0;
    double aa = fabs(a0), ab = fabs(b0);
    double m = (fabs(tv[0]) + aa * y->lin) + ab * x->lin;
    *te = ((((aa * y->e + ab * x->e) + ra * rb) + AU4 * m) * AF) + TINY;
}

/* affine._centred: the form of an interval, centre only */
static inline void a_centred(double lo, double hi, int d, double *tv, double *te) {
    int fin = isfinite(lo) && isfinite(hi);
    double m = fin ? 0.5 * lo + 0.5 * hi : 0.0;
    for (int j = 1; j <= d; ++j) tv[j] = 0.0;
    tv[0] = m;
    *te = fin ? mx(hi - m, m - lo) * AF + TINY : INFINITY;
}

/*
 * Runs the tape (the arrays of rnmpct_tape_run) on affine forms over N boxes of dimension
 * d (in_lo, in_hi: (N, d) row-major, finite); out_lo, out_hi, out_dom, out_sing: (N, n_out).
 * Returns 0, or 1 if the work vector could not be allocated.
 */
int rnmpct_affine_run(int n_steps, const int *op, const int *o, const int *a, const int *b,
                      const double *c, int n_work, long N, int d, const double *in_lo,
                      const double *in_hi, double *out_lo, double *out_hi,
                      unsigned char *out_dom, unsigned char *out_sing, int n_out) {
    size_t D1 = (size_t)d + 1, W = (size_t)(n_work > 0 ? n_work : 1);
    double *L = malloc(W * sizeof(double)), *H = malloc(W * sizeof(double));
    double *E = malloc(W * sizeof(double)), *LN = malloc(W * sizeof(double));
    double *V = malloc(W * D1 * sizeof(double));
    double *tv = malloc(D1 * sizeof(double)), *t2 = malloc(D1 * sizeof(double));
    unsigned char *FD = calloc(W, 1), *FS = calloc(W, 1);
    if (!L || !H || !E || !LN || !V || !tv || !t2 || !FD || !FS) {
        free(L); free(H); free(E); free(LN); free(V); free(tv); free(t2); free(FD); free(FS);
        return 1;
    }
    for (long i = 0; i < N; ++i) {
        const double *bl = in_lo + (size_t)i * d, *bh = in_hi + (size_t)i * d;
        for (int k = 0; k < n_steps; ++k) {
            int K = op[k];
            double cc = c[k];
            if (K == OUTPUT) {
                size_t q = (size_t)i * n_out + o[k];
                double lo = L[a[k]], hi = H[a[k]];
                out_lo[q] = lo != lo ? -INFINITY : lo;
                out_hi[q] = hi != hi ? INFINITY : hi;
                out_dom[q] = FD[a[k]];
                out_sing[q] = FS[a[k]];
                continue;
            }
            int s0 = o[k];
            double *vo = V + (size_t)s0 * D1;
            if (K == INPUT) {
                int col = a[k];
                double lo = bl[col], hi = bh[col];
                double cen = mn(mx(0.5 * lo + 0.5 * hi, lo), hi);
                double r = mx(hi - cen, cen - lo) * AF + TINY;
                for (size_t j = 0; j < D1; ++j) vo[j] = 0.0;
                vo[0] = cen;
                vo[1 + col] = r;
                L[s0] = lo; H[s0] = hi; E[s0] = 0.0; LN[s0] = r; FD[s0] = 0; FS[s0] = 0;
                continue;
            }
            if (K == CONST) {
                for (size_t j = 0; j < D1; ++j) vo[j] = 0.0;
                LN[s0] = 0.0; FS[s0] = 0; FD[s0] = 0;
                if (cc != cc) {
                    L[s0] = -INFINITY; H[s0] = INFINITY; E[s0] = INFINITY; FD[s0] = 1;
                } else if (isinf(cc)) {
                    L[s0] = cc > 0 ? 1.7976931348623157e308 : -INFINITY;
                    H[s0] = cc > 0 ? INFINITY : -1.7976931348623157e308;
                    E[s0] = INFINITY;
                } else {
                    vo[0] = cc; L[s0] = cc; H[s0] = cc; E[s0] = 0.0;
                }
                continue;
            }
            int two = K >= ADD && K <= POW;
            int ia = a[k], ib = two ? b[k] : a[k];
            AForm x = {L[ia], H[ia], E[ia], LN[ia], V + (size_t)ia * D1};
            AForm y = {L[ib], H[ib], E[ib], LN[ib], V + (size_t)ib * D1};
            double nlo, nhi, te = 0.0, lin = 0.0;
            unsigned char f = FD[ia] | FD[ib], s = FS[ia] | FS[ib];
            a_natural(K, cc, x.lo, x.hi, y.lo, y.hi, &nlo, &nhi, &f, &s);
            int aff = 1;
            switch (K) {
            case ADDC: case SUBC: case RSUBC:
                if (K == RSUBC) {
                    for (size_t j = 0; j < D1; ++j) tv[j] = -x.v[j];
                    tv[0] += cc;
                } else {
                    for (size_t j = 0; j < D1; ++j) tv[j] = x.v[j];
                    tv[0] += K == ADDC ? cc : -cc;
                }
                te = (x.e + AU4 * fabs(tv[0])) * AF + TINY;
                break;
            case TWICE:
                for (size_t j = 0; j < D1; ++j) tv[j] = 2.0 * x.v[j];
                te = 2.0 * x.e;
                break;
            case MULC: case DIVC: {
                double fc;
                if (K == DIVC) {
                    for (size_t j = 0; j < D1; ++j) tv[j] = x.v[j] / cc;
                    fc = 1.0 / fabs(cc);
                } else {
                    for (size_t j = 0; j < D1; ++j) tv[j] = x.v[j] * cc;
                    fc = fabs(cc);
                }
                double m = fabs(tv[0]) + a_linsum(tv, d);
                te = ((x.e * fc) * AF + AU4 * m) * AF + TINY;
                break;
            }
            case ASSIGN:
                for (size_t j = 0; j < D1; ++j) tv[j] = x.v[j];
                te = x.e;
                break;
            case ADD: case SUB: {
                if (K == ADD) for (size_t j = 0; j < D1; ++j) tv[j] = x.v[j] + y.v[j];
                else for (size_t j = 0; j < D1; ++j) tv[j] = x.v[j] - y.v[j];
                double m = fabs(tv[0]) + a_linsum(tv, d);
                te = ((x.e + y.e) + AU4 * m) * AF + TINY;
                break;
            }
            case MUL: a_mul(&x, &y, d, tv, &te); break;
            case DIV: {
                AForm iy;
                double ie;
                a_unary(INV, 0.0, &y, d, t2, &ie);
                a_inv(y.lo, y.hi, &iy.lo, &iy.hi);
                iy.e = ie;
                iy.lin = a_linsum(t2, d);
                iy.v = t2;
                a_mul(&x, &iy, d, tv, &te);
                break;
            }
            case RDIVC: {
                double e0;
                a_unary(INV, 0.0, &x, d, tv, &e0);
                for (size_t j = 0; j < D1; ++j) tv[j] = tv[j] * cc;
                double m = fabs(tv[0]) + a_linsum(tv, d);
                te = ((e0 * fabs(cc)) * AF + AU4 * m) * AF + TINY;
                break;
            }
            case NEG:
                for (size_t j = 0; j < D1; ++j) tv[j] = -x.v[j];
                te = x.e;
                break;
            case SQRT: case EXP: case LOG: case INV: case SQ: case SIN: case COS:
                a_unary(K, 0.0, &x, d, tv, &te);
                break;
            case POWI: a_unary(POWI, cc, &x, d, tv, &te); break;
            case POWC:
                if (isfinite(cc) && cc == floor(cc) && cc > 0.0) a_unary(POWC, cc, &x, d, tv, &te);
                else aff = 0;
                break;
            default: aff = 0; break;
            }
            if (aff) lin = a_linsum(tv, d);
            else a_centred(nlo, nhi, d, tv, &te);
            /* affine.AffineEvaluator._step: the natural interval ∩ the form's range */
            double x0 = tv[0], rad = (lin + te) * AF;
            double alo = ndn(x0 - rad), ahi = nup(x0 + rad);
            int ok = isfinite(alo) && isfinite(ahi);
            double lo = ok ? mx(nlo, alo) : nlo, hi = ok ? mn(nhi, ahi) : nhi;
            int empty = lo > hi;
            if (empty) { lo = nlo; hi = nhi; }
            if (lo != lo) lo = -INFINITY;
            if (hi != hi) hi = INFINITY;
            if (!ok || empty) {
                a_centred(lo, hi, d, tv, &te);
                lin = 0.0;
            }
            for (size_t j = 0; j < D1; ++j) vo[j] = tv[j];
            L[s0] = lo; H[s0] = hi; E[s0] = te; LN[s0] = lin; FD[s0] = f; FS[s0] = s;
        }
    }
    free(L); free(H); free(E); free(LN); free(V); free(tv); free(t2); free(FD); free(FS);
    return 0;
}
"""

#: The C source: the interval rules of :data:`.native.C_SOURCE` and ``rnmpct_affine_run``.
AFFINE_SOURCE = native.C_SOURCE + _AFFINE_C

_Result = tuple[FloatArray, FloatArray, BoolArray, BoolArray]


@functools.cache
def affine_library() -> ctypes.CDLL | None:
    """The compiled affine interpreter (built on first use, cached on disk), or ``None``
    without a C compiler, on a build or load failure, or when it does not reproduce the
    numpy interpreter bit for bit on the correctly rounded rules (:func:`_exact_check`; the
    library-function rules are checked apart, :func:`affine_libm_ok`).

    Returns
    -------
    ctypes.CDLL or None
        Its function ``rnmpct_affine_run``; ctypes releases the GIL during the call.
    """
    cc = c_compiler()
    if cc is None:
        return None
    lib = native._library_path(cc, AFFINE_SOURCE, "rnmpct_affine")
    if not lib.exists() and not native._build(lib, cc, source=AFFINE_SOURCE):
        return None
    try:
        dll = ctypes.CDLL(str(lib))
        fn = dll.rnmpct_affine_run
    except (OSError, AttributeError):
        return None
    fn.restype = ctypes.c_int
    fn.argtypes = [
        ctypes.c_int,
        *([ctypes.c_void_p] * 5),
        ctypes.c_int,
        ctypes.c_long,
        ctypes.c_int,
        *([ctypes.c_void_p] * 6),
        ctypes.c_int,
    ]
    return dll if _exact_check(dll) else None


@functools.cache
def affine_libm_ok() -> bool:
    """Whether the compiled affine interpreter is there and its library-function rules
    (:data:`.native.LIBM_KINDS`) pass their self-check (:func:`_libm_check`); otherwise
    tapes holding them keep the numpy interpreter (the other tapes still run in C).

    Returns
    -------
    bool
    """
    dll = affine_library()
    return dll is not None and _libm_check(dll)


def affine_check_function() -> ca.Function:
    """An SX function whose tape uses every correctly rounded rule of the affine C
    interpreter, on ten inputs (so that the sums of the linear parts take numpy's
    eight-accumulator path), for the self-check of :func:`affine_library` and the tests.

    Returns
    -------
    casadi.Function
        ``x`` (10) -> one output of 31 entries.
    """
    x = ca.SX.sym("x", 10)
    x0, x1, x2 = x[0], x[1], x[2]
    s = ca.sum1(x[3:]) * 0.25
    inf = ca.SX(np.inf)
    p = x0 * x1 - x1 * x2 + s
    terms = [
        x0 + 1.5,
        2.5 * x1 - x1 * 2.5,
        -3.0 * x2 + s,
        x0 + x0,
        x1 - 0.7,
        0.3 - x2,
        x0 / 4.0 + x1 / -3.0,
        2.0 / (x2 + 3.0),
        -2.0 / x0,
        0.0 / x1,
        0.0 * x2,
        -x1 + p,
        (x2 - x0) * (x2 - x0),
        ca.sqrt(x0 * x0 + 1.0 + s * s),
        ca.sqrt(x1),
        ca.fabs(x1 - x2) + ca.sign(x2),
        1.0 / (x0 + 2.5),
        p * p - x0 * p,
        p / (x1 * x1 + 0.5),
        x1 / x0,
        ca.fmin(x0, x2) + ca.fmax(x1, p),
        ca.sqrt(x0 * x1 + x2 * x2) / (x0 - x2),
        x0 * inf,
        x1 - inf,
        ca.fabs(x0 * x1) * ca.sign(x0 - x1),
        (x0 + s) * (x0 + s) * (x0 + s),
        x1 * x1 * x1 * x1 - 2.0 * x1 * x1,
        (1.0 + x2 * 0.1) / (2.0 - x0 * 0.1) * (x0 * s - x1),
        ca.SX(np.nan) + x0,
        p - p,
        -(x0 * x1) * s,
    ]
    return ca.Function("affine_check", [x], [ca.vertcat(*terms)])


def affine_libm_check_function() -> ca.Function:
    """An SX function whose tape uses every library-function rule of the affine C
    interpreter (:data:`.native.LIBM_KINDS`), for the self-check of
    :func:`affine_libm_ok` and the tests.

    Returns
    -------
    casadi.Function
        ``x`` (3) -> one output of 19 entries.
    """
    x = ca.SX.sym("x", 3)
    x0, x1, x2 = x[0], x[1], x[2]
    terms = [
        ca.exp(x0) * x1,
        ca.exp(-2.5 * x1 + x0 * x2),
        ca.log(x1) + x0,
        ca.log(x0 * x0 + 0.5 + x1),
        x0**3 - x1,
        x1**-3,
        x2 * x2 * x2 * x2 * x2,
        x0**2.5,
        ca.power(x0, x1),
        ca.exp(ca.log(x2) * 0.5) / (1.0 + x0 * x0),
        x0 * ca.exp(-x1 / (x2 * x2 + 1.0)),
        ca.sin(x0) + ca.cos(x1 * x2),
        ca.sin(3.0 * x2) * ca.cos(x0 - x1),
        ca.power(x0 + x1, ca.SX(2.0)) + ca.power(x2, ca.SX(3.0)),
        ca.exp(x0) - x0,
        ca.log(x1 * x1 + 3.0) - 0.3 * x1,
        ca.sin(x0) - x0 + ca.cos(x2) * x2,
        (x0 + 2.0) ** 3 - x0 * x0 * x0,
        ca.sqrt(x1 * x1 + 1.0) * ca.exp(-x1),
    ]
    return ca.Function("affine_libm_check", [x], [ca.vertcat(*terms)])


def check_boxes(rng: np.random.Generator, n: int, k: int) -> tuple[FloatArray, FloatArray]:
    """Random finite boxes with zeros, signed zeros, subnormals, points and sign changes.

    Parameters
    ----------
    rng : numpy.random.Generator
        The random numbers.
    n, k : int
        Boxes and their dimension.

    Returns
    -------
    tuple of numpy.ndarray
        ``lo``, ``hi``, shape (n, k), ``lo <= hi``.
    """
    pool = np.array([0.0, -0.0, 1.0, -1.0, 2.5, -3.0, 1e-310, -1e-310, 1e-3, 7.0])
    lo = rng.uniform(-2.0, 2.0, (n, k))
    lo = np.where(rng.random(lo.shape) < 0.3, rng.choice(pool, lo.shape), lo)
    width = rng.exponential(1.0, lo.shape) * 10.0 ** rng.integers(-8, 1, lo.shape)
    hi = lo + np.where(rng.random(lo.shape) < 0.2, 0.0, width)
    return lo, hi


def _check_run(dll: ctypes.CDLL, fun: ca.Function, seed: int) -> tuple[_Result | None, _Result]:
    """The C and the numpy interpreter's results of ``fun`` on random boxes."""
    from .affine import AffineEvaluator

    ev = AffineEvaluator(fun)
    lo, hi = check_boxes(np.random.default_rng(seed), 512, ev.d)
    tape = AffineTape.of(ev.tape, gate=False)
    got = None if tape is None else tape.run(dll, lo, hi)
    r = ev.evaluate_flat_detailed(lo, hi, native=False)
    return got, (r.lo, r.hi, r.domain, r.singular)


def _exact_check(dll: ctypes.CDLL) -> bool:
    """The kernel reproduces the numpy interpreter bit for bit on a tape using every
    correctly rounded rule (:func:`affine_check_function`: bounds, domain and singularity
    flags, on random boxes, :func:`check_boxes`)."""
    got, want = _check_run(dll, affine_check_function(), 2468)
    return got is not None and all(
        np.array_equal(g.view(np.uint8), w.view(np.uint8)) for g, w in zip(got, want, strict=True)
    )


def _libm_check(dll: ctypes.CDLL) -> bool:
    """On a tape using every library-function rule (:func:`affine_libm_check_function`) the
    kernel has the numpy interpreter's flags and infinite bounds, its finite bounds within
    :data:`.native.LIBM_ULPS` floats (:func:`.native.libm_agrees`), and contains CasADi's
    values at sampled points of the boxes."""
    fun = affine_libm_check_function()
    got, want = _check_run(dll, fun, 97531)
    lo, hi = check_boxes(np.random.default_rng(97531), 512, 3)
    return (
        got is not None
        and native.libm_agrees(got, want)
        and native._contains_points(fun, got, lo, hi, np.random.default_rng(8642))
    )


class AffineTape:
    """A decoded tape in the arrays of the affine C interpreter (those of
    :class:`.native.NativeTape`).

    Parameters
    ----------
    tape : NativeTape
        The arrays (opcodes, slots, constants, sizes).
    """

    def __init__(self, tape: native.NativeTape) -> None:
        self.tape = tape

    @classmethod
    def of(cls, ev: object, gate: bool = True) -> AffineTape | None:
        """The tape of an :class:`~.interval.IntervalEvaluator` of one input, or ``None`` if
        it has several inputs, holds an instruction outside :data:`.native.NATIVE_KINDS`,
        or one of :data:`.native.LIBM_KINDS` while those rules failed their self-check
        (:func:`affine_libm_ok`).

        Parameters
        ----------
        ev : IntervalEvaluator
            The evaluator (its ``native_steps()``).
        gate : bool
            Ask :func:`affine_libm_ok` for a tape with library functions (False: the
            self-checks themselves).
        """
        if ev.n_in != 1:  # type: ignore[attr-defined]
            return None
        tape = native.NativeTape.of(ev, gate=False)
        if tape is None:
            return None
        if gate:
            libm = {i for i, name in enumerate(native._OPCODE_NAMES) if name in native.LIBM_KINDS}
            if np.isin(tape.op, list(libm)).any() and not affine_libm_ok():
                return None
        return cls(tape)

    def run(self, dll: ctypes.CDLL, lo: FloatArray, hi: FloatArray) -> _Result | None:
        """Evaluate N boxes.

        Parameters
        ----------
        dll : ctypes.CDLL
            :func:`affine_library`.
        lo, hi : numpy.ndarray
            Shape (N, d): the boxes (finite; checked by the caller).

        Returns
        -------
        tuple of numpy.ndarray or None
            ``lo``, ``hi`` (N, n_out), ``domain``, ``singular`` (N, n_out, bool); ``None``
            if the kernel could not allocate its work vector.
        """
        t = self.tape
        lo = np.ascontiguousarray(lo, dtype=np.float64)
        hi = np.ascontiguousarray(hi, dtype=np.float64)
        n = lo.shape[0]
        olo = np.zeros((n, t.n_out))
        ohi = np.zeros((n, t.n_out))
        dom = np.zeros((n, t.n_out), dtype=np.bool_)
        sing = np.zeros((n, t.n_out), dtype=np.bool_)
        rc = dll.rnmpct_affine_run(
            int(t.op.size),
            t.op.ctypes.data,
            t.out.ctypes.data,
            t.a.ctypes.data,
            t.b.ctypes.data,
            t.c.ctypes.data,
            int(t.n_work),
            int(n),
            int(t.n_in),
            lo.ctypes.data,
            hi.ctypes.data,
            olo.ctypes.data,
            ohi.ctypes.data,
            dom.ctypes.data,
            sing.ctypes.data,
            int(t.n_out),
        )
        if rc != 0:
            return None
        return olo, ohi, dom, sing
