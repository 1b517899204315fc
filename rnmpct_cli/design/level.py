"""The terminal level ρ of ``X_f = {V_f ≤ ρ}`` and ``Ω = {V_f ≤ ρ_Ω}`` (Assumption 7).

With ``V_f(δ) = δᵀ P δ`` and ``√ρ_Ω = √ρ + c``, ``c = max_{|e| ≤ F(N_p−1)} ‖e‖_P``
(Assumption 7.4), ρ is the largest level for which, for all ``y_s ∈ Y_t``:

* (7.2) ``Ω × {v_f} ⊆ Z_π(N_p−1)`` and (7.3) ``X_f × {v_f} ⊆ Z_π(N_p)``, via the support
  function ``max cᵀδ = √(ρ cᵀ P⁻¹ c)`` (:func:`level_limit_from_margins`);
* (7.5) ``f(Ω) ⊆ X_f`` and the decrease eq. (rnmpct_lyap_ineq) on Ω, nonconvex: checked by
  dense sampling of ``(y_s, δ)`` and local maximisation (:class:`TerminalChecker`); the
  worst margins are recorded.

This is the last part of Algorithm ``alg:terminal_ingredients``.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np

from ..model.plant import Plant
from ..sets.ellipsoid import rho_omega
from .pointwise import PointTape
from .types import Design, SteadyMargins, TerminalLevel, terminal_inflation

SUPPORT_MARGIN = 0.01
"""Relative margin on √ρ kept below the sampled minimum of the support-function room."""

CERTIFIED_STATUS = "lowered to the largest level of the scan the y-box certificate holds at"
"""The status of a level chosen by the certified bounds (:mod:`.certified`)."""


def level_limit_from_margins(
    xs: np.ndarray,
    us: np.ndarray,
    x_lo: np.ndarray,
    x_hi: np.ndarray,
    u_lo: np.ndarray,
    u_hi: np.ndarray,
    sig_x: np.ndarray,
    sig_u: np.ndarray,
) -> np.ndarray:
    """Largest ``s = √level`` per steady state whose ellipsoid fits the given bounds.

    ``x_s ± s σ_x`` and ``u_s ± s σ_u`` stay in the bounds (Assumption 7.2-7.3 through the
    support function of ``{δᵀPδ ≤ 1}``, :func:`~rnmpct_cli.sets.ellipsoid.support_widths`).

    Parameters
    ----------
    xs : (N, n) array
        Steady states.
    us : (N, m) array
        Steady inputs.
    x_lo, x_hi : (n,) arrays
        State bounds (a stage of the tightened constraints Z_π(j)).
    u_lo, u_hi : (m,) arrays
        Input bounds.
    sig_x : (n,) array
        Half-widths of the unit ellipsoid along each state.
    sig_u : (m,) array
        Half-widths along each input ``K δ``.

    Returns
    -------
    (N,) array
        ``s``; negative when the steady state itself is outside.
    """
    mx = np.minimum(xs - x_lo, x_hi - xs) / sig_x
    mu = np.minimum(us - u_lo, u_hi - us) / np.where(sig_u > 0, sig_u, np.inf)
    return np.minimum(mx.min(axis=1), mu.min(axis=1) if us.shape[1] else np.inf)


class TerminalChecker:
    """Evaluates the nonconvex conditions (7.5) and eq. (rnmpct_lyap_ineq) at many points.

    Built once per (plant, K, P). With ``δ = x − x_s``, ``δ⁺ = f(x, Kδ + u_s, 0) − x_s``:

    * ``c = δ⁺ᵀ P δ⁺``                            (must be ≤ ρ on Ω, Assumption 7.5);
    * ``d = δ⁺ᵀ P δ⁺ − δᵀ P δ + δᵀ Q δ``          (must be ≤ 0 on Ω, eq. (rnmpct_lyap_ineq)).

    Points of Ω are written ``δ = s L⁻ᵀ ξ`` with ``P = L Lᵀ``, ``|ξ| ≤ 1``, ``s = √ρ_Ω``.

    Parameters
    ----------
    plant : Plant
        The plant (its spec gives Q).
    K : (m, n) array
        Local gain.
    P : (n, n) array
        Terminal weight.
    """

    def __init__(self, plant: Plant, K: np.ndarray, P: np.ndarray) -> None:
        n, m = plant.n, plant.m
        self.P = P
        self.Linv_T = np.linalg.inv(np.linalg.cholesky(P)).T  # δ = s L⁻ᵀ ξ ⇒ δᵀPδ = s²|ξ|²
        xi = ca.SX.sym("xi", n)
        xs = ca.SX.sym("xs", n)
        us = ca.SX.sym("us", m)
        s = ca.SX.sym("s")
        delta = s * ca.mtimes(ca.DM(self.Linv_T), xi)
        x = xs + delta
        u = us + ca.mtimes(ca.DM(K), delta)
        xplus = plant.f(x, u, ca.DM.zeros(plant.r))
        dp = xplus - xs
        Pd = ca.DM(P)
        c = ca.mtimes([dp.T, Pd, dp])
        d = c - ca.mtimes([delta.T, Pd, delta]) + ca.mtimes([delta.T, ca.DM(plant.spec.Q), delta])
        self.fun = ca.Function("terminal_check", [xi, xs, us, s], [c, d])
        # the same expressions of one stacked input, for the numpy tape (same values)
        self._tape = PointTape.build(
            ca.Function("terminal_check_z", [ca.vertcat(xi, xs, us, s)], [ca.vertcat(c, d)])
        )
        self.grad = ca.Function(
            "terminal_check_grad", [xi, xs, us, s], [c, d, ca.jacobian(c, xi), ca.jacobian(d, xi)]
        )
        self.n = n
        self.rng = np.random.default_rng(0)

    def directions(self, count: int) -> np.ndarray:
        """±unit vectors, then random points on and inside the unit ball.

        Parameters
        ----------
        count : int
            Number of points (at least the 2n unit vectors).

        Returns
        -------
        (max(count, 2n), n) array
            The points ξ, drawn from the checker's seeded generator.
        """
        eye = np.eye(self.n)
        base = np.concatenate([eye, -eye])
        rnd = self.rng.standard_normal((max(count - base.shape[0], 0), self.n))
        rnd /= np.linalg.norm(rnd, axis=1, keepdims=True)
        radii = np.ones(rnd.shape[0])
        radii[rnd.shape[0] // 2 :] = self.rng.random(rnd.shape[0] - rnd.shape[0] // 2) ** (
            1 / self.n
        )
        return np.concatenate([base, rnd * radii[:, None]])

    def worst(
        self,
        xs: np.ndarray,
        us: np.ndarray,
        rho: float,
        rho_omega: float,
        n_dirs: int = 400,
        local: int = 4,
    ) -> tuple[float, float, dict[str, np.ndarray]]:
        """Worst margins over Ω of the given steady states.

        Parameters
        ----------
        xs : (N, n) array
            Steady states.
        us : (N, m) array
            Steady inputs.
        rho : float
            Level ρ of X_f.
        rho_omega : float
            Level ρ_Ω of Ω.
        n_dirs : int
            Sampled points ξ per steady state.
        local : int
            Local maximisations (SLSQP) from the worst samples of each condition.

        Returns
        -------
        margin_c : float
            ``max(c) − ρ`` (≤ 0 holds).
        margin_d : float
            ``max(d) / ρ_Ω`` (≤ 0 holds).
        where : dict
            ``"c"``, ``"d"``: the argmax points ``(x_s, ξ)``, each (2n,).
        """
        Xi = self.directions(n_dirs)
        N, D = xs.shape[0], Xi.shape[0]
        s = np.sqrt(rho_omega)
        XI = np.tile(Xi, (N, 1))
        XS = np.repeat(xs, D, axis=0)
        US = np.repeat(us, D, axis=0)
        if self._tape is not None:
            c, d = self._tape.evaluate(np.hstack([XI, XS, US, np.full((N * D, 1), s)]))
        else:
            mapped = self.fun.map(N * D, "thread", 2)
            c, d = mapped(XI.T, XS.T, US.T, np.full((1, N * D), s))
            c = np.asarray(c).ravel()
            d = np.asarray(d).ravel()
        c = np.where(np.isfinite(c), c, np.inf)
        d = np.where(np.isfinite(d), d, np.inf)
        best_c, best_d = float(c.max()), float(d.max())
        arg_c, arg_d = int(c.argmax()), int(d.argmax())
        where = {
            "c": np.concatenate([XS[arg_c], XI[arg_c]]),
            "d": np.concatenate([XS[arg_d], XI[arg_d]]),
        }
        for which, vals in (("c", c), ("d", d)):
            for idx in np.argsort(-vals)[:local]:
                val, xi = self._local(XI[idx], XS[idx], US[idx], s, 0 if which == "c" else 1)
                if which == "c" and val > best_c:
                    best_c, where["c"] = val, np.concatenate([XS[idx], xi])
                if which == "d" and val > best_d:
                    best_d, where["d"] = val, np.concatenate([XS[idx], xi])
        return best_c - rho, best_d / rho_omega, where

    def _local(
        self, xi0: np.ndarray, xs: np.ndarray, us: np.ndarray, s: float, k: int
    ) -> tuple[float, np.ndarray]:
        from scipy.optimize import minimize

        def obj(xi: np.ndarray) -> tuple[float, np.ndarray]:
            out = self.grad(xi, xs, us, s)
            return -float(out[k]), -np.asarray(out[2 + k]).ravel()

        cons = {"type": "ineq", "fun": lambda xi: 1.0 - xi @ xi, "jac": lambda xi: -2 * xi}
        res = minimize(
            obj, xi0, jac=True, method="SLSQP", constraints=[cons], options={"maxiter": 60}
        )
        xi = res.x / max(1.0, float(np.linalg.norm(res.x)))
        val = float(self.fun(xi, xs, us, s)[k])
        return (val if np.isfinite(val) else np.inf), xi


def dynamic_conditions_hold(
    checker: TerminalChecker,
    xs: np.ndarray,
    us: np.ndarray,
    rho: float,
    inflation: float,
    n_dirs: int,
    local: int = 4,
) -> tuple[bool, float, float]:
    """Assumption 7.5 and eq. (rnmpct_lyap_ineq) at level ρ for the steady states given.

    Parameters
    ----------
    checker : TerminalChecker
        The checker of (plant, K, P).
    xs : (N, n) array
        Steady states.
    us : (N, m) array
        Steady inputs.
    rho : float
        Level ρ; Ω has level ``ρ_Ω = (√ρ + inflation)²``.
    inflation : float
        ``c = max_{|e| ≤ F(N_p−1)} ‖e‖_P``.
    n_dirs : int
        Sampled points per steady state.
    local : int
        Local maximisations per condition.

    Returns
    -------
    holds : bool
    margin_invariance : float
        ``ρ − max V_f(δ⁺)`` (≥ 0 holds).
    margin_decrease : float
        ``−max(ΔV_f + ℓ) / ρ_Ω`` (≥ 0 holds).
    """
    mc, md, _ = checker.worst(xs, us, rho, rho_omega(rho, inflation), n_dirs=n_dirs, local=local)
    return (mc <= 0 and md <= 0), -mc, -md


def subsample(idx: np.ndarray, k: int, seed: int = 0) -> np.ndarray:
    """At most ``k`` of the indices ``idx`` (a seeded random choice without repetition)."""
    if idx.size <= k:
        return idx
    return np.random.default_rng(seed).choice(idx, size=k, replace=False)


def _search_level(
    holds: Callable[[float], bool], rho_ab: float, rho_target: float
) -> tuple[float, str]:
    """The first level at which ``holds``: from ``rho_ab`` geometrically down to the target
    (8 levels), then below it to 1e-3 of it (11 levels). Returns ``(ρ, status)``, ρ = 0
    when none holds."""
    target = min(rho_target, rho_ab)
    upper = np.geomspace(rho_ab, target, 8) if rho_ab > target else np.array([rho_ab])
    lower = target * np.geomspace(1.0, 1e-3, 12)[1:]
    rho = 0.0
    for level in [*upper, *lower]:
        if holds(float(level)):
            rho = float(level)
            break
    if 0 < rho < rho_ab:
        return rho, "reduced by the nonlinear conditions (7.5)/(rnmpct_lyap_ineq)"
    return rho, "largest level allowed by Ass. 7.2-7.3"


def terminal_level(
    design: Design,
    plant: Plant,
    samples: np.ndarray,
    margins: SteadyMargins,
    n_dirs: int = 400,
    rho: float | None = None,
) -> TerminalLevel:
    """ρ: the largest level with Assumption 7.2-7.5 and eq. (rnmpct_lyap_ineq) on Y_t.

    ``ρ_ab = ((1 − SUPPORT_MARGIN) min_{y_s} min(s_Xf, s_Ω − c))²`` is the largest level of
    Assumption 7.2-7.3 on the samples (with a relative margin, the minimum being sampled);
    the level is then lowered until (7.5) and eq. (rnmpct_lyap_ineq) hold at the vertices of
    Y_t and 60 interior samples (unless the spec fixes ``design.terminal.rho``).

    Parameters
    ----------
    design : Design
        With ``gain``, ``tubes`` and ``setpoints``.
    plant : Plant
        The plant.
    samples : (M, p) array
        Samples of Y_t, its vertices first.
    margins : SteadyMargins
        :func:`~rnmpct_cli.design.setpoints.steady_margins` of ``samples``.
    n_dirs : int
        Sampled points of Ω per steady state.
    rho : float or None
        A level chosen by the certified y-box bounds (:mod:`.certified`, below the sampled
        one): kept as it is, its sampled margins recorded; None: searched as above.

    Returns
    -------
    TerminalLevel
        ``seconds`` is 0: the caller times the whole step.
    """
    mg, poly = margins, design.setpoints.polytope
    inflation = terminal_inflation(design)
    s_ab = float(np.min(np.minimum(mg.s_xf, mg.s_omega - inflation)))
    # the minimum over Y_t is sampled: keep a relative margin on sqrt(level) (recorded)
    rho_ab = (max(s_ab, 0.0) * (1.0 - SUPPORT_MARGIN)) ** 2
    checker = TerminalChecker(plant, design.gain.K, design.gain.P)
    nv = len(poly.vertices)
    pick = np.concatenate([np.arange(nv), subsample(np.arange(nv, len(samples)), 60)])
    xs_c, us_c = mg.xs[pick], mg.us[pick]

    def holds(level: float) -> bool:
        return dynamic_conditions_hold(checker, xs_c, us_c, level, inflation, n_dirs)[0]

    chosen, rho, status = rho, 0.0, "largest level allowed by Ass. 7.2-7.3"
    fixed = design.spec.design.terminal.rho
    if chosen is not None:
        rho, status = float(chosen), CERTIFIED_STATUS
    elif fixed is not None:
        rho, status = float(fixed), "fixed by the spec (design.terminal.rho)"
    elif rho_ab > 0:
        rho, status = _search_level(holds, rho_ab, design.setpoints.rho_target)
    if rho <= 0 < rho_ab:
        rho = rho_ab
        status = (
            "FAILS (7.5)/(rnmpct_lyap_ineq) at every level; kept the largest level of Ass. 7.2-7.3"
        )
    if rho <= 0:
        status = "no admissible level"
    m_inv = m_dec = -np.inf
    if rho > 0:
        _, m_inv, m_dec = dynamic_conditions_hold(checker, xs_c, us_c, rho, inflation, n_dirs)
    s = np.sqrt(rho)
    return TerminalLevel(
        rho=float(rho),
        rho_omega=rho_omega(rho, inflation),
        inflation=float(inflation),
        rho_ab=float(rho_ab),
        margin_omega_in_Z=float(np.min(mg.s_omega) - (s + inflation)),
        margin_xf_in_Z=float(np.min(mg.s_xf) - s),
        margin_invariance=float(m_inv),
        margin_decrease=float(m_dec),
        n_setpoints=len(samples),
        n_directions=int(n_dirs),
        seconds=0.0,
        status=status,
    )
