"""Design diagnostics: why an LMI is infeasible or ρ comes out small, as advice to act on.

* the smallest contraction factor ζ for which the terminal LMIs of Algorithm
  ``alg:terminal_ingredients`` are feasible (bisection);
* which linearisations bind the LMI (residual eigenvalue within a tolerance of zero);
* what shrinking the candidate setpoint region buys (log det W of the LMI, the Ω inflation);
* which condition limits ρ: the room of Assumption 7.2-7.3 on Y_t, or the invariance (7.5)
  at small levels, whose linearised form ``√ζ_eff (√ρ + c) ≤ √ρ`` needs
  ``√ρ ≥ √ζ_eff c / (1 − √ζ_eff)`` with ``c = max_{|e| ≤ F(N_p−1)} ‖e‖_P``.

:func:`~rnmpct_cli.design.pipeline.design_all` uses the ζ threshold when an LMI fails.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DesignError
from ..model.plant import Plant
from ..model.spec import PlantSpec, SlackRule
from ..sets.polytope import region_grid
from .gain import lmi_residuals, solve_design_lmi, steady_linearisations
from .types import Design, terminal_inflation


@dataclass(frozen=True, eq=False)
class Diagnosis:
    """Findings and advice. ``zeta_min``: smallest feasible ζ (nan if not searched);
    ``binding`` (k, p): steady outputs whose linearisation binds the LMI; ``zeta_eff``:
    largest contraction ``λ_max(P^{-½} A_Kᵀ P A_K P^{-½})`` over the check set;
    ``rho_low``: the small-level limit of (7.5) from it; ``logdet_full`` /
    ``logdet_shrunk``: ``log det W`` of the LMI over the region / the shrunk region (nan if
    not solved); ``advice``: sentences to act on."""

    zeta_min: float
    binding: np.ndarray
    zeta_eff: float
    rho_low: float
    logdet_full: float
    logdet_shrunk: float
    advice: tuple[str, ...]


def _solve(spec: PlantSpec, A: np.ndarray, B: np.ndarray, zeta: float):
    return solve_design_lmi(spec, A, B, zeta, spec.design.terminal.lmi_slack)


def region_linearisations(
    plant: Plant, lo: np.ndarray, hi: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steady outputs of a ``k``-per-axis grid of the box ``[lo, hi]`` (p,) whose equilibrium
    lies in X x U, and their linearisations: ``ys`` (N, p), ``A`` (N, n, n), ``B`` (N, n, m)."""
    ys = region_grid(lo, hi, k)
    inside, A, B = steady_linearisations(plant, ys)
    return ys[inside], A, B


def zeta_threshold(spec: PlantSpec, A: np.ndarray, B: np.ndarray, tol: float = 0.005) -> float:
    """Smallest ζ in (0, 1) for which the terminal LMIs over ``(A_j, B_j)`` are feasible.

    A bisection to ``tol``: the feasible set is an interval ``[ζ*, 1)`` since the contraction
    LMI only loosens with ζ. The LMIs carry the slack of the design
    (:func:`~rnmpct_cli.design.gain.solve_design_lmi`).

    Parameters
    ----------
    spec : PlantSpec
        Gives Q, R, the constraint boxes and ``design.terminal.lmi_slack``.
    A : (N, n, n) array
        Linearisations ``f_x``.
    B : (N, n, m) array
        Linearisations ``f_u``.
    tol : float
        Width of the final bracket.

    Returns
    -------
    float
        ζ*, or ``nan`` when even ζ = 0.999 is infeasible.
    """

    def feasible(z: float) -> bool:
        try:
            _solve(spec, A, B, z)
            return True
        except DesignError:
            return False

    if not feasible(0.999):
        return float("nan")
    lo, hi = 0.05, 0.999
    if feasible(lo):
        return lo
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if feasible(mid) else (mid, hi)
    return float(hi)


def lqr_contraction(spec: PlantSpec, A: np.ndarray, B: np.ndarray) -> float:
    """A reference for ζ: the contraction of the spec's discrete LQR gain over the
    linearisations, ``max_j λ_max(P^{-½} A_K,jᵀ P A_K,j P^{-½})``.

    K and P solve the Riccati equation of ``(Q, R)`` at the linearisation nearest the mean
    of ``(A_j, B_j)``; ζ below this value needs a faster closed loop than LQR's (not a
    proof that none exists: a reference to read the threshold against).

    Parameters
    ----------
    spec : PlantSpec
        Gives Q and R.
    A : (N, n, n) array
        Linearisations ``f_x``.
    B : (N, n, m) array
        Linearisations ``f_u``.

    Returns
    -------
    float
        The contraction, ``nan`` when the Riccati equation has no stabilising solution.
    """
    from scipy.linalg import solve_discrete_are

    Z = np.concatenate([A.reshape(len(A), -1), B.reshape(len(B), -1)], axis=1)
    j = int(np.argmin(np.linalg.norm(Z - Z.mean(axis=0), axis=1)))
    try:
        P = solve_discrete_are(A[j], B[j], spec.Q, spec.R)
    except (np.linalg.LinAlgError, ValueError):
        return float("nan")
    K = -np.linalg.solve(spec.R + B[j].T @ P @ B[j], B[j].T @ P @ A[j])
    e, V = np.linalg.eigh(0.5 * (P + P.T))
    if e.min() <= 0:
        return float("nan")
    Ph, Pi = (V * np.sqrt(e)) @ V.T, (V / np.sqrt(e)) @ V.T
    M = Ph @ (A + B @ K) @ Pi
    return float(np.linalg.norm(M, 2, axis=(1, 2)).max() ** 2)


def lmi_zeta_threshold(spec: PlantSpec, plant: Plant) -> float:
    """:func:`zeta_threshold` over the LMI grid (``design.terminal.lmi_grid`` per axis) of
    the candidate region of ``spec``; ``nan`` when no steady state of it lies in X x U."""
    sp, t = spec.design.setpoints, spec.design.terminal
    _, A, B = region_linearisations(plant, sp.region_min, sp.region_max, t.lmi_grid)
    return zeta_threshold(spec, A, B) if len(A) else float("nan")


def diagnose(design: Design, plant: Plant, shrink: float | None = None) -> Diagnosis:
    """Diagnose a (possibly partial) design; see the module doc.

    Parameters
    ----------
    design : Design
        Any prefix of the steps (the spec alone, or with gain, tubes, setpoints, level).
    plant : Plant
        The plant.
    shrink : float or None
        Region shrink factor whose effect on the LMI is estimated; None:
        ``design.setpoints.shrink``.

    Returns
    -------
    Diagnosis
    """
    spec = design.spec
    sp, t = spec.design.setpoints, spec.design.terminal
    shrink = sp.shrink if shrink is None else shrink
    ys, A, B = region_linearisations(plant, sp.region_min, sp.region_max, t.lmi_grid)
    nan = float("nan")
    if len(A) == 0:
        return Diagnosis(
            nan,
            np.zeros((0, spec.p)),
            nan,
            nan,
            nan,
            nan,
            (
                "no steady state of design.setpoints.region lies inside X x U: "
                "move or enlarge the region",
            ),
        )
    zmin = zeta_threshold(spec, A, B) if t.K is None else nan
    if t.K is None:
        lqr = lqr_contraction(spec, A, B) if np.isnan(zmin) else float("nan")
        advice = _zeta_advice(zmin, lqr, t.lmi_slack, t.contraction_rule)
    else:
        advice = []
    binding = np.zeros((0, spec.p))
    logdet_full = logdet_shrunk = zeta_eff = rho_low = nan
    if design.gain is not None:
        binding, more = _binding(design, ys, A, B)
        advice += more
        if design.gain.source == "lmi":
            logdet_full, logdet_shrunk, more = _shrink_effect(design, plant, A, B, shrink)
            advice += more
        zeta_eff, rho_low, more = _contraction(design, plant)
        advice += more
    if design.level is not None and design.setpoints is not None:
        advice.append(_level_advice(design, rho_low))
    return Diagnosis(
        zmin, binding, zeta_eff, rho_low, float(logdet_full), float(logdet_shrunk), tuple(advice)
    )


def _zeta_advice(zmin: float, lqr: float, slack: float, rule: SlackRule) -> list[str]:
    if np.isnan(zmin):
        asked = 0.999 * (1 - rule.contraction_slack(0.999, slack))
        how = "zeta (1 - lmi_slack/5)" if rule is SlackRule.LINEAR else "zeta^(1 + lmi_slack/5)"
        why = ""
        if np.isfinite(lqr) and lqr > asked:
            why = (
                f" (the LMIs ask a contraction {how} <= {asked:.4g} per sample; "
                f"the LQR gain of Q, R contracts by {lqr:.4g}: a slow closed loop per sample, "
                "often a short Ts: lower design.terminal.lmi_slack, lengthen dynamics.Ts"
                + (
                    " or set design.terminal.slack_rule: power)"
                    if rule is SlackRule.LINEAR
                    else ")"
                )
            )
        return [
            "the terminal LMIs are infeasible for every zeta < 1 over this region"
            f"{why}: shrink design.setpoints.region or reduce the nonlinearity it covers"
        ]
    return [
        f"the terminal LMIs are feasible for zeta >= {zmin:.3f} "
        "(design.terminal.zeta); smaller zeta gives more contraction "
        "(a smaller rho is invariant) but a larger P"
    ]


def _binding(
    design: Design, ys: np.ndarray, A: np.ndarray, B: np.ndarray
) -> tuple[np.ndarray, list[str]]:
    """The steady outputs whose linearisation binds the LMI (residual above −1e-6)."""
    spec, g = design.spec, design.gain
    c, d = lmi_residuals(g.K, g.P, A, B, spec.Q, spec.R, g.zeta)
    binding = ys[(c > -1e-6) | (d > -1e-6)]
    if not len(binding):
        return binding, []
    pts = ", ".join(f"({', '.join(f'{v:.3g}' for v in y)})" for y in binding[:6])
    return binding, [
        f"{len(binding)} linearisation(s) bind the LMI, at y_s = {pts}"
        f"{' ...' if len(binding) > 6 else ''}"
    ]


def _shrink_effect(
    design: Design, plant: Plant, A: np.ndarray, B: np.ndarray, shrink: float
) -> tuple[float, float, list[str]]:
    """``log det W`` of the LMI over the region and over the region shrunk by ``shrink``."""
    spec, g = design.spec, design.gain
    sp, t = spec.design.setpoints, spec.design.terminal
    logdet_full = logdet_shrunk = float("nan")
    try:
        logdet_full = _solve(spec, A, B, g.zeta)[2]
        cen = 0.5 * (sp.region_min + sp.region_max)
        half = 0.5 * (sp.region_max - sp.region_min) * shrink
        _, As, Bs = region_linearisations(plant, cen - half, cen + half, t.lmi_grid)
        if len(As):
            logdet_shrunk = _solve(spec, As, Bs, g.zeta)[2]
            gain = np.exp((logdet_shrunk - logdet_full) / 2)
            return (
                logdet_full,
                logdet_shrunk,
                [
                    f"shrinking the candidate region by {shrink:g} changes the "
                    f"unit-level ellipsoid volume by a factor {gain:.3g}"
                ],
            )
    except DesignError:
        pass
    return logdet_full, logdet_shrunk, []


def zeta_eff(design: Design, plant: Plant) -> float:
    """``ζ_eff = max λ_max(P^{-½} A_Kᵀ P A_K P^{-½})`` over the linearisations of the
    design's check grid (``design.terminal.check_grid`` of its candidate region): the
    largest contraction of ``V_f`` by the linearised closed loop.

    Parameters
    ----------
    design : Design
        With ``gain`` (K, P).
    plant : Plant
        The plant.

    Returns
    -------
    float
        ``ζ_eff`` (≥ 1 when K does not contract V_f at some linearisation).
    """
    spec, g = design.spec, design.gain
    sp, t = spec.design.setpoints, spec.design.terminal
    _, Ac, Bc = region_linearisations(plant, sp.region_min, sp.region_max, t.check_grid)
    Li = np.linalg.inv(np.linalg.cholesky(g.P))
    AK = Ac + Bc @ g.K
    M = Li @ np.transpose(AK, (0, 2, 1)) @ g.P @ AK @ Li.T
    return float(np.linalg.eigvalsh(M).max())


def invariance_root(zeta: float, inflation: float) -> float:
    """``√ρ_low = √ζ c / (1 − √ζ)``: the smallest ``√ρ`` with ``√ζ (√ρ + c) ≤ √ρ``, the
    linearised Assumption 7.5 for a closed loop that contracts ``V_f`` by ζ.

    Parameters
    ----------
    zeta : float
        The contraction ``ζ_eff`` (:func:`zeta_eff`), in [0, 1).
    inflation : float
        ``c = max_{|e| ≤ F(N_p−1)} ‖e‖_P``.

    Returns
    -------
    float
        ``√ρ_low`` (inf when ``ζ ≥ 1``).
    """
    if not zeta < 1:
        return float("inf")
    rz = float(np.sqrt(zeta))
    return rz * inflation / (1.0 - rz)


def _contraction(design: Design, plant: Plant) -> tuple[float, float, list[str]]:
    """``ζ_eff`` (:func:`zeta_eff`) and the small-level limit
    ``ρ_low = (√ζ_eff c / (1 − √ζ_eff))²`` of (7.5)."""
    z = zeta_eff(design, plant)
    if design.tubes is not None and z < 1:
        cinf = terminal_inflation(design)
        rho_low = invariance_root(z, cinf) ** 2
        return (
            z,
            rho_low,
            [
                f"invariance (Ass. 7.5) needs rho >= about {rho_low:.3g} (linearised: "
                f"zeta_eff = {z:.3f}, Omega inflation c = {cinf:.3g}); a smaller zeta "
                "or a shorter horizon (smaller F(N_p-1)) lowers it"
            ],
        )
    if z >= 1:
        return (
            z,
            float("nan"),
            [
                f"K does not contract V_f at some linearisation (zeta_eff = "
                f"{z:.3f} >= 1): the gain does not stabilise the region"
            ],
        )
    return z, float("nan"), []


def _level_advice(design: Design, rho_low: float) -> str:
    lv = design.level
    if lv.rho_ab <= (rho_low if np.isfinite(rho_low) else 0):
        return (
            f"rho is squeezed: Ass. 7.2-7.3 on Y_t allow at most {lv.rho_ab:.3g} but the "
            f"invariance needs about {rho_low:.3g}: shrink Y_t (lower "
            "design.setpoints.keep_area) or lower zeta"
        )
    return f"rho = {lv.rho:.4g} ({lv.status}); Ass. 7.2-7.3 allow {lv.rho_ab:.4g} on Y_t"
