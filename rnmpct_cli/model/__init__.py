"""The plant: its spec (a validated YAML schema), its expressions and its CasADi model.

:func:`load_spec` / :func:`parse_spec` read a spec into a :class:`PlantSpec` (every field in
:data:`SPEC_FIELDS`, rendered by :func:`spec_reference`), :func:`spec_from_casadi` builds one
from a CasADi model and :func:`spec_to_yaml` gives its YAML; :func:`build_plant` makes the
:class:`Plant` ``x+ = f(x, u, w)``, ``y = h(x, u)`` (eq. (rnmpct_system_equations)), and
:func:`steady_state` its equilibria ``x_s = g_x(y_s)``, ``u_s = g_u(y_s)``
(eq. (rnmpct_gx_gu), Assumption 3).
"""

from .casadi_spec import spec_from_casadi, spec_to_yaml
from .integrators import INTEGRATORS
from .plant import Plant, SteadyStates, build_plant, steady_state
from .spec import (
    SPEC_FIELDS,
    InvarianceRetry,
    PlantSpec,
    SlackRule,
    SpecField,
    TubeGainMode,
    load_spec,
    parse_spec,
    spec_from_dict,
    spec_reference,
)

__all__ = [
    "INTEGRATORS",
    "SPEC_FIELDS",
    "InvarianceRetry",
    "Plant",
    "PlantSpec",
    "SlackRule",
    "SpecField",
    "SteadyStates",
    "TubeGainMode",
    "build_plant",
    "load_spec",
    "parse_spec",
    "spec_from_casadi",
    "spec_from_dict",
    "spec_reference",
    "spec_to_yaml",
    "steady_state",
]
