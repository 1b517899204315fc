"""Certified bounds on ``sup_z |g_k(z)|`` over a box, by interval branch and bound.

:func:`certified_abs_sup` bounds, for every output entry ``g_k`` of a CasADi function
``g: R^d -> R^K``, the supremum of ``|g_k|`` over a box ``[lo, hi]``:

* the **upper** bound ``U_k`` is sound: it comes only from outward-rounded interval
  enclosures (:mod:`rnmpct_cli.certify.interval`) of ``g_k`` over the leaves of a partition
  of the box, never from samples;
* the **lower** bound ``S_k`` is the largest ``|g_k(z)|`` proven (again with interval
  arithmetic, on degenerate boxes) at points actually evaluated: random samples,
  box vertices, local maximisation (L-BFGS-B with a CasADi gradient) and points
  visited during the search.

Algorithm
---------
Every output ``k`` and sign ``s = +-1`` is a separate problem ``sup_z s*g_k(z)``
(``sup |g| = max(sup g, sup -g)``), solved over a shared, vectorised work list of
``(box, k, s)`` items. For an item the bound is the minimum of

1. the natural interval enclosure of ``s*g_k`` on the box ``X``;
2. in the second search (for the outputs a first search with 1. and 3. alone leaves
   unsettled within a tenth of the box budget, at most 500 boxes per root item), on
   every box that 1. and 3. do not settle: the enclosures of ``g_k`` and of its gradient
   in affine arithmetic (:mod:`rnmpct_cli.certify.affine`, which keeps the dependency of
   the sub-expressions on the box variables), intersected with the natural ones, and 3.
   computed from them;
3. when ``g_k`` is continuous on ``X`` (no jump operation on the tape, no pole or
   domain problem on ``X``) and the interval gradient ``G`` of ``g_k`` on ``X`` is
   finite: the **monotonicity reduction** -- coordinates in which ``s*g_k`` is proven
   monotone are fixed at the maximising end, giving a reduced box ``X_r`` that
   contains a maximiser of ``s*g_k`` over ``X``; then the natural enclosure on
   ``X_r`` and the **mean-value form** ``s*g_k(c) + sum_j |G_j| r_j`` around the centre
   ``c`` of ``X_r``.

An item is *settled* once its bound is ``<= max(S_k (1 + rtol), S_k + atol)``; its bound
is then folded into a running maximum ``D_k`` so that the final bound
``U_k = max(D_k, bounds of all unsettled items)`` is the maximum over every leaf of a
partition of the box. Unsettled items are bisected along the coordinate with the largest
``|G_j| * width_j`` (the smear rule); without a usable gradient, along the coordinate with
the largest smear of the first guard (a square-root argument, a denominator, ...) whose
enclosure fails on the box (:class:`~rnmpct_cli.certify.guards.DomainGuards`), else the
largest relative width; many items per iteration. An output whose bound stays infinite
names the first failing tape instruction on such a leaf (``failures``).
"""

from __future__ import annotations

import functools
import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import numpy.typing as npt

from ..design.pointwise import PointTape
from ..executor import Executor, LocalExecutor, Recipe, fingerprint
from .affine import AffineEvaluator
from .bnb import Batch, Budget, Search, bisect, branch_and_bound
from .guards import DomainGuards, EnclosureFailure, first_failure
from .interval import IntervalEvaluator, IntervalResult
from .rounding import mig

__all__ = ["AbsSupBound", "AbsSupRecipe", "certified_abs_sup"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]

_INF = math.inf
_MV_SLACK = 1.0 + 1e-10  # covers the rounding of a d-term sum of nonnegative terms
_MAX_BATCH = 16384  # items split per iteration (2x as many children evaluated)
_MAX_VERTICES = 4096
_NATURAL_SHARE = 10  # the natural-forms search gets at most 1/10 of the box budget
_NATURAL_PER_ROOT = 500  # and at most this many boxes per root item
#: What a piece costs, in natural enclosures of one box, when a remote executor chooses how
#: many pieces to cut (:meth:`~rnmpct_cli.executor.Executor.pieces`) and where: ``(per box,
#: per output)``. The natural forms run compiled tapes (about 0.05 ms a box on the
#: fermenter); the affine forms interpret the tape in Python, about 0.16 s an output and
#: call whatever the boxes, then 0.5 ms a box (measured under load). Never changes a result.
_NATURAL_COST = (1, 0)
_AFFINE_COST = (10, 3000)


def _readonly(a: npt.NDArray[np.generic]) -> npt.NDArray[np.generic]:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class AbsSupBound:
    """Certified two-sided bounds on ``sup_{z in box} |g_k(z)|`` for each output ``k``.

    Attributes
    ----------
    upper : numpy.ndarray
        Shape (K,). Sound upper bounds ``U_k >= sup |g_k|`` (``inf`` if the enclosure
        could not be made finite, e.g. persistent domain violations). Exactly ``0.0``
        for structurally zero outputs.
    lower : numpy.ndarray
        Shape (K,). Proven lower bounds ``S_k <= |g_k(argmax_k)| <= sup |g_k|``.
    argmax : numpy.ndarray
        Shape (K, d). The point at which ``lower`` was attained.
    converged : numpy.ndarray
        Shape (K,), bool. ``upper <= max(lower * (1 + rtol), lower + atol)``.
    n_boxes : int
        Number of (box, output, sign) enclosures evaluated by the search.
    unsettled : int
        Items left unsettled because the box budget was spent (0 when it was not).
    seconds : float
        Wall-clock time (measured, never used to decide).
    rtol : float
        Relative tolerance that was requested.
    atol : float
        Absolute tolerance that was requested.
    failures : tuple of EnclosureFailure or None
        Length K (or empty): for an output whose ``upper`` is ``inf``, the first tape
        instruction of ``g_k`` whose enclosure fails on a leaf box with an infinite bound
        (:func:`~rnmpct_cli.certify.guards.first_failure`); None for the others.
    """

    upper: FloatArray
    lower: FloatArray
    argmax: FloatArray
    converged: BoolArray
    n_boxes: int
    unsettled: int
    seconds: float
    rtol: float
    atol: float = field(default=0.0)
    failures: tuple[EnclosureFailure | None, ...] = field(default=())

    @property
    def gap(self) -> FloatArray:
        """Shape (K,): ``upper - lower`` (``>= 0``)."""
        return self.upper - self.lower

    @property
    def rel_gap(self) -> FloatArray:
        """Shape (K,): ``(upper - lower) / lower`` (0 where both are 0, inf where only
        ``lower`` is 0)."""
        safe = np.where(self.lower > 0.0, self.lower, 1.0)
        rel = np.where(self.lower > 0.0, self.gap / safe, 0.0)
        return np.where((self.lower == 0.0) & (self.upper > 0.0), _INF, rel)

    @property
    def all_converged(self) -> bool:
        """Whether every output reached the tolerance."""
        return bool(np.all(self.converged))


@dataclass
class _Output:
    """Per-output data: evaluators of ``g_k`` and ``[g_k; grad g_k]``."""

    k: int
    expr: ca.SX
    value: IntervalEvaluator
    with_grad: IntervalEvaluator
    smooth: bool
    num: ca.Function  # numeric z -> (g_k, grad g_k)
    affine: AffineEvaluator  # affine ∩ natural enclosures of [g_k; grad g_k]
    f_val: ca.Function  # z -> g_k
    f_grad: ca.Function  # z -> [g_k; grad g_k]
    _guards: DomainGuards | None = None

    @property
    def guards(self) -> DomainGuards:
        """The guards of the tape of ``[g_k; grad g_k]`` (built when first needed)."""
        if self._guards is None:
            self._guards = DomainGuards(self.f_grad)
        return self._guards


def _as_sx(fun: ca.Function) -> ca.Function:
    if fun.is_a("SXFunction"):
        return fun
    try:
        out = fun.expand()
    except Exception as exc:
        raise TypeError(f"function {fun.name()!r} is not SX and cannot be expanded") from exc
    if not out.is_a("SXFunction"):
        raise TypeError(f"function {fun.name()!r} did not expand to SX")
    return out


def _vertices(lo: FloatArray, hi: FloatArray, rng: np.random.Generator) -> FloatArray:
    """Box vertices (all of them up to 4096, otherwise a random subset); shape (V, d)."""
    d = lo.size
    if d <= 12:
        bits = (np.arange(2**d)[:, None] >> np.arange(d)[None, :]) & 1
    else:
        bits = rng.integers(0, 2, size=(_MAX_VERTICES, d))
    return np.where(bits.astype(bool), hi[None, :], lo[None, :])


class _Search:
    """State of one call of :func:`certified_abs_sup`."""

    def __init__(
        self,
        outputs: list[_Output],
        lo: FloatArray,
        hi: FloatArray,
        rtol: float,
        atol: float,
    ) -> None:
        self.outputs = outputs
        self.lo = lo
        self.hi = hi
        self.d = lo.size
        self.rtol = rtol
        self.atol = atol
        m = len(outputs)
        self.best = np.zeros(m)  # proven lower bounds S
        self.best_z = np.tile(0.5 * (lo + hi), (m, 1))
        self.n_boxes = 0
        self.inf_box: dict[int, tuple[FloatArray, FloatArray]] = {}  # a leaf with bound inf
        self.affine = False  # whether boxes the natural forms do not settle get affine forms
        scale = hi - lo
        self.scale = np.where(scale > 0.0, scale, 1.0)
        self.executor: Executor = LocalExecutor()
        self.recipe: Recipe[list[_Output]] | None = None

    def run(
        self,
        fn: Callable[[list[_Output], list[_Part]], list[_Bounds]],
        parts: list[tuple[int, FloatArray, FloatArray, FloatArray]],
        cost: tuple[int, int],
    ) -> list[_Bounds]:
        """``fn`` of the boxes of ``parts`` on the executor (:func:`_spread`)."""
        return _spread(self.executor, fn, self.outputs, self.recipe, parts, self.scale, cost)

    # ---- lower bounds ---------------------------------------------------------------

    def threshold(self) -> FloatArray:
        """Shape (m,): an item is settled once its bound is at most this."""
        return np.maximum(self.best * (1.0 + self.rtol), self.best + self.atol)

    def offer(self, j: int, z: FloatArray, proven: FloatArray) -> None:
        """Offer points ``z`` (n, d) with proven values ``|g_j(z)| >= proven`` (n,)."""
        if proven.size == 0:
            return
        i = int(np.argmax(proven))
        if proven[i] > self.best[j]:
            self.best[j] = proven[i]
            self.best_z[j] = z[i]

    def prove_points(self, j: int, z: FloatArray) -> FloatArray:
        """Shape (n,): proven lower bounds of ``|g_j|`` at the points ``z`` (n, d)."""
        return _prove_points(self.outputs[j], z)

    # ---- enclosures -------------------------------------------------------------------

    def take_natural(self, j: int, res: _Bounds) -> tuple[FloatArray, IntArray]:
        """The bounds and split coordinates of :func:`_natural_piece` for output ``j``; its
        centre points offered as lower bounds."""
        bound, split_dim, c, proven = res
        self.offer(j, c, proven)
        return bound.copy(), split_dim.copy()

    def redo(self, j: int, bound: FloatArray) -> BoolArray:
        """The boxes whose natural bound does not settle (they get affine forms, which keep
        the dependency; each of their enclosures lies inside the natural one)."""
        if not self.affine:
            return np.zeros(bound.shape, dtype=bool)
        return ~(bound <= self.threshold()[j])

    def take_affine(
        self, j: int, bound: FloatArray, split_dim: IntArray, redo: BoolArray, res: _Bounds
    ) -> None:
        """Fold the :func:`_affine_piece` of the boxes ``redo`` into ``bound`` and
        ``split_dim`` (in place); its centre points offered as lower bounds."""
        b2, s2, c, proven = res
        self.offer(j, c, proven)
        bound[redo] = np.minimum(bound[redo], b2)
        split_dim[redo] = s2


#: :func:`_bound` of some boxes of one output: bounds (n,), split coordinates (n,), the
#: centre points (n, d) of the reduced boxes and their proven values ``|g_j| ≥`` (n,).
_Bounds = tuple[FloatArray, IntArray, FloatArray, FloatArray]
#: A piece of the boxes of one output: ``(j, lo, hi, sense, scale)``.
_Part = tuple[int, FloatArray, FloatArray, FloatArray, FloatArray]


def _natural_piece(outputs: list[_Output], parts: list[_Part]) -> list[_Bounds]:
    """:func:`_bound` with the natural enclosures of ``[g_j; grad g_j]``, per part (a piece
    for an executor)."""
    out = []
    for j, blo, bhi, sense, scale in parts:
        o = outputs[j]
        out.append(_bound(o, scale, blo, bhi, sense, o.with_grad.evaluate_flat_detailed(blo, bhi)))
    return out


def _affine_piece(outputs: list[_Output], parts: list[_Part]) -> list[_Bounds]:
    """:func:`_bound` with the affine ∩ natural enclosures, per part (a piece for an
    executor)."""
    out = []
    for j, blo, bhi, sense, scale in parts:
        o = outputs[j]
        out.append(_bound(o, scale, blo, bhi, sense, o.affine.evaluate_flat_detailed(blo, bhi)))
    return out


def _bound(
    out: _Output,
    scale: FloatArray,
    blo: FloatArray,
    bhi: FloatArray,
    sense: FloatArray,
    res: IntervalResult,
) -> _Bounds:
    """:meth:`_Search.bound_items` from the enclosures ``res`` of ``[g_j; grad g_j]`` on the
    boxes (natural or affine), each box on its own; ``scale`` (d,) the widths of the
    search's box."""
    n = blo.shape[0]
    pos = sense > 0.0
    glo, ghi = res.lo[:, 0], res.hi[:, 0]
    bad = res.domain[:, 0]
    nat = np.where(pos, ghi, -glo)
    nat = np.where(bad, _INF, nat)
    dlo, dhi = res.lo[:, 1:], res.hi[:, 1:]
    usable = (
        out.smooth
        & ~bad
        & ~res.singular[:, 0]
        & ~res.domain[:, 1:].any(axis=1)
        & np.isfinite(dlo).all(axis=1)
        & np.isfinite(dhi).all(axis=1)
    )
    # gradient of s*g
    slo = np.where(pos[:, None], dlo, -dhi)
    shi = np.where(pos[:, None], dhi, -dlo)
    inc = usable[:, None] & (slo >= 0.0)
    dec = usable[:, None] & (shi <= 0.0) & ~inc
    rlo = np.where(inc, bhi, blo)
    rhi = np.where(dec, blo, bhi)
    c = np.clip(0.5 * (rlo + rhi), rlo, rhi)
    res2 = out.value.evaluate_flat_detailed(np.vstack([rlo, c]), np.vstack([rhi, c]))
    r_lo, r_hi = res2.lo[:n, 0], res2.hi[:n, 0]
    p_lo, p_hi = res2.lo[n:, 0], res2.hi[n:, 0]
    p_bad = res2.domain[n:, 0]
    nat_r = np.where(pos, r_hi, -r_lo)
    nat_r = np.where(res2.domain[:n, 0], _INF, nat_r)
    with np.errstate(all="ignore"):
        rad = np.nextafter(np.maximum(c - rlo, rhi - c), _INF)
        mag = np.maximum(np.abs(dlo), np.abs(dhi))
        corr = np.nextafter(np.sum(mag * rad, axis=1) * _MV_SLACK, _INF)
        centre = np.where(pos, p_hi, -p_lo)
        mv = np.nextafter(centre + corr, _INF)
    mv = np.where(p_bad | ~np.isfinite(mv), _INF, mv)
    tight = np.minimum(nat_r, mv)
    bound = np.where(usable, np.minimum(nat, tight), nat)
    bound = np.where(np.isnan(bound), _INF, bound)
    # lower bounds from the centre points (proven: mig of a point enclosure)
    proven = np.where(p_bad, 0.0, mig(p_lo, p_hi))
    # where to split: only coordinates whose midpoint is strictly inside
    width = bhi - blo
    mid = 0.5 * (blo + bhi)
    splittable = (mid > blo) & (mid < bhi)
    score_grad = np.where(inc | dec | ~splittable, 0.0, mag * width)
    score_grad = np.where(np.isfinite(score_grad), score_grad, 0.0)
    score_rel = np.where(splittable, width / scale[None, :], -1.0)
    has_grad = usable & (score_grad.max(axis=1, initial=0.0) > 0.0)
    split_dim = np.where(
        has_grad, np.argmax(score_grad, axis=1), np.argmax(score_rel, axis=1)
    ).astype(np.intp)
    # no usable gradient: bisect the coordinate that drives the first failing guard
    need = ~has_grad & splittable.any(axis=1)
    if need.any():
        gd = out.guards.split_dims(blo[need], bhi[need], splittable[need])
        split_dim[need] = np.where(gd >= 0, gd, split_dim[need])
    # -1: the box cannot be bisected any more (floating-point resolution reached)
    split_dim = np.where(splittable.any(axis=1), split_dim, -1)
    return bound, split_dim, c, proven


def _prove_points(out: _Output, z: FloatArray) -> FloatArray:
    """Shape (n,): proven lower bounds of ``|g|`` at the points ``z`` (n, d)."""
    res = out.value.evaluate_flat_detailed(z, z)
    lb = mig(res.lo[:, 0], res.hi[:, 0])
    return np.where(res.domain[:, 0], 0.0, lb)


@dataclass(frozen=True, eq=False)
class AbsSupRecipe:
    """What a worker of a cluster needs for the pieces of :func:`certified_abs_sup` (a
    :class:`~rnmpct_cli.executor.Recipe`): the per-output evaluators, built from the
    function that ``fun`` builds.

    Attributes
    ----------
    fun : Recipe
        Builds the function ``g`` (a ``casadi.Function``) on the worker.
    """

    fun: Recipe[ca.Function]

    @functools.cached_property
    def key(self) -> str:
        """Hash of the key of ``fun``."""
        return fingerprint("abs_sup", self.fun.key)

    def build(self) -> list[_Output]:
        """The evaluators of the nonzero outputs of ``g``, in the order of the client's.

        Returns
        -------
        list of _Output
        """
        f = _as_sx(self.fun.build())
        return _build_outputs(f, int(f.nnz_in(0)))[0]


def _build_outputs(fun: ca.Function, d: int) -> tuple[list[_Output], list[int], int, ca.SX]:
    """Per-output evaluators, the linear indices of structurally zero outputs, the
    number of outputs K and the input symbol (d, 1) the expressions are written in."""
    zf = ca.SX.sym("z", d)
    g = fun.call([ca.reshape(zf, fun.size1_in(0), fun.size2_in(0))])[0]
    k_total = int(g.numel())
    sp = g.sparsity()
    lin = [int(i) for i in sp.find()]
    nz = g.nonzeros()
    outputs: list[_Output] = []
    in_sparsity = set(lin)
    zero: list[int] = [k for k in range(k_total) if k not in in_sparsity]
    for k, e in zip(lin, nz, strict=True):
        if e.is_zero():
            zero.append(k)
            continue
        grad = ca.densify(ca.gradient(e, zf)) if d else ca.SX(0, 1)
        f_val = ca.Function(f"g{k}", [zf], [e])
        f_grad = ca.Function(f"dg{k}", [zf], [ca.vertcat(e, grad)])
        value = IntervalEvaluator(f_val)
        with_grad = IntervalEvaluator(f_grad)
        outputs.append(
            _Output(
                k=k,
                expr=e,
                value=value,
                with_grad=with_grad,
                smooth=not value.has_discontinuities(),
                num=ca.Function(f"ng{k}", [zf], [e, grad]),
                affine=AffineEvaluator(with_grad),
                f_val=f_val,
                f_grad=f_grad,
            )
        )
    return outputs, sorted(zero), k_total, zf


def _sample_phase(
    search: _Search,
    fun_active: ca.Function,
    n_samples: int,
    rng: np.random.Generator,
) -> list[FloatArray]:
    """Random samples + vertices + centre; returns per-output start points (n_j, d)."""
    lo, hi = search.lo, search.hi
    d = search.d
    pts = [0.5 * (lo + hi)[None, :], _vertices(lo, hi, rng)]
    if n_samples > 0:
        pts.append(lo + (hi - lo) * rng.random((n_samples, d)))
    z = np.vstack(pts)
    m = len(search.outputs)
    tape = PointTape.build(fun_active)
    if tape is not None:  # CasADi's values bit for bit, without CasADi matrices
        vals = tape.evaluate(z).T
    else:
        vals = np.empty((z.shape[0], m))
        chunk = 20000
        for s in range(0, z.shape[0], chunk):
            block = z[s : s + chunk]
            vals[s : s + chunk] = np.array(fun_active(block.T), dtype=float).reshape(m, -1).T
    absv = np.where(np.isnan(vals), -_INF, np.abs(vals))
    starts: list[FloatArray] = []
    n_starts = min(3, z.shape[0])
    for j in range(m):
        top = np.argpartition(-absv[:, j], n_starts - 1)[:n_starts]
        top = top[np.argsort(-absv[top, j])]
        starts.append(z[top])
        search.offer(j, z[top[:1]], search.prove_points(j, z[top[:1]]))
    return starts


def _local_piece(
    outputs: list[_Output], item: tuple[int, FloatArray, FloatArray, FloatArray, int]
) -> tuple[FloatArray, FloatArray]:
    """L-BFGS-B maximisations of ``|g_j|`` from the start points (S, d) in the box: the
    points found (F, d) and their proven values ``|g_j| ≥`` (F,) (a piece for an executor)."""
    from scipy import optimize

    j, starts, lo, hi, maxiter = item
    out = outputs[j]
    bounds = list(zip(lo.tolist(), hi.tolist(), strict=True))
    found = []
    for z0 in starts:
        v0 = float(out.num(z0)[0])
        if not math.isfinite(v0):
            continue
        s = 1.0 if v0 >= 0.0 else -1.0

        def obj(zz: FloatArray, s: float = s) -> tuple[float, FloatArray]:
            v, gr = out.num(zz)
            return -s * float(v), -s * np.array(gr, dtype=float).ravel()

        try:
            r = optimize.minimize(
                obj, z0, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": maxiter}
            )
        except (ValueError, RuntimeError, FloatingPointError):  # pragma: no cover
            continue
        if np.all(np.isfinite(r.x)):
            found.append(np.clip(r.x, lo, hi))
    if not found:
        return np.zeros((0, lo.size)), np.zeros(0)
    zz = np.array(found)
    return zz, _prove_points(out, zz)


def _local_max(search: _Search, starts: list[FloatArray], maxiter: int = 200) -> None:
    """:func:`_local_piece` of every output (one task each on a remote executor), the
    points found offered in the order of the outputs."""
    items = [(j, st, search.lo, search.hi, maxiter) for j, st in enumerate(starts)]
    res = search.executor.map(_local_piece, search.outputs, search.recipe, items)
    for j, (zz, proven) in enumerate(res):
        if zz.shape[0]:
            search.offer(j, zz, proven)


def certified_abs_sup(
    fun: ca.Function,
    lo: npt.ArrayLike,
    hi: npt.ArrayLike,
    *,
    rtol: float = 0.01,
    atol: float = 1e-12,
    max_boxes: int = 2_000_000,
    n_samples: int = 100_000,
    seed: int = 0,
    executor: Executor | None = None,
    recipe: Recipe[ca.Function] | None = None,
) -> AbsSupBound:
    """Certified upper and lower bounds of ``sup_{lo <= z <= hi} |g_k(z)|`` for all ``k``.

    Parameters
    ----------
    fun : casadi.Function
        One input ``z`` (dense, ``d`` entries) and one output ``g(z)`` with ``K``
        entries (``K = numel``; a matrix output is flattened column-major, entries
        outside its sparsity are structural zeros). SX, or MX that can be expanded.
    lo, hi : numpy.ndarray
        Shape (d,): finite box bounds, ``lo <= hi``.
    rtol, atol : float
        Output ``k`` is converged when ``U_k <= max(S_k (1 + rtol), S_k + atol)``.
    max_boxes : int
        Budget of box enclosures evaluated by the branch and bound; one enclosure is one
        (box, output, sign) item (the search counts work, never seconds). A first search
        with natural forms gets a tenth of it, at most 500 boxes per root item; the
        outputs it leaves unsettled are searched again with affine forms (item 2 of the
        module docstring) on the rest. The sampling,
        the local maximisation and the ``2 x (number of nonzero outputs)`` root items
        always run, so a zero budget still gives sound (root-box) bounds.
    n_samples : int
        Uniform random points used for the initial lower bounds.
    seed : int
        Seed of the random sampling.
    executor : Executor, optional
        Where the local maximisations (one piece per output) and the enclosures of each
        round (in pieces of boxes) run (:mod:`rnmpct_cli.executor`; default: in this
        process). The lower bounds, the settling and the choice of the boxes to bisect
        stay here, in the same order, so the result is the same bit for bit (only
        ``seconds`` differs).
    recipe : Recipe, optional
        Builds ``fun`` on a worker (needed with a remote ``executor``; e.g.
        :class:`~rnmpct_cli.design.lipschitz.BlocksRecipe`).

    Returns
    -------
    AbsSupBound
        ``upper`` (K,), ``lower`` (K,), ``argmax`` (K, d), ``converged`` (K,), ...

    Raises
    ------
    ValueError
        If the box is malformed or ``fun`` does not have one dense input / one output, or
        a remote ``executor`` comes without ``recipe``.
    UnsupportedOperationError
        If ``fun`` contains an operation without interval rule.
    """
    t0 = time.perf_counter()
    if rtol < 0.0 or atol < 0.0:
        raise ValueError("rtol and atol must be nonnegative")
    fun = _as_sx(fun)
    if fun.n_in() != 1 or fun.n_out() != 1:
        raise ValueError("fun must have exactly one input and one output")
    if not fun.sparsity_in(0).is_dense():
        raise ValueError("the input of fun must be dense")
    d = int(fun.nnz_in(0))
    if d == 0:
        raise ValueError("the input of fun must have at least one entry")
    lo_a = np.asarray(lo, dtype=np.float64).reshape(-1)
    hi_a = np.asarray(hi, dtype=np.float64).reshape(-1)
    if lo_a.shape != (d,) or hi_a.shape != (d,):
        raise ValueError(f"lo and hi must have shape ({d},)")
    if not (np.all(np.isfinite(lo_a)) and np.all(np.isfinite(hi_a)) and np.all(lo_a <= hi_a)):
        raise ValueError("the box must be finite with lo <= hi")

    outputs, zero_k, k_total, zsym = _build_outputs(fun, d)
    m = len(outputs)
    search = _Search(outputs, lo_a, hi_a, rtol, atol)
    if executor is not None and executor.remote:
        if recipe is None:
            raise ValueError("certified_abs_sup: a remote executor needs the recipe of fun")
        search.executor, search.recipe = executor, AbsSupRecipe(recipe)
    rng = np.random.default_rng(seed)

    if m:
        fun_active = ca.Function("g_active", [zsym], [ca.vertcat(*[o.expr for o in outputs])])
        starts = _sample_phase(search, fun_active, n_samples, rng)
        _local_max(search, starts)

    # natural forms first (cheap); the outputs they leave unsettled within a tenth of the
    # budget (at most 500 boxes per root item) are searched again, with affine forms on
    # every box the natural ones do not settle, with the rest of the budget (the lower
    # bounds found so far are kept; both searches give sound bounds, the smaller is taken)
    first = min(max_boxes // _NATURAL_SHARE, _NATURAL_PER_ROOT * 2 * m)
    upper_active, unsettled = _branch_and_bound(search, Budget(first, reserve=2), np.arange(m))
    redo = np.flatnonzero(~(upper_active <= search.threshold()))
    left = max_boxes - search.n_boxes
    if redo.size and left > 2 * redo.size:
        search.affine = True
        for j in redo:
            search.inf_box.pop(int(j), None)
        again, unsettled = _branch_and_bound(search, Budget(left, reserve=2), redo)
        upper_active[redo] = np.minimum(upper_active[redo], again[redo])

    upper = np.zeros(k_total)
    lower = np.zeros(k_total)
    argmax = np.tile(0.5 * (lo_a + hi_a), (k_total, 1))
    converged = np.ones(k_total, dtype=bool)
    for j, o in enumerate(outputs):
        u = float(upper_active[j]) + 0.0  # normalises -0.0
        s = float(search.best[j])
        upper[o.k] = max(u, s)  # u >= s always holds mathematically; guard rounding
        lower[o.k] = s
        argmax[o.k] = search.best_z[j]
        converged[o.k] = bool(upper[o.k] <= max(s * (1.0 + rtol), s + atol))
    for k in zero_k:
        upper[k] = 0.0
        lower[k] = 0.0
    failures: list[EnclosureFailure | None] = [None] * k_total
    for j, o in enumerate(outputs):
        if not math.isfinite(upper[o.k]) and j in search.inf_box:
            failures[o.k] = first_failure(o.f_val, *search.inf_box[j])
    return AbsSupBound(
        upper=_readonly(upper),
        lower=_readonly(lower),
        argmax=_readonly(argmax),
        converged=_readonly(converged),
        n_boxes=search.n_boxes,
        unsettled=unsettled,
        seconds=time.perf_counter() - t0,
        rtol=rtol,
        atol=atol,
        failures=tuple(failures),
    )


@dataclass(frozen=True, eq=False)
class _Items(Batch):
    """(box, output, sign) items: boxes (N, d), output ``k`` and sign ``s`` (N,)."""

    lo: FloatArray
    hi: FloatArray
    k: IntArray
    s: FloatArray


@dataclass(frozen=True, eq=False)
class _Bounded(Batch):
    """Items with their bound ``u`` of ``sup s*g_k`` and split coordinate ``dim`` (N,)."""

    lo: FloatArray
    hi: FloatArray
    k: IntArray
    s: FloatArray
    u: FloatArray
    dim: IntArray


def _branch_and_bound(search: _Search, budget: Budget, active: IntArray) -> tuple[FloatArray, int]:
    """Run the search over the outputs ``active``; returns the sound upper bounds (m,) of
    ``sup |g_j|`` (``0`` for the outputs not searched) and the items left unsettled when
    the budget was spent.

    Root items: every active output, both signs. An item is settled once its bound is below the
    current threshold of its output (:meth:`_Search.threshold`, which rises as lower
    bounds are proven, so the whole work list is re-checked each round) or it cannot be
    bisected; up to ``_MAX_BATCH`` items per round (and no more than the box budget
    allows) are bisected, the largest ``bound / threshold`` first.
    """
    m = len(search.outputs)
    if m == 0:
        return np.zeros(0), 0
    na = active.size
    roots = _Items(
        np.tile(search.lo, (2 * na, 1)),
        np.tile(search.hi, (2 * na, 1)),
        np.repeat(active, 2),
        np.tile(np.array([1.0, -1.0]), na),
    )

    def bound(it: _Items) -> _Bounded:
        u, dim = _evaluate(search, it.lo, it.hi, it.k, it.s)
        return _Bounded(it.lo, it.hi, it.k, it.s, u, dim)

    def settle(it: _Bounded) -> BoolArray:
        return (it.u <= search.threshold()[it.k]) | (it.dim < 0)

    def fold(dropped: FloatArray, it: _Bounded) -> FloatArray:
        for i in np.flatnonzero(~np.isfinite(it.u)):
            search.inf_box.setdefault(int(it.k[i]), (it.lo[i].copy(), it.hi[i].copy()))
        out = dropped.copy()
        np.maximum.at(out, it.k, it.u)
        return out

    def split(it: _Bounded, n_boxes: int) -> tuple[_Items, npt.NDArray[np.bool_]]:
        n_live = len(it)
        n_split = min(n_live, _MAX_BATCH, (budget.max_boxes - n_boxes) // 2)
        rest = np.zeros(n_live, dtype=bool)
        if n_split < n_live:
            thr = search.threshold()
            with np.errstate(divide="ignore", invalid="ignore"):
                key = it.u / np.maximum(thr[it.k], 1e-300)
            sel = np.argpartition(-key, n_split - 1)[:n_split]
            rest[:] = True
            rest[sel] = False
        else:
            sel = np.arange(n_live)
        p = it.take(sel)
        c_lo, c_hi = bisect(p.lo, p.hi, p.dim)
        return _Items(c_lo, c_hi, np.concatenate([p.k, p.k]), np.concatenate([p.s, p.s])), rest

    res = branch_and_bound(roots, Search(bound, settle, fold, split), np.full(m, -_INF), budget)
    return np.maximum(res.value, 0.0), res.unsettled


def _evaluate(
    search: _Search, blo: FloatArray, bhi: FloatArray, k: IntArray, s: FloatArray
) -> tuple[FloatArray, IntArray]:
    """Bounds and split coordinates of items (n,) grouped by output: the natural enclosures
    of every group, their centre points offered; then the affine ones of the boxes they do
    not settle (:meth:`_Search.redo`), their centre points offered. With a remote executor
    both batches run in pieces on its workers; the offers and the choice of the boxes to
    redo stay here, output by output in the same order, so the result is the same."""
    n = k.size
    u = np.empty(n)
    dim = np.zeros(n, dtype=np.intp)
    order = np.argsort(k, kind="stable")
    ks = k[order]
    cuts = np.flatnonzero(np.diff(ks)) + 1
    groups = [g for g in np.split(order, cuts) if g.size]
    js = [int(k[g[0]]) for g in groups]
    parts = [(j, blo[g], bhi[g], s[g]) for j, g in zip(js, groups, strict=True)]
    nat = search.run(_natural_piece, parts, _NATURAL_COST)
    done = []
    for j, res in zip(js, nat, strict=True):
        b, d = search.take_natural(j, res)
        done.append((j, b, d, search.redo(j, b)))
    todo = [(j, g, b, d, r) for (j, b, d, r), g in zip(done, groups, strict=True) if r.any()]
    parts = [(j, blo[g][r], bhi[g][r], s[g][r]) for j, g, _, _, r in todo]
    aff = search.run(_affine_piece, parts, _AFFINE_COST)
    for (j, _, b, d, r), res in zip(todo, aff, strict=True):
        search.take_affine(j, b, d, r, res)
    for g, (_, b, d, _) in zip(groups, done, strict=True):
        u[g], dim[g] = b, d
    search.n_boxes += n
    return u, dim


def _spread(
    executor: Executor,
    fn: Callable[[list[_Output], list[_Part]], list[_Bounds]],
    outputs: list[_Output],
    recipe: Recipe[list[_Output]] | None,
    parts: list[tuple[int, FloatArray, FloatArray, FloatArray]],
    scale: FloatArray,
    cost: tuple[int, int] = _NATURAL_COST,
) -> list[_Bounds]:
    """``fn`` of the boxes of ``parts`` (``(j, lo, hi, sense)``), one result per part: in
    this process as one call, on a remote executor in ``executor.pieces`` spans of the
    boxes of all parts in order (a span may hold the end of one part and the start of the
    next), put back together per part. The spans carry equal shares of the cost
    (``cost = (per box, per part)`` in items of the executor's :meth:`pieces`). Each box is
    bounded on its own (:func:`_bound`), so the results do not depend on the spans."""
    if not parts:
        return []
    if not executor.remote:
        return fn(outputs, [(j, lo, hi, se, scale) for j, lo, hi, se in parts])
    sizes = np.array([p[1].shape[0] for p in parts])
    starts = np.concatenate([[0], np.cumsum(sizes)])
    total = int(starts[-1])
    # the cost of the rows in order: each box its share, the first row of a part also the
    # part's; cut where the cumulated cost passes equal shares
    row_cost = np.full(total, float(cost[0]))
    row_cost[starts[:-1][sizes > 0]] += cost[1]
    cum = np.cumsum(row_cost)
    n_pieces = max(1, min(total, executor.pieces(int(cum[-1]))))
    inner = np.searchsorted(cum, cum[-1] * np.arange(1, n_pieces) / n_pieces, side="left")
    cuts = np.unique(np.concatenate([[0], inner, [total]]).clip(0, total))
    owners: list[list[int]] = []
    pieces: list[list[_Part]] = []
    for a, b in itertools.pairwise(int(c) for c in cuts):
        own, sub = [], []
        for i, (j, lo, hi, se) in enumerate(parts):
            s0, s1 = max(a, int(starts[i])), min(b, int(starts[i + 1]))
            if s0 < s1:
                r0, r1 = s0 - int(starts[i]), s1 - int(starts[i])
                own.append(i)
                sub.append((j, lo[r0:r1], hi[r0:r1], se[r0:r1], scale))
        owners.append(own)
        pieces.append(sub)
    got: list[list[_Bounds]] = [[] for _ in parts]
    for own, res in zip(owners, executor.map(fn, outputs, recipe, pieces), strict=True):
        for i, r in zip(own, res, strict=True):
            got[i].append(r)
    return [
        (
            np.concatenate([r[0] for r in rs]),
            np.concatenate([r[1] for r in rs]),
            np.concatenate([r[2] for r in rs]),
            np.concatenate([r[3] for r in rs]),
        )
        for rs in got
    ]
