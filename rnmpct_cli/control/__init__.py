"""The online controller: the robust MPC for tracking and its problem P_Np(x, y_t).

Modules: :mod:`.types` (options, step result, status), :mod:`.layout` (where variables and
constraints sit in the solver's vectors), :mod:`.ocp` (the NLP P_Np), :mod:`.check` (the
independent feasibility check of a plan), :mod:`.fallback` (Lemma 1's shifted plan),
:mod:`.projection` (the best admissible steady output), :mod:`.solver` (solvers and the
wrapped call), :mod:`.jit` (in-place calls, compilation to C), :mod:`.controller`
(:class:`TrackingMPC`).
"""

from .controller import TrackingMPC
from .fallback import SampleDeadline
from .projection import project_to_polytope
from .types import FALLBACK_STATUSES, ControllerOptions, SolveStatus, StepBrief, StepResult

__all__ = [
    "FALLBACK_STATUSES",
    "ControllerOptions",
    "SampleDeadline",
    "SolveStatus",
    "StepBrief",
    "StepResult",
    "TrackingMPC",
    "project_to_polytope",
]
