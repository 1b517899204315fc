"""The horizon N_p after a try on which Assumption 7.5 failed at every level.

The horizon enters the terminal conditions twice: the inflation of Ω,
``c(N_p) = max_{|e| ≤ F(N_p−1)} ‖e‖_P``, and the room of Assumption 7.2-7.3, through the
tightenings R(N_p−1) (Ω in Z_π(N_p−1)) and R(N_p) (X_f in Z_π(N_p)). The linearised
invariance ``√ζ_eff (√ρ + c) ≤ √ρ`` (:func:`~rnmpct_cli.design.diagnostics.zeta_eff`)
needs ``√ρ ≥ √ρ_need(N_p) = √ζ_eff c(N_p) / (1 − √ζ_eff)``
(:func:`~rnmpct_cli.design.diagnostics.invariance_root`); a steady output of the grid can
hold such a level when it is admissible at stage N_p with room for X_f at that level and
for Ω around it (:meth:`~rnmpct_cli.design.types.SteadyMargins.admissible`).
:func:`invariance_horizon` counts those outputs for every N_p in ``1..max_horizon`` (the
tubes from the try's Lipschitz tables, which do not depend on N_p) and returns the horizon
that keeps the most; the next try then runs every step and check at it, so the choice is
only a guess of which try to make, never part of the design's soundness.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..model.plant import Plant, steady_state
from .diagnostics import invariance_root, zeta_eff
from .setpoints import steady_margins
from .tubes import compute_tubes, empty_stages
from .types import Design, require, terminal_inflation


@dataclass(frozen=True, eq=False)
class HorizonChoice:
    """The horizons scored by :func:`invariance_horizon`.

    Attributes
    ----------
    horizon : int
        The horizon with the most steady outputs that can hold the linearised invariance.
    horizons : (H,) int array
        The horizons scored (those whose tightened constraints are not empty).
    holding : (H,) int array
        Grid outputs that can hold ``√ρ_need(N_p)`` at each horizon.
    slack : (H,) array
        ``max_y min(s_Xf − √ρ_need, s_Ω − √ρ_need − c)`` over the ε-admissible grid outputs,
        in √level (> 0 for some output exactly when ``holding`` > 0).
    inflation : (H,) array
        ``c(N_p)``.
    zeta_eff : float
        ``max λ_max(P^{-½} A_Kᵀ P A_K P^{-½})`` over the check grid.
    """

    horizon: int
    horizons: np.ndarray
    holding: np.ndarray
    slack: np.ndarray
    inflation: np.ndarray
    zeta_eff: float


def invariance_horizon(design: Design, plant: Plant, max_horizon: int) -> HorizonChoice | None:
    """The horizon whose linearised Assumption 7.5 leaves the most admissible setpoints.

    Parameters
    ----------
    design : Design
        A finished try (``gain``, ``lipschitz``, ``tubes``, ``setpoints``): its K, P,
        Lipschitz tables and setpoint grid are kept, only N_p varies.
    plant : Plant
        The plant.
    max_horizon : int
        Largest horizon scored (``design.max_horizon``).

    Returns
    -------
    HorizonChoice or None
        None when K does not contract V_f on the check grid (``ζ_eff ≥ 1``: no level is
        invariant at any horizon) or no horizon has non-empty tightened constraints. Ties
        in ``holding`` go to the larger ``slack``, then to the longer horizon.
    """
    require(design, "gain", "lipschitz", "tubes", "setpoints")
    spec, lt, K = design.spec, design.lipschitz, design.gain.K
    z = zeta_eff(design, plant)
    if not z < 1:
        return None
    grid = design.setpoints.grid
    steady = steady_state(plant, grid)  # the same equilibria at every horizon
    rows = []
    for N in range(1, max_horizon + 1):
        tb = compute_tubes(
            lt.L_x, lt.L_w, spec.w_bar, K, N, spec.x_min, spec.x_max, spec.u_min, spec.u_max
        )
        if empty_stages(tb):
            continue
        trial = replace(design, tubes=tb, setpoints=None, level=None, horizon=N)
        c = terminal_inflation(trial)
        need = invariance_root(z, c)
        mg = steady_margins(trial, plant, grid, steady)
        hold = mg.admissible(need**2, c)
        adm = mg.ok & (mg.margin0 >= 0)
        room = np.minimum(mg.s_xf - need, mg.s_omega - need - c)
        slack = float(room[adm].max()) if adm.any() else -np.inf
        rows.append((N, int(hold.sum()), slack, c))
    if not rows:
        return None
    best = max(rows, key=lambda r: (r[1], r[2], r[0]))
    arr = np.array(rows, dtype=float)
    return HorizonChoice(
        horizon=best[0],
        horizons=arr[:, 0].astype(int),
        holding=arr[:, 1].astype(int),
        slack=arr[:, 2],
        inflation=arr[:, 3],
        zeta_eff=z,
    )
