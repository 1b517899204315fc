"""A compiled tape interpreter for :class:`~.interval.IntervalEvaluator`: the same interval
rules, in C (bit for bit for the correctly rounded ones).

The numpy interpreter (``IntervalEvaluator._run``) walks the tape in Python and calls a
few numpy functions per instruction over all N boxes; on the terminal certificates that is
about 30 ns per box and instruction, most of it Python and ``nextafter`` passes. This
module holds a small C interpreter of the same decoded tape (:data:`C_SOURCE`): one call
evaluates all N boxes, in blocks of :data:`BLOCK` boxes so that the work vector of a block
stays in cache, each instruction a tight loop over the block.

The rules
---------
The C interpreter runs the instructions of :data:`NATIVE_KINDS`: ``+ − · /`` and ``sqrt``
(correctly rounded), the constant forms, ``neg``, ``sq``, ``fabs``, ``sign``, ``inv``,
``fmin``, ``fmax``, inputs, constants, outputs, and the library-function rules of
:data:`LIBM_KINDS`: ``exp``, ``log``, integer powers ``x^n`` (``powi``), real constant
powers ``x^c`` (``powc``), ``x^y = exp(y log x)`` (``pow``), ``sin`` and ``cos``: every
instruction of the corpus plants' tapes. A tape holding any other instruction (``tan``,
``tanh``, ``if_else``, ...) keeps the numpy interpreter. Each C rule
performs the numpy rule's operations in the same order, with

* ``nextafter`` done on the bit pattern exactly as ``numpy.nextafter`` (checked on load);
* ``numpy.minimum`` / ``numpy.maximum`` as ``(a < b || a ≠ a) ? a : b`` /
  ``(a > b || a ≠ a) ? a : b`` (NaN propagates; of two equal values the second, as numpy
  does for signed zeros);
* the domain and singularity flags of every work slot or-ed as the numpy interpreter does.

Soundness of the library functions: ``exp``, ``log``, ``pow``, ``sin``, ``cos`` are libm's,
which is not correctly rounded (glibc documents at most 1 ulp for each on x86_64; numpy may
call its own SIMD versions instead, of similar accuracy). As in the numpy rules, a monotone
function is evaluated at the interval's endpoints (``x^n`` of even ``n`` at ``mig`` and
``mag``; ``sin`` and ``cos`` at the endpoints, their extrema ±1 where a multiple of π/2 of
the right residue may lie inside, with a relative margin of 10⁻¹² on the multiples) and
the result is widened by a relative ``2⁻⁴⁹`` (at least 8 ulps; ``(n + 8)·2⁻⁵²`` for ``x^n``,
which also covers CasADi's repeated squaring) plus an absolute ``2⁻¹⁰²¹`` (subnormal results),
then rounded outward by one ulp: both libm's and numpy's value of each endpoint and the
exact one lie inside. Domains as in numpy: ``log`` and real powers of a negative part of
the interval are flagged and bounded on the part inside the domain, poles (``log``, ``pow``
at 0, ``x^c`` of ``c < 0`` over an interval containing 0) flagged singular.

Checked on load
---------------
The library is compiled without floating-point contraction and without fast-math
(``-ffp-contract=off``, :data:`CFLAGS`), so the compiler keeps every operation as
written. After loading, on random boxes (with zeros, infinities and signed zeros among the
inputs) the kernel must reproduce the numpy interpreter bit for bit on a test tape that uses
every correctly rounded rule (:func:`check_function`: bounds, domain and singularity flags),
otherwise it is not used (:func:`native_library`). On a test tape that uses every
library-function rule (:func:`libm_check_function`) it must have the numpy interpreter's
flags and infinite bounds, finite bounds within :data:`LIBM_ULPS` floats of numpy's
(:func:`libm_agrees`), and contain CasADi's values at sampled points of the boxes; otherwise
tapes with library functions keep the numpy interpreter (:func:`libm_rules_ok`), the others
still run in C. Hence the certificates of tapes
without library functions do not depend on whether a C compiler is present: without one
(or when the check fails) every tape runs in numpy, with the same values. Tapes with
library functions give the same certificate run to run and under any load on one machine
(libm is deterministic, the blocks do not change a box's value) and, where libm and numpy
call the same functions (as on this x86-64 build without AVX-512), the numpy values bit for
bit; elsewhere the two may differ by an ulp of a library value, both sound.

Cache: the library is built once per machine (about 3 s), in the cache directory of the
controller's compiled functions (``$RNMPCT_CACHE_DIR``, else ``$XDG_CACHE_HOME/rnmpct``,
else ``~/.cache/rnmpct``), under a name derived from the SHA-256 of the
source, the compiler and its flags (written atomically: concurrent processes may race,
with the same content).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np
import numpy.typing as npt

from .._build import c_compiler, cache_dir
from .rounding import BoolArray, FloatArray

__all__ = [
    "BLOCK",
    "CFLAGS",
    "C_SOURCE",
    "LIBM_KINDS",
    "LIBM_ULPS",
    "NATIVE_KINDS",
    "NativeTape",
    "check_function",
    "libm_agrees",
    "libm_check_function",
    "libm_rules_ok",
    "native_library",
    "ulp_distance",
]

#: Boxes per block of the C interpreter (the block's work vector: ``n_work·BLOCK·18`` bytes).
BLOCK = 128

#: Compiler flags: IEEE semantics kept (no contraction into FMA, no fast-math).
CFLAGS = ("-O3", "-ffp-contract=off", "-fno-math-errno", "-fPIC", "-shared")

# the opcode names, in the order of the C enum of :data:`C_SOURCE`
_OPCODE_NAMES = (
    "addc",
    "mulc",
    "twice",
    "subc",
    "rsubc",
    "divc",
    "rdivc",
    "assign",
    "neg",
    "sq",
    "sqrt",
    "fabs",
    "sign",
    "inv",
    "exp",
    "log",
    "powi",
    "powc",
    "sin",
    "cos",
    "add",
    "sub",
    "div",
    "mul",
    "fmin",
    "fmax",
    "pow",
    "input",
    "const",
    "output",
)

#: Names of the instructions the C interpreter runs (the constant forms of the decoded
#: tape, the unary and binary rules by the name of their numpy rule).
NATIVE_KINDS: frozenset[str] = frozenset(_OPCODE_NAMES)

#: The instructions whose rule calls libm (``exp``, ``log``, ``pow``): not correctly rounded,
#: so the C and numpy results may differ by an ulp of the library value (both are sound).
LIBM_KINDS: frozenset[str] = frozenset({"exp", "log", "powi", "powc", "pow", "sin", "cos"})

#: The largest distance in floats between the C and the numpy interpreter's bounds that
#: the self-check accepts on a tape with library functions (:func:`libm_agrees`): numpy may
#: use its own SIMD ``exp``/``log`` (AVX-512 builds), a few ulps from glibc's, and ``pow``'s
#: ``exp(y log x)`` multiplies the ulps of ``log`` by ``|y log x|`` (up to about 8 on the
#: check's boxes). Soundness rests on the widening and the containment check, not on this.
LIBM_ULPS = 32

C_SOURCE = r"""
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

enum { ADDC, MULC, TWICE, SUBC, RSUBC, DIVC, RDIVC, ASSIGN, NEG, SQ, SQRT, FABS, SIGN,
       INV, EXP, LOG, POWI, POWC, SIN, COS, ADD, SUB, DIV, MUL, FMIN, FMAX, POW, INPUT, CONST,
       OUTPUT };

/* the widening of a library function's result (interval._dn_lib / _up_lib) */
#define REL 0x1p-49
#define TINY 0x1p-1021

/* numpy.nextafter(x, +inf), bit for bit, without branches (as rounding.up): +inf -> MAX,
 * -0 -> +0 (same successors), then the integer successor of the pattern: +1 for x >= +0,
 * -1 (magnitude one smaller) for x < 0; a NaN stays a NaN */
static inline double nup(double x) {
    int64_t i;
    double y = x > 1.7976931348623157e308 ? 1.7976931348623157e308 : x;
    y = y + 0.0;
    memcpy(&i, &y, 8);
    i += i < 0 ? -1 : 1;
    memcpy(&y, &i, 8);
    return y;
}
/* numpy.nextafter(x, -inf) = -nextafter(-x, +inf) */
static inline double ndn(double x) { return -nup(-x); }
/* numpy.minimum / numpy.maximum: NaN propagates; of equal values the second */
static inline double mn(double a, double b) { return (a < b || a != a) ? a : b; }
static inline double mx(double a, double b) { return (a > b || a != a) ? a : b; }
/* numpy.fmin / numpy.fmax: NaN ignored (only used before rounding: zeros' sign moot) */
static inline double fmn(double a, double b) { return (a < b || b != b) ? a : b; }
static inline double fmx(double a, double b) { return (a > b || b != b) ? a : b; }
/* rounding.mig, rounding.mag */
static inline double mig(double l, double h) { return l > 0.0 ? l : (h < 0.0 ? -h : 0.0); }
static inline double mag(double l, double h) { return mx(-l, h); }
static inline double sgn(double x) {
    return x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : (x == 0.0 ? 0.0 : x));
}

/* interval._dn_rel / _up_rel: a library result x widened by rel |x| + TINY, then one ulp */
static inline double dnrel(double x, double rel) { return ndn(x * (1.0 - rel * sgn(x)) - TINY); }
static inline double uprel(double x, double rel) { return nup(x * (1.0 + rel * sgn(x)) + TINY); }

/* the library-function rules (interval._exp, _log, _powi, _powc, _pow), the same operations
 * in the same order; exp, log, pow are libm's (within REL = 2^-49, at least 8 ulps, of the
 * exact value: glibc documents at most 1-2 ulps) */
static inline void r_exp(double xl, double xh, double *lo, double *hi) {
    *lo = mx(dnrel(exp(xl), REL), 0.0);
    *hi = uprel(exp(xh), REL);
}
static inline void r_log(double xl, double xh, double *lo, double *hi) {
    double l = dnrel(log(mx(xl, 0.0)), REL);
    double h = uprel(log(mx(xh, 0.0)), REL);
    *lo = l;
    *hi = mx(h, l);
}
/* x^n, n >= 1: widened by (n + 8) ulps of 1 (CasADi's repeated squaring and pow) */
static inline void r_powi(double xl, double xh, int64_t n, double *lo, double *hi) {
    double rel = (double)(n + 8) * 0x1p-52, e = (double)n;
    if (n % 2 == 0) {
        double mi = mig(xl, xh), ma = mag(xl, xh);
        *lo = mx(dnrel(pow(mi, e), rel), 0.0);
        *hi = uprel(pow(ma, e), rel);
    } else {
        *lo = dnrel(pow(xl, e), rel);
        *hi = uprel(pow(xh, e), rel);
    }
}
/* x^c for a finite constant c; *f: the domain flag (x < 0, or x <= 0 for c < 0, for a
 * non-integer c) */
static inline void r_powc(double xl, double xh, double c, double *lo, double *hi,
                          unsigned char *f) {
    if (c == 0.0) { *lo = 1.0; *hi = 1.0; return; }
    if (c == 1.0) { *lo = xl; *hi = xh; return; }
    if (c == 2.0) {
        double mi = mig(xl, xh), ma = mag(xl, xh);
        *lo = mx(ndn(mi * mi), 0.0);
        *hi = nup(ma * ma);
        return;
    }
    if (c == floor(c) && fabs(c) < 0x1p53) {
        int64_t n = (int64_t)c;
        if (n > 0) { r_powi(xl, xh, n, lo, hi); return; }
        double pl, ph;
        r_powi(xl, xh, -n, &pl, &ph);
        int z = (pl <= 0.0) && (ph >= 0.0);
        *lo = z ? -INFINITY : ndn(1.0 / ph);
        *hi = z ? INFINITY : nup(1.0 / pl);
        return;
    }
    double bl = mx(xl, 0.0), bh = mx(xh, 0.0), l, h;
    if (c > 0.0) {
        *f |= (unsigned char)(xl < 0.0);
        l = mx(dnrel(pow(bl, c), REL), 0.0);
        h = uprel(pow(bh, c), REL);
    } else {
        *f |= (unsigned char)(xl <= 0.0);
        l = mx(dnrel(pow(bh, c), REL), 0.0);
        h = uprel(pow(bl, c), REL);
    }
    *lo = l;
    *hi = mx(h, l);
}
/* numpy.mod(b - r, 4.0) >= 0 (npy_divmod: fmod, moved into [0, 4)), then
 * interval._has_residue: an integer = r mod 4 lies in [a, b] */
static inline int has_res(double a, double b, double r) {
    double md = fmod(b - r, 4.0);
    if (md != 0.0) {
        if (md < 0.0) md += 4.0;
    } else {
        md = 0.0;
    }
    return (b - md) >= a;
}
/* interval._sincos: sin (rmax 1, rmin 3) or cos (rmax 0, rmin 2) over [xl, xh] in units of
 * pi/2 (interval._trig_setup: HALF_PI the double nearest pi/2, eps 1e-12 relative) */
static inline void r_sincos(double xl, double xh, int is_sin, double *lo, double *hi) {
    const double HALF_PI = 1.5707963267948966, TWO_PI_DN = 6.283185307179585;
    double fl = is_sin ? sin(xl) : cos(xl), fh = is_sin ? sin(xh) : cos(xh);
    double l = dnrel(mn(fl, fh), REL), h = uprel(mx(fl, fh), REL);
    double tl = xl / HALF_PI, th = xh / HALF_PI;
    double eps = 1e-12 * (1.0 + mx(fabs(tl), fabs(th)));
    double a = ceil(tl - eps), b = floor(th + eps);
    int trivial = !isfinite(xl) || !isfinite(xh) || (mx(fabs(xl), fabs(xh)) > 1048576.0) ||
                  ((xh - xl) >= TWO_PI_DN);
    int has_max = has_res(a, b, is_sin ? 1.0 : 0.0) || trivial;
    int has_min = has_res(a, b, is_sin ? 3.0 : 2.0) || trivial;
    h = has_max ? 1.0 : mn(h, 1.0);
    l = has_min ? -1.0 : mx(l, -1.0);
    *lo = l != l ? -INFINITY : l;
    *hi = h != h ? INFINITY : h;
}
/* x^y = exp(y log x) for intervals x >= 0 (flagged otherwise), y */
static inline void r_pow(double xl, double xh, double yl, double yh, double *lo,
                         double *hi) {
    double ll, lh;
    r_log(mx(xl, 0.0), mx(xh, 0.0), &ll, &lh);
    double p1 = yl * ll, p2 = yl * lh, p3 = yh * ll, p4 = yh * lh;
    double ml = fmn(fmn(p1, p2), fmn(p3, p4)), mh = fmx(fmx(p1, p2), fmx(p3, p4));
    if (ml != ml) { ml = 0.0; mh = 0.0; }
    double l, h;
    r_exp(ndn(ml), nup(mh), &l, &h);
    *lo = l != l ? -INFINITY : l;
    *hi = h != h ? INFINITY : h;
}

/*
 * Runs the tape over N boxes. Steps: op[k], o[k] (work slot; for OUTPUT the output
 * column), a[k] (work slot; for INPUT the input column), b[k], c[k] (constant).
 * in_lo, in_hi: (N, n_in) row-major; out_lo, out_hi, out_dom, out_sing: (N, n_out),
 * zero-initialised by the caller. track: compute the singularity flags.
 * Returns 0, or 1 if the work vector could not be allocated.
 */
int rnmpct_tape_run(int n_steps, const int *op, const int *o, const int *a, const int *b,
                    const double *c, int n_work, long N, int block,
                    const double *in_lo, const double *in_hi, int n_in,
                    double *out_lo, double *out_hi, unsigned char *out_dom,
                    unsigned char *out_sing, int n_out, int track) {
    size_t W = (size_t)n_work * (size_t)block;
    double *wl = malloc(W * sizeof(double));
    double *wh = malloc(W * sizeof(double));
    unsigned char *wf = calloc(W, 1);
    unsigned char *ws = calloc(W, 1);
    if (!wl || !wh || !wf || !ws) { free(wl); free(wh); free(wf); free(ws); return 1; }
    for (long i0 = 0; i0 < N; i0 += block) {
        int B = (int)((N - i0) < block ? (N - i0) : block);
        for (int k = 0; k < n_steps; ++k) {
            int K = op[k];
            double cc = c[k];
            if (K == OUTPUT) {
                const double *sl = wl + (size_t)a[k] * block, *sh = wh + (size_t)a[k] * block;
                const unsigned char *sf = wf + (size_t)a[k] * block;
                const unsigned char *ss = ws + (size_t)a[k] * block;
                for (int j = 0; j < B; ++j) {
                    size_t e = (size_t)(i0 + j) * n_out + o[k];
                    out_lo[e] = sl[j];
                    out_hi[e] = sh[j];
                    out_dom[e] = sf[j];
                    if (track) out_sing[e] = ss[j];
                }
                continue;
            }
            double *dl = wl + (size_t)o[k] * block, *dh = wh + (size_t)o[k] * block;
            unsigned char *df = wf + (size_t)o[k] * block, *ds = ws + (size_t)o[k] * block;
            if (K == INPUT) {
                for (int j = 0; j < B; ++j) {
                    size_t e = (size_t)(i0 + j) * n_in + a[k];
                    dl[j] = in_lo[e];
                    dh[j] = in_hi[e];
                    df[j] = 0;
                    ds[j] = 0;
                }
                continue;
            }
            if (K == CONST) {
                double lo = cc, hi = cc;
                unsigned char f = 0;
                if (cc != cc) { lo = -INFINITY; hi = INFINITY; f = 1; }
                else if (cc == INFINITY) { lo = 1.7976931348623157e308; }
                else if (cc == -INFINITY) { hi = -1.7976931348623157e308; }
                for (int j = 0; j < B; ++j) { dl[j] = lo; dh[j] = hi; df[j] = f; ds[j] = 0; }
                continue;
            }
            const double *al = wl + (size_t)a[k] * block, *ah = wh + (size_t)a[k] * block;
            const unsigned char *af = wf + (size_t)a[k] * block;
            const unsigned char *as = ws + (size_t)a[k] * block;
            int two = K >= ADD && K <= POW;
            const double *bl = two ? wl + (size_t)b[k] * block : al;
            const double *bh = two ? wh + (size_t)b[k] * block : ah;
            const unsigned char *bf = two ? wf + (size_t)b[k] * block : af;
            const unsigned char *bs = two ? ws + (size_t)b[k] * block : as;
            /* one loop per rule: the rule's operations on box j of the block */
#define RULE(...)                                                                    \
    for (int j = 0; j < B; ++j) {                                                    \
        double xl = al[j], xh = ah[j], yl = bl[j], yh = bh[j], lo, hi;               \
        unsigned char f = af[j] | bf[j], s = as[j] | bs[j];                           \
        (void)yl; (void)yh;                                                          \
        __VA_ARGS__                                                                  \
        dl[j] = lo; dh[j] = hi; df[j] = f; ds[j] = s;                                \
    }                                                                                \
    break;
            switch (K) {
            case ADDC: RULE(lo = ndn(xl + cc); hi = nup(xh + cc);)
            case MULC:
                if (cc > 0.0) { RULE(lo = ndn(xl * cc); hi = nup(xh * cc);) }
                else if (cc == 0.0) { RULE(lo = 0.0; hi = 0.0;) }
                else { RULE(lo = ndn(xh * cc); hi = nup(xl * cc);) }
                break;
            case TWICE: RULE(lo = ndn(2.0 * xl); hi = nup(2.0 * xh);)
            case SUBC: RULE(lo = ndn(xl - cc); hi = nup(xh - cc);)
            case RSUBC: RULE(lo = ndn(cc - xh); hi = nup(cc - xl);)
            case DIVC:
                if (cc > 0.0) { RULE(lo = ndn(xl / cc); hi = nup(xh / cc);) }
                else { RULE(lo = ndn(xh / cc); hi = nup(xl / cc);) }
                break;
            case RDIVC:
                RULE({
                    int z = (xl <= 0.0) && (xh >= 0.0);
                    double q1, q2;
                    if (cc >= 0.0) { q1 = cc / xh; q2 = cc / xl; }
                    else { q1 = cc / xl; q2 = cc / xh; }
                    if (cc == 0.0) { q1 = 0.0; q2 = 0.0; }
                    else { q1 = ndn(q1); q2 = nup(q2); }
                    lo = z ? -INFINITY : q1;
                    hi = z ? INFINITY : q2;
                    s |= (unsigned char)z;
                })
            case ASSIGN: RULE(lo = xl; hi = xh;)
            case NEG: RULE(lo = -xh; hi = -xl;)
            case SQ:
                RULE({
                    double mi = mig(xl, xh), ma = mag(xl, xh);
                    lo = mx(ndn(mi * mi), 0.0);
                    hi = nup(ma * ma);
                })
            case SQRT:
                RULE({
                    f |= (unsigned char)(xl < 0.0);
                    lo = mx(ndn(sqrt(mx(xl, 0.0))), 0.0);
                    hi = nup(sqrt(mx(xh, 0.0)));
                })
            case FABS: RULE(lo = mig(xl, xh); hi = mag(xl, xh);)
            case SIGN: RULE(lo = sgn(xl); hi = sgn(xh);)
            case INV:
                RULE({
                    int z = (xl <= 0.0) && (xh >= 0.0);
                    lo = z ? -INFINITY : ndn(1.0 / xh);
                    hi = z ? INFINITY : nup(1.0 / xl);
                    s |= (unsigned char)z;
                })
            case EXP: RULE(r_exp(xl, xh, &lo, &hi);)
            case LOG:
                RULE({
                    f |= (unsigned char)(xl <= 0.0);
                    s |= (unsigned char)(xl <= 0.0);
                    r_log(xl, xh, &lo, &hi);
                })
            case POWI: RULE(r_powi(xl, xh, (int64_t)cc, &lo, &hi);)
            case POWC:
                RULE({
                    r_powc(xl, xh, cc, &lo, &hi, &f);
                    if (cc < 0.0) s |= (unsigned char)((xl <= 0.0) && (xh >= 0.0));
                })
            case SIN: RULE(r_sincos(xl, xh, 1, &lo, &hi);)
            case COS: RULE(r_sincos(xl, xh, 0, &lo, &hi);)
            case POW:
                RULE({
                    f |= (unsigned char)(xl < 0.0);
                    s |= (unsigned char)(xl <= 0.0);
                    r_pow(xl, xh, yl, yh, &lo, &hi);
                })
            case ADD: RULE(lo = ndn(xl + yl); hi = nup(xh + yh);)
            case SUB: RULE(lo = ndn(xl - yh); hi = nup(xh - yl);)
            case DIV:
                RULE({
                    int z = (yl <= 0.0) && (yh >= 0.0);
                    double q1 = xl / yl, q2 = xl / yh, q3 = xh / yl, q4 = xh / yh;
                    lo = mn(mn(q1, q2), mn(q3, q4));
                    hi = mx(mx(q1, q2), mx(q3, q4));
                    if (lo != lo) lo = -INFINITY;
                    if (hi != hi) hi = INFINITY;
                    lo = z ? -INFINITY : ndn(lo);
                    hi = z ? INFINITY : nup(hi);
                    s |= (unsigned char)z;
                })
            case MUL:
                RULE({
                    double p1 = xl * yl, p2 = xl * yh, p3 = xh * yl, p4 = xh * yh;
                    lo = fmn(fmn(p1, p2), fmn(p3, p4));
                    hi = fmx(fmx(p1, p2), fmx(p3, p4));
                    if (lo != lo) { lo = 0.0; hi = 0.0; }
                    lo = ndn(lo);
                    hi = nup(hi);
                })
            case FMIN: RULE(lo = mn(xl, yl); hi = mn(xh, yh);)
            case FMAX: RULE(lo = mx(xl, yl); hi = mx(xh, yh);)
            default: RULE(lo = -INFINITY; hi = INFINITY; f = 1;)
            }
#undef RULE
        }
    }
    free(wl); free(wh); free(wf); free(ws);
    return 0;
}
"""


def _library_path(cc: str, source: str = C_SOURCE, stem: str = "rnmpct_tape") -> Path:
    """The cached library of ``source``: named by the SHA-256 of the source, the compiler
    and :data:`CFLAGS`."""
    key = hashlib.sha256("\0".join([source, cc, *CFLAGS]).encode()).hexdigest()[:24]
    return cache_dir() / f"{stem}_{key}.so"


def _build(lib: Path, cc: str, timeout: float = 120.0, source: str = C_SOURCE) -> bool:
    """Compile ``source`` (:data:`C_SOURCE`) into ``lib`` (atomically); False on any
    failure."""
    try:
        lib.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=lib.parent, prefix=".build-") as tmp:
            c_file = Path(tmp) / "rnmpct_tape.c"
            c_file.write_text(source)
            out = Path(tmp) / lib.name
            subprocess.run(
                [cc, *CFLAGS, str(c_file), "-o", str(out), "-lm"],
                check=True,
                capture_output=True,
                timeout=timeout,
            )
            os.replace(out, lib)
    except (OSError, subprocess.SubprocessError):
        return False
    return True


@functools.cache
def native_library() -> ctypes.CDLL | None:
    """The compiled interpreter (built on first use, cached on disk), or ``None`` without a
    C compiler, on a build or load failure, or when it does not reproduce the numpy
    interpreter bit for bit on the correctly rounded rules (:func:`_exact_check`; the
    library-function rules are checked apart, :func:`libm_rules_ok`).

    Returns
    -------
    ctypes.CDLL or None
        Its function ``rnmpct_tape_run``; ctypes releases the GIL during the call.
    """
    cc = c_compiler()
    if cc is None:
        return None
    lib = _library_path(cc)
    if not lib.exists() and not _build(lib, cc):
        return None
    try:
        dll = ctypes.CDLL(str(lib))
        fn = dll.rnmpct_tape_run
    except (OSError, AttributeError):
        return None
    fn.restype = ctypes.c_int
    fn.argtypes = [
        ctypes.c_int,
        *([ctypes.c_void_p] * 5),
        ctypes.c_int,
        ctypes.c_long,
        ctypes.c_int,
        ctypes.c_void_p,
        ctypes.c_void_p,
        ctypes.c_int,
        *([ctypes.c_void_p] * 4),
        ctypes.c_int,
        ctypes.c_int,
    ]
    return dll if _exact_check(dll) else None


@functools.cache
def libm_rules_ok() -> bool:
    """Whether the compiled interpreter is there and its library-function rules
    (:data:`LIBM_KINDS`) pass their self-check (:func:`_libm_check`); otherwise tapes
    holding them keep the numpy interpreter (the other tapes still run in C).

    Returns
    -------
    bool
    """
    dll = native_library()
    return dll is not None and _libm_check(dll)


def check_function() -> ca.Function:
    """An SX function whose tape uses every rule of the C interpreter (the self-check of
    :func:`native_library` and the tests).

    Returns
    -------
    casadi.Function
        ``x`` (3) -> one output of 26 entries.
    """
    x = ca.SX.sym("x", 3)
    x0, x1, x2 = x[0], x[1], x[2]
    inf = ca.SX(np.inf)
    terms = [
        x0 + 1.5,
        2.5 * x1,
        -3.0 * x2,
        x0 + x0,
        x1 - 0.7,
        0.3 - x2,
        x0 / 4.0,
        x1 / -3.0,
        2.0 / x2,
        -2.0 / x0,
        -x1,
        x2 * x2,
        ca.sqrt(x0),
        ca.fabs(x1),
        ca.sign(x2),
        1.0 / x0,
        x0 + x1,
        x1 - x2,
        x0 * x2,
        x1 / x0,
        ca.fmin(x0, x2),
        ca.fmax(x1, x2),
        ca.sqrt(x0 * x1 + x2 * x2) / (x0 - x2),
        x0 * inf,
        x1 - inf,
        ca.fabs(x0 * x1) * ca.sign(x0 - x1),
    ]
    return ca.Function("native_check", [x], [ca.vertcat(*terms)])


def libm_check_function() -> ca.Function:
    """An SX function whose tape uses every library-function rule of the C interpreter
    (:data:`LIBM_KINDS`: ``exp``, ``log``, integer and real constant powers, ``pow``,
    ``sin``, ``cos``), for the self-check of :func:`libm_rules_ok` and the tests.

    Returns
    -------
    casadi.Function
        ``x`` (3) -> one output of 18 entries.
    """
    x = ca.SX.sym("x", 3)
    x0, x1, x2 = x[0], x[1], x[2]
    terms = [
        ca.exp(x0),
        ca.exp(-2.5 * x1),
        ca.exp(x0 * x2) * x1,
        ca.log(x1),
        ca.log(x0 * x0 + 0.5),
        x0**3,
        x1**-3,
        x2 * x2 * x2 * x2 * x2,
        x0**2.5,
        x1**-1.5,
        ca.power(x0, x1),
        ca.power(x2, x0 * x1),
        ca.exp(ca.log(x2) * 0.5) / (1.0 + x0 * x0),
        x0 * ca.exp(-x1 / (x2 * x2 + 1.0)),
        ca.sin(x0),
        ca.cos(x1),
        ca.sin(3.0 * x2) * ca.cos(x0 - x1),
        ca.cos(20.0 * x0 * x1),
    ]
    return ca.Function("native_libm_check", [x], [ca.vertcat(*terms)])


def ulp_distance(a: FloatArray, b: FloatArray) -> npt.NDArray[np.int64]:
    """How many floats lie between ``a`` and ``b`` (0: the same value; ``+0`` and ``-0``
    are the same; an infinity is one step beyond the largest float).

    Parameters
    ----------
    a, b : numpy.ndarray
        Float64 arrays of one shape, without NaN.

    Returns
    -------
    numpy.ndarray
        Same shape, int64 (saturated at ``2**62``; opposite signs at ``2**61`` each).
    """

    def key(v: FloatArray) -> npt.NDArray[np.int64]:
        # order-preserving: the magnitude bits, negated for a negative sign (-0 -> 0)
        i = np.ascontiguousarray(v, dtype=np.float64).view(np.int64)
        m = i & np.int64(0x7FFF_FFFF_FFFF_FFFF)
        return np.where(i < 0, -m, m)

    ka, kb = key(a), key(b)
    cap = np.int64(2**62)
    with np.errstate(over="ignore"):
        same = np.abs(ka - kb)  # no overflow where the signs agree
    half = np.int64(2**61)
    apart = np.minimum(np.abs(ka), half) + np.minimum(np.abs(kb), half)
    return np.minimum(np.where((ka < 0) == (kb < 0), same, apart), cap)


def _check_boxes(rng: np.random.Generator, n: int, k: int) -> tuple[FloatArray, FloatArray]:
    """Random boxes with zeros, signed zeros, infinities, subnormals and sign changes."""
    pool = np.array([0.0, -0.0, 1.0, -1.0, 2.5, -3.0, np.inf, -np.inf, 1e-310, -1e-310])
    lo = rng.uniform(-2.0, 2.0, (n, k))
    lo = np.where(rng.random(lo.shape) < 0.3, rng.choice(pool, lo.shape), lo)
    hi = lo + np.where(rng.random(lo.shape) < 0.3, 0.0, rng.exponential(1.0, lo.shape))
    hi = np.where(np.isnan(hi), np.inf, hi)
    lo = np.where(lo == np.inf, np.finfo(float).max, lo)
    hi = np.where(hi == -np.inf, -np.finfo(float).max, hi)
    return lo, hi


def libm_agrees(
    got: tuple[FloatArray, FloatArray, BoolArray, BoolArray],
    want: tuple[FloatArray, FloatArray, BoolArray, BoolArray],
    ulps: int = LIBM_ULPS,
) -> bool:
    """Whether the C interpreter's result ``got`` of a tape with library functions agrees
    with the numpy interpreter's ``want``: the same domain and singularity flags, the same
    infinite bounds, and finite bounds at most ``ulps`` floats apart.

    Parameters
    ----------
    got, want : tuple of numpy.ndarray
        ``lo``, ``hi`` (N, n_out), ``domain``, ``singular`` (N, n_out, bool).
    ulps : int
        The largest distance of two finite bounds, in floats.

    Returns
    -------
    bool
    """
    glo, ghi, gdom, gsing = got
    wlo, whi, wdom, wsing = want
    if not (np.array_equal(gdom, wdom) and np.array_equal(gsing, wsing)):
        return False
    for g, w in ((glo, wlo), (ghi, whi)):
        if np.isnan(g).any() or np.isnan(w).any():
            return False
        if not np.array_equal(np.isinf(g), np.isinf(w)) or not np.array_equal(
            g[np.isinf(g)], w[np.isinf(w)]
        ):
            return False
        if (ulp_distance(g, w) > ulps).any():
            return False
    return True


def _contains_points(
    fun: ca.Function,
    got: tuple[FloatArray, FloatArray, BoolArray, BoolArray],
    lo: FloatArray,
    hi: FloatArray,
    rng: np.random.Generator,
) -> bool:
    """Whether ``got`` contains CasADi's values of ``fun`` at random points of the finite
    boxes, wherever the function is defined (no domain flag, finite value)."""
    glo, ghi, gdom, _ = got
    fin = np.isfinite(lo).all(axis=1) & np.isfinite(hi).all(axis=1)
    bl, bh = lo[fin], hi[fin]
    if bl.shape[0] == 0:
        return True
    for _ in range(3):
        pts = np.clip(bl + rng.random(bl.shape) * (bh - bl), bl, bh)
        vals = np.asarray(fun.map(pts.shape[0])(pts.T)).T.reshape(pts.shape[0], -1)
        ok = np.isfinite(vals) & ~gdom[fin]
        inside = (glo[fin] <= vals) & (vals <= ghi[fin])
        if not inside[ok].all():
            return False
    return True


def _check_run(
    dll: ctypes.CDLL, fun: ca.Function, seed: int
) -> tuple[
    tuple[FloatArray, FloatArray, BoolArray, BoolArray] | None, object, FloatArray, FloatArray
]:
    """The C and the numpy interpreter's results of ``fun`` on random boxes."""
    from .interval import IntervalEvaluator

    ev = IntervalEvaluator(fun)
    lo, hi = _check_boxes(np.random.default_rng(seed), 512, ev.total_in)
    tape = NativeTape.of(ev, gate=False)
    got = None if tape is None else tape.run(dll, lo, hi, True)
    return got, ev.evaluate_flat_detailed(lo, hi, native=False), lo, hi


def _exact_check(dll: ctypes.CDLL) -> bool:
    """The kernel reproduces the numpy interpreter bit for bit on a tape using every
    correctly rounded rule (:func:`check_function`: bounds, domain and singularity flags,
    on random boxes with zeros, signed zeros, infinities and sign changes)."""
    got, r, _, _ = _check_run(dll, check_function(), 12345)
    want = (r.lo, r.hi, r.domain, r.singular)  # type: ignore[attr-defined]
    return got is not None and all(
        np.array_equal(g.view(np.uint8), w.view(np.uint8)) for g, w in zip(got, want, strict=True)
    )


def _libm_check(dll: ctypes.CDLL) -> bool:
    """On a tape using every library-function rule (:func:`libm_check_function`) the kernel
    has the numpy interpreter's flags and infinite bounds, its finite bounds within
    :data:`LIBM_ULPS` floats (:func:`libm_agrees`), and contains CasADi's values at sampled
    points of the boxes (random boxes as in :func:`_exact_check`)."""
    fun = libm_check_function()
    got, r, lo, hi = _check_run(dll, fun, 54321)
    want = (r.lo, r.hi, r.domain, r.singular)  # type: ignore[attr-defined]
    return (
        got is not None
        and libm_agrees(got, want)
        and _contains_points(fun, got, lo, hi, np.random.default_rng(6789))
    )


class NativeTape:
    """A decoded tape in the arrays of the C interpreter.

    Parameters
    ----------
    op, out, a, b : numpy.ndarray
        Shape (n_steps,), int32: opcode, destination slot (output column for an output),
        first operand slot (input column for an input), second operand slot.
    c : numpy.ndarray
        Shape (n_steps,): the constants.
    n_work : int
        Work slots.
    n_in, n_out : int
        Total input / output nonzeros (columns of the flat boxes).
    """

    def __init__(
        self,
        op: np.ndarray,
        out: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        c: FloatArray,
        n_work: int,
        n_in: int,
        n_out: int,
    ) -> None:
        self.op, self.out, self.a, self.b, self.c = op, out, a, b, c
        self.n_work, self.n_in, self.n_out = n_work, n_in, n_out

    @classmethod
    def of(cls, ev: object, gate: bool = True) -> NativeTape | None:
        """The tape of an :class:`~.interval.IntervalEvaluator`, or ``None`` if it holds an
        instruction outside :data:`NATIVE_KINDS`, or one of :data:`LIBM_KINDS` while those
        rules failed their self-check (:func:`libm_rules_ok`).

        Parameters
        ----------
        ev : IntervalEvaluator
            The evaluator (its ``native_steps()``).
        gate : bool
            Ask :func:`libm_rules_ok` for a tape with library functions (False: the
            self-checks themselves).
        """
        steps = ev.native_steps()  # type: ignore[attr-defined]
        if steps is None:
            return None
        if gate and any(st[0] in LIBM_KINDS for st in steps) and not libm_rules_ok():
            return None
        codes = {name: i for i, name in enumerate(_OPCODE_NAMES)}
        op = np.array([codes[s[0]] for s in steps], dtype=np.int32)
        out = np.array([s[1] for s in steps], dtype=np.int32)
        a = np.array([s[2] for s in steps], dtype=np.int32)
        b = np.array([s[3] for s in steps], dtype=np.int32)
        c = np.array([s[4] for s in steps], dtype=np.float64)
        return cls(op, out, a, b, c, ev.n_work, ev.total_in, ev.total_out)  # type: ignore[attr-defined]

    def run(
        self, dll: ctypes.CDLL, lo: FloatArray, hi: FloatArray, track: bool
    ) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray] | None:
        """Evaluate N boxes.

        Parameters
        ----------
        dll : ctypes.CDLL
            :func:`native_library`.
        lo, hi : numpy.ndarray
            Shape (N, n_in): the boxes (checked by the caller).
        track : bool
            Also compute the singularity flags (all False otherwise).

        Returns
        -------
        tuple of numpy.ndarray or None
            ``lo``, ``hi`` (N, n_out), ``domain``, ``singular`` (N, n_out, bool); ``None``
            if the kernel could not allocate its work vector.
        """
        lo = np.ascontiguousarray(lo, dtype=np.float64)
        hi = np.ascontiguousarray(hi, dtype=np.float64)
        N = lo.shape[0]
        olo = np.zeros((N, self.n_out))
        ohi = np.zeros((N, self.n_out))
        dom = np.zeros((N, self.n_out), dtype=np.bool_)
        sing = np.zeros((N, self.n_out), dtype=np.bool_)
        rc = dll.rnmpct_tape_run(
            int(self.op.size),
            self.op.ctypes.data,
            self.out.ctypes.data,
            self.a.ctypes.data,
            self.b.ctypes.data,
            self.c.ctypes.data,
            int(max(self.n_work, 1)),
            int(N),
            BLOCK,
            lo.ctypes.data,
            hi.ctypes.data,
            int(self.n_in),
            olo.ctypes.data,
            ohi.ctypes.data,
            dom.ctypes.data,
            sing.ctypes.data,
            int(self.n_out),
            int(bool(track)),
        )
        if rc != 0:
            return None
        return olo, ohi, dom, sing
