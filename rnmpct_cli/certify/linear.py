"""Certified bounds of the linearised terminal conditions over Y_t: ``λ̄ ≥ max ‖M(y)‖₂²``
(contraction, ``M = P^{1/2} A_K P^{-1/2}``) and ``μ ≤ min λ_min(S(y))`` (linear decrease,
``S = P^{-1/2}(P − Q − A_KᵀPA_K)P^{-1/2}``), by branch and bound over y-boxes with
the interval matrices of :meth:`~.functions.TerminalFunctions.matrices`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..design.types import Design
from ..model.plant import Plant
from ..sets.polytope import Polytope
from .bnb import (
    Batch,
    Boxes,
    Budget,
    Search,
    SearchResult,
    bisect_widest,
    branch_and_bound,
    polytope_root,
    pruner,
)
from .functions import TerminalFunctions
from .implicit import ImplicitMatrices, terminal_matrices
from .rounding import BoolArray, FloatArray, IntArray


@dataclass(frozen=True, eq=False)
class LinearCertificate:
    """Certified bounds of the linearised terminal conditions over Y_t.

    Attributes
    ----------
    lambda_bar : float
        ``λ̄ ≥ max_{y∈Y_t} ‖P^{1/2} A_K(y) P^{-1/2}‖₂²`` (contraction of the linearisation).
    lambda_sampled : float
        ``max`` of the exact value over the samples (a lower bound of the true max).
    mu : float
        ``μ ≤ min_{y∈Y_t} λ_min(P^{-1/2}(P − Q − A_KᵀPA_K)P^{-1/2})`` (linear decrease).
    mu_sampled : float
        ``min`` of the exact value over the samples.
    box_lo, box_hi : numpy.ndarray
        Shape (B, p): the y-boxes (leaves) covering Y_t.
    box_lambda, box_mu : numpy.ndarray
        Shape (B,): λ̄_b and μ_b of each leaf.
    converged : bool
        Both bounds within the tolerance of the sampled values.
    n_boxes, n_samples : int
        Boxes bounded and samples of Y_t used for the targets.
    unsettled : int
        Leaves left unsettled because the box budget was spent (0 when it was not).
    seconds : float
        Wall-clock time (measured, never used to decide).
    method : str
        How it was certified (for reports).
    """

    lambda_bar: float
    lambda_sampled: float
    mu: float
    mu_sampled: float
    box_lo: FloatArray
    box_hi: FloatArray
    box_lambda: FloatArray
    box_mu: FloatArray
    n_boxes: int
    n_samples: int
    converged: bool
    unsettled: int
    seconds: float
    method: str = (
        "interval matrices [M](Y_b), [S](Y_b) over y-boxes covering Y_t; "
        "‖M‖ ≤ ‖M_c‖ + ‖ΔM‖, λ_min(S) ≥ λ_min(S_c) − ‖ΔS‖"
    )


@dataclass(frozen=True, eq=False)
class _Bounded(Batch):
    """y-boxes (N, p) with their bounds λ̄_b, μ_b (N,)."""

    lo: FloatArray
    hi: FloatArray
    lam: FloatArray
    mu: FloatArray


def _linear_bnb(
    fns: TerminalFunctions | ImplicitMatrices,
    poly: Polytope,
    lam_target: float,
    mu_target: float,
    tol: float,
    budget: Budget,
) -> SearchResult[_Bounded | None]:
    """Leaves covering Y_t with their λ̄_b, μ_b (in the order they settled), the number of
    boxes bounded, whether every leaf settled and how many did not.

    Branch and bound from the bounding box of Y_t (boxes outside dropped); a leaf is
    settled when ``λ̄_b ≤ λ_s (1 + tol)`` and ``μ_b ≥ μ_s − tol max(|μ_s|, 1e-6)`` (or it
    can no longer be bisected); the others are all bisected along their widest coordinate
    relative to Y_t.
    """
    root, scale = polytope_root(poly)
    lam_ok = lam_target * (1.0 + tol)
    mu_ok = mu_target - tol * max(abs(mu_target), 1e-6)

    def bound(bx: Boxes) -> _Bounded:
        data = fns.lambda_mu(bx.lo, bx.hi)
        return _Bounded(bx.lo, bx.hi, data.lam, data.mu)

    def settle(it: _Bounded) -> BoolArray:
        width = (it.hi - it.lo) / scale
        can_split = (width.max(axis=1) > 1e-9) & (0.5 * (it.lo + it.hi) > it.lo).any(axis=1)
        return ((it.lam <= lam_ok) & (it.mu >= mu_ok)) | ~can_split

    def fold(leaves: _Bounded | None, it: _Bounded) -> _Bounded:
        return it if leaves is None else leaves.concat(it)

    def split(it: _Bounded, _n: int) -> tuple[Boxes, IntArray]:
        return bisect_widest(it.lo, it.hi, scale), np.zeros(0, dtype=np.intp)

    search = Search(bound, settle, fold, split, prune=pruner(poly))
    res = branch_and_bound(root, search, None, budget)
    return res


def certify_linear(
    design: Design,
    plant: Plant,
    *,
    tol: float = 2e-3,
    max_boxes: int = 200_000,
    n_samples: int = 2000,
    seed: int = 0,
    functions: TerminalFunctions | ImplicitMatrices | None = None,
) -> LinearCertificate | None:
    """Certified ``λ̄ ≥ max ‖P^{1/2}A_K P^{-1/2}‖₂²`` and ``μ ≤ min λ_min(S)`` over the whole Y_t
    (the linearised Assumption 7.5 and eq. (rnmpct_lyap_ineq)).

    Parameters
    ----------
    design : Design
        Needs ``gain`` and ``setpoints``.
    plant : Plant
        A closed form, or a square steady-state system (``p = m``).
    tol : float
        Relative tolerance against the sampled max of ``‖M‖²`` / min of ``λ_min(S)``.
    max_boxes : int
        Box budget; the bounds are sound whenever it ends (``unsettled`` counts the
        boxes it left).
    n_samples : int
        Samples of Y_t for the targets ``max ‖M‖²`` / ``min λ_min(S)``.
    seed : int
        Seed of the samples.
    functions : TerminalFunctions or ImplicitMatrices, optional
        Reused (its enclosure caches too); built from the design if absent: from the
        closed form, or else over the Krawczyk enclosures of the steady states
        (:class:`~.implicit.ImplicitMatrices`).

    Returns
    -------
    LinearCertificate or None
        ``None`` without a closed-form steady state when ``p != m``.
    """
    t0 = time.perf_counter()
    g = design.gain
    fns = functions or terminal_matrices(plant, g.K, g.P, design.spec.Q)
    if fns is None:
        return None
    poly = design.setpoints.polytope
    ys = poly.interior_samples(n_samples, seed=seed)
    lam_s, mu_s = fns.numeric_lambda_mu(ys)
    lam_s, mu_s = lam_s[np.isfinite(lam_s)], mu_s[np.isfinite(mu_s)]
    budget = Budget(max_boxes)
    res = _linear_bnb(fns, poly, float(lam_s.max()), float(mu_s.min()), tol, budget)
    leaves = res.value
    assert leaves is not None
    lo, hi, lam, mu = leaves.lo, leaves.hi, leaves.lam, leaves.mu
    return LinearCertificate(
        lambda_bar=float(lam.max()),
        lambda_sampled=float(lam_s.max()),
        mu=float(mu.min()),
        mu_sampled=float(mu_s.min()),
        box_lo=lo,
        box_hi=hi,
        box_lambda=lam,
        box_mu=mu,
        n_boxes=res.n_boxes,
        n_samples=len(ys),
        converged=res.converged,
        unsettled=res.unsettled,
        seconds=time.perf_counter() - t0,
    )
