"""K and P chosen for the invariance of the terminal set (Assumption 7.5), not its volume.

The terminal LMIs of :mod:`~rnmpct_cli.design.gain` pick, among all ``(K, P)`` that meet
them, the one whose ellipsoid ``{δᵀPδ ≤ 1}`` has the largest volume inside the box of
half-widths of X and U. The proofs need any ``(K, P)`` that meets the LMIs; what binds on
plants whose Assumption 7.5 fails is the linearised invariance
``√ζ_eff (√ρ + c) ≤ √ρ`` (:func:`~rnmpct_cli.design.diagnostics.invariance_root`),
``c = max_{|e| ≤ F(N_p−1)} ‖e‖_P``, against the room ``√ρ`` that Assumption 7.2-7.3 leave
around a steady state. Both ``c`` and the room are lengths in the P-norm, so only the shape
of P and the contraction ζ decide; the volume objective ignores the box ``F(N_p−1)``.

:func:`room_gain_lmi` solves, for one ζ, the same contraction LMIs (with the design's slack)
with the room of one steady state as the fit, scaled by γ, and

    minimise γ   subject to   eᵀ W⁻¹ e ≤ 1  for every vertex e of F(0)

(``W = P⁻¹``; the Schur complement ``[[1, eᵀ], [e, W]] ⪰ 0``, exact for a box with at most
:data:`MAX_VERTICES` distinct vertices, else the sufficient S-procedure
``[[W, diag F], [diag F, diag λ]] ⪰ 0``, ``Σ λ ≤ 1``): the smallest inflation against the
room, whatever the scale of P (:func:`inflation_ratio`); P is then scaled so that the
decrease LMIs hold. :func:`invariance_gain` does it for
a list of ζ and keeps the pair with the largest linearised capacity
(:func:`linearised_capacity`) at ``N_p = 1`` (``F(0) = L_w w̄`` and ``R(1) = F(0)`` do not
depend on K, so the score needs no new Lipschitz table). Nothing here is part of the
design's soundness: the next try runs every step and check with the chosen K and P
(``GainDesign.source`` ``"invariance"``), and ``verify`` checks them like any other.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import numpy as np

from ..errors import DesignError, DesignFailure
from ..model.plant import Plant, SteadyStates, steady_state
from ..sets.ellipsoid import omega_inflation
from ..sets.polytope import region_grid
from .diagnostics import invariance_root, zeta_eff
from .gain import LMI_RTOL, lmi_blocks, lmi_residuals, steady_linearisations
from .setpoints import steady_margins
from .tubes import compute_tubes, empty_stages
from .types import Design, require, terminal_inflation

MAX_VERTICES = 64
"""Distinct vertices of F(0) up to which the inflation is bounded exactly (vertex LMIs)."""

CONTRACTION_MARGIN = 1e-4
"""Relative margin on ζ in the solve, so that the solver's point passes the exact check at ζ."""

ZETA_GRID = (0.3, 0.5, 0.65, 0.75, 0.85, 0.9, 0.95)
"""Contraction factors scored besides the design's own candidates."""


@dataclass(frozen=True, eq=False)
class InvarianceGain:
    """The ``(K, P)`` of :func:`invariance_gain` and how it was chosen.

    Attributes
    ----------
    K : (m, n) array
        The gain.
    P : (n, n) array
        The terminal weight.
    zeta : float
        The contraction factor ζ of its LMIs.
    horizon : int
        The horizon the score assumed (1).
    score : float
        :func:`linearised_capacity` of ``(K, P)``: the largest multiple of the try's w̄
        at which the linearised invariance leaves one grid output room.
    base_score : float
        The same for the failed try's own K, P.
    zetas : tuple of float
        The ζ scored (those whose LMIs solved).
    scores : tuple of float
        Their scores.
    """

    K: np.ndarray
    P: np.ndarray
    zeta: float
    horizon: int
    score: float
    base_score: float
    zetas: tuple[float, ...]
    scores: tuple[float, ...]


def box_vertices(F: np.ndarray) -> np.ndarray:
    """The distinct vertices of the box ``{|e| ≤ F}`` (zero half-widths collapse).

    Parameters
    ----------
    F : (n,) array
        Half-widths (≥ 0).

    Returns
    -------
    (k, n) array
        ``k = 2^(number of nonzero entries)`` vertices.
    """
    nz = np.flatnonzero(F > 0)
    signs = np.array(list(itertools.product([-1.0, 1.0], repeat=nz.size))).reshape(-1, nz.size)
    E = np.zeros((len(signs), F.size))
    E[:, nz] = signs * F[nz]
    return E


def inflation_ratio(
    K: np.ndarray, P: np.ndarray, room_x: np.ndarray, room_u: np.ndarray, F: np.ndarray
) -> float:
    """``max_e eᵀPe · max(max_i (P⁻¹)_ii / r_x,i², max_k (K P⁻¹ Kᵀ)_kk / r_u,k²)``.

    The squared inflation of Ω over the vertices e of the box F
    (:func:`~rnmpct_cli.sets.ellipsoid.omega_inflation`), in units of the largest
    level whose ellipsoid ``{δᵀPδ ≤ ρ}`` fits the room (the support function along each
    state and each input): the same for P and any multiple of it.

    Parameters
    ----------
    K : (m, n) array
        The gain.
    P : (n, n) array
        The terminal weight.
    room_x : (n,) array
        Room along each state.
    room_u : (m,) array
        Room along each input.
    F : (n,) array
        Half-widths of the box.

    Returns
    -------
    float
    """
    Pi = np.linalg.inv(P)
    fit = max(
        float(np.max(np.diag(Pi) / room_x**2)), float(np.max(np.diag(K @ Pi @ K.T) / room_u**2))
    )
    return omega_inflation(P, np.asarray(F, dtype=float)) ** 2 * fit


def room_gain_lmi(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    zeta: float,
    zeta_lmi: float,
    room_x: np.ndarray,
    room_u: np.ndarray,
    F: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, float, str]:
    """The LMIs of the design with the smallest :func:`inflation_ratio` against a room.

    In coordinates scaled by the room (``x = diag(room_x) x̃``, ``u = diag(room_u) ũ``),
    with ``W = P⁻¹``, ``Y = K W``: the contraction LMIs ``A_K,jᵀ P A_K,j ⪯ ζ P``, the box F
    inside the unit ellipsoid (module doc) and ``W_ii ≤ γ``, ``K_i W K_iᵀ ≤ γ``; γ is
    minimised. All of these are invariant under ``P → α P``; the decrease
    ``A_K,jᵀ P A_K,j − P ⪯ −Q − Kᵀ R K`` is not, and holds for ``α P`` with
    ``α = max_j λ_max((P − A_K,jᵀ P A_K,j)⁻¹ (Q + Kᵀ R K))`` (the difference is positive
    definite by the contraction), which the returned P carries (times ``1 + 1e-6``).
    Accepted only when every residual of :func:`~rnmpct_cli.design.gain.lmi_residuals` at
    ``zeta_lmi`` is ``≤ LMI_RTOL``.

    Parameters
    ----------
    A : (N, n, n) array
        Linearisations ``f_x``.
    B : (N, n, m) array
        Linearisations ``f_u``.
    Q : (n, n) array
        State weight of the decrease LMI (with the design's slack).
    R : (m, m) array
        Input weight of the decrease LMI (with the design's slack).
    zeta : float
        The nominal contraction factor (for messages).
    zeta_lmi : float
        The contraction the LMI imposes (ζ with the design's slack).
    room_x : (n,) array
        Room of the ellipsoid along each state (> 0).
    room_u : (m,) array
        Room along each input (> 0).
    F : (n,) array
        Half-widths of the box whose inflation is minimised.

    Returns
    -------
    K : (m, n) array
    P : (n, n) array
    ratio : float
        :func:`inflation_ratio` of ``(K, P)``.
    status : str
        The solver's status.

    Raises
    ------
    DesignError
        ``LMI_INFEASIBLE``, ``LMI_SOLVER_FAILURE`` or ``LMI_INACCURATE`` (typed as the
        volume LMIs' failures).
    """
    import cvxpy as cp  # here, not at module level: the online controller never needs it

    _, n, m = B.shape
    Dx, Du = np.asarray(room_x, dtype=float), np.asarray(room_u, dtype=float)
    At = A / Dx[None, :, None] * Dx[None, None, :]
    Bt = B / Dx[None, :, None] * Du[None, None, :]
    Ft = np.asarray(F, dtype=float) / Dx
    W = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((m, n))
    g = cp.Variable(nonneg=True)
    cons = [W >> 1e-9 * np.eye(n)]
    for j in range(len(At)):  # a hair stricter: the optimum lies on the LMIs' boundary
        cons += lmi_blocks(At[j], Bt[j], W, Y, zeta_lmi * (1 - CONTRACTION_MARGIN))
    cons += [W[i, i] <= g for i in range(n)]
    gg = cp.reshape(g, (1, 1), order="C")
    cons += [cp.bmat([[gg, Y[i : i + 1, :]], [Y[i : i + 1, :].T, W]]) >> 0 for i in range(m)]
    E = box_vertices(Ft)
    if len(E) <= MAX_VERTICES:
        cons += [cp.bmat([[np.ones((1, 1)), e[None, :]], [e[:, None], W]]) >> 0 for e in E]
    else:
        nz = np.flatnonzero(Ft > 0)
        lam = cp.Variable(nz.size, nonneg=True)
        G = np.diag(Ft)[:, nz]
        cons += [cp.bmat([[W, G], [G.T, cp.diag(lam)]]) >> 0, cp.sum(lam) <= 1]
    prob = cp.Problem(cp.Minimize(g), cons)
    where = f"inflation LMI for zeta={zeta:g}"
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError:
        raise DesignError(
            f"{where}: the solver stopped without a solution (numerically ill-conditioned)",
            DesignFailure.LMI_SOLVER_FAILURE,
        ) from None
    if prob.status in ("infeasible", "infeasible_inaccurate"):
        raise DesignError(f"{where}: infeasible ({prob.status})", DesignFailure.LMI_INFEASIBLE)
    if prob.status not in ("optimal", "optimal_inaccurate") or W.value is None:
        raise DesignError(
            f"{where}: solver status {prob.status} without a solution",
            DesignFailure.LMI_SOLVER_FAILURE,
        )
    Wv = 0.5 * (W.value + W.value.T)
    K = Y.value @ np.linalg.inv(Wv) * Du[:, None] / Dx[None, :]
    P = np.linalg.inv(Wv) / np.outer(Dx, Dx)
    P = 0.5 * (P + P.T)
    AK = A + B @ K
    gap = P[None] - np.transpose(AK, (0, 2, 1)) @ P @ AK  # ⪰ (1 − ζ) P by the contraction
    if not np.linalg.eigvalsh(gap).min() > 0:
        raise DesignError(
            f"{where}: the solver's K does not contract P ({prob.status})",
            DesignFailure.LMI_INACCURATE,
        )
    Lg = np.linalg.inv(np.linalg.cholesky(gap))
    alpha = float(np.linalg.eigvalsh(Lg @ (Q + K.T @ R @ K) @ np.transpose(Lg, (0, 2, 1))).max())
    P = P * alpha * (1 + 1e-6)
    c, d = lmi_residuals(K, P, A, B, Q, R, zeta_lmi)
    miss = float(max(c.max(), d.max()))
    if not miss <= LMI_RTOL:
        raise DesignError(
            f"{where}: the solver's point violates the LMIs by {miss:.2g} > {LMI_RTOL:g} "
            f"({prob.status})",
            DesignFailure.LMI_INACCURATE,
        )
    return K, P, inflation_ratio(K, P, Dx, Du, F), prob.status


def linearised_capacity(
    design: Design,
    plant: Plant,
    K: np.ndarray,
    P: np.ndarray,
    ys: np.ndarray,
    steady: SteadyStates,
    horizon: int = 1,
) -> float:
    """The largest scale s of the try's w̄ at which the linearised Assumption 7.5 holds.

    With the try's Lipschitz tables (``L_w`` does not depend on K; at ``N_p = 1`` ``L_x``
    does not enter), the tubes of ``s w̄``, ``ζ_eff`` of ``(K, P)`` and
    ``√ρ_need = invariance_root(ζ_eff, c)``: s is admissible when some output of ``ys`` has
    room for ``X_f`` at ``ρ_need`` and for Ω around it
    (:meth:`~rnmpct_cli.design.types.SteadyMargins.admissible`). Bisection on s (the
    condition is monotone in s: the inflation grows and the room shrinks with it) to a
    relative 1e-3, on ``[0, 64]``.

    Parameters
    ----------
    design : Design
        A finished try (``gain``, ``lipschitz``).
    plant : Plant
        The plant.
    K : (m, n) array
        The gain scored.
    P : (n, n) array
        The terminal weight scored.
    ys : (N, p) array
        Steady outputs.
    steady : SteadyStates
        Their equilibria.
    horizon : int
        N_p.

    Returns
    -------
    float
        s (0 when no positive scale holds).
    """
    require(design, "gain", "lipschitz")
    spec, lt = design.spec, design.lipschitz
    trial0 = replace(design, gain=replace(design.gain, K=K, P=P))
    z = zeta_eff(trial0, plant)
    if not z < 1:
        return 0.0

    def holds(s: float) -> bool:
        tb = compute_tubes(
            lt.L_x, lt.L_w, s * spec.w_bar, K, horizon, spec.x_min, spec.x_max, spec.u_min,
            spec.u_max,
        )  # fmt: skip
        if empty_stages(tb):
            return False
        trial = replace(trial0, tubes=tb, setpoints=None, level=None, horizon=horizon)
        c = terminal_inflation(trial)
        need = invariance_root(z, c)
        return bool(steady_margins(trial, plant, ys, steady).admissible(need**2, c).any())

    lo, hi = 0.0, 64.0
    if holds(hi):
        return hi
    s = 1.0
    while s > 1e-6 and not holds(s):
        hi, s = s, s / 4
    if s <= 1e-6:
        return 0.0
    lo = s
    while hi - lo > 1e-3 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if holds(mid) else (lo, mid)
    return lo


def invariance_gain(
    design: Design,
    plant: Plant,
    zetas: tuple[float, ...] = (),
    grid: tuple[float, ...] = ZETA_GRID,
) -> InvarianceGain | None:
    """``(K, P)`` for the largest linearised capacity at ``N_p = 1`` (module doc).

    The room is that of the steady output of the try's setpoint grid with the largest
    admissibility slack at ``N_p = 1`` under the try's K (tightened by ``R(1) = L_w w̄``
    and ``|K| R(1)``); F is ``F(0) = L_w w̄``; the LMIs are those of the design (its
    linearisations, slack and slack rule). Every ζ of ``zetas`` and ``grid`` is
    scored by :func:`linearised_capacity`; one whose LMIs fail is skipped.

    Parameters
    ----------
    design : Design
        A finished try on which Assumption 7.5 failed (``gain``, ``lipschitz``,
        ``setpoints``).
    plant : Plant
        The plant.
    zetas : tuple of float
        Further contraction factors to score (the design's candidates).
    grid : tuple of float
        The contraction factors scored besides ``zetas`` (default :data:`ZETA_GRID`; each
        costs one solve of the room LMIs over the design's linearisations).

    Returns
    -------
    InvarianceGain or None
        None when no steady output is admissible at ``N_p = 1``, no ζ solves, or no
        score beats the try's own ``(K, P)`` and reaches 1 (the try's w̄).
    """
    require(design, "gain", "lipschitz", "setpoints")
    spec, lt, g = design.spec, design.lipschitz, design.gain
    ys = design.setpoints.grid
    steady = steady_state(plant, ys)
    tb = compute_tubes(
        lt.L_x, lt.L_w, spec.w_bar, g.K, 1, spec.x_min, spec.x_max, spec.u_min, spec.u_max
    )
    if empty_stages(tb):
        return None
    mg = steady_margins(replace(design, tubes=tb, horizon=1), plant, ys, steady)
    slack = np.where(mg.ok, mg.margin0, -np.inf)
    k = int(np.argmax(slack))
    if not slack[k] > 0:
        return None
    room_x = np.minimum(mg.xs[k] - tb.x_lo[1], tb.x_hi[1] - mg.xs[k])
    room_u = np.minimum(mg.us[k] - tb.u_lo[1], tb.u_hi[1] - mg.us[k])
    t = spec.design.terminal
    sp = design.spec.design.setpoints
    _, A, B = steady_linearisations(plant, region_grid(sp.region_min, sp.region_max, t.lmi_grid))
    Qs, Rs = (1 + t.lmi_slack) * spec.Q, (1 + t.lmi_slack) * spec.R
    rule = t.contraction_rule
    base = linearised_capacity(design, plant, g.K, g.P, ys, steady)
    best: tuple[float, float, np.ndarray, np.ndarray] | None = None
    scored: list[tuple[float, float]] = []
    for z in sorted({float(v) for v in grid} | {float(v) for v in zetas if 0 < v < 1}):
        zl = z * (1 - rule.contraction_slack(z, t.lmi_slack))
        try:
            K, P, _, _ = room_gain_lmi(A, B, Qs, Rs, z, zl, room_x, room_u, tb.F[0])
        except DesignError as exc:
            if exc.reason.is_lmi:
                continue
            raise
        s = linearised_capacity(design, plant, K, P, ys, steady)
        scored.append((z, s))
        if best is None or s > best[0]:
            best = (s, z, K, P)
    if best is None or not best[0] > base or not best[0] >= 1.0:
        return None
    return InvarianceGain(
        K=best[2],
        P=best[3],
        zeta=best[1],
        horizon=1,
        score=best[0],
        base_score=base,
        zetas=tuple(z for z, _ in scored),
        scores=tuple(s for _, s in scored),
    )
