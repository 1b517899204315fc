"""The set Y_t of feasible setpoints (eq. (rnmpct_feasible_setpoints), Assumption 9).

A steady output ``y_s`` is admissible when ``x_s = g_x(y_s)``, ``u_s = g_u(y_s)``
(eq. (rnmpct_gx_gu)) satisfy the stage-N_p tightened constraints with the inactive-constraint
margin ε (eq. (rnmpct_inactive_constraints)),

    x_min + R(N_p) + ε <= x_s <= x_max − R(N_p) − ε,
    u_min + |K| R(N_p) + ε <= u_s <= u_max − |K| R(N_p) − ε,

and, so that the terminal set fits (Assumption 7.2-7.3), ``Ω(y_s)`` lies in Z_π(N_p−1) and
``X_f(y_s)`` in Z_π(N_p). Y_t is a convex polytope inside the admissible steady outputs of
a grid of the candidate region (Assumption 9.1: convex and bounded), sized for a target
terminal level at which the nonlinear conditions (7.5) and eq. (rnmpct_lyap_ineq) hold.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from ..errors import DesignError, DesignFailure
from ..model.plant import Plant, SteadyStates, steady_state
from ..sets.ellipsoid import support_widths
from ..sets.polytope import Polytope, inner_polytope, region_grid, shrink
from .explain import explain_no_admissible
from .level import TerminalChecker, dynamic_conditions_hold, level_limit_from_margins, subsample
from .types import Design, SetpointDesign, SteadyMargins, require, terminal_inflation

Report = Callable[[str], None]


def _quiet(_: str) -> None:
    return None


def steady_margins(
    design: Design, plant: Plant, ys: np.ndarray, steady: SteadyStates | None = None
) -> SteadyMargins:
    """Admissibility data of the steady outputs ``ys`` (see :class:`SteadyMargins`).

    ``margin0 = min(x_s − x_lo(N_p) − ε, x_hi(N_p) − ε − x_s, same for u_s)``, and the
    support-function room ``s_Xf`` in Z_π(N_p), ``s_Ω`` in Z_π(N_p−1)
    (:func:`~rnmpct_cli.design.level.level_limit_from_margins`).

    Parameters
    ----------
    design : Design
        With ``gain`` and ``tubes``.
    plant : Plant
        The plant.
    ys : (N, p) array
        Steady outputs.
    steady : SteadyStates or None
        Their equilibria when already solved (``steady_state(plant, ys)``, which does not
        depend on the design); None: solved here.

    Returns
    -------
    SteadyMargins
        Arrays of shape (N,) (``xs`` (N, n), ``us`` (N, m)); where no equilibrium is found
        ``ok`` is False, ``margin0`` is −inf and ``xs``, ``us`` are 0.
    """
    require(design, "gain", "tubes")
    spec, tb, g = design.spec, design.tubes, design.gain
    eps = spec.design.setpoints.epsilon
    N = tb.horizon
    ss = steady_state(plant, ys) if steady is None else steady
    xs, us = ss.x, ss.u
    finite = ss.ok & np.isfinite(xs).all(axis=1) & np.isfinite(us).all(axis=1)
    xs = np.where(finite[:, None], xs, 0.0)
    us = np.where(finite[:, None], us, 0.0)
    m0 = np.minimum(
        np.minimum(xs - tb.x_lo[N] - eps, tb.x_hi[N] - eps - xs).min(axis=1),
        np.minimum(us - tb.u_lo[N] - eps, tb.u_hi[N] - eps - us).min(axis=1),
    )
    sig_x, sig_u = support_widths(g.K, g.P)
    s_xf = level_limit_from_margins(
        xs, us, tb.x_lo[N], tb.x_hi[N], tb.u_lo[N], tb.u_hi[N], sig_x, sig_u
    )
    Nm1 = max(N - 1, 0)
    s_om = level_limit_from_margins(
        xs, us, tb.x_lo[Nm1], tb.x_hi[Nm1], tb.u_lo[Nm1], tb.u_hi[Nm1], sig_x, sig_u
    )
    return SteadyMargins(finite, np.where(finite, m0, -np.inf), s_om, s_xf, xs, us)


def fit_polytope(
    design: Design,
    plant: Plant,
    grid: np.ndarray,
    room: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    rho: float,
    inflation: float,
    rounds: int = 3,
    n_check: int = 3000,
) -> tuple[Polytope, np.ndarray, float]:
    """Y_t: a convex polytope inside the grid points with room, whose samples all pass.

    The cutting-plane inner polytope (:func:`~rnmpct_cli.sets.polytope.inner_polytope`) is
    re-cut up to ``rounds`` times with the failing samples as extra inadmissible points,
    then shrunk about its Chebyshev centre by 0.98 until every sample passes
    :meth:`SteadyMargins.admissible` at level ``rho``.

    Parameters
    ----------
    design : Design
        With ``gain`` and ``tubes``.
    plant : Plant
        The plant.
    grid : (G, p) array
        Grid of the candidate region.
    room : (G,) bool array
        Grid points admissible with room for the terminal set of level ``rho``.
    lo, hi : (p,) arrays
        The candidate region.
    rho : float
        Terminal level the room is for.
    inflation : float
        ``c`` of ``√ρ_Ω = √ρ + c``.
    rounds : int
        Re-cuts with failing samples.
    n_check : int
        Interior samples checked.

    Returns
    -------
    polytope : Polytope
    samples : (M, p) array
        The last samples checked (vertices, edge midpoints, ``n_check`` interior points).
    factor : float
        The shrink factor (1 when not shrunk).

    Raises
    ------
    DesignError
        ``SETPOINT_POLYTOPE`` below a shrink factor of 0.5.
    """
    extra_bad = np.zeros((0, grid.shape[1]))
    poly = None
    for _round in range(rounds):
        pts = np.concatenate([grid, extra_bad])
        okm = np.concatenate([room, np.zeros(len(extra_bad), dtype=bool)])
        poly = inner_polytope(pts, okm, lo, hi)
        samples = poly.interior_samples(n_check)
        chk = steady_margins(design, plant, samples).admissible(rho, inflation)
        if chk.all():
            break
        extra_bad = np.concatenate([extra_bad, samples[~chk]])
    factor = 1.0
    while not chk.all():
        factor *= 0.98
        if factor < 0.5:
            raise DesignError(
                "Y_t: could not find a polytope whose samples are all admissible",
                DesignFailure.SETPOINT_POLYTOPE,
            )
        poly = shrink(poly, 0.98)
        samples = poly.interior_samples(n_check)
        chk = steady_margins(design, plant, samples).admissible(rho, inflation)
    return poly, samples, factor


def _no_terminal_room() -> DesignError:
    return DesignError(
        "no admissible steady state leaves room for a terminal set",
        DesignFailure.NO_TERMINAL_ROOM,
    )


def candidate_levels(
    design: Design, plant: Plant, mg: SteadyMargins, adm0: np.ndarray, report: Report = _quiet
) -> tuple[np.ndarray, list[float], bool]:
    """Levels at which the terminal conditions hold on the admissible steady states.

    Candidates run geometrically from ``s_max²``, the largest level that fits anywhere
    (Assumption 7.2-7.3), down to 1e-4 of it (25 levels); a level is kept when (7.5) and
    eq. (rnmpct_lyap_ineq) hold on (at most 64 of) the admissible steady states with room
    for it. When none holds, every level with room is kept and a warning is reported.

    Parameters
    ----------
    design : Design
        With ``gain`` and ``tubes``.
    plant : Plant
        The plant.
    mg : SteadyMargins
        Margins of the grid of the candidate region.
    adm0 : (G,) bool array
        The ε-admissible grid points.
    report : callable
        Receives the warning.

    Returns
    -------
    levels : (25,) array
        The candidates.
    holding : list of float
        The kept levels.
    ok : bool
        Whether the conditions held at any level.
    """
    inflation = terminal_inflation(design)
    checker = TerminalChecker(plant, design.gain.K, design.gain.P)
    s_max = float(np.minimum(mg.s_xf, mg.s_omega - inflation)[adm0].max())
    if s_max <= 0:
        raise _no_terminal_room()
    pick = subsample(np.flatnonzero(adm0), 64)
    sub = SteadyMargins(
        mg.ok[pick], mg.margin0[pick], mg.s_omega[pick], mg.s_xf[pick], mg.xs[pick], mg.us[pick]
    )
    levels = s_max**2 * np.geomspace(1.0, 1e-4, 25)
    holding = []
    for level in levels:
        mask = sub.admissible(level, inflation)
        if mask.sum() == 0:
            continue
        ok, _, _ = dynamic_conditions_hold(
            checker, sub.xs[mask], sub.us[mask], level, inflation, n_dirs=200, local=1
        )
        if ok:
            holding.append(float(level))
    if holding:
        return levels, holding, True
    report(
        "  WARNING: the terminal conditions (invariance f(Omega) in X_f, Lyapunov decrease) "
        "fail at every candidate level; Y_t is sized for its area only and `verify` will "
        "fail: try a smaller zeta (design.terminal.zeta) or a shorter horizon"
    )
    holding = [float(lv) for lv in levels if sub.admissible(lv, inflation).any()]
    if not holding:
        raise _no_terminal_room()
    return levels, holding, False


def _worst_margin(chk: SteadyMargins, rho: float, inflation: float) -> float:
    """Smallest of ``margin0``, ``s_Xf − √ρ`` and ``s_Ω − √ρ − c`` over the samples."""
    return float(
        np.min(
            np.minimum(
                chk.margin0,
                np.minimum(chk.s_xf - np.sqrt(rho), chk.s_omega - np.sqrt(rho) - inflation),
            )
        )
    )


def setpoint_design(design: Design, plant: Plant, report: Report = _quiet) -> SetpointDesign:
    """Y_t inside the admissible steady outputs, with room for the terminal set.

    The target level ``ρ_target`` is the largest :func:`candidate_levels` level whose
    admissible region keeps ``design.setpoints.keep_area`` of the ε-admissible one (else
    the one that keeps most); Y_t is then :func:`fit_polytope` of the grid points with room
    for it.

    Parameters
    ----------
    design : Design
        With ``gain``, ``lipschitz`` and ``tubes``.
    plant : Plant
        The plant.
    report : callable
        Receives one-line progress messages.

    Returns
    -------
    SetpointDesign

    Raises
    ------
    DesignError
        ``NO_ADMISSIBLE_SETPOINT``, ``NO_TERMINAL_ROOM`` or ``SETPOINT_POLYTOPE``.
    """
    require(design, "gain", "lipschitz", "tubes")
    t0 = time.perf_counter()
    spec = design.spec
    sp = spec.design.setpoints
    lo, hi = sp.region_min, sp.region_max
    k = sp.grid if spec.p <= 2 else max(5, round(200_000 ** (1 / spec.p)))
    G = region_grid(lo, hi, k)
    mg = steady_margins(design, plant, G)
    adm0 = mg.ok & (mg.margin0 >= 0)
    if not adm0.any():
        raise DesignError(
            "design.setpoints.region: no steady output of the candidate region is admissible: "
            + explain_no_admissible(spec, design.tubes, mg),
            DesignFailure.NO_ADMISSIBLE_SETPOINT,
        )
    inflation = terminal_inflation(design)
    levels, holding, ok_any = candidate_levels(design, plant, mg, adm0, report)
    area = {lv: float(mg.admissible(lv, inflation).sum()) / adm0.sum() for lv in holding}
    enough = [lv for lv in holding if area[lv] >= sp.keep_area]
    rho_target = max(enough) if enough else max(holding, key=lambda lv: area[lv])
    held = f"hold at {len(holding)}/{len(levels)} candidate levels" if ok_any else "FAIL"
    report(
        f"  setpoints: {adm0.sum()}/{len(G)} grid points admissible; terminal conditions "
        f"{held}; target rho {rho_target:.4g} keeps {100 * area[rho_target]:.0f}% of the "
        "admissible region"
    )
    room = mg.admissible(rho_target, inflation)
    poly, samples, factor = fit_polytope(design, plant, G, room, lo, hi, rho_target, inflation)
    if factor < 1.0:
        report(f"  setpoints: Y_t shrunk by {factor:.3f} so that every check sample is admissible")
    cell = float(np.prod((hi - lo) / (k - 1)))
    return SetpointDesign(
        polytope=poly,
        epsilon=sp.epsilon,
        rho_target=rho_target,
        rho_dynamic=float(max(holding) if ok_any else 0.0),
        grid=G,
        admissible=adm0,
        with_room=room,
        area=poly.volume,
        admissible_area=float(adm0.sum()) * cell,
        n_checked=len(samples),
        worst_margin=_worst_margin(steady_margins(design, plant, samples), rho_target, inflation),
        seconds=time.perf_counter() - t0,
    )
