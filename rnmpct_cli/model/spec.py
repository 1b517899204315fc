"""Plant spec: YAML text to a validated, immutable :class:`PlantSpec`.

The spec is data. It is read with a ``yaml.SafeLoader`` that also refuses duplicate keys
(YAML would let the last ``h1:`` silently replace the first) and nesting deeper than
:data:`MAX_YAML_DEPTH`; every field is checked here with a
message naming the file, the dotted field path and what was expected, e.g.
``four_tank.yaml: constraints.x.max: expected 4 numbers, got 3``. Expressions are only
checked for syntax and names here (see :mod:`rnmpct_cli.model.expr`); :mod:`rnmpct_cli.model.plant`
turns them into CasADi functions.

Every field is declared once, in :data:`SPEC_FIELDS` (type, unit, default, meaning): the
parser takes the allowed and required keys of each mapping from it, the defaults of the
options are those of the option dataclasses, and :func:`spec_reference` renders it as
``docs/spec.md``.
"""

from __future__ import annotations

import hashlib
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import yaml

from ..errors import SpecError
from ..limits import MAX_BOUND, spec_limit
from .expr import CONSTANTS, FUNCTIONS, ExpressionError, parse_expression
from .integrators import INTEGRATORS

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_RESERVED = set(FUNCTIONS) | set(CONSTANTS)
MAX_YAML_DEPTH = 50
"""Deepest nesting of mappings and lists a spec may have."""


class _SpecLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses duplicate keys and nesting beyond MAX_YAML_DEPTH."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                mark = self.peek_event().start_mark
                raise yaml.composer.ComposerError(
                    None, None, f"nested deeper than {MAX_YAML_DEPTH} levels", mark
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.get(key)
            except TypeError:  # unhashable: the base class says so
                continue
            if first is not None:
                raise yaml.constructor.ConstructorError(
                    None,
                    None,
                    f"duplicate key {key!r} (first given on line {first + 1})",
                    key_node.start_mark,
                )
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep)


def _ascii_problem(name: str) -> str:
    """'' for an ASCII name, else a phrase naming its first non-ASCII character."""
    for ch in name:
        if ord(ch) > 127:
            return f" (it contains the non-ASCII character {ch!r}, U+{ord(ch):04X})"
    return ""


@dataclass(frozen=True)
class Variable:
    """A named signal with its unit (free text, e.g. ``"m^3/h"``)."""

    name: str
    unit: str
    description: str = ""


@dataclass(frozen=True, eq=False)
class Dynamics:
    """``kind='continuous'``: ``dx/dt = rhs`` discretised by ``integrator`` (a name of
    :data:`~rnmpct_cli.model.integrators.INTEGRATORS`) over ``Ts`` in ``substeps`` steps;
    ``kind='discrete'``: ``x+ = rhs`` directly. ``time_unit`` names the unit of ``Ts`` and
    of the time in ``rhs`` (free text, ``""`` when the spec does not say)."""

    kind: str
    rhs: tuple[str, ...]
    integrator: str = "rk4"
    Ts: float = 1.0
    substeps: int = 1
    time_unit: str = ""


@dataclass(frozen=True, eq=False)
class SteadyStateSpec:
    """Optional closed form of ``g_x(y_s)``, ``g_u(y_s)`` and a Newton initial guess."""

    definitions: tuple[tuple[str, str], ...]
    x: tuple[str, ...] | None
    u: tuple[str, ...] | None
    guess_x: np.ndarray | None
    guess_u: np.ndarray | None


@dataclass(frozen=True, eq=False)
class LipschitzOptions:
    """``design.lipschitz`` (Algorithm ``alg:lipschitz``); the defaults are the schema's."""

    method: str = "sampled"
    grid: int = 4
    random: int = 200_000
    seed: int = 0
    margin: float = 0.01
    local_starts: int = 3
    max_boxes: int = 2_000_000


class TubeGainMode(Enum):
    """``design.terminal.tube_gain``: when the design chooses K for the tube as well as for
    the terminal LMI (:func:`~rnmpct_cli.design.tube_gain.tube_gain`).

    ``PLAIN``: never (K of the terminal LMI, the paper's construction as it stands);
    ``LP``: on every try; ``AUTO``: after a try that the tube bound (empty tubes, no
    admissible setpoint), as the retry policy of
    :func:`~rnmpct_cli.design.pipeline.next_attempt` says.
    """

    PLAIN = "plain"
    LP = "lp"
    AUTO = "auto"


class InvarianceRetry(Enum):
    """``design.invariance_retry``: the next try after one on which Assumption 7.5
    (``f(Ω) ⊆ X_f``) failed at every level the room of Assumption 7.2-7.3 allows
    (:attr:`~rnmpct_cli.errors.DesignFailure.INVARIANCE`).

    ``ZETA``: the next ζ of the list, as after any other failure (the appendix's advice);
    ``HORIZON``: first the horizon N_p at which the linearised invariance condition leaves
    the most admissible setpoints (:func:`~rnmpct_cli.design.horizon.invariance_horizon`:
    N_p sets both the inflation ``c`` of Ω through F(N_p−1) and the room through R(N_p−1),
    R(N_p)), then the next ζ; ``CAPACITY``: first, once, K and P chosen for the invariance
    instead of the terminal set's volume
    (:func:`~rnmpct_cli.design.invariance_pair.invariance_gain`: the same LMIs, the
    smallest inflation of Ω against the room of the steady state with the most room, ζ by
    the linearised capacity at N_p = 1), then as ``HORIZON``; ``CAPACITY`` also after a try
    that the certified level scan refuses (``NOT_CERTIFIED``): that pair at the try's
    horizon and region, ζ among the try's candidates.
    """

    ZETA = "zeta"
    HORIZON = "horizon"
    CAPACITY = "capacity"


class SlackRule(Enum):
    """``design.terminal.slack_rule``: the contraction the LMIs impose for a slack ``s``.

    ``LINEAR``: ``ζ (1 − s/5)``; ``POWER``: ``ζ^(1 + s/5)``, the same margin in the exponent
    of the contraction per unit time (invariant under the sampling time: a plant sampled
    k times faster contracts by ``ζ^(1/k)`` per sample, and ``(ζ^(1/k))^(1 + s/5)`` is
    ``ζ^(1 + s/5)`` over k samples).
    """

    LINEAR = "linear"
    POWER = "power"

    def contraction_slack(self, zeta: float, slack: float) -> float:
        """The relative slack ``c`` with which ``ζ (1 − c)`` is imposed.

        Parameters
        ----------
        zeta : float
            Nominal contraction factor ζ in (0, 1).
        slack : float
            The slack ``s >= 0`` (``design.terminal.lmi_slack``).

        Returns
        -------
        float
            ``s/5`` (linear) or ``1 − ζ^(s/5)`` (power).
        """
        if self is SlackRule.LINEAR:
            return slack / 5
        return -math.expm1(slack / 5 * math.log(zeta))


@dataclass(frozen=True, eq=False)
class TerminalOptions:
    """``design.terminal`` (Algorithm ``alg:terminal_ingredients``); ``rho``, ``K``, ``P``
    None: computed; ``zeta`` None: chosen from the plant
    (:func:`~rnmpct_cli.design.gain.zeta_candidates`); ``tube_gain`` when K is chosen for
    the tube (:class:`TubeGainMode`), ``slack_rule`` how ``lmi_slack`` tightens the
    contraction (:class:`SlackRule`; None: :attr:`contraction_rule`)."""

    zeta: tuple[float, ...] | None = None
    lmi_grid: int = 9
    check_grid: int = 31
    rho_samples: int = 4000
    lmi_slack: float = 0.1
    tube_gain: TubeGainMode = TubeGainMode.AUTO
    slack_rule: SlackRule | None = None
    rho: float | None = None
    K: np.ndarray | None = None
    P: np.ndarray | None = None

    @property
    def contraction_rule(self) -> SlackRule:
        """The slack rule in force: ``slack_rule``, or when the spec gives none, ``POWER``
        with the contraction factors chosen from the plant (``zeta`` None; invariant under
        the sampling time, like the candidates) and ``LINEAR`` with the spec's own ζ."""
        if self.slack_rule is not None:
            return self.slack_rule
        return SlackRule.POWER if self.zeta is None else SlackRule.LINEAR


@dataclass(frozen=True, eq=False)
class SetpointOptions:
    """``design.setpoints`` (Y_t, Assumption 9): the candidate region ``region_min``,
    ``region_max`` (p,) and the options of the cut."""

    region_min: np.ndarray
    region_max: np.ndarray
    epsilon: float = 1e-3
    grid: int = 61
    keep_area: float = 0.8
    shrink: float = 0.85


@dataclass(frozen=True, eq=False)
class DesignOptions:
    """``design``: the options of every step and the bounds of the design iteration."""

    lipschitz: LipschitzOptions
    terminal: TerminalOptions
    setpoints: SetpointOptions
    max_tries: int = 6
    max_horizon: int = 12
    invariance_retry: InvarianceRetry = InvarianceRetry.CAPACITY


@dataclass(frozen=True, eq=False)
class Scenario:
    """The default closed-loop scenario: ``x0``, a setpoint schedule, a constant ``w``."""

    x0: np.ndarray
    setpoints: tuple[tuple[np.ndarray, int], ...]
    w: np.ndarray


@dataclass(frozen=True, eq=False)
class PlantSpec:
    """A validated plant spec (the fields of :data:`SPEC_FIELDS`).

    ``name``, ``description``; ``source`` the file name, ``text`` the YAML text and
    ``sha256`` its hash; ``states``, ``inputs``, ``perturbations``, ``outputs`` the
    variables (n, m, r, p of them), ``output_exprs`` the expressions of h, ``parameters``
    and ``definitions`` the named constants and sub-expressions, ``dynamics`` the model;
    ``x_min``, ``x_max`` (n,) and ``u_min``, ``u_max`` (m,) the boxes X, U, ``w_bar`` (r,)
    the perturbation bounds; ``horizon`` N_p, ``Q`` (n, n), ``R`` (m, m), ``T`` (p, p) the
    weights; ``steady_state`` the closed form of g_x, g_u (or None), ``design`` the design
    options, ``scenario`` the default scenario (or None).
    """

    name: str
    source: str
    text: str
    sha256: str
    states: tuple[Variable, ...]
    inputs: tuple[Variable, ...]
    perturbations: tuple[Variable, ...]
    outputs: tuple[Variable, ...]
    output_exprs: tuple[str, ...]
    parameters: dict[str, float]
    definitions: tuple[tuple[str, str], ...]
    dynamics: Dynamics
    x_min: np.ndarray
    x_max: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    w_bar: np.ndarray
    horizon: int
    Q: np.ndarray
    R: np.ndarray
    T: np.ndarray
    steady_state: SteadyStateSpec | None
    design: DesignOptions
    scenario: Scenario | None
    description: str = ""

    def to_yaml(self) -> str:
        """The YAML text this spec was validated from (``text``): the file, or the text a
        Python-built spec was written as; :func:`parse_spec` of it gives the same spec.

        Returns
        -------
        str
        """
        return self.text

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def m(self) -> int:
        return len(self.inputs)

    @property
    def r(self) -> int:
        return len(self.perturbations)

    @property
    def p(self) -> int:
        return len(self.outputs)


# --------------------------------------------------------------------------------------
# the schema: every field of a spec, once. The parser takes the allowed and the required
# keys of every mapping from it; the option defaults are those of the dataclasses above;
# docs/spec.md is :func:`spec_reference`.


@dataclass(frozen=True)
class SpecField:
    """One field of the spec schema.

    ``path`` is dotted, ``[]`` marks the items of a list (``states[].name``); ``kind`` the
    expected YAML value, ``unit`` its unit, ``default`` the value used when it is absent
    (text), ``meaning`` what it is, ``required`` whether a spec must give it.
    """

    path: str
    kind: str
    meaning: str
    unit: str = ""
    default: str = ""
    required: bool = False


def _default(value: Any) -> str:
    if isinstance(value, Enum):
        return repr(value.value)
    if isinstance(value, tuple):
        return "[" + ", ".join(f"{v:g}" for v in value) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    return f"{value!r}" if isinstance(value, str) else str(value)


_VAR = "list of mappings"
_OUT_UNITS = "units of the outputs"

SPEC_FIELDS: tuple[SpecField, ...] = (
    SpecField("name", "string", "Name of the plant.", required=True),
    SpecField("description", "string", "Free text.", default="''"),
    SpecField("states", _VAR, "The states x (n of them), in order.", required=True),
    SpecField("states[].name", "name", "Symbol of the state in expressions.", required=True),
    SpecField("states[].unit", "string", "Unit of the state (free text).", required=True),
    SpecField("states[].description", "string", "Free text.", default="''"),
    SpecField("inputs", _VAR, "The inputs u (m of them), in order.", required=True),
    SpecField("inputs[].name", "name", "Symbol of the input in expressions.", required=True),
    SpecField("inputs[].unit", "string", "Unit of the input (free text).", required=True),
    SpecField("inputs[].description", "string", "Free text.", default="''"),
    SpecField("perturbations", _VAR, "The perturbations w (r of them), in order.", required=True),
    SpecField("perturbations[].name", "name", "Symbol in expressions.", required=True),
    SpecField("perturbations[].unit", "string", "Unit (free text).", required=True),
    SpecField("perturbations[].description", "string", "Free text.", default="''"),
    SpecField(
        "perturbations[].bound",
        "number >= 0",
        "The bound w̄ of the box W = {|w| <= w̄} (Assumption 2).",
        unit="unit of the perturbation",
        required=True,
    ),
    SpecField("outputs", _VAR, "The outputs y = h(x, u) (p of them).", required=True),
    SpecField("outputs[].name", "name", "Symbol of the output.", required=True),
    SpecField("outputs[].unit", "string", "Unit of the output (free text).", required=True),
    SpecField("outputs[].description", "string", "Free text.", default="''"),
    SpecField(
        "outputs[].expr",
        "expression",
        "h_i(x, u): states, inputs, parameters and definitions only.",
        required=True,
    ),
    SpecField("parameters", "mapping name: number", "Named constants.", default="{}"),
    SpecField(
        "definitions",
        "ordered mapping name: expression",
        "Named sub-expressions; each may use the ones before it.",
        default="{}",
    ),
    SpecField("dynamics", "mapping", "The plant model.", required=True),
    SpecField(
        "dynamics.type",
        "'continuous' | 'discrete'",
        "dx/dt = rhs, discretised; or x+ = next.",
        required=True,
    ),
    SpecField(
        "dynamics.rhs",
        "mapping state: expression",
        "dx/dt for every state (continuous only; required then).",
        unit="unit of the state per time unit of Ts",
    ),
    SpecField(
        "dynamics.next",
        "mapping state: expression",
        "x+ for every state (discrete only; required then).",
        unit="unit of the state",
    ),
    SpecField(
        "dynamics.integrator",
        "'rk4' | 'euler'",
        "Integrator of the discretisation (continuous only).",
        default=_default(Dynamics.integrator),
    ),
    SpecField(
        "dynamics.Ts",
        "number > 0",
        "Sampling time (continuous only; required then); u and w are held over it.",
        unit="time unit of rhs",
    ),
    SpecField(
        "dynamics.time_unit",
        "string",
        "Unit of Ts and of the time in rhs (free text, e.g. s); labels the time axis of the "
        "results (continuous only).",
        default=_default(Dynamics.time_unit),
    ),
    SpecField(
        "dynamics.substeps",
        "integer >= 1",
        "Integrator steps per sample (continuous only).",
        default=_default(Dynamics.substeps),
    ),
    SpecField("constraints", "mapping", "The constraint set Z = X x U.", required=True),
    SpecField("constraints.x", "mapping", "The box X.", required=True),
    SpecField(
        "constraints.x.min", "n numbers", "Lower bounds of X.", "units of the states", "", True
    ),
    SpecField(
        "constraints.x.max", "n numbers", "Upper bounds of X.", "units of the states", "", True
    ),
    SpecField("constraints.u", "mapping", "The box U.", required=True),
    SpecField(
        "constraints.u.min", "m numbers", "Lower bounds of U.", "units of the inputs", "", True
    ),
    SpecField(
        "constraints.u.max", "m numbers", "Upper bounds of U.", "units of the inputs", "", True
    ),
    SpecField("mpc", "mapping", "The MPC for tracking.", required=True),
    SpecField("mpc.horizon", "integer >= 1", "Prediction horizon N_p.", "steps", "", True),
    SpecField(
        "mpc.Q",
        "number | n numbers | n x n matrix",
        "State weight of the stage cost (positive semidefinite; a number means times I, "
        "a list the diagonal).",
        required=True,
    ),
    SpecField(
        "mpc.R",
        "number | m numbers | m x m matrix",
        "Input weight of the stage cost (positive definite).",
        required=True,
    ),
    SpecField(
        "mpc.T",
        "number | p numbers | p x p matrix",
        "Weight of the offset cost V_O (positive definite).",
        required=True,
    ),
    SpecField(
        "steady_state",
        "mapping",
        "Closed form of g_x, g_u (eq. (rnmpct_gx_gu)); without it a Newton method solves "
        "for the equilibrium and p must equal m.",
        default="Newton method",
    ),
    SpecField(
        "steady_state.definitions",
        "ordered mapping name: expression",
        "Sub-expressions in the outputs and parameters.",
        default="{}",
    ),
    SpecField(
        "steady_state.x",
        "mapping state: expression",
        "x_s = g_x(y_s), in the outputs (with steady_state.u).",
    ),
    SpecField(
        "steady_state.u",
        "mapping input: expression",
        "u_s = g_u(y_s), in the outputs (with steady_state.x).",
    ),
    SpecField("steady_state.guess", "mapping", "Initial guess of the Newton method."),
    SpecField(
        "steady_state.guess.x", "n numbers", "Guess of x_s.", "units of the states", "centre of X"
    ),
    SpecField(
        "steady_state.guess.u", "m numbers", "Guess of u_s.", "units of the inputs", "centre of U"
    ),
    SpecField("design", "mapping", "Options of the offline design.", required=True),
    SpecField("design.lipschitz", "mapping", "Algorithm alg:lipschitz."),
    SpecField(
        "design.lipschitz.method",
        "'sampled' | 'certified'",
        "Sampled maximum times (1 + margin), or a certified interval branch and bound.",
        default=_default(LipschitzOptions.method),
    ),
    SpecField(
        "design.lipschitz.grid",
        "integer >= 2",
        "Grid points per axis of X x U x W.",
        default=_default(LipschitzOptions.grid),
    ),
    SpecField(
        "design.lipschitz.random",
        "integer >= 0",
        "Uniform random samples of X x U x W.",
        default=_default(LipschitzOptions.random),
    ),
    SpecField(
        "design.lipschitz.seed",
        "integer >= 0",
        "Seed of the random samples.",
        default=_default(LipschitzOptions.seed),
    ),
    SpecField(
        "design.lipschitz.margin",
        "number >= 0",
        "Relative margin on the sampled maximum (sampled), or relative tolerance (certified).",
        unit="fraction",
        default=_default(LipschitzOptions.margin),
    ),
    SpecField(
        "design.lipschitz.local_starts",
        "integer >= 0",
        "Local maximisations per table entry from its best samples.",
        default=_default(LipschitzOptions.local_starts),
    ),
    SpecField(
        "design.lipschitz.max_boxes",
        "integer >= 0",
        "Box budget of the certified branch and bound (boxes, never seconds).",
        default=_default(LipschitzOptions.max_boxes),
    ),
    SpecField("design.terminal", "mapping", "Algorithm alg:terminal_ingredients."),
    SpecField(
        "design.terminal.zeta",
        "number | list of numbers in (0, 1)",
        "Contraction factors ζ of the LMI, tried in turn. Not given: from the plant, "
        "ζ_k = ρ_K^(2 θ_k), θ = 0.5, 0.7, 0.9, 0.35, 0.2 of the decay rate of the LQR closed "
        "loops (ρ_K their largest spectral radius over the LMI's linearisations), the same "
        "per unit time at any sampling time.",
        default="from the plant",
    ),
    SpecField(
        "design.terminal.lmi_grid",
        "integer >= 2",
        "Points per axis of the candidate region whose linearisations enter the LMIs.",
        default=_default(TerminalOptions.lmi_grid),
    ),
    SpecField(
        "design.terminal.check_grid",
        "integer >= 2",
        "Points per axis where the LMI residuals are checked.",
        default=_default(TerminalOptions.check_grid),
    ),
    SpecField(
        "design.terminal.rho_samples",
        "integer >= 10",
        "Interior samples of Y_t on which the level rho is computed.",
        default=_default(TerminalOptions.rho_samples),
    ),
    SpecField(
        "design.terminal.lmi_slack",
        "number >= 0",
        "Slack s of the LMIs: (1 + s) Q, (1 + s) R, ζ (1 - s/5).",
        unit="fraction",
        default=_default(TerminalOptions.lmi_slack),
    ),
    SpecField(
        "design.terminal.slack_rule",
        "'linear' or 'power'",
        "How lmi_slack tightens the contraction: 'linear' ζ (1 - s/5), 'power' ζ^(1 + s/5) "
        "(the same margin at any sampling time).",
        default="'power' when ζ is from the plant, else 'linear'",
    ),
    SpecField(
        "design.terminal.tube_gain",
        "'plain', 'lp' or 'auto'",
        "When K is also chosen for the tube (an LP over sampled Jacobians that minimises the "
        "growth of the entry-wise bound of f_x + f_u K; P from the LMIs for that K): 'plain' "
        "never, 'lp' on every try, 'auto' after a try that the tube bound.",
        default=_default(TerminalOptions.tube_gain),
    ),
    SpecField(
        "design.terminal.rho",
        "number > 0",
        "A fixed terminal level rho instead of the computed one.",
        default="computed",
    ),
    SpecField(
        "design.terminal.K",
        "m x n matrix",
        "A fixed gain K (with P) instead of the LMI.",
        default="computed",
    ),
    SpecField(
        "design.terminal.P",
        "n x n matrix",
        "A fixed terminal weight P (positive definite, with K).",
        default="computed",
    ),
    SpecField("design.setpoints", "mapping", "The set Y_t (Assumption 9).", required=True),
    SpecField(
        "design.setpoints.region", "mapping", "Candidate box of steady outputs.", required=True
    ),
    SpecField("design.setpoints.region.min", "p numbers", "Lower corner.", _OUT_UNITS, "", True),
    SpecField("design.setpoints.region.max", "p numbers", "Upper corner.", _OUT_UNITS, "", True),
    SpecField(
        "design.setpoints.epsilon",
        "number >= 0",
        "Inactive-constraint margin ε (eq. (rnmpct_inactive_constraints)).",
        unit="units of the states and inputs",
        default=_default(SetpointOptions.epsilon),
    ),
    SpecField(
        "design.setpoints.grid",
        "integer >= 5",
        "Grid points per axis of the region (p <= 2).",
        default=_default(SetpointOptions.grid),
    ),
    SpecField(
        "design.setpoints.keep_area",
        "number in (0, 1]",
        "Fraction of the admissible region Y_t should keep when the terminal level is chosen.",
        unit="fraction",
        default=_default(SetpointOptions.keep_area),
    ),
    SpecField(
        "design.setpoints.shrink",
        "number in (0, 1)",
        "Factor by which a retry shrinks the candidate region.",
        unit="fraction",
        default=_default(SetpointOptions.shrink),
    ),
    SpecField(
        "design.max_tries",
        "integer >= 1",
        "Bound on the tries of the design iteration.",
        default=_default(DesignOptions.max_tries),
    ),
    SpecField(
        "design.max_horizon",
        "integer >= 1",
        "Bound on N_p when a retry lengthens the horizon.",
        default=_default(DesignOptions.max_horizon),
    ),
    SpecField(
        "design.invariance_retry",
        "'zeta', 'horizon' or 'capacity'",
        "The next try after Ass. 7.5 (f(Omega) in X_f) failed at every level: 'zeta' the "
        "next zeta of the list, 'horizon' first the N_p whose linearised invariance condition "
        "leaves the most admissible setpoints (N_p sets the inflation of Omega and the room), "
        "then the next zeta; 'capacity' first, once, K and P chosen for the invariance (the "
        "same LMIs, the smallest inflation of Omega against the room, zeta by the linearised "
        "capacity at N_p = 1), then as 'horizon'; 'capacity' also after a try that the "
        "certified level scan refuses (NOT_CERTIFIED): that pair at the try's horizon and "
        "region, zeta among the try's candidates.",
        default=_default(DesignOptions.invariance_retry),
    ),
    SpecField("scenario", "mapping", "The default closed-loop scenario.", default="none"),
    SpecField("scenario.x0", "n numbers in X", "Initial state.", "units of the states", "", True),
    SpecField(
        "scenario.setpoints",
        "list of mappings",
        "The setpoint schedule y_t, segment by segment.",
        required=True,
    ),
    SpecField("scenario.setpoints[].y", "p numbers", "Target output.", _OUT_UNITS, "", True),
    SpecField("scenario.setpoints[].steps", "integer >= 1", "Length.", "steps", "", True),
    SpecField(
        "scenario.w",
        "r numbers, |w| <= w̄",
        "Constant perturbation.",
        unit="units of the perturbations",
        default="zeros",
    ),
)
"""Every field of a spec (see :class:`SpecField`)."""


def _children(path: str) -> tuple[set[str], set[str]]:
    """The allowed and the required keys of the mapping at ``path`` of the schema."""
    prefix = f"{path}." if path else ""
    allowed: set[str] = set()
    required: set[str] = set()
    for f in SPEC_FIELDS:
        rest = f.path[len(prefix) :]
        if f.path.startswith(prefix) and rest and "." not in rest.replace("[]", ""):
            key = rest.removesuffix("[]")
            allowed.add(key)
            if f.required:
                required.add(key)
    return allowed, required


def spec_reference() -> str:
    """The reference of every spec field as Markdown (the text of ``docs/spec.md``).

    Returns
    -------
    str
        One table row per :data:`SPEC_FIELDS` entry: field, type, unit, default, meaning.
    """
    lines = [
        "# Spec reference",
        "",
        "Every field of a plant spec (YAML), generated from the schema in",
        "`rnmpct_cli/model/spec.py` (`SPEC_FIELDS`, rendered by `spec_reference()`); a test",
        "keeps this file equal to it. `[]` marks the items of a list; *required* fields have",
        "no default. n, m, r, p are the numbers of states, inputs, perturbations, outputs.",
        "",
        "A spec can also be built in Python from a CasADi model with `spec_from_casadi`",
        "(README, *From a CasADi model*): it writes f, h (and g_x, g_u) as expression text,",
        "fills in this tree and validates it by the same code as a file; `spec_to_yaml`",
        "gives its YAML text, which the artifact carries.",
        "",
        "| field | type | unit | default | meaning |",
        "|---|---|---|---|---|",
    ]
    for f in SPEC_FIELDS:
        default = "*required*" if f.required else f.default
        cells = (f"`{f.path}`", f.kind, f.unit, default, f.meaning)
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------
# reading helpers: every accessor knows its dotted path, every failure names it


class _Node:
    def __init__(self, value: Any, path: str, source: str) -> None:
        self.value = value
        self.path = path
        self.source = source

    def fail(self, message: str) -> SpecError:
        return SpecError(self.path or "(top level)", message, self.source)

    def child(self, key: str | int) -> _Node:
        sep = "." if self.path else ""
        path = f"{self.path}[{key}]" if isinstance(key, int) else f"{self.path}{sep}{key}"
        val = self.value[key] if isinstance(key, int) else self.value.get(key)
        return _Node(val, path, self.source)

    def mapping(self, allowed: set[str], required: set[str] = frozenset()) -> _Node:
        if not isinstance(self.value, dict):
            raise self.fail(f"expected a mapping, got {_kind(self.value)}")
        for key in self.value:
            if not isinstance(key, str):
                raise self.fail(f"keys must be strings, got {key!r}")
            if key not in allowed:
                raise self.child(key).fail(
                    f"unknown field (allowed here: {', '.join(sorted(allowed))})"
                    + _ascii_problem(key)
                )
        for key in sorted(required):
            if self.value.get(key) is None:
                raise self.child(key).fail("required field is missing")
        return self

    def fields(self, optional: frozenset[str] = frozenset()) -> _Node:
        """:meth:`mapping` with the keys :data:`SPEC_FIELDS` gives this node's path; the
        keys in ``optional`` are not required here (their absence is checked elsewhere)."""
        allowed, required = _children(re.sub(r"\[\d+\]", "[]", self.path))
        return self.mapping(allowed, required - optional)

    def has(self, key: str) -> bool:
        return isinstance(self.value, dict) and self.value.get(key) is not None

    def number(self, *, positive: bool = False, nonneg: bool = False) -> float:
        v = self.value
        if isinstance(v, bool) or not isinstance(v, int | float):
            if isinstance(v, str):
                try:
                    v = float(v)
                except ValueError:
                    raise self.fail(f"expected a number, got the string {self.value!r}") from None
            else:
                raise self.fail(f"expected a number, got {_kind(v)}")
        try:
            v = float(v)
        except OverflowError:
            raise self.fail("expected a finite number, got one too large for a float") from None
        if not math.isfinite(v):
            raise self.fail(f"expected a finite number, got {v}")
        if positive and v <= 0:
            raise self.fail(f"expected a positive number, got {v:g}")
        if nonneg and v < 0:
            raise self.fail(f"expected a number >= 0, got {v:g}")
        return v

    def integer(self, *, minimum: int = 1) -> int:
        """An integer >= ``minimum`` and, for a size option, <= its maximum in
        :data:`~rnmpct_cli.limits.LIMITS` (looked up by this node's schema path)."""
        v = self.value
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(f"expected an integer >= {minimum}, got {_kind(v)}")
        if v < minimum:
            raise self.fail(f"expected an integer >= {minimum}, got {v}")
        top = spec_limit(re.sub(r"\[\d+\]", "[]", self.path))
        if top is not None and v > top.maximum:
            raise self.fail(f"expected an integer <= {top.maximum} ({top.why}), got {v}")
        return int(v)

    def string(self) -> str:
        if not isinstance(self.value, str):
            raise self.fail(f"expected a string, got {_kind(self.value)}")
        return self.value

    def vector(self, length: int, **kw: bool) -> np.ndarray:
        v = self.value
        if not isinstance(v, list):
            raise self.fail(f"expected {length} numbers, got {_kind(v)}")
        if len(v) != length:
            raise self.fail(f"expected {length} numbers, got {len(v)}")
        return np.array([self.child(i).number(**kw) for i in range(length)], dtype=float)

    def matrix(self, rows: int, cols: int) -> np.ndarray:
        v = self.value
        if not isinstance(v, list) or len(v) != rows:
            got = f"{len(v)} rows" if isinstance(v, list) else _kind(v)
            raise self.fail(f"expected a {rows}x{cols} matrix, got {got}")
        out = np.zeros((rows, cols))
        for i in range(rows):
            row = self.child(i)
            if not isinstance(row.value, list) or len(row.value) != cols:
                got = len(row.value) if isinstance(row.value, list) else _kind(row.value)
                raise row.fail(f"expected a row of {cols} numbers, got {got}")
            out[i] = [row.child(j).number() for j in range(cols)]
        return out

    def weight(self, size: int, *, definite: bool) -> np.ndarray:
        """A weight matrix: a number (times I), a diagonal (list) or a full matrix."""
        v = self.value
        if isinstance(v, int | float) and not isinstance(v, bool):
            mat = self.number() * np.eye(size)
        elif isinstance(v, list) and v and all(not isinstance(e, list) for e in v):
            mat = np.diag(self.vector(size))
        else:
            mat = self.matrix(size, size)
        if np.abs(mat).max() > 1e150:
            raise self.fail("entries too large (above 1e150): rescale the weight")
        if not np.allclose(mat, mat.T, rtol=0, atol=1e-12 * max(1.0, np.abs(mat).max())):
            raise self.fail("expected a symmetric matrix")
        eig = np.linalg.eigvalsh(0.5 * (mat + mat.T))
        if definite and eig.min() <= 0:
            raise self.fail(
                f"expected a positive definite matrix, smallest eigenvalue {eig[0]:.3g}"
            )
        if not definite and eig.min() < -1e-12:
            raise self.fail(
                f"expected a positive semidefinite matrix, smallest eigenvalue {eig[0]:.3g}"
            )
        return 0.5 * (mat + mat.T)


def _kind(v: Any) -> str:
    if v is None:
        return "nothing"
    if isinstance(v, bool):
        return f"a boolean ({v})"
    if isinstance(v, list):
        return f"a list of {len(v)}"
    if isinstance(v, dict):
        return "a mapping"
    if isinstance(v, str):
        return f"the string {v!r}"
    return f"{type(v).__name__} {v!r}"


# --------------------------------------------------------------------------------------


def load_spec(path: str | Path) -> PlantSpec:
    """Read and validate a spec file.

    Parameters
    ----------
    path : str or Path
        The YAML file; its name is the ``source`` of error messages.

    Returns
    -------
    PlantSpec

    Raises
    ------
    SpecError
        On any problem, naming the file and the dotted field.
    """
    path = Path(path)
    if not path.is_file():
        raise SpecError("(file)", "no such file", str(path))
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError("(file)", f"cannot read: {exc}", path.name) from None
    return parse_spec(text, source=path.name)


def spec_from_dict(data: Mapping[str, Any], source: str = "spec") -> PlantSpec:
    """Validate a spec given as Python objects (the same tree a YAML file gives).

    The tree is written as YAML text and parsed by :func:`parse_spec`, so the spec's text
    and sha256 (which travel inside every artifact) exist for it as for a file.

    Parameters
    ----------
    data : Mapping
        The spec as nested dicts, lists, strings and numbers (numpy arrays and scalars
        are accepted and turned into lists and floats).
    source : str
        Names the spec in error messages.

    Returns
    -------
    PlantSpec

    Raises
    ------
    SpecError
        On any problem, naming ``source`` and the dotted field.
    """
    return parse_spec(dump_spec_tree(data, source), source=source)


_VARIABLE_KEYS = {"name", "unit", "description", "bound", "expr"}


class _SpecDumper(yaml.SafeDumper):
    """``yaml.SafeDumper`` writing as a hand-written spec does: lists of numbers or
    strings on one line (``[0.2, 0.2]``), a short variable ``{name: h1, unit: m}`` too."""


def _represent_list(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
    flat = bool(data) and all(isinstance(v, int | float | str) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flat)


def _represent_dict(dumper: yaml.SafeDumper, data: dict) -> yaml.Node:
    short = sum(len(str(k)) + len(str(v)) + 4 for k, v in data.items()) <= 80
    flat = (
        bool(data)
        and set(data) <= _VARIABLE_KEYS
        and short
        and all(isinstance(v, int | float | str) for v in data.values())
    )
    return dumper.represent_mapping("tag:yaml.org,2002:map", data, flow_style=flat)


_SpecDumper.add_representer(list, _represent_list)
_SpecDumper.add_representer(dict, _represent_dict)


def dump_spec_tree(data: Mapping[str, Any], source: str = "spec") -> str:
    """The YAML text of a spec tree (not validated: :func:`parse_spec` does that).

    Parameters
    ----------
    data : Mapping
        The spec as nested dicts, lists, strings and numbers (numpy arrays and scalars
        are turned into lists and floats).
    source : str
        Names the spec in error messages.

    Returns
    -------
    str
        Block YAML in the order of ``data``, flat lists and short variables on one line,
        every expression on one line (no wrapping).

    Raises
    ------
    SpecError
        If ``data`` holds something YAML cannot write.
    """
    try:
        return yaml.dump(
            _plain(data), Dumper=_SpecDumper, sort_keys=False, allow_unicode=True, width=10**9
        )
    except yaml.YAMLError as exc:
        raise SpecError("(root)", f"not a tree of plain values: {exc}", source) from None


def text_perturbation_bounds(text: str) -> np.ndarray:
    """The perturbation bounds w̄ (r,) written in a valid spec's ``text``, read from its YAML
    tree alone (a few milliseconds; :func:`parse_spec` validates all of it).

    Parameters
    ----------
    text : str
        The YAML text of a spec that :func:`parse_spec` accepted.

    Returns
    -------
    (r,) array
    """
    # the text was validated when it was parsed: the C loader, where PyYAML has it
    data = yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    return np.array([float(item["bound"]) for item in data["perturbations"]], dtype=float)


def perturbation_text(
    text: str, w_bar: np.ndarray, scenario_w: np.ndarray | None, note: str
) -> str:
    """Spec ``text`` with the perturbation bounds ``w_bar`` (and, where the text gives the
    scenario's constant w, ``scenario_w``) written in: the YAML tree written again
    (:func:`dump_spec_tree`; the file's comments are not kept) under the comment ``note``.

    The values are written exactly (``repr``), so :func:`parse_spec` of the result gives
    ``w_bar`` bit for bit (:func:`text_perturbation_bounds` reads them back).

    Parameters
    ----------
    text : str
        A valid spec's YAML text.
    w_bar : (r,) array
        The bounds to write (non-negative).
    scenario_w : (r,) array or None
        The scenario's w to write (ignored when the text gives none).
    note : str
        One line, written as a comment on top.

    Returns
    -------
    str
    """
    data = yaml.load(text, Loader=_SpecLoader)
    for item, b in zip(data["perturbations"], np.asarray(w_bar, dtype=float), strict=True):
        item["bound"] = float(b)
    scenario = data.get("scenario")
    if scenario_w is not None and isinstance(scenario, dict) and "w" in scenario:
        scenario["w"] = [float(v) for v in np.asarray(scenario_w, dtype=float)]
    return f"# {note}\n" + dump_spec_tree(data)


def _plain(value: Any) -> Any:
    """``value`` with numpy arrays and scalars replaced by lists and Python numbers."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def parse_spec(text: str, source: str = "spec") -> PlantSpec:
    """Validate spec ``text`` (YAML) against :data:`SPEC_FIELDS`.

    Parameters
    ----------
    text : str
        The YAML text.
    source : str
        Names the file in error messages.

    Returns
    -------
    PlantSpec

    Raises
    ------
    SpecError
        On any problem, naming ``source`` and the dotted field.
    """
    try:
        data = yaml.load(text, Loader=_SpecLoader)  # a SafeLoader subclass
    except RecursionError:
        raise SpecError("(file)", "invalid YAML: nested too deeply", source) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "(file)"
        problem = " ".join(str(getattr(exc, "problem", None) or exc).split())  # one line
        raise SpecError(where, f"invalid YAML: {problem}", source) from None
    root = _Node(data, "", source)
    root.fields(optional=frozenset({"design"}))  # a missing design has its own message
    name = root.child("name").string()
    description = root.child("description").string() if root.has("description") else ""

    states = _variables(root.child("states"))
    inputs = _variables(root.child("inputs"))
    perts = _variables(root.child("perturbations"), bound=True)
    outputs = _variables(root.child("outputs"), expr=True)
    n, m, r, p = len(states), len(inputs), len(perts), len(outputs)

    params = _parameters(root)
    names = _claim_names(root, states, inputs, perts, outputs, params)

    symbols: dict[str, Any] = {v.name: ca.SX.sym(v.name) for v in (*states, *inputs, *perts)}
    symbols.update(params)
    definitions = _definitions(root, "definitions", symbols, names)

    dynamics = _dynamics(root.child("dynamics"), states, symbols)
    output_exprs = _output_exprs(root.child("outputs"), perts, symbols)

    cons = root.child("constraints").fields()
    x_min, x_max = _box(cons.child("x"), n)
    u_min, u_max = _box(cons.child("u"), m)
    w_bar = np.array([float(v.description_bound) for v in perts]) if r else np.zeros(0)

    mpc = root.child("mpc").fields()
    horizon = mpc.child("horizon").integer(minimum=1)
    Q = mpc.child("Q").weight(n, definite=False)
    R = mpc.child("R").weight(m, definite=True)
    T = mpc.child("T").weight(p, definite=True)

    steady = _steady_state(root, states, inputs, outputs, params, names)
    if (steady is None or steady.x is None) and p != m:
        raise root.child("outputs").fail(
            f"without a closed-form steady_state the steady-state map needs as many outputs as "
            f"inputs (got {p} outputs, {m} inputs); add steady_state.x and steady_state.u"
        )
    design = _design(root.child("design"), n, m, p, x_min, x_max)
    scenario = _scenario(root.child("scenario"), n, p, r, x_min, x_max, w_bar)

    return PlantSpec(
        name=name,
        source=source,
        text=text,
        sha256=hashlib.sha256(text.encode("utf-8")).hexdigest(),
        states=tuple(Variable(v.name, v.unit, v.description) for v in states),
        inputs=tuple(Variable(v.name, v.unit, v.description) for v in inputs),
        perturbations=tuple(Variable(v.name, v.unit, v.description) for v in perts),
        outputs=tuple(Variable(v.name, v.unit, v.description) for v in outputs),
        output_exprs=output_exprs,
        parameters=params,
        definitions=definitions,
        dynamics=dynamics,
        x_min=x_min,
        x_max=x_max,
        u_min=u_min,
        u_max=u_max,
        w_bar=w_bar,
        horizon=horizon,
        Q=Q,
        R=R,
        T=T,
        steady_state=steady,
        design=design,
        scenario=scenario,
        description=description,
    )


def _parameters(root: _Node) -> dict[str, float]:
    params: dict[str, float] = {}
    if root.has("parameters"):
        pnode = root.child("parameters")
        if not isinstance(pnode.value, dict):
            raise pnode.fail(f"expected a mapping of name: number, got {_kind(pnode.value)}")
        for key in pnode.value:
            _check_name(pnode.child(str(key)), str(key))
            params[str(key)] = pnode.child(str(key)).number()
    return params


def _claim_names(
    root: _Node,
    states: list[_Var],
    inputs: list[_Var],
    perts: list[_Var],
    outputs: list[_Var],
    params: dict[str, float],
) -> dict[str, str]:
    """Every name of the spec once: name -> what it names."""
    names: dict[str, str] = {}
    for kind, group in (
        ("state", states),
        ("input", inputs),
        ("perturbation", perts),
        ("output", outputs),
    ):
        for i, var in enumerate(group):
            _claim(names, var.name, kind, root.child(kind + "s").child(i).child("name"))
    for key in params:
        _claim(names, key, "parameter", root.child("parameters").child(key))
    return names


def _output_exprs(onode: _Node, perts: list[_Var], symbols: dict[str, Any]) -> tuple[str, ...]:
    """The output expressions, in the states, inputs and parameters only (y = h(x, u))."""
    pert_names = {v.name for v in perts}
    xu_symbols = {k: v for k, v in symbols.items() if k not in pert_names}
    exprs = tuple(_expr(onode.child(i).child("expr"), xu_symbols) for i in range(len(onode.value)))
    for i, out_expr in enumerate(exprs):
        used = {str(v) for v in ca.symvar(parse_expression(out_expr, xu_symbols))}
        if used & pert_names:
            raise (
                onode.child(i)
                .child("expr")
                .fail(
                    f"depends on the perturbation {sorted(used & pert_names)[0]!r} (through a "
                    "definition); y = h(x, u) may use states, inputs and parameters only"
                )
            )
    return exprs


@dataclass(frozen=True)
class _Var:
    name: str
    unit: str
    description: str
    description_bound: float = 0.0
    expr: str = ""


def _check_name(node: _Node, name: str) -> None:
    if not _NAME.fullmatch(name):
        raise node.fail(
            f"'{name}' is not a valid name (ASCII letters, digits, _; not starting with a "
            f"digit){_ascii_problem(name)}"
        )
    if name in _RESERVED:
        raise node.fail(f"'{name}' is reserved (a function or constant of the expression language)")


def _claim(names: dict[str, str], name: str, kind: str, node: _Node) -> None:
    if name in names:
        article = "an" if names[name][0] in "aeiou" else "a"
        raise node.fail(f"name '{name}' is already used by {article} {names[name]}")
    names[name] = kind


def _variables(node: _Node, *, bound: bool = False, expr: bool = False) -> list[_Var]:
    if not isinstance(node.value, list) or not node.value:
        raise node.fail(f"expected a non-empty list of variables, got {_kind(node.value)}")
    out = []
    for i in range(len(node.value)):
        item = node.child(i).fields()
        name = item.child("name").string()
        _check_name(item.child("name"), name)
        unit = item.child("unit").string()
        desc = item.child("description").string() if item.has("description") else ""
        b = item.child("bound").number(nonneg=True) if bound else 0.0
        _bounded(item.child("bound"), np.array([b]))
        e = item.child("expr").value if expr else ""
        out.append(_Var(name, unit, desc, b, e))
    return out


def _expr(node: _Node, symbols: dict[str, Any]) -> str:
    value = node.value
    if isinstance(value, int | float) and not isinstance(value, bool):
        value = repr(float(value))
    if not isinstance(value, str):
        raise node.fail(f"expected an expression string, got {_kind(value)}")
    try:
        parse_expression(value, symbols)
    except ExpressionError as exc:
        raise node.fail(str(exc)) from None
    return value


def _definitions(
    node: _Node, key: str, symbols: dict[str, Any], names: dict[str, str]
) -> tuple[tuple[str, str], ...]:
    """Ordered named sub-expressions; each may use the ones before it."""
    if not node.has(key):
        return ()
    dnode = node.child(key)
    if not isinstance(dnode.value, dict):
        raise dnode.fail(
            f"expected an ordered mapping of name: expression, got {_kind(dnode.value)}"
        )
    out = []
    for dname in dnode.value:
        dname = str(dname)
        child = dnode.child(dname)
        _check_name(child, dname)
        _claim(names, dname, "definition", child)
        text = _expr(child, symbols)
        symbols[dname] = parse_expression(text, symbols)
        out.append((dname, text))
    return tuple(out)


def _dynamics(node: _Node, states: list[_Var], symbols: dict[str, Any]) -> Dynamics:
    node.fields()
    kind = node.child("type").string()
    if kind not in ("continuous", "discrete"):
        raise node.child("type").fail(f"expected 'continuous' or 'discrete', got {kind!r}")
    key = "rhs" if kind == "continuous" else "next"
    other = "next" if kind == "continuous" else "rhs"
    if node.has(other):
        raise node.child(other).fail(f"a {kind} plant gives its dynamics under '{key}'")
    if not node.has(key):
        raise node.child(key).fail("required field is missing")
    body = node.child(key)
    if not isinstance(body.value, dict):
        raise body.fail(f"expected a mapping state name: expression, got {_kind(body.value)}")
    state_names = [s.name for s in states]
    for k in body.value:
        if k not in state_names:
            raise body.child(str(k)).fail(
                f"not a state (states: {', '.join(state_names)}){_ascii_problem(str(k))}"
            )
    for s in state_names:
        if s not in body.value:
            raise body.child(s).fail("missing: every state needs an equation")
    exprs = tuple(_expr(body.child(s), symbols) for s in state_names)
    if kind == "discrete":
        for k in ("integrator", "Ts", "substeps", "time_unit"):
            if node.has(k):
                raise node.child(k).fail("only for continuous-time dynamics")
        return Dynamics(kind, exprs)
    integrator = _opt(node, "integrator", Dynamics.integrator, _Node.string)
    if integrator not in INTEGRATORS:
        names = " or ".join(repr(k) for k in INTEGRATORS)
        raise node.child("integrator").fail(f"expected {names}, got {integrator!r}")
    if not node.has("Ts"):
        raise node.child("Ts").fail(
            "required field is missing (sampling time of the discretisation)"
        )
    Ts = node.child("Ts").number(positive=True)
    substeps = _opt(node, "substeps", Dynamics.substeps, lambda c: c.integer(minimum=1))
    time_unit = _opt(node, "time_unit", Dynamics.time_unit, _Node.string)
    return Dynamics(kind, exprs, integrator, Ts, substeps, time_unit)


def _bounded(node: _Node, values: np.ndarray) -> np.ndarray:
    big = np.flatnonzero(np.abs(values) > MAX_BOUND)
    if big.size:
        i = int(big[0])
        where = node.child(i) if values.ndim and isinstance(node.value, list) else node
        raise where.fail(f"{values[i]:g} is too large (above {MAX_BOUND:g}): rescale the variable")
    return values


def _box(node: _Node, size: int) -> tuple[np.ndarray, np.ndarray]:
    node.fields()
    lo = _bounded(node.child("min"), node.child("min").vector(size))
    hi = _bounded(node.child("max"), node.child("max").vector(size))
    bad = np.flatnonzero(lo >= hi)
    if bad.size:
        i = int(bad[0])
        raise node.fail(f"empty box: min[{i}] = {lo[i]:g} is not below max[{i}] = {hi[i]:g}")
    return lo, hi


def _steady_state(
    root: _Node,
    states: list[_Var],
    inputs: list[_Var],
    outputs: list[_Var],
    params: dict[str, float],
    names: dict[str, str],
) -> SteadyStateSpec | None:
    if not root.has("steady_state"):
        return None
    node = root.child("steady_state").fields()
    symbols: dict[str, Any] = {v.name: ca.SX.sym(v.name) for v in outputs}
    symbols.update(params)
    defs = _definitions(node, "definitions", symbols, dict(names))
    x_exprs = u_exprs = None
    if node.has("x") != node.has("u"):
        missing = "u" if node.has("x") else "x"
        raise node.child(missing).fail("a closed form needs both steady_state.x and steady_state.u")
    if node.has("x"):
        x_exprs = _closed_form(node.child("x"), [s.name for s in states], symbols)
        u_exprs = _closed_form(node.child("u"), [s.name for s in inputs], symbols)
    gx = gu = None
    if node.has("guess"):
        g = node.child("guess").fields()
        gx = g.child("x").vector(len(states)) if g.has("x") else None
        gu = g.child("u").vector(len(inputs)) if g.has("u") else None
    return SteadyStateSpec(defs, x_exprs, u_exprs, gx, gu)


def _closed_form(node: _Node, keys: list[str], symbols: dict[str, Any]) -> tuple[str, ...]:
    if not isinstance(node.value, dict):
        raise node.fail(
            f"expected a mapping name: expression in the outputs, got {_kind(node.value)}"
        )
    for k in node.value:
        if k not in keys:
            raise node.child(str(k)).fail(
                f"unknown name (expected: {', '.join(keys)}){_ascii_problem(str(k))}"
            )
    for k in keys:
        if k not in node.value:
            raise node.child(k).fail("missing from the closed form")
    return tuple(_expr(node.child(k), symbols) for k in keys)


def _opt(node: _Node, key: str, default: Any, read: Callable[[_Node], Any]) -> Any:
    """``read`` of the child ``key`` when the spec gives it, else ``default``."""
    return read(node.child(key)) if node.has(key) else default


def _design(
    node: _Node, n: int, m: int, p: int, x_min: np.ndarray, x_max: np.ndarray
) -> DesignOptions:
    if node.value is None:
        raise node.fail("required field is missing (at least design.setpoints.region)")
    node.fields()
    lip = _lipschitz_options(node.child("lipschitz")) if node.has("lipschitz") else None
    term = _terminal_options(node.child("terminal"), n, m) if node.has("terminal") else None
    d = DesignOptions
    return DesignOptions(
        lipschitz=lip or LipschitzOptions(),
        terminal=term or TerminalOptions(),
        setpoints=_setpoint_options(node.child("setpoints"), p),
        max_tries=_opt(node, "max_tries", d.max_tries, lambda c: c.integer(minimum=1)),
        max_horizon=_opt(node, "max_horizon", d.max_horizon, lambda c: c.integer(minimum=1)),
        invariance_retry=_opt(
            node, "invariance_retry", d.invariance_retry, _choice(InvarianceRetry)
        ),
    )


def _lipschitz_options(ln: _Node) -> LipschitzOptions:
    ln.fields()
    d = LipschitzOptions
    method = _opt(ln, "method", d.method, _Node.string)
    if method not in ("sampled", "certified"):
        raise ln.child("method").fail(f"expected 'sampled' or 'certified', got {method!r}")
    return LipschitzOptions(
        method=method,
        grid=_opt(ln, "grid", d.grid, lambda c: c.integer(minimum=2)),
        random=_opt(ln, "random", d.random, lambda c: c.integer(minimum=0)),
        seed=_opt(ln, "seed", d.seed, lambda c: c.integer(minimum=0)),
        margin=_opt(ln, "margin", d.margin, lambda c: c.number(nonneg=True)),
        local_starts=_opt(ln, "local_starts", d.local_starts, lambda c: c.integer(minimum=0)),
        max_boxes=_opt(ln, "max_boxes", d.max_boxes, lambda c: c.integer(minimum=0)),
    )


def _zeta(zn: _Node) -> tuple[float, ...]:
    vals = zn.value if isinstance(zn.value, list) else [zn.value]
    if not vals:
        raise zn.fail("expected at least one contraction factor in (0, 1)")
    zeta = tuple(_Node(v, zn.path, zn.source).number() for v in vals)
    for z in zeta:
        if not 0 < z < 1:
            raise zn.fail(f"expected contraction factors in (0, 1), got {z:g}")
    return zeta


def _choice(kind: type[Enum]) -> Callable[[_Node], Any]:
    """A reader of the member of the enum ``kind`` whose value the node's string is."""

    def read(node: _Node) -> Any:
        text = node.string()
        try:
            return kind(text)
        except ValueError:
            names = ", ".join(repr(v.value) for v in kind)
            raise node.fail(f"expected one of {names}, got {text!r}") from None

    return read


def _terminal_options(tn: _Node, n: int, m: int) -> TerminalOptions:
    tn.fields()
    d = TerminalOptions
    zeta = _opt(tn, "zeta", d.zeta, _zeta)
    K = tn.child("K").matrix(m, n) if tn.has("K") else None
    P = tn.child("P").weight(n, definite=True) if tn.has("P") else None
    if (K is None) != (P is None):
        raise tn.child("P" if K is not None else "K").fail("give both K and P, or neither")
    return TerminalOptions(
        zeta=zeta,
        lmi_grid=_opt(tn, "lmi_grid", d.lmi_grid, lambda c: c.integer(minimum=2)),
        check_grid=_opt(tn, "check_grid", d.check_grid, lambda c: c.integer(minimum=2)),
        lmi_slack=_opt(tn, "lmi_slack", d.lmi_slack, lambda c: c.number(nonneg=True)),
        tube_gain=_opt(tn, "tube_gain", d.tube_gain, _choice(TubeGainMode)),
        slack_rule=_opt(tn, "slack_rule", d.slack_rule, _choice(SlackRule)),
        rho_samples=_opt(tn, "rho_samples", d.rho_samples, lambda c: c.integer(minimum=10)),
        rho=_opt(tn, "rho", d.rho, lambda c: c.number(positive=True)),
        K=K,
        P=P,
    )


def _setpoint_options(sn: _Node, p: int) -> SetpointOptions:
    sn.fields()
    rlo, rhi = _box(sn.child("region"), p)
    d = SetpointOptions
    sp = SetpointOptions(
        region_min=rlo,
        region_max=rhi,
        epsilon=_opt(sn, "epsilon", d.epsilon, lambda c: c.number(nonneg=True)),
        grid=_opt(sn, "grid", d.grid, lambda c: c.integer(minimum=5)),
        keep_area=_opt(sn, "keep_area", d.keep_area, lambda c: c.number(positive=True)),
        shrink=_opt(sn, "shrink", d.shrink, lambda c: c.number(positive=True)),
    )
    if not sp.keep_area <= 1:
        raise sn.child("keep_area").fail(f"expected a fraction in (0, 1], got {sp.keep_area:g}")
    if not sp.shrink < 1:
        raise sn.child("shrink").fail(f"expected a factor in (0, 1), got {sp.shrink:g}")
    return sp


def _scenario(
    node: _Node,
    n: int,
    p: int,
    r: int,
    x_min: np.ndarray,
    x_max: np.ndarray,
    w_bar: np.ndarray,
) -> Scenario | None:
    if node.value is None:
        return None
    node.fields()
    x0 = node.child("x0").vector(n)
    out = np.flatnonzero((x0 < x_min) | (x0 > x_max))
    if out.size:
        i = int(out[0])
        raise node.child("x0").fail(
            f"x0[{i}] = {x0[i]:g} is outside the state box [{x_min[i]:g}, {x_max[i]:g}]"
        )
    sched = node.child("setpoints")
    if not isinstance(sched.value, list) or not sched.value:
        raise sched.fail(
            f"expected a non-empty list of {{y: [...], steps: N}}, got {_kind(sched.value)}"
        )
    items = []
    for i in range(len(sched.value)):
        it = sched.child(i).fields()
        items.append((it.child("y").vector(p), it.child("steps").integer(minimum=1)))
    w = node.child("w").vector(r) if node.has("w") else np.zeros(r)
    big = np.flatnonzero(np.abs(w) > w_bar)
    if big.size:
        i = int(big[0])
        raise node.child("w").fail(f"|w[{i}]| = {abs(w[i]):g} exceeds its bound {w_bar[i]:g}")
    return Scenario(x0, tuple(items), w)
