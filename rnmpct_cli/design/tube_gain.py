"""A prestabilising gain K chosen for the tube as well as for the terminal LMI.

The tubes of Algorithm ``alg:F_R`` grow like the spectral radius of the state Lipschitz
table ``L_x[i, a] = sup_z |(f_x + f_u K)[i, a]|`` over ``z ∈ X × U × W`` (Assumption 1,
eq. (rnmpct_componentwise_Lipschitz)). The gain of the terminal LMIs is chosen at the
steady states only; over the whole box its ``L_x`` may grow (ρ(L_x) > 1) where another K
contracts. Any K is admissible in the paper's construction (its proofs only need the tables
of the K used, and the terminal LMIs for it), so K may be chosen to make ρ(L_x) small:

* Jacobians ``(A_i, B_i)`` at ``N`` points of ``X × U × W`` (the grid and random points of
  :func:`~rnmpct_cli.design.lipschitz.sample_points`), in coordinates scaled by the
  half-widths of X and U;
* for a positive weight ``v``, the linear programme

      minimise  t + λ Σ|K̃|   over K̃, M̃ ≥ 0, t
      subject to  −M̃ ≤ Ã_i + B̃_i K̃ ≤ M̃  (entrywise, every i),   M̃ v ≤ t v,

  whose optimum bounds ``ρ(max_i |Ã_i + B̃_i K̃|) ≤ t`` (Collatz-Wielandt);
* ``v`` the Perron vector of the tight ``max_i |Ã_i + B̃_i K̃|`` of the last K, starting
  from the terminal LMI's K; the best K found is kept (the sequence of t is
  non-increasing from the start's spectral radius).

``P`` then solves the terminal LMIs for this fixed K
(:func:`~rnmpct_cli.design.gain.solve_gain_lmi` with ``K_fixed``). The table ``L_x`` that
the design uses is computed afterwards over the whole box as for any K
(:func:`~rnmpct_cli.design.lipschitz.compute_lipschitz`), so nothing here needs to be an
upper bound: the LP only chooses K.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.plant import Plant
from .lipschitz import domain_box, eval_chunks, jacobian_blocks, sample_points


@dataclass(frozen=True, eq=False)
class TubeGain:
    """The gain of :func:`tube_gain` and what it buys on the samples.

    Attributes
    ----------
    K : (m, n) array
        The gain.
    growth : float
        ``ρ(max_i |A_i + B_i K|)`` over the samples.
    growth_start : float
        The same for the starting gain.
    iterations : int
        Linear programmes solved.
    samples : int
        Jacobian samples N.
    """

    K: np.ndarray
    growth: float
    growth_start: float
    iterations: int
    samples: int


def box_jacobians(
    plant: Plant, n_random: int = 1500, seed: int = 0, max_vertices: int = 512
) -> tuple[np.ndarray, np.ndarray]:
    """``f_x`` and ``f_u`` at grid and random points of ``X × U × W``.

    Parameters
    ----------
    plant : Plant
        The plant.
    n_random : int
        Random points (uniform, ``seed``), besides the 3-per-axis grid (at most
        ``max_vertices`` of its points).
    seed : int
        Seed.
    max_vertices : int
        Cap on the grid points.

    Returns
    -------
    A : (N, n, n) array
    B : (N, n, m) array
    """
    n, m = plant.n, plant.m
    lo, hi = domain_box(plant)
    Z, *_ = sample_points(lo, hi, 3, n_random, seed, max_vertices=max_vertices)
    fun, _ = jacobian_blocks(plant, np.zeros((m, n)))
    T = eval_chunks(fun, Z).reshape(Z.shape[0], -1, n).transpose(0, 2, 1)
    finite = np.isfinite(T).all(axis=(1, 2))
    return T[finite, :, :n], T[finite, :, n : n + m]


def closed_loop_bound(A: np.ndarray, B: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``max_i |A_i + B_i K|`` entrywise, (n, n).

    Parameters
    ----------
    A : (N, n, n) array
        Samples of ``f_x``.
    B : (N, n, m) array
        Samples of ``f_u``.
    K : (m, n) array
        The gain.

    Returns
    -------
    (n, n) array
    """
    return np.abs(A + B @ np.asarray(K, dtype=float)[None]).max(axis=0)


def _spectral_radius(M: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def _perron_vector(M: np.ndarray) -> np.ndarray:
    ev, vec = np.linalg.eig(M)
    v = np.abs(np.real(vec[:, int(np.argmax(np.abs(ev)))]))
    return np.maximum(v, 1e-3 * max(float(v.max()), 1e-300))


def _growth_lp(At: np.ndarray, Bt: np.ndarray, v: np.ndarray, lam: float) -> np.ndarray | None:
    """The LP of the module doc in scaled coordinates; returns K̃ (m, n) or None."""
    from scipy import sparse
    from scipy.optimize import linprog

    N, n, _ = At.shape
    m = Bt.shape[2]
    nk, nM = m * n, n * n
    iK, iM, it, iS = 0, nk, nk + nM, nk + nM + 1
    nv = iS + nk
    # ±(Ã_i + B̃_i K̃)[r, a] − M̃[r, a] ≤ ∓Ã_i[r, a]: one row per (i, r, a, sign)
    j, r, a = np.meshgrid(np.arange(N), np.arange(n), np.arange(n), indexing="ij")
    j, r, a = j.ravel(), r.ravel(), a.ravel()
    rows_k = np.repeat(np.arange(j.size), m)
    cols_k = iK + (np.arange(m)[None, :] * n + a[:, None]).ravel()
    vals_k = Bt[j, r, :].ravel()
    rows, cols, vals, rhs = [], [], [], []
    for sgn, off in ((1.0, 0), (-1.0, j.size)):
        rows += [rows_k + off, np.arange(j.size) + off]
        cols += [cols_k, iM + r * n + a]
        vals += [sgn * vals_k, -np.ones(j.size)]
        rhs.append(-sgn * At[j, r, a])
    base = 2 * j.size
    # (M̃ v)_r − t v_r ≤ 0
    rr, aa = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    rows += [base + rr.ravel(), base + np.arange(n)]
    cols += [iM + (rr * n + aa).ravel(), np.full(n, it)]
    vals += [v[aa.ravel()], -v]
    rhs.append(np.zeros(n))
    base += n
    # ±K̃ − S ≤ 0
    q = np.arange(nk)
    for sgn, off in ((1.0, 0), (-1.0, nk)):
        rows += [base + off + q, base + off + q]
        cols += [iK + q, iS + q]
        vals += [np.full(nk, sgn), -np.ones(nk)]
    rhs.append(np.zeros(2 * nk))
    A_ub = sparse.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(base + 2 * nk, nv),
    )
    c = np.zeros(nv)
    c[it] = 1.0
    c[iS:] = lam
    bounds = [(None, None)] * nk + [(0, None)] * (nM + 1 + nk)
    res = linprog(c, A_ub=A_ub, b_ub=np.concatenate(rhs), bounds=bounds, method="highs")
    return res.x[:nk].reshape(m, n) if res.status == 0 else None


def tube_gain(
    plant: Plant,
    K0: np.ndarray,
    lam: float = 1e-3,
    iterations: int = 6,
    n_random: int = 1500,
    seed: int = 0,
) -> TubeGain:
    """The gain that makes the tube grow least, by the LPs of the module doc.

    Parameters
    ----------
    plant : Plant
        The plant (its boxes give the samples and the scaling).
    K0 : (m, n) array
        The starting gain (the terminal LMI's).
    lam : float
        Weight of ``Σ|K̃|`` (scaled gain): keeps ``|K| R(j)``, the input tightening, small.
    iterations : int
        Linear programmes at most (stops when the growth no longer drops by 1e-6).
    n_random : int
        Random Jacobian samples (:func:`box_jacobians`).
    seed : int
        Their seed.

    Returns
    -------
    TubeGain
        The best gain seen (``K0`` itself when no LP improves on it).
    """
    spec = plant.spec
    dx = 0.5 * (spec.x_max - spec.x_min)
    du = 0.5 * (spec.u_max - spec.u_min)
    A, B = box_jacobians(plant, n_random, seed)
    At = A / dx[None, :, None] * dx[None, None, :]
    Bt = B / dx[None, :, None] * du[None, None, :]
    K0 = np.asarray(K0, dtype=float)
    best_K, best = K0, _spectral_radius(closed_loop_bound(A, B, K0))
    start = best
    Kt = K0 / du[:, None] * dx[None, :]
    done = 0
    for done in range(1, iterations + 1):  # noqa: B007 - the count is reported
        Mt = np.abs(At + Bt @ Kt[None]).max(axis=0)
        nxt = _growth_lp(At, Bt, _perron_vector(Mt), lam)
        if nxt is None:
            break
        K = nxt * du[:, None] / dx[None, :]
        g = _spectral_radius(closed_loop_bound(A, B, K))
        improved = g < best - 1e-6
        if g < best:
            best_K, best = K, g
        if not improved:
            break
        Kt = nxt
    return TubeGain(best_K, best, start, done, A.shape[0])


__all__ = ["TubeGain", "box_jacobians", "closed_loop_bound", "tube_gain"]
