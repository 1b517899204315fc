"""The offline design of the robust MPC for tracking (the paper's appendix algorithms).

Steps (each returns a new :class:`Design`): :func:`step_gain` (K, P; Algorithm
``alg:terminal_ingredients``), :func:`step_lipschitz` (Algorithm ``alg:lipschitz``),
:func:`step_tubes` (F(j), R(j); Algorithm ``alg:F_R``, Assumptions 5-6),
:func:`step_setpoints` (Y_t; Assumption 9), :func:`step_level` (ρ, ρ_Ω; Assumption 7);
:func:`design_all` runs them with the retry iteration, :func:`design_from_tables` builds a
design from given tables, :func:`diagnose` turns a failed design into advice,
:func:`perturbation_capacity` finds the largest scale of the perturbation bounds that designs.
"""

from .capacity import Capacity, ScaleTrial, perturbation_capacity, scaled_spec
from .certified import CertifiedLevel, CertifiedOutcome, scan_levels
from .diagnostics import Diagnosis, diagnose, invariance_root, zeta_eff, zeta_threshold
from .explain import (
    explain_empty_tubes,
    explain_no_admissible,
    explain_no_steady_state,
    tube_growth,
)
from .gain import (
    LMI_RTOL,
    balancing_transform,
    design_gain,
    lmi_residuals,
    lmi_rows,
    lqr_spectral_radius,
    plant_zetas,
    solve_design_lmi,
    solve_gain_lmi,
    steady_linearisations,
    zeta_candidates,
)
from .given import design_from_tables
from .horizon import HorizonChoice, invariance_horizon
from .invariance_pair import InvarianceGain, invariance_gain, linearised_capacity, room_gain_lmi
from .level import (
    SUPPORT_MARGIN,
    TerminalChecker,
    dynamic_conditions_hold,
    level_limit_from_margins,
    terminal_level,
)
from .lipschitz import compute_lipschitz, domain_box, entry_table, eval_chunks, jacobian_blocks
from .pipeline import (
    CERTIFIED_CHECK,
    INVARIANCE_CHECK,
    Attempt,
    design_all,
    finished_failure,
    next_attempt,
    spec_zetas,
    step_gain,
    step_level,
    step_lipschitz,
    step_setpoints,
    step_tubes,
)
from .setpoints import candidate_levels, fit_polytope, setpoint_design, steady_margins
from .tube_gain import TubeGain, closed_loop_bound, tube_gain
from .tubes import compute_tubes, empty_stages, initial_spread, tightened_bounds, tube_sequences
from .types import (
    Design,
    GainDesign,
    LipschitzTables,
    SetpointDesign,
    SteadyMargins,
    TerminalLevel,
    Tubes,
    require,
    terminal_inflation,
)

__all__ = [
    "CERTIFIED_CHECK",
    "INVARIANCE_CHECK",
    "LMI_RTOL",
    "SUPPORT_MARGIN",
    "Attempt",
    "Capacity",
    "CertifiedLevel",
    "CertifiedOutcome",
    "Design",
    "Diagnosis",
    "GainDesign",
    "HorizonChoice",
    "InvarianceGain",
    "LipschitzTables",
    "ScaleTrial",
    "SetpointDesign",
    "SteadyMargins",
    "TerminalChecker",
    "TerminalLevel",
    "TubeGain",
    "Tubes",
    "balancing_transform",
    "candidate_levels",
    "closed_loop_bound",
    "compute_lipschitz",
    "compute_tubes",
    "design_all",
    "design_from_tables",
    "design_gain",
    "diagnose",
    "domain_box",
    "dynamic_conditions_hold",
    "empty_stages",
    "entry_table",
    "eval_chunks",
    "explain_empty_tubes",
    "explain_no_admissible",
    "explain_no_steady_state",
    "finished_failure",
    "fit_polytope",
    "initial_spread",
    "invariance_gain",
    "invariance_horizon",
    "invariance_root",
    "jacobian_blocks",
    "level_limit_from_margins",
    "linearised_capacity",
    "lmi_residuals",
    "lmi_rows",
    "lqr_spectral_radius",
    "next_attempt",
    "perturbation_capacity",
    "plant_zetas",
    "require",
    "room_gain_lmi",
    "scaled_spec",
    "scan_levels",
    "setpoint_design",
    "solve_design_lmi",
    "solve_gain_lmi",
    "spec_zetas",
    "steady_linearisations",
    "steady_margins",
    "step_gain",
    "step_level",
    "step_lipschitz",
    "step_setpoints",
    "step_tubes",
    "terminal_inflation",
    "terminal_level",
    "tightened_bounds",
    "tube_gain",
    "tube_growth",
    "tube_sequences",
    "zeta_candidates",
    "zeta_eff",
    "zeta_threshold",
]
