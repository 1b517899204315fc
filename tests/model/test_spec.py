"""Tests of rnmpct_cli.model.spec: the valid four-tank spec, weight forms, and bad specs.

Every bad spec is the valid ``configs/four_tank.yaml`` with one small mutation. For each,
:func:`load_spec` must raise :class:`SpecError` whose text starts with the file name and the
dotted field path; for a subset, ``rnmpct design lipschitz|all|terminal BAD.yaml -o OUT.h5``
must exit 2 with one line on stderr naming the field, no traceback, and leave nothing
behind (no OUT.h5, no temporary file).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from rnmpct_cli.errors import SpecError
from rnmpct_cli.model.spec import load_spec

ROOT = Path(__file__).resolve().parents[2]
FOUR_TANK = ROOT / "configs" / "four_tank.yaml"
CLI_TIMEOUT = 180


def _rnmpct() -> list[str]:
    """The console script next to the running interpreter (the venv's), else ``-c``."""
    script = Path(sys.executable).with_name("rnmpct")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "from rnmpct_cli.cli import app; app()"]


def _base() -> dict[str, Any]:
    return yaml.safe_load(FOUR_TANK.read_text(encoding="utf-8"))


# --------------------------------------------------------------------------------------
# positive tests
# --------------------------------------------------------------------------------------


def test_valid_four_tank_spec_loads() -> None:
    s = load_spec(FOUR_TANK)
    assert (s.n, s.m, s.r, s.p) == (4, 2, 2, 2)
    assert s.name == "four_tank"
    assert s.source == "four_tank.yaml"
    assert s.sha256 == hashlib.sha256(FOUR_TANK.read_bytes()).hexdigest()
    assert [v.name for v in s.states] == ["h1", "h2", "h3", "h4"]
    assert [v.name for v in s.inputs] == ["qa", "qb"]
    assert [v.name for v in s.perturbations] == ["w1", "w2"]
    assert [v.name for v in s.outputs] == ["y1", "y2"]
    assert [v.unit for v in s.inputs] == ["m^3/h", "m^3/h"]
    assert s.output_exprs == ("h1", "h2")
    np.testing.assert_array_equal(s.x_min, [0.2, 0.2, 0.2, 0.2])
    np.testing.assert_array_equal(s.x_max, [1.36, 1.36, 1.30, 1.30])
    np.testing.assert_array_equal(s.u_min, [0.0, 0.0])
    np.testing.assert_array_equal(s.u_max, [3.26, 4.0])
    np.testing.assert_array_equal(s.w_bar, [0.005, 0.005])
    assert s.horizon == 4
    np.testing.assert_array_equal(s.Q, np.diag([5, 2.5, 1, 1]))
    np.testing.assert_array_equal(s.R, np.diag([0.01, 0.01]))
    np.testing.assert_array_equal(s.T, np.diag([1e4, 1e4]))
    assert s.parameters["S"] == 0.06
    assert s.parameters["gamma_b"] == 0.4
    assert s.dynamics.kind == "continuous"
    assert s.dynamics.integrator == "rk4"
    assert s.dynamics.Ts == 15.0
    assert s.dynamics.substeps == 1
    assert s.dynamics.time_unit == ""  # optional, not stated by the four-tank config
    assert len(s.dynamics.rhs) == 4
    assert s.steady_state is not None
    assert s.steady_state.x is not None and len(s.steady_state.x) == 4
    assert s.steady_state.u == ("qa_s", "qb_s")
    assert s.design.terminal.zeta == (0.8, 0.85, 0.9, 0.75)
    np.testing.assert_array_equal(s.design.setpoints.region_min, [0.25, 0.25])
    np.testing.assert_array_equal(s.design.setpoints.region_max, [1.30, 1.30])
    assert s.scenario is not None
    np.testing.assert_array_equal(s.scenario.x0, [0.2837, 0.2943, 0.2168, 0.2864])
    assert len(s.scenario.setpoints) == 4
    np.testing.assert_array_equal(s.scenario.w, [0.0, 0.0])


def _with(tmp_path: Path, name: str, mutate: Callable[[dict[str, Any]], None]) -> Path:
    d = _base()
    mutate(d)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(d, sort_keys=False), encoding="utf-8")
    return path


_FULL_4 = [[3.0 if i == j else 0.0 for j in range(4)] for i in range(4)]


@pytest.mark.parametrize(
    ("key", "value", "expected"),
    [
        pytest.param("Q", 3, 3 * np.eye(4), id="Q-scalar-int"),
        pytest.param("Q", 3.0, 3 * np.eye(4), id="Q-scalar-float"),
        pytest.param("Q", [3, 3, 3, 3], 3 * np.eye(4), id="Q-diagonal"),
        pytest.param("Q", _FULL_4, 3 * np.eye(4), id="Q-full"),
        pytest.param("Q", [0, 1, 0, 2], np.diag([0.0, 1, 0, 2]), id="Q-psd-diagonal"),
        pytest.param(
            "Q",
            [[2, 1, 0, 0], [1, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
            np.array([[2.0, 1, 0, 0], [1, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
            id="Q-full-offdiagonal",
        ),
        pytest.param("R", 0.5, 0.5 * np.eye(2), id="R-scalar"),
        pytest.param("R", [0.5, 0.5], 0.5 * np.eye(2), id="R-diagonal"),
        pytest.param("R", [[0.5, 0.0], [0.0, 0.5]], 0.5 * np.eye(2), id="R-full"),
        pytest.param("T", 7, 7 * np.eye(2), id="T-scalar"),
        pytest.param("T", [7, 7], 7 * np.eye(2), id="T-diagonal"),
        pytest.param("T", [[7, 0], [0, 7]], 7 * np.eye(2), id="T-full"),
    ],
)
def test_weight_forms(tmp_path: Path, key: str, value: Any, expected: np.ndarray) -> None:
    spec = load_spec(_with(tmp_path, "w.yaml", lambda d: d["mpc"].__setitem__(key, value)))
    got = getattr(spec, key)
    assert got.shape == expected.shape
    np.testing.assert_array_equal(got, expected)


def test_scalar_diagonal_and_full_weights_agree(tmp_path: Path) -> None:
    forms = [2.5, [2.5] * 4, [[2.5 if i == j else 0 for j in range(4)] for i in range(4)]]
    mats = [
        load_spec(_with(tmp_path, f"q{i}.yaml", lambda d, f=f: d["mpc"].__setitem__("Q", f))).Q
        for i, f in enumerate(forms)
    ]
    for m in mats[1:]:
        np.testing.assert_array_equal(m, mats[0])
    np.testing.assert_array_equal(mats[0], 2.5 * np.eye(4))


def test_time_unit_is_read_and_only_for_continuous_dynamics(tmp_path: Path) -> None:
    data = _base()
    data["dynamics"]["time_unit"] = "s"
    path = tmp_path / "t.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    assert load_spec(path).dynamics.time_unit == "s"
    data["dynamics"]["time_unit"] = 15
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    with pytest.raises(SpecError, match=r"dynamics\.time_unit: expected a string"):
        load_spec(path)
    disc = _base()
    disc["dynamics"] = {"type": "discrete", "time_unit": "s", "next": disc["dynamics"]["rhs"]}
    path.write_text(yaml.safe_dump(disc, sort_keys=False), encoding="utf-8")
    with pytest.raises(SpecError, match=r"dynamics\.time_unit: only for continuous"):
        load_spec(path)


def test_invariance_retry_is_read_and_checked(tmp_path: Path) -> None:
    from rnmpct_cli.model import InvarianceRetry

    data = _base()
    path = tmp_path / "t.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    assert load_spec(path).design.invariance_retry is InvarianceRetry.CAPACITY
    for value, member in (("zeta", InvarianceRetry.ZETA), ("horizon", InvarianceRetry.HORIZON)):
        data["design"]["invariance_retry"] = value
        path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
        assert load_spec(path).design.invariance_retry is member
    data["design"]["invariance_retry"] = "shorter"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    with pytest.raises(SpecError, match=r"design\.invariance_retry"):
        load_spec(path)


def test_missing_spec_file(tmp_path: Path) -> None:
    with pytest.raises(SpecError) as info:
        load_spec(tmp_path / "nope.yaml")
    assert info.value.field == "(file)"
    assert "nope.yaml" in str(info.value)
    assert "no such file" in str(info.value)


# --------------------------------------------------------------------------------------
# bad specs
# --------------------------------------------------------------------------------------

Mutation = Callable[[dict[str, Any]], None]


def _get(d: Any, path: tuple[str | int, ...]) -> Any:
    for k in path:
        d = d[k]
    return d


def _set(*path: str | int, value: Any) -> Mutation:
    def f(d: dict[str, Any]) -> None:
        _get(d, path[:-1])[path[-1]] = value

    return f


def _del(*path: str | int) -> Mutation:
    def f(d: dict[str, Any]) -> None:
        del _get(d, path[:-1])[path[-1]]

    return f


def _rename(*path: str | int, to: str) -> Mutation:
    def f(d: dict[str, Any]) -> None:
        parent = _get(d, path[:-1])
        parent[to] = parent.pop(path[-1])

    return f


def _all(*fs: Mutation) -> Mutation:
    def f(d: dict[str, Any]) -> None:
        for g in fs:
            g(d)

    return f


def _no_closed_form_one_output(d: dict[str, Any]) -> None:
    del d["steady_state"]
    d["outputs"] = d["outputs"][:1]
    d["mpc"]["T"] = 1.0e4


def _add_unused_input(d: dict[str, Any]) -> None:
    d["inputs"].append({"name": "qc", "unit": "m^3/h"})
    d["constraints"]["u"] = {"min": [0.0, 0.0, 0.0], "max": [3.26, 4.0, 1.0]}
    d["mpc"]["R"] = 0.01


def _break_yaml(text: str) -> str:
    first, rest = text.split("\n", 1)
    assert first == "name: four_tank"
    return "name: four_tank: [oops\n" + rest


@dataclass(frozen=True)
class Case:
    id: str
    mutate: Mutation
    field: str  # the dotted field path the error must name
    fragment: str  # a piece of the message saying what was expected
    cli: tuple[str, ...] = ()  # design steps to also run through the CLI
    edit_text: Callable[[str], str] | None = None

    def text(self) -> str:
        d = _base()
        self.mutate(d)
        text = yaml.safe_dump(d, sort_keys=False)
        return self.edit_text(text) if self.edit_text else text


CASES: list[Case] = [
    # missing required fields
    Case("missing-name", _del("name"), "name", "required field is missing", ("lipschitz",)),
    Case("missing-states", _del("states"), "states", "required field is missing"),
    Case("missing-dynamics", _del("dynamics"), "dynamics", "required field is missing"),
    Case(
        "missing-constraints.x",
        _del("constraints", "x"),
        "constraints.x",
        "required field is missing",
    ),
    Case("missing-mpc.Q", _del("mpc", "Q"), "mpc.Q", "required field is missing", ("all",)),
    Case("missing-Ts", _del("dynamics", "Ts"), "dynamics.Ts", "required field is missing"),
    Case(
        "missing-bound",
        _del("perturbations", 0, "bound"),
        "perturbations[0].bound",
        "required field is missing",
    ),
    Case(
        "missing-setpoints-region",
        _del("design", "setpoints", "region"),
        "design.setpoints.region",
        "required field is missing",
    ),
    # wrong shapes
    Case(
        "x.max-3-numbers",
        _set("constraints", "x", "max", value=[1.36, 1.36, 1.30]),
        "constraints.x.max",
        "expected 4 numbers, got 3",
        ("lipschitz",),
    ),
    Case(
        "Q-3x3",
        _set("mpc", "Q", value=[[1, 0, 0], [0, 1, 0], [0, 0, 1]]),
        "mpc.Q",
        "expected a 4x4 matrix, got 3 rows",
    ),
    Case(
        "Q-ragged-row",
        _set("mpc", "Q", value=[[1, 0, 0, 0], [0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
        "mpc.Q[1]",
        "expected a row of 4 numbers, got 3",
    ),
    Case("R-3-numbers", _set("mpc", "R", value=[0.01] * 3), "mpc.R", "expected 2 numbers, got 3"),
    Case(
        "region-wrong-dimension",
        _set("design", "setpoints", "region", "min", value=[0.25, 0.25, 0.25]),
        "design.setpoints.region.min",
        "expected 2 numbers, got 3",
    ),
    # weights
    Case(
        "Q-negative-eigenvalue",
        _set("mpc", "Q", value=[[1, 2, 0, 0], [2, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
        "mpc.Q",
        "expected a positive semidefinite matrix, smallest eigenvalue -1",
        ("lipschitz",),
    ),
    Case(
        "Q-negative-diagonal",
        _set("mpc", "Q", value=[5, -2.5, 1, 1]),
        "mpc.Q",
        "positive semidefinite",
    ),
    Case(
        "R-singular", _set("mpc", "R", value=[0.01, 0.0]), "mpc.R", "expected a positive definite"
    ),
    Case("T-negative", _set("mpc", "T", value=-1), "mpc.T", "expected a positive definite"),
    Case(
        "Q-not-symmetric",
        _set("mpc", "Q", value=[[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
        "mpc.Q",
        "expected a symmetric matrix",
    ),
    # boxes
    Case(
        "empty-box-x",
        _set("constraints", "x", "min", 2, value=1.30),
        "constraints.x",
        "empty box: min[2] = 1.3 is not below max[2] = 1.3",
        ("all",),
    ),
    Case(
        "empty-box-u",
        _set("constraints", "u", "min", value=[4.0, 0.0]),
        "constraints.u",
        "empty box: min[0]",
    ),
    # expressions
    Case(
        "unknown-function",
        _set("dynamics", "rhs", "h1", value="-a1/S*sqr(2*g*h1) + a3/S*sqrt(2*g*h3)"),
        "dynamics.rhs.h1",
        "unknown function 'sqr'",
    ),
    Case(
        "python-call",
        _set("dynamics", "rhs", "h2", value='__import__("os").system("touch pwned")'),
        "dynamics.rhs.h2",
        "only calls of whitelisted functions by name",
        ("lipschitz",),
    ),
    Case(
        "python-import-in-output",
        _set("outputs", 0, "expr", value='__import__("os")'),
        "outputs[0].expr",
        "unknown function '__import__'",
    ),
    Case(
        "unknown-name",
        _set("dynamics", "rhs", "h3", value="-a3/S*sqrt(2*g*h3) + (1 - gamma_c)*qb"),
        "dynamics.rhs.h3",
        "unknown name 'gamma_c'",
    ),
    Case(
        "output-uses-perturbation",
        _set("outputs", 1, "expr", value="h2 + w2"),
        "outputs[1].expr",
        "unknown name 'w2'",
    ),
    Case(
        "closed-form-unknown-name",
        _set("steady_state", "x", "h1", value="y1 + h2"),
        "steady_state.x.h1",
        "unknown name 'h2'",
    ),
    Case(
        "expression-not-a-string",
        _set("dynamics", "rhs", "h4", value=True),
        "dynamics.rhs.h4",
        "expected an expression string",
    ),
    # non-finite numbers
    Case(
        "nan-parameter",
        _set("parameters", "S", value=float("nan")),
        "parameters.S",
        "expected a finite number, got nan",
    ),
    Case(
        "nan-bound",
        _set("perturbations", 1, "bound", value=float("nan")),
        "perturbations[1].bound",
        "finite",
    ),
    Case(
        "infinite-bound",
        _set("constraints", "x", "max", 2, value=float("inf")),
        "constraints.x.max[2]",
        "expected a finite number, got inf",
    ),
    Case(
        "infinite-u-min",
        _set("constraints", "u", "min", 0, value=float("-inf")),
        "constraints.u.min[0]",
        "finite",
    ),
    # units, names
    Case(
        "unit-int",
        _set("states", 0, "unit", value=3),
        "states[0].unit",
        "expected a string, got int 3",
    ),
    Case(
        "unit-list",
        _set("inputs", 1, "unit", value=["m^3", "h"]),
        "inputs[1].unit",
        "expected a string, got a list of 2",
    ),
    Case(
        "duplicate-state",
        _set("states", 3, "name", value="h1"),
        "states[3].name",
        "name 'h1' is already used by a state",
    ),
    Case(
        "parameter-shadows-input",
        _set("parameters", "qa", value=1.0),
        "parameters.qa",
        "name 'qa' is already used by",
    ),
    Case(
        "reserved-name",
        _set("states", 0, "name", value="sqrt"),
        "states[0].name",
        "'sqrt' is reserved",
    ),
    Case(
        "invalid-name",
        _set("states", 0, "name", value="h 1"),
        "states[0].name",
        "not a valid name",
    ),
    Case("empty-states", _set("states", value=[]), "states", "expected a non-empty list"),
    # dynamics
    Case(
        "state-missing-from-dynamics",
        _del("dynamics", "rhs", "h4"),
        "dynamics.rhs.h4",
        "missing: every state needs an equation",
    ),
    Case(
        "dynamics-extra-state",
        _set("dynamics", "rhs", "h5", value="0"),
        "dynamics.rhs.h5",
        "not a state",
    ),
    Case(
        "wrong-dynamics-type",
        _set("dynamics", "type", value="hybrid"),
        "dynamics.type",
        "expected 'continuous' or 'discrete', got 'hybrid'",
    ),
    Case(
        "dynamics-not-a-mapping",
        _set("dynamics", value="dx/dt = f(x)"),
        "dynamics",
        "expected a mapping",
    ),
    Case(
        "discrete-with-rhs",
        _set("dynamics", "type", value="discrete"),
        "dynamics.rhs",
        "a discrete plant gives its dynamics under 'next'",
    ),
    Case(
        "unknown-integrator",
        _set("dynamics", "integrator", value="rk45"),
        "dynamics.integrator",
        "expected 'rk4' or 'euler'",
    ),
    # unknown fields (typos)
    Case(
        "typo-top-level",
        _rename("constraints", to="constraint"),
        "constraint",
        "unknown field",
    ),
    Case(
        "typo-mpc.horizon",
        _rename("mpc", "horizon", to="horizn"),
        "mpc.horizn",
        "unknown field (allowed here: Q, R, T, horizon)",
    ),
    Case(
        "typo-unit",
        _rename("states", 0, "unit", to="units"),
        "states[0].units",
        "unknown field",
    ),
    # perturbations, scenario, design options
    Case(
        "negative-perturbation-bound",
        _set("perturbations", 0, "bound", value=-0.005),
        "perturbations[0].bound",
        "expected a number >= 0, got -0.005",
    ),
    Case(
        "x0-outside-box",
        _set("scenario", "x0", 1, value=1.5),
        "scenario.x0",
        "x0[1] = 1.5 is outside the state box [0.2, 1.36]",
    ),
    Case(
        "scenario-w-beyond-bound",
        _set("scenario", "w", value=[0.0, 0.01]),
        "scenario.w",
        "|w[1]| = 0.01 exceeds its bound 0.005",
    ),
    Case(
        "zeta-one",
        _set("design", "terminal", "zeta", value=[0.8, 1.0]),
        "design.terminal.zeta",
        "expected contraction factors in (0, 1), got 1",
    ),
    Case(
        "zeta-zero-scalar",
        _set("design", "terminal", "zeta", value=0),
        "design.terminal.zeta",
        "in (0, 1)",
    ),
    Case(
        "K-without-P",
        _set("design", "terminal", "K", value=[[0.0] * 4] * 2),
        "design.terminal.P",
        "give both K and P",
    ),
    Case(
        "keep-area-above-one",
        _set("design", "setpoints", "keep_area", value=1.5),
        "design.setpoints.keep_area",
        "expected a fraction in (0, 1]",
    ),
    # steady state
    Case(
        "steady-x-without-u",
        _del("steady_state", "u"),
        "steady_state.u",
        "a closed form needs both steady_state.x and steady_state.u",
    ),
    Case(
        "closed-form-missing-state",
        _del("steady_state", "x", "h4"),
        "steady_state.x.h4",
        "missing from the closed form",
    ),
    Case(
        "outputs-ne-inputs-no-closed-form",
        _no_closed_form_one_output,
        "outputs",
        "needs as many outputs as inputs (got 1 outputs, 2 inputs)",
    ),
    # syntax and types
    Case(
        "invalid-yaml",
        lambda d: None,
        "line 1",
        "invalid YAML",
        ("lipschitz",),
        edit_text=_break_yaml,
    ),
    Case(
        "string-for-number",
        _set("dynamics", "Ts", value="fast"),
        "dynamics.Ts",
        "expected a number, got the string 'fast'",
    ),
    Case(
        "string-in-vector",
        _set("constraints", "u", "max", 1, value="four"),
        "constraints.u.max[1]",
        "expected a number, got the string 'four'",
    ),
    Case(
        "horizon-float",
        _set("mpc", "horizon", value=4.5),
        "mpc.horizon",
        "expected an integer >= 1, got float 4.5",
    ),
    Case(
        "horizon-string",
        _set("mpc", "horizon", value="4"),
        "mpc.horizon",
        "expected an integer >= 1, got the string '4'",
    ),
    Case("horizon-zero", _set("mpc", "horizon", value=0), "mpc.horizon", "got 0"),
    Case("horizon-bool", _set("mpc", "horizon", value=True), "mpc.horizon", "a boolean"),
    # rich markup in the message: load_spec is right, the CLI printing is not
    Case(
        "markup-closing-tag-field",
        _set("mpc", "[/b]", value=1),
        "mpc.[/b]",
        "unknown field",
        ("lipschitz",),
    ),
    Case(
        "markup-closing-tag-expression",
        _set("dynamics", "rhs", "h1", value="h1[/x]"),
        "dynamics.rhs.h1",
        "invalid syntax",
    ),
    Case(
        "markup-tag-field",
        _set("mpc", "[red]x", value=1),
        "mpc.[red]x",
        "unknown field",
        ("lipschitz",),
    ),
    # library bugs: load_spec does not reject these with a SpecError
    Case(
        "huge-integer",
        _set("constraints", "x", "max", 0, value=10**400),
        "constraints.x.max[0]",
        "finite",
    ),
    Case(
        "weight-overflows",
        _set("mpc", "Q", value=[[1e308] * 4 for _ in range(4)]),
        "mpc.Q",
        "",
    ),
    Case(
        "zeta-empty-list",
        _set("design", "terminal", "zeta", value=[]),
        "design.terminal.zeta",
        "",
        ("terminal",),
    ),
    Case(
        "steady-state-guess-only-outputs-ne-inputs",
        _all(
            _set("steady_state", value={"guess": {"x": [0.5] * 4, "u": [1.0, 1.0, 0.5]}}),
            _add_unused_input,
        ),
        "outputs",
        "as many outputs as inputs",
    ),
    Case(
        "output-perturbation-via-definition",
        _all(
            _set("definitions", value={"dw": "w1"}),
            _set("outputs", 0, "expr", value="h1 + dw"),
        ),
        "outputs[0].expr",
        "",
    ),
    Case(
        "deeply-nested-expression",
        _set("dynamics", "rhs", "h1", value="1+" * 3000 + "h1"),
        "dynamics.rhs.h1",
        "nested deeper",
    ),
]

assert len({c.id for c in CASES}) == len(CASES)


def _load_params() -> list[Any]:
    return [pytest.param(c, id=c.id) for c in CASES]


@pytest.mark.parametrize("case", _load_params())
def test_bad_spec_load(case: Case, tmp_path: Path) -> None:
    fname = f"four_tank_{case.id}.yaml"
    path = tmp_path / fname
    path.write_text(case.text(), encoding="utf-8")
    with pytest.raises(SpecError) as info:
        load_spec(path)
    exc = info.value
    msg = str(exc)
    assert msg.startswith(f"{fname}: {case.field}: "), msg
    assert exc.field == case.field
    assert exc.source == fname
    assert case.fragment in exc.message, msg
    assert "\n" not in msg
    assert sorted(p.name for p in tmp_path.iterdir()) == [fname]


# --------------------------------------------------------------------------------------
# the same bad specs through the CLI (a subset, run concurrently)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CliResult:
    returncode: int
    stdout: str
    stderr: str
    directory: Path


def _cli_params() -> list[Any]:
    out = []
    for c in CASES:
        for step in c.cli:
            out.append(pytest.param(c, step, id=f"{step}-{c.id}"))
    return out


def _run_cli(step: str, directory: Path) -> CliResult:
    proc = subprocess.run(
        [*_rnmpct(), "design", step, "BAD.yaml", "-o", "OUT.h5"],
        cwd=directory,
        capture_output=True,
        text=True,
        timeout=CLI_TIMEOUT,
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
    )
    return CliResult(proc.returncode, proc.stdout, proc.stderr, directory)


@pytest.fixture(scope="module")
def cli_results(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> dict[tuple[str, str], CliResult]:
    """Run every selected CLI case at once (each in its own directory)."""
    wanted: list[tuple[Case, str]] = []
    for item in request.session.items:
        callspec = getattr(item, "callspec", None)
        if getattr(item, "originalname", None) == "test_bad_spec_cli" and callspec is not None:
            wanted.append((callspec.params["case"], callspec.params["step"]))
    jobs: dict[tuple[str, str], Path] = {}
    for case, step in wanted:
        d = tmp_path_factory.mktemp(f"cli-{step}-{case.id}", numbered=True)
        (d / "BAD.yaml").write_text(case.text(), encoding="utf-8")
        jobs[(case.id, step)] = d
    workers = max(2, os.cpu_count() or 2)
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {key: pool.submit(_run_cli, key[1], d) for key, d in jobs.items()}
        return {key: f.result() for key, f in futures.items()}


@pytest.mark.parametrize(("case", "step"), _cli_params())
def test_bad_spec_cli(case: Case, step: str, cli_results: dict[tuple[str, str], CliResult]) -> None:
    res = cli_results[(case.id, step)]
    report = f"exit {res.returncode}\nstderr:\n{res.stderr}\nstdout:\n{res.stdout}"
    assert res.returncode == 2, report
    assert "Traceback" not in res.stderr, report
    assert "Traceback" not in res.stdout, report
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, report
    line = lines[0]
    assert "BAD.yaml" in line, report
    assert f"{case.field}:" in line, report
    # nothing left behind: no artifact, no temporary file, no side effect of the spec
    assert sorted(p.name for p in res.directory.iterdir()) == ["BAD.yaml"], report


def test_spec_from_python_objects_equals_the_file(tmp_path) -> None:
    """A spec given as Python objects (numpy arrays included) validates to the same plant as
    its YAML file, and a bad field is named the same way."""
    import dataclasses

    import numpy as np
    import yaml

    from rnmpct_cli.model import spec_from_dict

    path = ROOT / "configs" / "four_tank.yaml"
    data = yaml.safe_load(path.read_text())
    data["constraints"]["x"]["max"] = np.array(data["constraints"]["x"]["max"])
    data["mpc"]["horizon"] = np.int64(data["mpc"]["horizon"])
    a, b = load_spec(path), spec_from_dict(data, source="mine")
    assert b.source == "mine" and b.horizon == a.horizon
    assert dataclasses.asdict(b.dynamics) == dataclasses.asdict(a.dynamics)
    for name in ("x_min", "x_max", "u_min", "u_max", "w_bar", "Q", "R", "T"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    data["mpc"]["horizon"] = -1
    with pytest.raises(SpecError, match=r"mine: mpc\.horizon"):
        spec_from_dict(data, source="mine")


# --------------------------------------------------------------------------------------
# hostile YAML: duplicate keys, deep nesting, non-finite constants, lookalike names
# --------------------------------------------------------------------------------------


def _spec_error(text: str) -> str:
    from rnmpct_cli.model.spec import parse_spec

    with pytest.raises(SpecError) as info:
        parse_spec(text, source="s.yaml")
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def test_a_duplicate_key_is_refused_with_its_line() -> None:
    text = FOUR_TANK.read_text(encoding="utf-8")
    lines = text.splitlines(keepends=True)
    # the first 'h1:' inside dynamics.rhs, given twice: YAML alone keeps the last silently
    start = next(i for i, ln in enumerate(lines) if ln.strip() == "rhs:")
    i = next(k for k in range(start, len(lines)) if lines[k].strip().startswith("h1:"))
    doubled = "".join([*lines[: i + 1], lines[i].replace("h1:", "h1: 0 +"), *lines[i + 1 :]])
    msg = _spec_error(doubled)
    assert (
        msg
        == f"s.yaml: line {i + 2}: invalid YAML: duplicate key 'h1' (first given on line {i + 1})"
    )
    assert "duplicate key 'name'" in _spec_error("name: a\nname: b\n")


def test_nesting_is_limited() -> None:
    from rnmpct_cli.model.spec import MAX_YAML_DEPTH

    for depth in (MAX_YAML_DEPTH + 1, 500, 5000):
        msg = _spec_error("a: " + "[" * depth + "]" * depth + "\n")
        assert f"nested deeper than {MAX_YAML_DEPTH} levels" in msg
    # within the limit YAML parses and the schema check speaks instead
    assert "nested" not in _spec_error("a: " + "[" * 40 + "]" * 40 + "\n")


@pytest.mark.parametrize(
    ("expr", "shown"),
    [("1/0", "'1 / 0' evaluates to inf"), ("sqrt(-1)", "evaluates to nan"),
     ("9**9**9**9", "evaluates to inf"), ("h1/0", "evaluates to inf")],
)  # fmt: skip
def test_non_finite_constants_are_refused_at_validation(tmp_path, expr, shown) -> None:
    data = _base()
    data["definitions"] = {**(data.get("definitions") or {}), "c_bad": expr}
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    with pytest.raises(SpecError, match=r"definitions\.c_bad") as info:
        load_spec(path)
    assert shown in str(info.value)


def test_lookalike_names_are_refused_with_the_code_point(tmp_path) -> None:
    data = _base()
    data["parameters"]["ɡ"] = 9.81  # U+0261 LATIN SMALL LETTER SCRIPT G, not 'g'
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True), encoding="utf-8")
    with pytest.raises(SpecError, match="U\\+0261"):
        load_spec(path)
    data = _base()
    data["dynamics"]["rhs"]["h1"] = data["dynamics"]["rhs"]["h1"].replace("h1", "\uff481")
    path.write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True), encoding="utf-8")
    with pytest.raises(SpecError, match="U\\+FF48") as info:
        load_spec(path)
    assert "dynamics.rhs.h1" in str(info.value)
