"""The best admissible steady output: the T-weighted projection of a target on Y_t.

Solved exactly, in numpy alone (no scipy: ``rnmpct simulate`` and a controller in a user's
loop never import scipy.optimize, half a second of every start): the projection is a least
distance problem, which Lawson and Hanson reduce to a non-negative least squares problem
(C. L. Lawson, R. J. Hanson, *Solving Least Squares Problems*, SIAM 1995, ch. 23), solved
by their active-set algorithm in finitely many steps.
"""

from __future__ import annotations

import contextlib

import numpy as np


def nnls(E: np.ndarray, f: np.ndarray) -> np.ndarray:
    """``argmin_{w ≥ 0} ‖E w − f‖``: Lawson and Hanson's active-set algorithm (NNLS).

    Parameters
    ----------
    E : (m, k)
        Matrix.
    f : (m,)
        Right-hand side.

    Returns
    -------
    (k,) array
        The minimiser (its zero entries exactly 0).

    Raises
    ------
    RuntimeError
        When the algorithm has not ended after ``3 k`` outer steps (it ends in finitely
        many in exact arithmetic; round-off can make it cycle).
    """
    m, k = E.shape
    w = np.zeros(k)
    passive = np.zeros(k, dtype=bool)
    tol = 10.0 * np.finfo(float).eps * max(m, k) * max(1.0, float(np.abs(E).sum(axis=0).max()))
    for _ in range(3 * k + 1):
        grad = E.T @ (f - E @ w)
        free = ~passive & (grad > tol)
        if not free.any():
            return w
        passive[int(np.argmax(np.where(free, grad, -np.inf)))] = True
        while True:
            s = np.zeros(k)
            s[passive] = np.linalg.lstsq(E[:, passive], f, rcond=None)[0]
            if (s[passive] > tol).all():
                break
            # back along w -> s to the first passive entry that reaches zero, drop it
            bad = passive & (s <= tol)
            alpha = float(np.min(w[bad] / (w[bad] - s[bad])))
            w = w + alpha * (s - w)
            passive &= w > tol
            w[~passive] = 0.0
        w = s
    raise RuntimeError(f"nnls: no solution after {3 * k + 1} steps (round-off cycling)")


def project_to_polytope(A: np.ndarray, b: np.ndarray, T: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``y_s* = argmin_{z : A z ≤ b} (z − y)ᵀ T (z − y)``: the best admissible steady output.

    The steady output the closed loop converges to for a constant target ``y_t = y``
    (the offset cost ‖y_s − y_t‖²_T of P_Np is minimised over Y_t). With ``T = L Lᵀ`` and
    ``u = Lᵀ (z − y)`` it is the least distance problem ``min ‖u‖ s.t. G u ≥ h``,
    ``G = −A L⁻ᵀ``, ``h = A y − b`` (rows scaled to unit norm), solved through the
    non-negative least squares problem ``min_{w ≥ 0} ‖[Gᵀ; hᵀ] w − e_{p+1}‖`` (:func:`nnls`):
    with its residual ``r``, ``u = −r_{1..p} / r_{p+1}``.

    Parameters
    ----------
    A : (k, p)
        Rows of Y_t = {z : A z ≤ b} (bounded, non-empty).
    b : (k,)
        Right-hand side.
    T : (p, p)
        Positive definite weight (the offset cost's T).
    y : (p,)
        The target y_t.

    Returns
    -------
    (p,) array
        ``y`` itself when it is in Y_t; else the least distance solution, polished by
        solving the KKT system of its active set exactly (kept when primal and dual
        feasible).

    Raises
    ------
    ValueError
        When ``A z ≤ b`` has no solution (the residual of the NNLS problem vanishes).
    """
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    T = np.asarray(T, dtype=float)
    y = np.asarray(y, dtype=float).reshape(-1)
    if (A @ y <= b).all():
        return y.copy()
    p = y.size
    norms = np.linalg.norm(A, axis=1)
    norms = np.where(norms > 0.0, norms, 1.0)
    L = np.linalg.cholesky(T)
    # G = −A L⁻ᵀ (rows of unit norm), h = A y − b in the same scaling
    G = -np.linalg.solve(L, A.T).T / norms[:, None]
    h = (A @ y - b) / norms
    E = np.vstack([G.T, h[None, :]])
    f = np.zeros(p + 1)
    f[p] = 1.0
    r = E @ nnls(E, f) - f
    if abs(r[p]) <= 1e-12:
        raise ValueError("project_to_polytope: {z : A z <= b} is empty")
    u = -r[:p] / r[p]
    z = y + np.linalg.solve(L.T, u)
    act = np.flatnonzero(A @ z >= b - 1e-7)
    if act.size:
        Aa = A[act]
        Ti = np.linalg.inv(T)
        with contextlib.suppress(np.linalg.LinAlgError):
            lam = np.linalg.solve(Aa @ Ti @ Aa.T, Aa @ y - b[act])
            zp = y - Ti @ Aa.T @ lam
            if (A @ zp <= b + 1e-10).all() and (lam >= -1e-9).all():
                z = zp
    return z


__all__ = ["nnls", "project_to_polytope"]
