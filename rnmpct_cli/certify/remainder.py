"""The remainder of the linearisation, ``‖e(δ)‖_P ≤ ½ η ‖δ‖²_P`` on Ω, and the analytic
margins of Assumption 7.5 and eq. (rnmpct_lyap_ineq) built on it.

``e_i(δ) = ∫₀¹(1−t) δᵀ ∇²φ_i(tδ) δ dt`` (Taylor with integral remainder; ``tδ ∈ Ω`` for
``δ ∈ Ω``), so ``|e_i| ≤ ½ |δ|ᵀ H̄_i |δ|`` with ``H̄_i ≥ |∂²φ_i/∂δ²|`` entrywise over the
y-boxes and ``‖δ‖_P ≤ s``. The Hessian is that of ``F_i(x, u)`` along ``[I; K]``; it is
enclosed over ``x ∈ [x_s](Y_b) ± s σ_x``, ``u ∈ [u_s](Y_b) ± s σ_u`` (these contain every
such point), subdivided uniformly. Then ``|e_i| ≤ ½ s² h_i`` and
``‖e‖_P ≤ ½ s² η``, ``η = max_{signs} ‖D h‖_P`` (exact vertex enumeration).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from ..design.types import Design, terminal_inflation
from ..model.plant import Plant
from ..sets.ellipsoid import rho_omega as omega_level
from ..sets.ellipsoid import support_widths
from .implicit import TerminalIngredients, design_terminal_functions
from .linear import LinearCertificate, certify_linear
from .rounding import INF, LINALG_SAFETY, UNIT_ROUNDOFF, FloatArray, down, mag, sqrt_factors, up


@dataclass(frozen=True, eq=False)
class RemainderBound:
    """``‖φ(δ) − A_K δ‖_P ≤ ½ η ‖δ‖_P²`` for all ``y ∈ Y_t`` and ``‖δ‖_P ≤ s``.

    Attributes
    ----------
    s : float
        Radius (in ``‖·‖_P``) the bound holds for.
    eta : float
        ``η = max_{signs} ‖D h‖_P`` (``inf`` if an enclosure left the plant's domain).
    h : numpy.ndarray
        Shape (n,): ``|e_i| ≤ ½ s² h_i``.
    H_bar : numpy.ndarray
        Shape (n, n, n): ``H_bar[i] ≥ |∂²φ_i/∂δ²|`` entrywise.
    n_boxes : int
        Sub-boxes of (x, u) enclosed.
    method : str
        How it was bounded (for reports).
    """

    s: float
    eta: float
    h: FloatArray
    H_bar: FloatArray
    n_boxes: int
    method: str = (
        "interval Hessian of F along [I; K] over x ∈ [x_s](Y_b) ± s σ_x, u ∈ [u_s](Y_b) ± s σ_u "
        "(uniform subdivision), h_i = min(σᵀH̄_iσ, max_D λ_max(G D H̄_i D G)), vertex enumeration"
    )


def remainder_eta(H_bar: FloatArray, P: FloatArray) -> tuple[float, FloatArray]:
    """``η`` and ``h`` from an entrywise Hessian bound.

    Parameters
    ----------
    H_bar : numpy.ndarray
        Shape (n, n, n), entries ≥ 0: ``H_bar[i] ≥ |∂²φ_i/∂δ²|`` on the region.
    P : numpy.ndarray
        Shape (n, n).

    Returns
    -------
    eta : float
        ``max_{D = diag(±1)} √((D h)ᵀ P (D h))``, so ``‖e‖_P ≤ ½ s² η``.
    h : numpy.ndarray
        Shape (n,): ``h_i ≥ max_{‖δ‖_P ≤ 1} |δ|ᵀ H̄_i |δ|``.
    """
    n = P.shape[0]
    if not np.isfinite(H_bar).all():
        return INF, np.full(n, INF)
    sig_x = np.sqrt(np.diag(np.linalg.inv(P)))
    sig_up = up(sig_x * (1 + 1e-12))
    h_sigma = np.array(
        [up(sig_up @ H_bar[i] @ sig_up * (1 + 4 * n * n * UNIT_ROUNDOFF)) for i in range(n)]
    )
    _, G = sqrt_factors(P)
    signs = np.array(list(itertools.product([-1.0, 1.0], repeat=n)))
    h_eig = np.empty(n)
    for i in range(n):
        DHD = signs[:, :, None] * H_bar[i][None, :, :] * signs[:, None, :]
        A = G[None] @ DHD @ G[None]
        ev = np.linalg.eigvalsh(0.5 * (A + np.transpose(A, (0, 2, 1))))[:, -1]
        fro = np.sqrt((A * A).sum(axis=(1, 2)))
        # |δ|ᵀH̄|δ| = δᵀ D H̄ D δ with D = sign(δ); with δ = Gξ, ‖ξ‖ ≤ 1: ≤ λ_max(G D H̄ D G)
        # (the 1e-6 widening also covers G ≠ P^{-1/2} by rounding)
        h_eig[i] = up(max(float((ev + LINALG_SAFETY * fro).max()), 0.0) * (1 + 1e-6))
    h = np.minimum(h_sigma, h_eig)
    E = signs * h[None, :]
    q = np.einsum("ij,jk,ik->i", E, P, E)
    err = np.einsum("ij,jk,ik->i", np.abs(E), np.abs(P), np.abs(E)) * (4 * n * n * UNIT_ROUNDOFF)
    eta = float(up(np.sqrt(up((q + err).max()))))
    return eta, h


def certify_remainder(
    fns: TerminalIngredients,
    ylo: FloatArray,
    yhi: FloatArray,
    s: float,
    sig_x: FloatArray,
    sig_u: FloatArray,
    *,
    subdivisions: int = 2,
) -> RemainderBound:
    """The remainder bound: ``H̄`` and ``η`` for ``y`` in the given boxes and ``‖δ‖_P ≤ s``.

    Parameters
    ----------
    fns : TerminalFunctions or ImplicitMatrices
        The ingredients; the steady states of the boxes come from its seam ``steady``
        (closed form or Krawczyk enclosures).
    ylo, yhi : numpy.ndarray
        Shape (B, p): y-boxes covering Y_t.
    s : float
        Radius ``√ρ_Ω`` (or smaller, for the inner ball of the directional certificate).
    sig_x, sig_u : numpy.ndarray
        Shapes (n,), (m,): support widths of the unit ellipsoid.
    subdivisions : int
        Each (x, u) region is split into ``subdivisions^(n+m)`` equal sub-boxes.

    Returns
    -------
    RemainderBound
    """
    n, m = fns.n, fns.m
    xlo, xhi = fns.steady.box(ylo, yhi)
    rad = np.concatenate([up(s * sig_x * (1 + 1e-12)), up(s * sig_u * (1 + 1e-12))])
    rlo = down(xlo - rad[None, :])
    rhi = up(xhi + rad[None, :])
    k = max(int(subdivisions), 1)
    d = n + m
    grid = np.array(list(itertools.product(range(k), repeat=d)), dtype=float)  # (k^d, d)
    H_bar = np.zeros(n * n * n)
    count = 0
    chunk = max(1, 20_000 // grid.shape[0])
    for start in range(0, rlo.shape[0], chunk):
        a, b = rlo[start : start + chunk], rhi[start : start + chunk]
        w = (b - a) / k
        sub_lo = a[:, None, :] + grid[None, :, :] * w[:, None, :]
        sub_hi = a[:, None, :] + (grid[None, :, :] + 1.0) * w[:, None, :]
        sub_lo = np.where(grid[None] == 0, a[:, None, :], down(sub_lo)).reshape(-1, d)
        sub_hi = np.where(grid[None] == k - 1, b[:, None, :], up(sub_hi)).reshape(-1, d)
        res = fns.hess.evaluate_flat_detailed(sub_lo, sub_hi)
        hm = np.where(res.domain, INF, mag(res.lo, res.hi))
        H_bar = np.maximum(H_bar, hm.max(axis=0))
        count += sub_lo.shape[0]
    # vec of each n×n Hessian is column-major; Hessians are symmetric, so take the max
    Hb = H_bar.reshape(n, n, n).transpose(0, 2, 1)
    Hb = np.maximum(Hb, Hb.transpose(0, 2, 1))
    eta, h = remainder_eta(Hb, fns.P)
    return RemainderBound(s=float(s), eta=eta, h=h, H_bar=Hb, n_boxes=count)


def remainder_bound(
    design: Design,
    plant: Plant,
    *,
    s: float | None = None,
    linear: LinearCertificate | None = None,
    subdivisions: int = 2,
) -> RemainderBound | None:
    """The remainder bound of a design: ``η`` for ``y ∈ Y_t`` and ``‖δ‖_P ≤ s``.

    Parameters
    ----------
    design : Design
        Needs ``gain``, ``tubes``, ``setpoints`` and ``level`` (unless ``s`` is given).
    plant : Plant
        A closed form, or a square steady-state system (``p = m``: Krawczyk enclosures).
    s : float, optional
        Radius; ``√ρ_Ω`` of the design's level by default.
    linear : LinearCertificate, optional
        Its y-boxes (covering Y_t) are used; computed if absent.
    subdivisions : int
        Each (x, u) region is split into ``subdivisions^(n+m)`` equal sub-boxes.

    Returns
    -------
    RemainderBound or None
        ``None`` without a closed-form steady state when ``p != m``.
    """
    fns = design_terminal_functions(design, plant)
    if fns is None:
        return None
    if linear is None:
        linear = certify_linear(design, plant, functions=fns)
    assert linear is not None
    if s is None:
        s = math.sqrt(omega_level(design.level.rho, terminal_inflation(design)))
    sig_x, sig_u = support_widths(design.gain.K, design.gain.P)
    return certify_remainder(
        fns, linear.box_lo, linear.box_hi, s, sig_x, sig_u, subdivisions=subdivisions
    )


def invariance_margin(lambda_bar: float, eta: float, rho: float, rho_omega: float) -> float:
    """Analytic Ass. 7.5 margin ``√ρ − (√λ̄ √ρ_Ω + ½ η ρ_Ω)`` (≥ 0 certifies ``f(Ω) ⊆ X_f``).

    ``‖φ(δ)‖_P ≤ ‖A_Kδ‖_P + ‖e(δ)‖_P ≤ √λ̄ s + ½ η s²`` for ``s = ‖δ‖_P ≤ √ρ_Ω``; the right
    side increases with s, so ``√ρ_Ω`` is the worst case.

    Parameters
    ----------
    lambda_bar : float
        ``λ̄ ≥ max ‖P^{1/2} A_K P^{-1/2}‖₂²`` over Y_t.
    eta : float
        ``η`` with ``‖e(δ)‖_P ≤ ½ η ‖δ‖²_P`` on Ω.
    rho, rho_omega : float
        The levels of ``X_f`` and Ω.

    Returns
    -------
    float
    """
    return math.sqrt(rho) - (math.sqrt(lambda_bar) * math.sqrt(rho_omega) + 0.5 * eta * rho_omega)


def decrease_margin(lambda_bar: float, mu: float, eta: float, rho_omega: float) -> float:
    """Analytic eq. (rnmpct_lyap_ineq) margin ``μ − (√λ̄ η √ρ_Ω + ¼ η² ρ_Ω)`` (≥ 0 certifies it).

    ``V_f(φ) − s² + δᵀQδ = −δᵀ(P − Q − A_KᵀPA_K)δ + 2(A_Kδ)ᵀPe + ‖e‖²_P
    ≤ −μ s² + 2√λ̄ s·½ η s² + ¼ η² s⁴ = −s²(μ − √λ̄ η s − ¼ η² s²)``, and the bracket
    decreases with s: the margin at ``s = √ρ_Ω`` bounds ``(V_f(φ) − V_f(δ) + δᵀQδ)/‖δ‖²_P``
    from above by its negative on all of Ω.

    Parameters
    ----------
    lambda_bar : float
        ``λ̄ ≥ max ‖P^{1/2} A_K P^{-1/2}‖₂²`` over Y_t.
    mu : float
        ``μ ≤ min λ_min(P^{-1/2}(P − Q − A_KᵀPA_K)P^{-1/2})`` over Y_t.
    eta : float
        ``η`` with ``‖e(δ)‖_P ≤ ½ η ‖δ‖²_P`` on Ω.
    rho_omega : float
        The level of Ω.

    Returns
    -------
    float
    """
    s = math.sqrt(rho_omega)
    return mu - (math.sqrt(lambda_bar) * eta * s + 0.25 * eta * eta * rho_omega)
