"""The local gain K and the terminal weight P from LMIs (Algorithm ``alg:terminal_ingredients``).

The nominal plant is modelled, near the steady states of the candidate setpoint region, by
its linearisations ``(A_j, B_j)``. With ``W = P⁻¹`` and ``Y = K W``, for every ``j``:

* contraction  ``A_K,jᵀ P A_K,j ⪯ ζ P``                (Algorithm ``alg:terminal_ingredients``),
* decrease     ``A_K,jᵀ P A_K,j − P ⪯ −Q − Kᵀ R K``    (eq. (rnmpct_lyap_ineq), linearised),

with ``A_K,j = A_j + B_j K``, both as Schur complements in ``(W, Y)``. So that the terminal
set is not tiny, the volume ``log det W`` of the ellipsoid ``{δᵀ P δ ≤ 1}`` is maximised
while it fits the box of design margins ``d_x, d_u`` (half-widths of X and U):
``W_ii ≤ d_x,i²`` and ``K_i W K_iᵀ ≤ d_u,i²``, which keeps the gain from eating the input
range. Solved with cvxpy + Clarabel (imported on first use only); small problems with all
linearisations at once, large ones by an active set of linearisations grown until the exact
eigenvalue check holds at all of them (:func:`solve_gain_lmi`). A failure says why, typed
(:class:`~rnmpct_cli.errors.DesignFailure`): infeasible (the solver's certificate), or
numerically ill-conditioned (the solver gave up, or its points keep missing the check).

The LMIs are solved with a robustness slack ``s`` (:func:`solve_design_lmi`): ``(1 + s) Q``,
``(1 + s) R`` and ``ζ (1 − s/5)``, so that both inequalities still hold between and slightly
beyond the linearisation points; residuals are reported for the nominal ``Q``, ``R``, ``ζ``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..errors import DesignError, DesignFailure
from ..model.plant import Plant, steady_state
from ..model.spec import PlantSpec
from .explain import explain_no_steady_state
from .types import GainDesign


def lmi_residuals(
    K: np.ndarray,
    P: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    zeta: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Largest eigenvalues of the contraction and decrease residuals at each ``(A_j, B_j)``.

    ``λ_max(A_Kᵀ P A_K − ζ P) / λ_max(P)`` and ``λ_max(A_Kᵀ P A_K − P + Q + Kᵀ R K) / λ_max(P)``
    (Algorithm ``alg:terminal_ingredients``, eq. (rnmpct_lyap_ineq) linearised); ≤ 0 holds.

    Parameters
    ----------
    K : (m, n) array
        Local gain.
    P : (n, n) array
        Terminal weight.
    A : (N, n, n) array
        Linearisations ``f_x`` at N steady states.
    B : (N, n, m) array
        Linearisations ``f_u``.
    Q : (n, n) array
        State weight.
    R : (m, m) array
        Input weight.
    zeta : float
        Contraction factor ζ.

    Returns
    -------
    contraction, decrease : (N,) arrays
        The residuals, scaled by ``λ_max(P)`` so that they read as relative margins.
    """
    AK = A + B @ K
    M = np.transpose(AK, (0, 2, 1)) @ P @ AK
    scale = float(np.linalg.eigvalsh(P).max())
    c = np.linalg.eigvalsh(M - zeta * P).max(axis=1) / scale
    d = np.linalg.eigvalsh(M - P + Q + K.T @ R @ K).max(axis=1) / scale
    return c, d


def _sqrtm_psd(M: np.ndarray) -> np.ndarray:
    e, V = np.linalg.eigh(0.5 * (M + M.T))
    return (V * np.sqrt(np.clip(e, 0, None))) @ V.T


LMI_RTOL = 1e-7
"""Acceptance tolerance of the LMIs: every residual of :func:`lmi_residuals` (the largest
eigenvalue of the un-Schur'd inequality divided by ``λ_max(P)``, so invariant under the
scale of P) of the LMIs asked for must be ``<= LMI_RTOL`` at every linearisation."""

NOMINAL_MISS = 1e-4
"""A miss of the slackened LMIs up to this is the solver's inaccuracy (on the corpus of
published plants: 1e-7 to 1e-5, an optimum on their boundary); such a solution is accepted
when it satisfies the nominal LMIs to ``LMI_RTOL``; a larger miss is re-solved with a margin."""

FULL_ROWS_LIMIT = 5000
"""Up to this many constraint rows (:func:`lmi_rows`) all linearisations enter the solver at
once (the four-tank reference: 21 x 141 = 2,961 rows); above it, or when that solve fails
numerically, the active-set formulation of :func:`solve_gain_lmi` is used."""

_MARGIN_TRIES = 3
_START_POINTS = 5
_ADD_PER_ROUND = 4


def lmi_rows(n: int, m: int, count: int) -> int:
    """Constraint rows of the LMIs over ``count`` linearisations (the PSD cones' triangles).

    Per linearisation the contraction block is ``2n x 2n`` and the decrease block
    ``(3n + m) x (3n + m)``; a symmetric ``k x k`` block has ``k (k + 1) / 2`` rows.

    Parameters
    ----------
    n : int
        States.
    m : int
        Inputs.
    count : int
        Linearisations.

    Returns
    -------
    int
    """
    a, b = 2 * n, 3 * n + m
    return count * (a * (a + 1) // 2 + b * (b + 1) // 2)


def solve_gain_lmi(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    zeta: float,
    d_x: np.ndarray,
    d_u: np.ndarray,
    contraction_slack: float = 0.0,
    formulation: str = "auto",
    K_fixed: np.ndarray | None = None,
    nominal: tuple[np.ndarray, np.ndarray, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, float, str]:
    """Solve the LMIs of the module doc for ``K, P`` over the linearisations ``(A_j, B_j)``.

    With ``K_fixed`` the gain is given and only ``P`` is sought: ``Y = K W`` makes the same
    LMIs linear in ``W`` alone.

    Two formulations with the same optimum (``log det W`` is strictly concave, so W is
    unique; the relaxation's optimum is the full problem's when it satisfies all its LMIs):

    * ``"full"``: all N linearisations enter the solver at once (Clarabel with its chordal
      decomposition);
    * ``"active"``: the LMIs at a few linearisations spread over the set (farthest-point
      order in the scaled ``(A, B)``), then repeatedly the worst violated ones of the
      exact eigenvalue check at all N are added until none is violated. The relaxation
      being infeasible proves the full problem infeasible.

    When Clarabel gives up numerically, the solve is repeated with its chordal
    decomposition switched (on the cascaded tanks it stalls with it at n = 12, and in the
    full formulation from n = 4); the setting that worked is kept for the later solves.

    ``"auto"`` is ``"full"`` up to :data:`FULL_ROWS_LIMIT` rows and ``"active"`` above it
    or when the full solve fails numerically. Acceptance is independent of the solver's
    status: every residual of :func:`lmi_residuals` of the LMIs asked for must be
    ``<= LMI_RTOL`` at every one of the N linearisations; when only the solver's own
    inaccuracy misses it (the violated LMIs were in the solve), the LMIs are re-solved
    with a margin ``μ I`` on each Schur block, μ from the miss, up to three times.

    When K is sought and the solve fails numerically (``LMI_INACCURATE`` or
    ``LMI_SOLVER_FAILURE``) in the box-scaled coordinates, the same LMIs are solved again
    in the coordinates of :func:`balancing_transform` (an exact change of variables: same
    feasible set, same optimum; the residuals still checked in the box-scaled ones); the
    status then ends in ``", in balanced coordinates"``, and a failure there carries its
    own typed reason and both messages. (The double pendulum of the corpus, sampled at
    20 ms: cond(W) about 2e3 box-scaled, the solver's points miss by 1e-4 to 0.2 at every
    ζ; balanced, cond(W) about 5 and ``optimal`` from ζ = 0.9.)

    Parameters
    ----------
    A : (N, n, n) array
        Linearisations ``f_x``.
    B : (N, n, m) array
        Linearisations ``f_u``.
    Q : (n, n) array
        State weight of the decrease LMI.
    R : (m, m) array
        Input weight of the decrease LMI.
    zeta : float
        Contraction factor ζ.
    d_x : (n,) array
        State design margins the unit ellipsoid ``{δᵀPδ ≤ 1}`` must fit.
    d_u : (m,) array
        Input design margins ``K δ`` must fit.
    contraction_slack : float
        The contraction LMI is imposed with ``ζ (1 − contraction_slack)``.
    formulation : str
        ``"auto"``, ``"full"`` or ``"active"`` (see above).
    K_fixed : (m, n) array or None
        A given gain (e.g. :func:`~rnmpct_cli.design.tube_gain.tube_gain`); None: K is a
        decision variable.
    nominal : (Q, R, zeta) or None
        Weaker LMIs that suffice (the nominal ones, when those asked for carry a robustness
        slack): a solution whose residuals miss the LMIs asked for by the solver's
        inaccuracy (at most ``NOMINAL_MISS``) is accepted when it satisfies these to
        ``LMI_RTOL`` at the solved
        linearisations, before any margin re-solve (the optimum lies on the boundary of the
        LMIs asked for, inside the nominal ones).

    Returns
    -------
    K : (m, n) array
    P : (n, n) array
    logdet_W : float
        ``log det P⁻¹``.
    status : str
        The solver status of the accepted solve, with ``" (active set k/N)"`` when the
        active-set formulation made it, and ``", margin μ"`` when a margin was needed.

    Raises
    ------
    DesignError
        ``LMI_INFEASIBLE`` (the solver's certificate of infeasibility, of the full problem
        or of a relaxation of it, when no factorisation finds a solution),
        ``LMI_SOLVER_FAILURE`` (numerically ill-conditioned: the solver stopped with
        neither a solution nor a certificate) or ``LMI_INACCURATE``
        (the solver's points keep violating the LMIs after the margin re-solves), in both
        coordinates when K is sought.
    """
    if formulation not in ("auto", "full", "active"):
        raise ValueError(f"formulation must be auto, full or active, got {formulation!r}")
    # solve in coordinates scaled by the margins (x = D_x x~, u = D_u u~): the LMIs are
    # invariant under this change of variables and the solver is far better conditioned
    Dx, Du = np.asarray(d_x, dtype=float), np.asarray(d_u, dtype=float)
    At = A / Dx[None, :, None] * Dx[None, None, :]
    Bt = B / Dx[None, :, None] * Du[None, None, :]
    Qt = Q * np.outer(Dx, Dx)
    Rt = R * np.outer(Du, Du)
    Kf = None if K_fixed is None else np.asarray(K_fixed, dtype=float) / Du[:, None] * Dx[None, :]
    lmi = _ScaledLMI(At, Bt, Qt, Rt, zeta * (1.0 - contraction_slack), zeta, Kf)
    if nominal is not None:
        Qn, Rn, zn = nominal
        lmi.nominal = (Qn * np.outer(Dx, Dx), Rn * np.outer(Du, Du), float(zn))
    try:
        Wt, Yt, status = _solve_formulation(lmi, formulation)
    except DesignError as exc:
        if exc.reason is DesignFailure.LMI_INFEASIBLE or Kf is not None:
            # with K given (P alone: the tube gain's blends) a numerical failure stays one;
            # the blend of :func:`_tube_gain_and_weight` then takes the next, smaller step
            raise
        # numerically ill-conditioned in the box-scaled coordinates: the same LMIs in the
        # coordinates balanced by the Riccati solution (an exact change of variables)
        T = balancing_transform(At, Bt, Qt, Rt)
        if T is None:
            raise
        bal = lmi.transformed(T)
        try:
            Wz, Yz, status = _solve_formulation(bal, formulation)
        except DesignError as again:
            raise DesignError(
                f"{exc}; in coordinates balanced by the Riccati solution: {again}",
                again.reason,
            ) from None
        Wt, Yt = T @ Wz @ T.T, Yz @ T.T
        status += ", in balanced coordinates"
    K = Yt @ np.linalg.inv(Wt) * Du[:, None] / Dx[None, :]
    P = np.linalg.inv(Wt) / np.outer(Dx, Dx)
    logdet_W = float(np.linalg.slogdet(Wt)[1] + 2 * np.log(Dx).sum())
    return K, 0.5 * (P + P.T), logdet_W, status


def _solve_formulation(lmi: _ScaledLMI, formulation: str) -> tuple[np.ndarray, np.ndarray, str]:
    """``W, Y, status`` of ``lmi`` by :func:`solve_gain_lmi`'s ``formulation`` rule."""
    N, n, m = lmi.B.shape
    full = formulation == "full" or (formulation == "auto" and lmi_rows(n, m, N) <= FULL_ROWS_LIMIT)
    if not full:
        return lmi.solve_active()
    try:
        return lmi.solve_full()
    except DesignError as exc:
        if formulation == "full" or exc.reason is DesignFailure.LMI_INFEASIBLE:
            raise
        return lmi.solve_active()


def balancing_transform(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray
) -> np.ndarray | None:
    """The change of coordinates ``x = T z`` in which the LQR's weight is a multiple of I.

    ``T = c P_∞^{-1/2}`` with ``P_∞`` the stabilising solution of the discrete Riccati
    equation of ``(Q, R)`` at the linearisation nearest the mean of ``(A_j, B_j)``, and ``c``
    the largest scale with ``(T Tᵀ)_ii <= 1`` (the unit ball of z fits the unit box). In z the
    LMIs' solution is near a multiple of I instead of an ellipsoid with axes 10^3 apart (a
    plant sampled fast, e.g. the double pendulum at 20 ms: cond(W) 2e3 in the box-scaled
    coordinates, ~5 in these), which interior-point solvers solve to full accuracy.

    Parameters
    ----------
    A : (N, n, n) array
        Linearisations ``f_x`` (already scaled by the box).
    B : (N, n, m) array
        Linearisations ``f_u``.
    Q : (n, n) array
        State weight.
    R : (m, m) array
        Input weight.

    Returns
    -------
    (n, n) array or None
        T, or None when the Riccati equation has no stabilising positive definite solution.
    """
    from scipy.linalg import solve_discrete_are

    j = _central(A, B)
    try:
        P = solve_discrete_are(A[j], B[j], Q, R)
    except (np.linalg.LinAlgError, ValueError):
        return None
    e, V = np.linalg.eigh(0.5 * (P + P.T))
    if not np.all(np.isfinite(e)) or e.min() <= 0:
        return None
    T = (V / np.sqrt(e)) @ V.T
    return T / np.sqrt(np.max(np.diag(T @ T.T)))


def _central(A: np.ndarray, B: np.ndarray) -> int:
    """Index of the linearisation nearest the mean of the flattened ``(A_j, B_j)``."""
    Z = np.concatenate([A.reshape(len(A), -1), B.reshape(len(B), -1)], axis=1)
    return int(np.argmin(np.linalg.norm(Z - Z.mean(axis=0), axis=1)))


class _ScaledLMI:
    """The LMIs with unit margins over N linearisations, and the two ways to solve them."""

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        Q: np.ndarray,
        R: np.ndarray,
        zeta_lmi: float,
        zeta: float,
        K_fixed: np.ndarray | None = None,
    ) -> None:
        self.A, self.B, self.Q, self.R = A, B, Q, R
        self.K_fixed = K_fixed  # a given scaled gain: Y = K W
        self.nominal: tuple[np.ndarray, np.ndarray, float] | None = None  # (Q, R, zeta)
        self.zeta_lmi, self.zeta = zeta_lmi, zeta
        self.Qh, self.Rh = _sqrtm_psd(Q), _sqrtm_psd(R)
        # Clarabel's chordal decomposition: on first; after a numerical failure the other
        # setting is tried and, when it succeeds, kept for the later solves of this problem
        self.chordal = True
        # in transformed coordinates x = T z (:meth:`transformed`): T, and the LMIs in the
        # coordinates x where the residuals are checked
        self.T: np.ndarray | None = None
        self.outer: _ScaledLMI | None = None

    def transformed(self, T: np.ndarray) -> _ScaledLMI:
        """The same LMIs in the coordinates ``z`` with ``x = T z`` (T invertible (n, n)).

        ``A_z = T⁻¹ A T``, ``B_z = T⁻¹ B``, ``Q_z = Tᵀ Q T``, ``K_z = K T``; with
        ``W_x = T W_z Tᵀ``, ``Y_x = Y_z Tᵀ`` the Schur blocks are congruent (same inertia),
        the input fit is unchanged, the state fit becomes ``(T W_z Tᵀ)_ii <= 1`` and
        ``log det W_x = log det W_z + 2 log |det T|``: the same problem and optimum. The
        residuals are checked in x (:meth:`residuals`).
        """
        Ti = np.linalg.inv(T)
        A = Ti[None] @ self.A @ T[None]
        B = Ti[None] @ self.B
        Kf = None if self.K_fixed is None else self.K_fixed @ T
        z = _ScaledLMI(A, B, T.T @ self.Q @ T, self.R, self.zeta_lmi, self.zeta, Kf)
        if self.nominal is not None:
            Qn, Rn, zn = self.nominal
            z.nominal = (T.T @ Qn @ T, Rn, zn)
        z.T, z.outer, z.chordal = T, self, self.chordal
        return z

    def _outer_point(self, W: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.T is None:
            return W, Y
        return self.T @ W @ self.T.T, Y @ self.T.T

    def residuals(self, W: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """(N,) worst of the contraction and decrease residuals of the LMIs asked for."""
        if self.outer is not None:
            return self.outer.residuals(*self._outer_point(W, Y))
        P = np.linalg.inv(W)
        c, d = lmi_residuals(Y @ P, 0.5 * (P + P.T), self.A, self.B, self.Q, self.R, self.zeta_lmi)
        return np.maximum(c, d)

    def nominal_miss(self, W: np.ndarray, Y: np.ndarray, idx: np.ndarray) -> float:
        """Worst residual of the nominal LMIs at ``idx`` (inf without nominal LMIs)."""
        if self.nominal is None:
            return float("inf")
        if self.outer is not None:
            return self.outer.nominal_miss(*self._outer_point(W, Y), idx)
        Qn, Rn, zn = self.nominal
        P = np.linalg.inv(W)
        c, d = lmi_residuals(Y @ P, 0.5 * (P + P.T), self.A[idx], self.B[idx], Qn, Rn, zn)
        return float(max(c.max(), d.max()))

    def margin_for(self, W: np.ndarray, miss: float) -> float:
        """μ with ``M_j ⪰ μ I`` on the Schur blocks moving the residuals by about ``4 miss``.

        ``[[ζW, X'], [X, W]] ⪰ μ I`` gives ``ζP − A_K'PA_K ⪰ μ P²`` (P = W⁻¹), a relative
        margin of ``μ λ_min(P)² / λ_max(P)``; the decrease block alike.
        """
        ev = np.linalg.eigvalsh(W)  # eigenvalues of P are 1/ev
        return float(4 * miss * (1 / ev[0]) / (1 / ev[-1]) ** 2)

    def solve_full(self) -> tuple[np.ndarray, np.ndarray, str]:
        """All N linearisations at once (chordal decomposition on), with margin re-solves."""
        W, Y, status, margin = self._solve_with_margins(np.arange(len(self.A)))
        return W, Y, status + margin

    def solve_active(self) -> tuple[np.ndarray, np.ndarray, str]:
        """The active-set formulation: add the worst violated linearisations until none is."""
        N = len(self.A)
        idx = _spread_points(self.A, self.B, min(N, _START_POINTS))
        while True:
            W, Y, status, rounds = self._solve_with_margins(idx)
            res = self.residuals(W, Y)
            outside = np.setdiff1d(np.flatnonzero(res > LMI_RTOL), idx)
            if not len(outside):
                return W, Y, status + f" (active set {len(idx)}/{N}){rounds}"
            worst = outside[np.argsort(-res[outside])][:_ADD_PER_ROUND]
            idx = np.sort(np.concatenate([idx, worst]))

    def _solve_with_margins(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, str, str]:
        """Solve at ``idx``; while a linearisation of ``idx`` misses :data:`LMI_RTOL`, re-solve
        with a margin. Returns W, Y, the status and the margin note."""
        mu = 0.0
        other = False  # the other factorisation (chordal setting) tried without a margin
        miss = float("inf")
        status = ""
        for _ in range(_MARGIN_TRIES + 2):
            try:
                W, Y, status = self._solve(idx, mu)
            except DesignError as exc:
                if mu == 0 or exc.reason is not DesignFailure.LMI_INFEASIBLE:
                    raise
                # the LMIs were solved without a margin (inaccurately): infeasible with one
                # is no proof that they are infeasible
                raise DesignError(
                    f"terminal LMI for zeta={self.zeta:g}: the solver's point violates the LMIs "
                    f"by {miss:.2g} > {LMI_RTOL:g} ({status}) and with a margin {mu:.2g} they "
                    "are infeasible: numerically inaccurate, not proven infeasible; try "
                    "another zeta",
                    DesignFailure.LMI_INACCURATE,
                ) from None
            miss = float(self.residuals(W, Y)[idx].max())
            if miss <= LMI_RTOL:
                return W, Y, status, (f", margin {mu:.2g}" if mu > 0 else "")
            if mu == 0 and miss <= NOMINAL_MISS and self.nominal_miss(W, Y, idx) <= LMI_RTOL:
                return W, Y, status, f", on the nominal LMIs (slackened ones missed by {miss:.1g})"
            if mu == 0 and not other:
                # an inaccurate point: the other factorisation first (on the corpus's
                # fermenter one setting gives a 1e-3 miss, the other an optimum), then margins
                other = True
                self.chordal = not self.chordal
                continue
            mu = max(2 * mu, self.margin_for(W, miss))
        raise DesignError(
            f"terminal LMI for zeta={self.zeta:g}: the solver's point violates the LMIs by "
            f"{miss:.2g} > {LMI_RTOL:g} ({status}) even with a margin {mu:.2g}: numerically "
            "inaccurate, not proven infeasible; try another zeta",
            DesignFailure.LMI_INACCURATE,
        )

    def _solve(self, idx: np.ndarray, mu: float) -> tuple[np.ndarray, np.ndarray, str]:
        """The LMIs at the linearisations ``idx`` with margin ``μ``: W, Y, solver status."""
        import cvxpy as cp  # here, not at module level: 0.4 s the online controller never needs

        _, n, m = self.B.shape
        Qh, Rh = self.Qh, self.Rh
        W = cp.Variable((n, n), symmetric=True)
        Y = cp.Variable((m, n))
        cons = [W >> 1e-9 * np.eye(n)]
        if self.K_fixed is not None:
            cons.append(Y == self.K_fixed @ W)
        for j in idx:
            cons += lmi_blocks(self.A[j], self.B[j], W, Y, self.zeta_lmi, Qh, Rh, mu)
        if self.T is None:
            fit = [W[i, i] <= 1.0 for i in range(n)]
        else:  # (T W Tᵀ)_ii = t_iᵀ W t_i
            fit = [cp.sum(cp.multiply(np.outer(t, t), W)) <= 1.0 for t in self.T]
        for i in range(m):
            fit.append(cp.bmat([[np.ones((1, 1)), Y[i : i + 1, :]], [Y[i : i + 1, :].T, W]]) >> 0)
        prob = cp.Problem(cp.Maximize(cp.log_det(W)), cons + fit)
        where = f"zeta={self.zeta:g}, {len(idx)} of {len(self.A)} linearisations"
        infeasible = ("infeasible", "infeasible_inaccurate")
        claims: list[str] = []
        for decompose in (self.chordal, not self.chordal):
            try:
                prob.solve(solver=cp.CLARABEL, chordal_decomposition_enable=decompose)
            except cp.error.SolverError:
                # cvxpy raises for Clarabel's NumericalError / InsufficientProgress / Unsolved:
                # numerically ill-conditioned; the other chordal setting factors differently
                continue
            if prob.status in infeasible:
                # Clarabel's certificate of infeasibility is not always right on these
                # problems: the other factorisation may still find a solution
                claims.append(prob.status)
                continue
            self.chordal = decompose
            break
        else:
            if claims:
                raise DesignError(
                    f"terminal LMI infeasible ({where}; solver status {claims[-1]}): try a "
                    "larger zeta (design.terminal.zeta) or a smaller design.setpoints.region",
                    DesignFailure.LMI_INFEASIBLE,
                )
            raise DesignError(
                f"terminal LMI ({where}): the solver stopped without a solution or an "
                "infeasibility certificate (numerical error or insufficient progress, with "
                "and without chordal decomposition): numerically ill-conditioned, not "
                "proven infeasible",
                DesignFailure.LMI_SOLVER_FAILURE,
            )
        status = prob.status
        if status not in ("optimal", "optimal_inaccurate") or W.value is None:
            raise DesignError(
                f"terminal LMI ({where}): solver status {status} without a solution: "
                "numerically ill-conditioned, not proven infeasible",
                DesignFailure.LMI_SOLVER_FAILURE,
            )
        return 0.5 * (W.value + W.value.T), Y.value, status


def lmi_blocks(
    A: np.ndarray,
    B: np.ndarray,
    W: Any,
    Y: Any,
    zeta: float,
    Qh: np.ndarray | None = None,
    Rh: np.ndarray | None = None,
    mu: float = 0.0,
) -> list[Any]:
    """The contraction and decrease LMIs at one linearisation, as Schur blocks in ``(W, Y)``.

    ``[[ζ W, (A W + B Y)ᵀ], [A W + B Y, W]] ⪰ μ I`` (``A_Kᵀ P A_K ⪯ ζ P``) and
    ``[[W, (AW + BY)ᵀ, W Q½, Yᵀ R½], [AW + BY, W, 0, 0], [Q½ W, 0, I, 0], [R½ Y, 0, 0, I]]
    ⪰ μ I`` (``A_Kᵀ P A_K − P ⪯ −Q − Kᵀ R K``), with ``W = P⁻¹``, ``Y = K W``.

    Parameters
    ----------
    A : (n, n) array
        ``f_x`` at the linearisation.
    B : (n, m) array
        ``f_u`` at the linearisation.
    W : cvxpy expression (n, n)
        ``P⁻¹``.
    Y : cvxpy expression (m, n)
        ``K W``.
    zeta : float
        The contraction factor the LMI imposes.
    Qh : (n, n) array or None
        ``Q½``; None: the contraction alone.
    Rh : (m, m) array or None
        ``R½`` (with ``Qh``).
    mu : float
        Margin on each block (0: none).

    Returns
    -------
    list
        The cvxpy constraints (two, or the contraction alone).
    """
    import cvxpy as cp

    n, m = B.shape
    AW = A @ W + B @ Y
    c = cp.bmat([[zeta * W, AW.T], [AW, W]])
    if Qh is None or Rh is None:
        return [c >> mu * np.eye(2 * n)] if mu > 0 else [c >> 0]
    d = cp.bmat(
        [
            [W, AW.T, W @ Qh, Y.T @ Rh],
            [AW, W, np.zeros((n, n)), np.zeros((n, m))],
            [Qh @ W, np.zeros((n, n)), np.eye(n), np.zeros((n, m))],
            [Rh @ Y, np.zeros((m, n)), np.zeros((m, n)), np.eye(m)],
        ]
    )
    if mu > 0:
        return [c >> mu * np.eye(2 * n), d >> mu * np.eye(3 * n + m)]
    return [c >> 0, d >> 0]


def _spread_points(A: np.ndarray, B: np.ndarray, k: int) -> np.ndarray:
    """``k`` indices of the linearisations in farthest-point order in the flattened
    ``(A_j, B_j)`` (the first is the farthest from their mean); sorted."""
    Z = np.concatenate([A.reshape(len(A), -1), B.reshape(len(B), -1)], axis=1)
    d = np.linalg.norm(Z - Z.mean(axis=0), axis=1)
    chosen = [int(np.argmax(d))]
    d = np.linalg.norm(Z - Z[chosen[0]], axis=1)
    while len(chosen) < k:
        j = int(np.argmax(d))
        chosen.append(j)
        d = np.minimum(d, np.linalg.norm(Z - Z[j], axis=1))
    return np.sort(np.array(chosen, dtype=int))


def solve_design_lmi(
    spec: PlantSpec,
    A: np.ndarray,
    B: np.ndarray,
    zeta: float,
    slack: float,
    formulation: str = "auto",
    K_fixed: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, float, str]:
    """The LMIs of the design with its robustness slack ``s``.

    :func:`solve_gain_lmi` with ``(1 + s) Q``, ``(1 + s) R`` and the contraction factor
    ``ζ (1 − s/5)``, or ``ζ^(1 + s/5)`` by ``design.terminal.slack_rule`` (a solution that
    misses these by the solver's inaccuracy is accepted on the nominal ``Q``, ``R``, ``ζ``),
    and the design margins ``d_x = (x_max − x_min)/2``, ``d_u = (u_max − u_min)/2``
    of the spec's constraint boxes.

    Parameters
    ----------
    spec : PlantSpec
        Gives ``Q``, ``R`` and the constraint boxes X, U.
    A : (N, n, n) array
        Linearisations ``f_x``.
    B : (N, n, m) array
        Linearisations ``f_u``.
    zeta : float
        Nominal contraction factor ζ.
    slack : float
        The slack ``s`` (``design.terminal.lmi_slack``).
    formulation : str
        ``"auto"``, ``"full"`` or ``"active"`` (:func:`solve_gain_lmi`).
    K_fixed : (m, n) array or None
        A given gain: only P is sought.

    Returns
    -------
    K, P, logdet_W, status
        As :func:`solve_gain_lmi`.
    """
    return solve_gain_lmi(
        A,
        B,
        (1 + slack) * spec.Q,
        (1 + slack) * spec.R,
        zeta,
        0.5 * (spec.x_max - spec.x_min),
        0.5 * (spec.u_max - spec.u_min),
        spec.design.terminal.contraction_rule.contraction_slack(zeta, slack),
        formulation=formulation,
        K_fixed=K_fixed,
        nominal=(spec.Q, spec.R, zeta),
    )


ZETA_FRACTIONS = (0.5, 0.7, 0.9, 0.35, 0.2)
"""Fractions θ of the LQR closed loops' decay rate that the automatic contraction factors
ask (:func:`zeta_candidates`), in the order tried after a failure beyond the LMI: the middle
first, then faster (smaller ζ: a smaller level is invariant, Ass. 7.5), then slower. After
a failed LMI the design iteration takes the next larger ζ instead
(:func:`~.pipeline.next_attempt`)."""

FALLBACK_ZETAS = (0.8, 0.85, 0.9, 0.75, 0.7)
"""The contraction factors tried when the plant gives no reference (no stabilising LQR
solution at some linearisation)."""


def lqr_spectral_radius(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> float:
    """ρ_K: the largest spectral radius of the LQR closed loops ``A_j + B_j K_j``.

    ``K_j = −(R + B_jᵀ P_j B_j)⁻¹ B_jᵀ P_j A_j`` with ``P_j`` the stabilising solution of the
    discrete Riccati equation of ``(Q, R)`` at ``(A_j, B_j)``.

    Parameters
    ----------
    A : (N, n, n) array
        Linearisations ``f_x``.
    B : (N, n, m) array
        Linearisations ``f_u``.
    Q : (n, n) array
        State weight.
    R : (m, m) array
        Input weight.

    Returns
    -------
    float
        ``max_j ρ(A_j + B_j K_j)``, ``nan`` when some Riccati equation has no stabilising
        solution (or N = 0).
    """
    from scipy.linalg import solve_discrete_are

    if len(A) == 0:
        return float("nan")
    worst = 0.0
    for a, b in zip(A, B, strict=True):
        try:
            P = solve_discrete_are(a, b, Q, R)
        except (np.linalg.LinAlgError, ValueError):
            return float("nan")
        K = -np.linalg.solve(R + b.T @ P @ b, b.T @ P @ a)
        worst = max(worst, float(np.abs(np.linalg.eigvals(a + b @ K)).max()))
    return worst if np.isfinite(worst) and worst < 1 else float("nan")


def zeta_candidates(rho_K: float) -> tuple[float, ...]:
    """The contraction factors tried when the spec gives no ``design.terminal.zeta``.

    The contraction LMI ``A_Kᵀ P A_K ⪯ ζ P`` needs ``ζ >= ρ(A_K)²``; the LQR closed loops
    (:func:`lqr_spectral_radius`) give the reference ``ρ_K²``. The candidates
    ``ζ_k = ρ_K^(2 θ_k)``, θ in :data:`ZETA_FRACTIONS`, lie in ``(ρ_K², 1)`` and ask the
    fraction θ_k of the LQR's decay rate ``−2 ln ρ_K / T_s`` per unit time: the same
    candidates at any sampling time (sampled k times faster, ρ_K becomes ``ρ_K^(1/k)`` and
    each ζ_k becomes ``ζ_k^(1/k)``), where a fixed list (0.8 per sample) asks the
    impossible of a fast-sampled plant.

    Parameters
    ----------
    rho_K : float
        ρ_K in [0, 1); not finite: :data:`FALLBACK_ZETAS`.

    Returns
    -------
    tuple of float
        The candidates in (0, 1), in the order tried.
    """
    if not (np.isfinite(rho_K) and 0 <= rho_K < 1):
        return FALLBACK_ZETAS
    r2 = max(float(rho_K), 1e-3) ** 2
    return tuple(float(r2**theta) for theta in ZETA_FRACTIONS)


def plant_zetas(plant: Plant, ys: np.ndarray) -> tuple[tuple[float, ...], float]:
    """:func:`zeta_candidates` of the linearisations at the steady states of ``ys``.

    Parameters
    ----------
    plant : Plant
        The plant (its spec gives Q, R, X, U).
    ys : (N, p) array
        Steady outputs (the LMI grid of the candidate region).

    Returns
    -------
    zetas : tuple of float
        The candidates.
    rho_K : float
        :func:`lqr_spectral_radius` there (``nan``: the fallback list).
    """
    _, A, B = steady_linearisations(plant, ys)
    rho = lqr_spectral_radius(A, B, plant.spec.Q, plant.spec.R)
    return zeta_candidates(rho), rho


def steady_linearisations(
    plant: Plant, ys: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linearisations of the nominal plant at the steady states of ``ys`` inside X x U.

    Parameters
    ----------
    plant : Plant
        The plant; its spec gives the boxes X and U.
    ys : (N, p) array
        Steady outputs.

    Returns
    -------
    inside : (N,) bool array
        The equilibrium ``(g_x(y_s), g_u(y_s))`` exists and lies in X x U.
    A : (k, n, n) array
        ``f_x`` at those k equilibria.
    B : (k, n, m) array
        ``f_u`` at them.
    """
    spec = plant.spec
    ss = steady_state(plant, ys)
    inside = ss.ok & _in_box(ss.x, spec.x_min, spec.x_max) & _in_box(ss.u, spec.u_min, spec.u_max)
    A, B = plant.linearise(ss.x[inside], ss.u[inside])
    return inside, A, B


def _in_box(v: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return ((v >= lo) & (v <= hi)).all(axis=1)


def design_gain(
    plant: Plant,
    ys_lmi: np.ndarray,
    ys_check: np.ndarray,
    zeta: float,
    K_fixed: np.ndarray | None = None,
    P_fixed: np.ndarray | None = None,
    slack: float = 0.1,
    tube: bool = False,
    given: str = "spec",
) -> GainDesign:
    """K, P from the LMIs (Algorithm ``alg:terminal_ingredients``) or the spec's fixed ones.

    With ``tube``, K is then re-chosen for the tube (:func:`~.tube_gain.tube_gain`, started
    from the LMI's K, blended back towards it until P exists) and P solves the LMIs for
    that K at the smallest feasible ζ' ≥ ζ (``zeta`` of the result; ``source`` ``"tube"``,
    or ``"lmi"`` when no blend has a P).

    The LMIs are imposed at the steady states of ``ys_lmi`` with the slack rule of
    :func:`solve_design_lmi`; the nominal residuals (:func:`lmi_residuals`) are recorded at
    ``ys_lmi`` and at the denser, independent ``ys_check``.

    Parameters
    ----------
    plant : Plant
        The plant (its spec gives Q, R, X, U).
    ys_lmi : (N, p) array
        Steady outputs whose linearisations enter the LMIs.
    ys_check : (M, p) array
        Steady outputs where the residuals are checked.
    zeta : float
        Contraction factor ζ.
    K_fixed : (m, n) array or None
        A given gain (with ``P_fixed``): no LMI is solved.
    P_fixed : (n, n) array or None
        A given terminal weight.
    slack : float
        The LMI slack ``s``.
    tube : bool
        Choose K for the tube (see above).
    given : str
        ``source`` of a given ``K_fixed``, ``P_fixed`` (``"spec"``, or ``"invariance"`` for
        the pair of :func:`~.invariance_pair.invariance_gain`).

    Returns
    -------
    GainDesign

    Raises
    ------
    DesignError
        ``NO_STEADY_STATE`` when no steady state of ``ys_lmi`` lies in X x U, or the LMI
        failures of :func:`solve_gain_lmi`.
    """
    t0 = time.perf_counter()
    spec = plant.spec
    inside, A, B = steady_linearisations(plant, ys_lmi)
    if inside.sum() == 0:
        raise DesignError(
            "design.setpoints.region: no steady state of the candidate region lies inside "
            "X x U: " + explain_no_steady_state(plant, ys_lmi),
            DesignFailure.NO_STEADY_STATE,
        )
    ins_c, Ac, Bc = steady_linearisations(plant, ys_check)
    if K_fixed is not None and P_fixed is not None:
        K, P, gam, status, source, solver = K_fixed, P_fixed, float("nan"), "fixed", given, "none"
    else:
        K, P, gam, status = solve_design_lmi(spec, A, B, zeta, slack)
        source, solver = "lmi", "cvxpy+CLARABEL"
        if tube:
            K, P, gam, status, zeta, source = _tube_gain_and_weight(
                plant, A, B, (K, P, gam, status), zeta, slack
            )
            solver = "scipy-HiGHS LP + cvxpy+CLARABEL" if source == "tube" else solver
    cv, dv = lmi_residuals(K, P, A, B, spec.Q, spec.R, zeta)
    cc, dc = lmi_residuals(K, P, Ac, Bc, spec.Q, spec.R, zeta) if len(Ac) else (cv, dv)
    return GainDesign(
        K=np.asarray(K, dtype=float),
        P=np.asarray(P, dtype=float),
        zeta=float(zeta),
        source=source,
        solver=solver,
        status=status,
        gamma=gam,
        n_vertices=int(inside.sum()),
        n_check=int(ins_c.sum()),
        residual_contraction_vertices=float(cv.max()),
        residual_decrease_vertices=float(dv.max()),
        residual_contraction_check=float(cc.max()),
        residual_decrease_check=float(dc.max()),
        seconds=time.perf_counter() - t0,
        lmi_points=ys_lmi[inside],
    )


def _tube_gain_and_weight(
    plant: Plant,
    A: np.ndarray,
    B: np.ndarray,
    first: tuple[np.ndarray, np.ndarray, float, str],
    zeta: float,
    slack: float,
) -> tuple[np.ndarray, np.ndarray, float, str, float, str]:
    """K for the tube and P for it: ``(K, P, log det W, status, ζ', source)``.

    The gain of :func:`~.tube_gain.tube_gain` from the LMI's ``K0`` is blended,
    ``K0 + α (K_tube − K0)`` for α = 1, ½, ¼, until the LMIs for the fixed gain are
    feasible at some ζ' ≤ 0.995; ζ' is then the smallest feasible in [ζ, 0.995] (bisection
    to 0.005). When no blend is feasible, the LMI's own solution ``first`` is kept
    (``source`` ``"lmi"``)."""
    from .tube_gain import tube_gain

    spec = plant.spec
    K0 = first[0]
    Kt = tube_gain(plant, K0).K

    def attempt(K: np.ndarray, z: float) -> tuple[np.ndarray, np.ndarray, float, str] | None:
        try:
            return solve_design_lmi(spec, A, B, z, slack, K_fixed=K)
        except DesignError as exc:
            if exc.reason.is_lmi:
                return None
            raise

    for alpha in (1.0, 0.5, 0.25):
        K = K0 + alpha * (Kt - K0)
        found = attempt(K, zeta)
        if found is not None:
            return (*found, zeta, "tube")
        best = attempt(K, 0.995)
        if best is None:
            continue
        lo, hi = zeta, 0.995
        while hi - lo > 0.005:
            mid = 0.5 * (lo + hi)
            got = attempt(K, mid)
            if got is None:
                lo = mid
            else:
                hi, best = mid, got
        return (*best, hi, "tube")
    return (*first, zeta, "lmi")
