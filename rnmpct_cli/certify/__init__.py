"""Certified bounds: outward-rounded interval arithmetic over partitions that cover a set.

Nothing here samples to conclude: samples only steer the branch and bound and report how
tight a bound is. Used by :mod:`rnmpct_cli.verify` (certified evidence of the assumptions)
and by :mod:`rnmpct_cli.design.lipschitz` (certified Lipschitz tables, Algorithm
``alg:lipschitz``).

Modules
-------
* ``rounding``: outward-rounded array operations on interval bounds (the one toolkit);
* ``interval``: the interval evaluator of CasADi SX graphs;
* ``native``: its tape interpreter compiled to C (the same values bit for bit, within a
  few ulps after ``exp``, ``log`` and powers; built once per machine; the numpy
  interpreter without a C compiler); ``native_affine``: the affine ∩ natural interpreter
  of ``affine`` compiled to C in the same way;
* ``forms``: mean-value and second-order Taylor enclosures;
* ``bnb``: the branch-and-bound driver every search below uses;
* ``branch_and_bound``: ``sup |g_k|`` over a box (Assumption 1, Lipschitz tables);
* ``steady_state``: Assumption 3 (steady-state Jacobian) and ``L_g`` of Assumption 10;
* ``implicit``: Krawczyk enclosures of the steady states over y-boxes and of their
  y-derivatives (no closed form); ``implicit_forms``: the y-forms of the terminal
  certificates over them by the chain rule;
* ``admissibility``: Y_t admissible (Assumption 9) and the room of Assumptions 7.2 / 7.3;
* ``functions``: the terminal ingredients ``M(y)``, ``S(y)``, ``ê`` and their enclosures;
* ``linear``: λ̄ and μ over Y_t;
* ``remainder``: η and the analytic margins of Assumption 7.5 and eq. (rnmpct_lyap_ineq);
* ``ybox``: the y-box certificate at one level (interval matrices, polynomial in n);
* ``directional``, ``terminal``: the directional certificate at one level (and the rule
  choosing between the two);
* ``level``: the largest certified level; ``design_certificate``: the whole certificate of a design.

Floating point: interval enclosures are outward rounded, and so is the post-processing
(sums and products of bounds). Dense small linear algebra (SVD, symmetric eigenvalues,
``P^{±1/2}``) is backward stable with errors ``≲ p(n)·2⁻⁵³·‖A‖``; every such result is
widened by ``1e-10 ‖A‖_F`` and every certified inequality must hold with a relative slack
of ``1e-9``, far above these errors.
"""

from .admissibility import (
    AdmissibilityCertificate,
    admissibility_expressions,
    certify_admissibility,
)
from .affine import AffineEvaluator
from .branch_and_bound import AbsSupBound, certified_abs_sup
from .design_certificate import ConditionResult, TerminalCertificate, certify_design
from .functions import TerminalFunctions
from .guards import EnclosureFailure, FailureKind, first_failure
from .implicit import ImplicitSteadyState, SteadyStateBoxes
from .interval import Interval, IntervalDomainError, IntervalEvaluator, UnsupportedOperationError
from .level import certified_level
from .linear import LinearCertificate, certify_linear
from .remainder import (
    RemainderBound,
    certify_remainder,
    decrease_margin,
    invariance_margin,
    remainder_bound,
    remainder_eta,
)
from .steady_state import (
    NO_CLOSED_FORM,
    JacobianCertificate,
    certified_steady_state_lipschitz,
    certify_steady_state_jacobian,
    steady_state_expressions,
)
from .terminal import MAX_BOXES, DirectionalCertificate, certify_terminal
from .ybox import (
    TerminalMethod,
    YBoxResult,
    box_betas,
    directional_affordable,
    ybox_bounds,
    ybox_search,
)

__all__ = [
    "MAX_BOXES",
    "NO_CLOSED_FORM",
    "AbsSupBound",
    "AdmissibilityCertificate",
    "AffineEvaluator",
    "ConditionResult",
    "DirectionalCertificate",
    "EnclosureFailure",
    "FailureKind",
    "ImplicitSteadyState",
    "Interval",
    "IntervalDomainError",
    "IntervalEvaluator",
    "JacobianCertificate",
    "LinearCertificate",
    "RemainderBound",
    "SteadyStateBoxes",
    "TerminalCertificate",
    "TerminalFunctions",
    "TerminalMethod",
    "UnsupportedOperationError",
    "YBoxResult",
    "admissibility_expressions",
    "box_betas",
    "certified_abs_sup",
    "certified_level",
    "certified_steady_state_lipschitz",
    "certify_admissibility",
    "certify_design",
    "certify_linear",
    "certify_remainder",
    "certify_steady_state_jacobian",
    "certify_terminal",
    "decrease_margin",
    "directional_affordable",
    "first_failure",
    "invariance_margin",
    "remainder_bound",
    "remainder_eta",
    "steady_state_expressions",
    "ybox_bounds",
    "ybox_search",
]
