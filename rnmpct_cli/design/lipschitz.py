"""Component-wise Lipschitz constants of the plant under the prestabilising law.

Algorithm ``alg:lipschitz`` of the paper's appendix (Assumption 1): with
``u = K x + c`` and ``z = (x, u, w)`` ranging over the box ``X × U × W``,

    L_x[i, a] >= sup_z |(f_x + f_u K)[i, a]|,
    L_v[i, b] >= sup_z |f_u[i, b]|,
    L_w[i, c] >= sup_z |f_w[i, c]|.

On the convex box these Jacobian bounds are component-wise Lipschitz constants in the
sense of eq. (rnmpct_componentwise_Lipschitz). A sampled maximum is only a LOWER bound of the
supremum; the ``sampled`` method therefore inflates it by a stated relative margin and
records the sample counts and the argmax of every entry. The ``certified`` method (a
branch and bound on interval enclosures, :mod:`rnmpct_cli.certify.branch_and_bound`) gives true
upper bounds.
"""

from __future__ import annotations

import functools
import itertools
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from ..errors import DesignError, DesignFailure
from ..executor import Executor, LocalExecutor, Recipe, fingerprint
from ..model.plant import Plant, build_plant
from ..model.spec import LipschitzOptions, PlantSpec
from .pointwise import PointTape
from .types import LipschitzTables

if TYPE_CHECKING:
    from ..certify.guards import EnclosureFailure

CHUNK = 100_000


def jacobian_blocks(plant: Plant, K: np.ndarray) -> tuple[ca.Function, np.ndarray]:
    """The Jacobian blocks whose suprema are the Lipschitz tables (Algorithm ``alg:lipschitz``).

    Parameters
    ----------
    plant : Plant
        The plant.
    K : (m, n) array
        Local gain of ``u = K x + c``.

    Returns
    -------
    fun : casadi.Function
        ``z = (x, u, w) -> vec([f_x + f_u K, f_u, f_w])`` (column-major, n·(n+m+r) entries).
    zero : (n, n+m+r) bool array
        Entries that are identically zero in the expression.
    """
    z = ca.vertcat(plant.x, plant.u, plant.w)
    fx = ca.jacobian(plant.f_expr, plant.x)
    fu = ca.jacobian(plant.f_expr, plant.u)
    fw = ca.jacobian(plant.f_expr, plant.w)
    M = ca.horzcat(fx + ca.mtimes(fu, ca.DM(K)), fu, fw)
    M = ca.densify(M)
    zero = np.array(
        [
            [bool(ca.is_equal(ca.simplify(M[i, j]), 0)) for j in range(M.shape[1])]
            for i in range(M.shape[0])
        ]
    )
    return ca.Function("lipschitz_blocks", [z], [ca.vec(M)]), zero


def entry_table(vec: np.ndarray, n: int) -> np.ndarray:
    """The table ``[L_x, L_v, L_w]`` of per-entry values in the order of :func:`jacobian_blocks`.

    Parameters
    ----------
    vec : (n·(n+m+r),) array
        Values, column-major.
    n : int
        Number of states.

    Returns
    -------
    (n, n+m+r) array
    """
    return np.asarray(vec, dtype=float).reshape(-1, n).T


def domain_box(plant: Plant) -> tuple[np.ndarray, np.ndarray]:
    """The box ``X × U × W`` over which the Lipschitz tables hold.

    Parameters
    ----------
    plant : Plant
        The plant (its spec gives the boxes and w̄).

    Returns
    -------
    lo, hi : (n+m+r,) arrays
    """
    s = plant.spec
    lo = np.concatenate([s.x_min, s.u_min, -s.w_bar])
    hi = np.concatenate([s.x_max, s.u_max, s.w_bar])
    return lo, hi


def eval_chunks(fun: ca.Function, Z: np.ndarray) -> np.ndarray:
    """Evaluate ``fun`` at the rows of ``Z``, bit for bit as ``fun(z)`` at every row.

    Parameters
    ----------
    fun : casadi.Function
        One input of size d, one output of size K_out.
    Z : (N, d) array
        The points.

    Returns
    -------
    (N, K_out) array
        (A transposed view of :func:`eval_columns`.)
    """
    return eval_columns(fun, Z).T


def eval_columns(fun: ca.Function, Z: np.ndarray) -> np.ndarray:
    """Evaluate ``fun`` at the rows of ``Z``, one output per row of the result.

    An SX function made of exactly reproducible instructions runs as a numpy tape
    (:class:`~.pointwise.PointTape`). Any other function is mapped over chunks of 100 000
    points (two threads): one mapped function of the chunk size, built once and called
    through CasADi's buffer interface on numpy arrays (no conversion through Python
    lists); the last, partial chunk is padded by repeating its last point. Either way the
    values are bit for bit those of ``fun(z)``.

    Parameters
    ----------
    fun : casadi.Function
        One input of size d, one output of size K_out.
    Z : (N, d) array
        The points.

    Returns
    -------
    (K_out, N) array
        Column ``j`` is ``fun(Z[j])``.
    """
    Z = np.asarray(Z, dtype=float)
    tape = PointTape.build(fun)
    if tape is not None:
        return tape.evaluate(Z)
    n_pts, k_out = Z.shape[0], fun.size1_out(0)
    out = np.empty((k_out, n_pts))
    if n_pts == 0:
        return out
    size = min(CHUNK, n_pts)
    mapped = fun.map(size, "thread", 2)
    # column-major (d, size) and (K_out, size) CasADi matrices are C-ordered (size, d) and
    # (size, K_out) numpy arrays
    z_buf = np.zeros((size, Z.shape[1]))
    v_buf = np.zeros((size, k_out))
    dense = fun.nnz_in(0) == fun.numel_in(0) and fun.nnz_out(0) == fun.numel_out(0)
    if dense:  # the buffers hold the nonzeros: only dense input and output map onto them
        buf, call = mapped.buffer()
        buf.set_arg(0, memoryview(z_buf))
        buf.set_res(0, memoryview(v_buf))
    for start in range(0, n_pts, size):
        stop = min(start + size, n_pts)
        z_buf[: stop - start] = Z[start:stop]
        z_buf[stop - start :] = Z[stop - 1]
        if dense:
            call()
        else:
            v_buf[:] = np.asarray(mapped(z_buf.T), dtype=float).T
        out[:, start:stop] = v_buf[: stop - start].T
    return out


def top_indices(v: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` largest entries of ``v``, largest first, ties by lowest index.

    The same as ``np.argsort(-v, kind="stable")[:k]``, without sorting all of ``v``: the
    ``k``-th largest value ``t`` by a partial selection, then a stable sort of the entries
    ``≥ t``. (A plain ``argsort`` leaves the order of ties to the sort algorithm, which
    differs between numpy builds and CPUs; where the top values are distinct both agree.)

    Parameters
    ----------
    v : (N,) array
        Values, without NaN.
    k : int
        How many.

    Returns
    -------
    (min(k, N),) int array
    """
    k = min(k, v.size)
    if k <= 0:
        return np.zeros(0, dtype=np.intp)
    t = np.partition(v, v.size - k)[v.size - k]
    cand = np.flatnonzero(v >= t)
    return cand[np.argsort(-v[cand], kind="stable")[:k]]


class _Gradient:
    """``z -> (g(z), ∂g/∂z)`` of a CasADi function through its buffer interface: the values
    of ``grad(z)`` without building CasADi matrices (the local searches call it often)."""

    def __init__(self, grad: ca.Function, d: int) -> None:
        self.z = np.zeros(d)
        self.g = np.zeros(int(grad.nnz_out(0)))
        self.jnz = np.zeros(int(grad.nnz_out(1)))
        rows, cols = grad.sparsity_out(1).get_triplet()
        self.rows = np.asarray(rows, dtype=int)
        self.cols = np.asarray(cols, dtype=int)
        self.d = d
        self.buf, self.call = grad.buffer()
        self.buf.set_arg(0, memoryview(self.z))
        self.buf.set_res(0, memoryview(self.g))
        self.buf.set_res(1, memoryview(self.jnz))

    def value(self, z: np.ndarray, k: int) -> float:
        """``g_k(z)``."""
        np.copyto(self.z, z)
        self.call()
        return float(self.g[k])

    def value_and_row(self, z: np.ndarray, k: int) -> tuple[float, np.ndarray]:
        """``g_k(z)`` and the dense row ``∂g_k/∂z`` (d,)."""
        np.copyto(self.z, z)
        self.call()
        row = np.zeros(self.d)
        sel = self.rows == k
        row[self.cols[sel]] = self.jnz[sel]
        return float(self.g[k]), row


def sample_points(
    lo: np.ndarray, hi: np.ndarray, grid: int, n_random: int, seed: int, max_vertices: int = 4096
) -> tuple[np.ndarray, int, int, int]:
    """Box vertices (all, or ``max_vertices`` random ones), a full grid with ``grid`` points
    per axis (capped at ~1e6 points) and ``n_random`` uniform points. Returns
    (Z (N, d), n_vertices, n_grid, n_random)."""
    d = lo.size
    rng = np.random.default_rng(seed)
    if 2**d <= max_vertices:
        corners = np.array(list(itertools.product([0.0, 1.0], repeat=d)))
    else:
        corners = rng.integers(0, 2, size=(max_vertices, d)).astype(float)
    V = lo + corners * (hi - lo)
    g = grid
    while g > 2 and g**d > 1_000_000:
        g -= 1
    axes = [np.linspace(lo[i], hi[i], g) for i in range(d)]
    G = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)
    Rn = lo + rng.random((n_random, d)) * (hi - lo)
    return np.concatenate([V, G, Rn]), V.shape[0], G.shape[0], Rn.shape[0]


class _Sampler:
    """The Jacobian blocks ``fun`` of the sampling and their gradient (built on first use,
    for the local searches)."""

    def __init__(self, fun: ca.Function) -> None:
        self.fun = fun
        self._grad: _Gradient | None = None

    @property
    def grad(self) -> _Gradient:
        """``z -> (g(z), ∂g/∂z)`` of ``fun``."""
        if self._grad is None:
            d = int(self.fun.size1_in(0))
            z = ca.SX.sym("z", d)
            g = self.fun(z)
            self._grad = _Gradient(ca.Function("grad", [z], [g, ca.jacobian(g, z)]), d)
        return self._grad


@dataclass(frozen=True, eq=False)
class BlocksRecipe:
    """What a worker of a cluster needs for the certified Lipschitz tables (a
    :class:`~rnmpct_cli.executor.Recipe` of the function of :func:`jacobian_blocks`, for
    :func:`~rnmpct_cli.certify.certified_abs_sup`): the plant is built anew from the spec.

    Attributes
    ----------
    spec : PlantSpec
        The plant spec (``build_plant(spec)``).
    K : numpy.ndarray
        Shape (m, n): the gain of ``u = K x + c``.
    """

    spec: PlantSpec
    K: np.ndarray

    @functools.cached_property
    def key(self) -> str:
        """Hash of the spec and K."""
        return fingerprint("lipschitz blocks", self.spec, self.K)

    def build(self) -> ca.Function:
        """The function of :func:`jacobian_blocks` for ``build_plant(spec)`` and K.

        Returns
        -------
        casadi.Function
        """
        return jacobian_blocks(build_plant(self.spec), self.K)[0]


@dataclass(frozen=True, eq=False)
class LipschitzRecipe(BlocksRecipe):
    """What a worker of a cluster needs for the sampling of the Lipschitz tables (a
    :class:`~rnmpct_cli.executor.Recipe`): the blocks of :class:`BlocksRecipe`, wrapped
    for the sampler.

    Attributes
    ----------
    spec : PlantSpec
        The plant spec (``build_plant(spec)``).
    K : numpy.ndarray
        Shape (m, n): the gain of ``u = K x + c``.
    """

    @functools.cached_property
    def key(self) -> str:
        """Hash of the spec and K."""
        return fingerprint("lipschitz", self.spec, self.K)

    def build(self) -> _Sampler:  # type: ignore[override]
        """The blocks of :func:`jacobian_blocks` for ``build_plant(spec)`` and K.

        Returns
        -------
        _Sampler
        """
        return _Sampler(super().build())


@dataclass(frozen=True)
class _SpanMaxima:
    """Per output (K_out,) of a span of the sample points: the largest ``|g_k|``, its first
    index, and the ``k`` best indices (ascending) with their values (:func:`top_indices`)."""

    best: np.ndarray
    idx: np.ndarray
    top_idx: tuple[np.ndarray, ...]
    top_val: tuple[np.ndarray, ...]


def _span_maxima(sm: _Sampler, item: tuple[np.ndarray, int, int]) -> _SpanMaxima:
    """:class:`_SpanMaxima` of the points ``Z`` (n, d) that start at index ``offset``."""
    Z, offset, k = item
    vals = eval_columns(sm.fun, Z)  # (n_out, n)
    np.abs(vals, out=vals)
    np.copyto(vals, -np.inf, where=~np.isfinite(vals))
    rows = np.arange(vals.shape[0])
    idx = vals.argmax(axis=1)
    tops = [np.sort(top_indices(v, k)) for v in vals]
    return _SpanMaxima(
        vals[rows, idx],
        idx + offset,
        tuple(t + offset for t in tops),
        tuple(v[t] for v, t in zip(vals, tops, strict=True)),
    )


def _merge_maxima(parts: list[_SpanMaxima], k: int) -> tuple[np.ndarray, np.ndarray, list]:
    """The maxima, their first indices and the ``k`` best indices (largest first, ties by
    lowest index, as :func:`top_indices` over all points) from the spans, in order."""
    best, idx = parts[0].best.copy(), parts[0].idx.copy()
    for pt in parts[1:]:
        more = pt.best > best  # a tie keeps the earlier span: the first index overall
        best[more], idx[more] = pt.best[more], pt.idx[more]
    starts = []
    for j in range(best.size):
        cidx = np.concatenate([pt.top_idx[j] for pt in parts])
        cval = np.concatenate([pt.top_val[j] for pt in parts])
        starts.append(cidx[top_indices(cval, k)])
    return best, idx, starts


def _refine(
    sm: _Sampler, item: tuple[int, np.ndarray, float, np.ndarray, np.ndarray, np.ndarray]
) -> tuple[float, np.ndarray, int]:
    """Bounded local maximisations of ``|g_k|`` from the start points (S, d): the best value
    and point (starting from the sampled ``best``, ``arg``) and the number of searches."""
    from scipy.optimize import minimize

    k, starts, best, arg, lo, hi = item
    grad = sm.grad
    bounds = list(zip(lo, hi, strict=True))
    arg = arg.copy()
    n_local = 0
    for z0 in starts:
        sign = 1.0 if grad.value(z0, k) >= 0 else -1.0

        def obj(zz: np.ndarray, k: int = k, sign: float = sign) -> tuple[float, np.ndarray]:
            gv, jv = grad.value_and_row(zz, k)
            return -sign * gv, -sign * jv

        res = minimize(
            obj, z0, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": 100}
        )
        n_local += 1
        zz = np.clip(res.x, lo, hi)
        val = abs(grad.value(zz, k))
        if np.isfinite(val) and val > best:
            best = val
            arg = zz
    return float(best), arg, n_local


def sampled_abs_max(
    fun: ca.Function,
    lo: np.ndarray,
    hi: np.ndarray,
    opts: LipschitzOptions,
    executor: Executor | None = None,
    recipe: Recipe[_Sampler] | None = None,
) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """Best sampled ``max |g_k(z)|`` of every output of ``fun`` over the box, refined by
    bounded local maximisation (L-BFGS-B with CasADi gradients) from the best
    ``opts.local_starts`` sample points of each output.

    With a remote ``executor`` the points are evaluated in spans and the local searches
    run one output a task on its workers (which build ``fun`` from ``recipe``); the maxima
    are merged here as over all points at once (first index of a maximum, best starts by
    value then index), so the result is the same.

    Returns ``best`` (K_out,), ``argmax`` (K_out, d) and the sample counts.
    """
    Z, nv, ng, nr = sample_points(lo, hi, opts.grid, opts.random, opts.seed)
    k = opts.local_starts
    local = _Sampler(fun)
    ex: Executor = LocalExecutor() if executor is None or not executor.remote else executor
    cuts = np.linspace(0, Z.shape[0], ex.pieces(Z.shape[0]) + 1).astype(int)
    spans = [(Z[a:b], int(a), k) for a, b in itertools.pairwise(cuts)]
    best, best_idx, starts = _merge_maxima(ex.map(_span_maxima, local, recipe, spans), k)
    arg = Z[best_idx].copy()
    todo = [j for j in range(best.size) if best[j] != 0.0]
    items = [(j, Z[starts[j]], float(best[j]), arg[j], lo, hi) for j in todo]
    n_local = 0
    for j, (bj, aj, nj) in zip(todo, ex.map(_refine, local, recipe, items), strict=True):
        best[j], arg[j] = bj, aj
        n_local += nj
    counts = {"vertices": nv, "grid": ng, "random": nr, "local": n_local}
    return best, arg, counts


def unbounded_entries(
    plant: Plant,
    upper: np.ndarray,
    lower: np.ndarray,
    boxes: int,
    failures: tuple[EnclosureFailure | None, ...] = (),
) -> None:
    """Refuse a certified table with an unbounded entry, naming it and the sub-expression.

    Parameters
    ----------
    plant : Plant
        Its variable names label the entries and the box coordinates.
    upper : (n, n+m+r) array
        Certified upper bounds (structural zeros 0).
    lower : (n, n+m+r) array
        Sampled lower bounds.
    boxes : int
        Boxes the branch and bound spent.
    failures : tuple of EnclosureFailure or None
        Per entry, in the column-major order of :func:`jacobian_blocks` (``k = col·n +
        row``): the first tape instruction whose enclosure failed on a leaf box with an
        infinite bound (:attr:`~rnmpct_cli.certify.AbsSupBound.failures`); may be empty.

    Raises
    ------
    DesignError
        ``LIPSCHITZ_UNBOUNDED`` when some entry is not finite: the entry (table, row and
        column names), its sampled value, the sub-expression whose enclosure fails (a
        square root of an interval reaching below 0, a denominator interval containing 0,
        ...) with its enclosure and the box where it does, and the way out.
    """
    bad = np.argwhere(~np.isfinite(upper))
    if bad.size == 0:
        return
    spec = plant.spec
    rows = [v.name for v in spec.states]
    names = rows + [v.name for v in spec.inputs] + [v.name for v in spec.perturbations]
    table = ["L_x"] * spec.n + ["L_v"] * spec.m + ["L_w"] * spec.r
    i, j = (int(v) for v in bad[0])
    k = j * spec.n + i
    fail = failures[k] if k < len(failures) else None
    sampled = (
        f"sampled maximum {lower[i, j]:.4g}" if np.isfinite(lower[i, j]) else "no finite sample"
    )
    if fail is None:
        where = "its interval enclosures are not finite on part of the box"
    else:
        box = ", ".join(
            f"{nm} in [{a:.4g}, {b:.4g}]"
            for nm, a, b in zip(names, fail.box_lo, fail.box_hi, strict=True)
        )
        where = f"on the box {box}: {fail.describe(names)}"
    raise DesignError(
        f"design.lipschitz.method: certified: {len(bad)} of {upper.size} entries stay "
        f"unbounded after {boxes} boxes, e.g. {table[j]}[{rows[i]}, {names[j]}] (the entry "
        f"d f_{rows[i]} / d {names[j]}; {sampled}); {where}. A pole or a domain boundary "
        "that the discretised map reaches inside X x U x W (often an integrator stage "
        "leaving the domain: more dynamics.substeps), or a box too wide for the budget "
        "(design.lipschitz.max_boxes); use method: sampled (a sampled maximum with the "
        "stated margin) only if the map is smooth on the box",
        DesignFailure.LIPSCHITZ_UNBOUNDED,
    )


def compute_lipschitz(
    plant: Plant,
    K: np.ndarray,
    opts: LipschitzOptions,
    method: str | None = None,
    executor: Executor | None = None,
) -> LipschitzTables:
    """The tables ``L_x, L_v, L_w`` of Algorithm ``alg:lipschitz`` for the gain ``K``.

    ``sampled``: the maximum over samples and local searches times ``1 + margin`` (a
    sampled maximum is a lower bound of the supremum); ``certified``: upper bounds by a
    branch and bound on interval enclosures. Structural zeros are exactly 0.

    Parameters
    ----------
    plant : Plant
        The plant.
    K : (m, n) array
        Local gain of ``u = K x + c``.
    opts : LipschitzOptions
        ``design.lipschitz`` of the spec.
    method : str or None
        ``"sampled"`` or ``"certified"``; None: ``opts.method``.
    executor : Executor, optional
        Where the sample points are evaluated and the local searches run, and for
        ``certified`` the local searches and the enclosures of each round of its branch
        and bound (:mod:`rnmpct_cli.executor`; default: in this process). A remote one (a
        dask cluster) builds the plant from ``plant.spec`` on its workers; the tables are
        the same (only ``seconds`` differs).

    Returns
    -------
    LipschitzTables
    """
    t0 = time.perf_counter()
    method = method or opts.method
    n, m, r = plant.n, plant.m, plant.r
    fun, zero = jacobian_blocks(plant, K)
    lo, hi = domain_box(plant)
    recipe = LipschitzRecipe(plant.spec, np.asarray(K, dtype=float))
    best, arg, counts = sampled_abs_max(fun, lo, hi, opts, executor, recipe)
    cols = n + m + r
    lower = entry_table(best, n)
    argmax = arg.reshape(cols, n, lo.size).transpose(1, 0, 2)
    converged = None
    boxes = 0
    if method == "certified":
        from ..certify import certified_abs_sup

        res = certified_abs_sup(
            fun,
            lo,
            hi,
            rtol=opts.margin if opts.margin > 0 else 0.01,
            max_boxes=opts.max_boxes,
            executor=executor,
            recipe=BlocksRecipe(plant.spec, np.asarray(K, dtype=float)),
        )
        upper = entry_table(res.upper, n)
        lower = np.maximum(lower, entry_table(res.lower, n))
        converged = np.asarray(res.converged).reshape(-1, n).T
        boxes = int(res.n_boxes)
        unbounded_entries(plant, np.where(zero, 0.0, upper), lower, boxes, res.failures)
    else:
        upper = lower * (1.0 + opts.margin)
    upper = np.where(zero, 0.0, upper)
    return LipschitzTables(
        L_x=upper[:, :n].copy(),
        L_v=upper[:, n : n + m].copy(),
        L_w=upper[:, n + m :].copy(),
        lower=lower,
        upper=upper,
        argmax=argmax,
        structural_zero=zero,
        method=method,
        margin=opts.margin,
        n_samples=counts["vertices"] + counts["grid"] + counts["random"],
        n_vertices=counts["vertices"],
        n_grid=counts["grid"],
        n_random=counts["random"],
        n_local=counts["local"],
        seconds=time.perf_counter() - t0,
        K=np.asarray(K, dtype=float),
        certified_converged=converged,
        certified_boxes=boxes,
    )
