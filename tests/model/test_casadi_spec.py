"""Tests of rnmpct_cli.model.casadi_spec: a spec from CasADi, validated and written as YAML.

The four-tank written in CasADi (SX expressions with symbolic parameters, and an MX
Function with the numbers baked in) must give the plant of ``configs/four_tank.yaml``; the
YAML text of a CasADi-built spec, parsed again, must evaluate to the user's own CasADi
function (independently evaluated) to 1e-14 relative at random points; bad models are
refused with one-line :class:`SpecError` naming the field; and a small plant built this way
designs, and its artifact's spec text parses again.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest
import yaml

from rnmpct_cli.design import design_all
from rnmpct_cli.errors import SpecError
from rnmpct_cli.io import load_design, save_design
from rnmpct_cli.model import (
    build_plant,
    load_spec,
    parse_spec,
    spec_from_casadi,
    spec_to_yaml,
)
from rnmpct_cli.model.casadi_spec import HEADER, MAX_INLINE_DEPTH
from rnmpct_cli.model.expr import parse_expression

ROOT = Path(__file__).resolve().parents[2]
FOUR_TANK = ROOT / "configs" / "four_tank.yaml"
YAML = yaml.safe_load(FOUR_TANK.read_text(encoding="utf-8"))
PARAMS = dict(YAML["parameters"])
RNG_SEED = 12


def _names(group: str) -> list[dict[str, Any]]:
    """The variables of the four-tank YAML without the fields the model supplies."""
    return [{k: v for k, v in it.items() if k not in ("bound", "expr")} for it in YAML[group]]


def _four_tank_kwargs() -> dict[str, Any]:
    c = YAML["constraints"]
    return dict(
        name="four_tank",
        description=YAML["description"],
        states=_names("states"),
        inputs=_names("inputs"),
        perturbations=_names("perturbations"),
        outputs=_names("outputs"),
        x_min=np.array(c["x"]["min"]),
        x_max=np.array(c["x"]["max"]),
        u_min=c["u"]["min"],
        u_max=ca.DM(c["u"]["max"]),
        w_bar=[it["bound"] for it in YAML["perturbations"]],
        Ts=YAML["dynamics"]["Ts"],
        integrator="rk4",
        substeps=1,
        mpc=YAML["mpc"],
        design=YAML["design"],
        scenario=YAML["scenario"],
    )


def _four_tank_rhs(x: Any, u: Any, w: Any, p: dict[str, Any]) -> Any:
    h1, h2, h3, h4 = (x[i] for i in range(4))
    qa, qb = u[0], u[1]
    S, g, ga, gb = p["S"], p["g"], p["gamma_a"], p["gamma_b"]
    a1, a2, a3, a4 = p["a1"], p["a2"], p["a3"], p["a4"]
    q1, q2 = a1 / S * ca.sqrt(2 * g * h1), a2 / S * ca.sqrt(2 * g * h2)
    return ca.vertcat(
        -q1 + a3 / S * ca.sqrt(2 * g * h3) + (ga + w[0]) / (3600 * S) * qa,
        -q2 + a4 / S * ca.sqrt(2 * g * h4) + (gb + w[1]) / (3600 * S) * qb,
        -a3 / S * ca.sqrt(2 * g * h3) + (1 - gb - w[1]) / (3600 * S) * qb,
        -a4 / S * ca.sqrt(2 * g * h4) + (1 - ga - w[0]) / (3600 * S) * qa,
    )


def _four_tank_closed_form(y: Any, p: dict[str, Any]) -> tuple[Any, Any]:
    """The YAML's steady_state, written in CasADi."""
    g, ga, gb = p["g"], p["gamma_a"], p["gamma_b"]
    det = ga * gb - (1 - ga) * (1 - gb)
    s1 = 3600 * p["a1"] * ca.sqrt(2 * g * y[0])
    s2 = 3600 * p["a2"] * ca.sqrt(2 * g * y[1])
    qa = (gb * s1 - (1 - gb) * s2) / det
    qb = (ga * s2 - (1 - ga) * s1) / det
    h3 = ((1 - gb) * qb / (3600 * p["a3"])) ** 2 / (2 * g)
    h4 = ((1 - ga) * qa / (3600 * p["a4"])) ** 2 / (2 * g)
    return ca.vertcat(y[0], y[1], h3, h4), ca.vertcat(qa, qb)


@pytest.fixture(scope="module")
def sx_spec():
    """The four-tank from SX expressions; the parameters are named symbols."""
    x, u, w, y = ca.SX.sym("x", 4), ca.SX.sym("u", 2), ca.SX.sym("w", 2), ca.SX.sym("y", 2)
    p = {k: ca.SX.sym(k) for k in PARAMS}
    gx, gu = _four_tank_closed_form(y, p)
    return spec_from_casadi(
        _four_tank_rhs(x, u, w, p),
        x[:2],
        symbols=(x, u, w),
        parameters=PARAMS,
        steady_state=(gx, gu),
        steady_symbol=y,
        **_four_tank_kwargs(),
    )


@pytest.fixture(scope="module")
def mx_spec():
    """The four-tank from MX Functions with the numbers baked in."""
    x, u, w, y = ca.MX.sym("x", 4), ca.MX.sym("u", 2), ca.MX.sym("w", 2), ca.MX.sym("y", 2)
    f = ca.Function("f", [x, u, w], [_four_tank_rhs(x, u, w, PARAMS)])
    h = ca.Function("h", [x, u], [ca.mtimes(ca.DM([[1, 0, 0, 0], [0, 1, 0, 0]]), x)])
    gx, gu = _four_tank_closed_form(y, PARAMS)
    closed = (ca.Function("gx", [y], [gx]), ca.Function("gu", [y], [gu]))
    return spec_from_casadi(f, h, steady_state=closed, **_four_tank_kwargs())


def _samples(spec, count: int = 500) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(RNG_SEED)
    x = rng.uniform(spec.x_min, spec.x_max, (count, spec.n))
    u = rng.uniform(spec.u_min, spec.u_max, (count, spec.m))
    w = rng.uniform(-spec.w_bar, spec.w_bar, (count, spec.r))
    return x, u, w


def _assert_same(a: np.ndarray, b: np.ndarray, rtol: float = 1e-14) -> None:
    np.testing.assert_allclose(a, b, rtol=rtol, atol=0)


@pytest.mark.parametrize("which", ["sx_spec", "mx_spec"])
def test_the_four_tank_from_casadi_is_the_yaml_plant(which: str, request) -> None:
    spec = request.getfixturevalue(which)
    ref = load_spec(FOUR_TANK)
    assert (spec.n, spec.m, spec.r, spec.p) == (4, 2, 2, 2)
    for group in ("states", "inputs", "perturbations", "outputs"):
        assert getattr(spec, group) == getattr(ref, group), group
    for field in ("x_min", "x_max", "u_min", "u_max", "w_bar", "Q", "R", "T"):
        np.testing.assert_array_equal(getattr(spec, field), getattr(ref, field), err_msg=field)
    assert spec.horizon == ref.horizon
    d, e = spec.dynamics, ref.dynamics
    assert (d.kind, d.Ts, d.integrator, d.substeps) == (e.kind, e.Ts, e.integrator, e.substeps)
    assert spec.design.setpoints.grid == ref.design.setpoints.grid
    assert spec.design.lipschitz.method == ref.design.lipschitz.method
    np.testing.assert_array_equal(spec.scenario.x0, ref.scenario.x0)
    plant, ref_plant = build_plant(spec), build_plant(ref)
    x, u, w = _samples(ref)
    _assert_same(plant.step_many(x, u, w), ref_plant.step_many(x, u, w))
    _assert_same(plant.output_many(x, u), ref_plant.output_many(x, u))
    ys = np.random.default_rng(1).uniform(0.25, 1.3, (200, 2))
    for got, want in zip(plant.closed_form(ys.T), ref_plant.closed_form(ys.T), strict=True):
        _assert_same(np.asarray(got), np.asarray(want))


def test_symbolic_parameters_are_written_by_name(sx_spec) -> None:
    assert sx_spec.parameters == PARAMS
    assert "sqrt(2*g*h1)" in sx_spec.dynamics.rhs[0]
    assert "gamma_a" in sx_spec.dynamics.rhs[0]
    assert sx_spec.output_exprs == ("h1", "h2")


def _rhs_function(spec) -> ca.Function:
    """The spec's rhs texts parsed on their own (not through build_plant)."""
    x, u, w = ca.SX.sym("x", spec.n), ca.SX.sym("u", spec.m), ca.SX.sym("w", spec.r)
    syms: dict[str, Any] = {v.name: x[i] for i, v in enumerate(spec.states)}
    syms.update({v.name: u[i] for i, v in enumerate(spec.inputs)})
    syms.update({v.name: w[i] for i, v in enumerate(spec.perturbations)})
    syms.update(spec.parameters)
    for name, text in spec.definitions:
        syms[name] = parse_expression(text, syms)
    body = ca.vertcat(*[parse_expression(t, syms) for t in spec.dynamics.rhs])
    return ca.Function("rhs", [x, u, w], [body])


def test_the_yaml_text_parses_back_to_the_users_function(mx_spec) -> None:
    text = spec_to_yaml(mx_spec)
    assert text == mx_spec.to_yaml() == mx_spec.text
    assert text.startswith(HEADER)
    assert "- {name: h1, unit: m, description: level of tank 1}\n" in text  # as written by hand
    assert "    max: [1.36, 1.36, 1.3, 1.3]\n" in text
    again = parse_spec(text, source="again")
    assert again.dynamics.rhs == mx_spec.dynamics.rhs
    assert again.output_exprs == mx_spec.output_exprs
    assert again.sha256 == mx_spec.sha256
    xs, us, ws = ca.MX.sym("x", 4), ca.MX.sym("u", 2), ca.MX.sym("w", 2)
    user = ca.Function("user", [xs, us, ws], [_four_tank_rhs(xs, us, ws, PARAMS)])
    x, u, w = _samples(again)
    got = np.asarray(_rhs_function(again).map(len(x))(x.T, u.T, w.T))
    want = np.asarray(user.map(len(x))(x.T, u.T, w.T))
    _assert_same(got, want)


def _every_operation(x: Any, u: Any, w: Any) -> Any:
    """A discrete plant with every whitelisted operation, shared values and negative
    constants (CasADi writes some as sq, twice, inv, constpow)."""
    a, b = x[0], x[1]
    shared = ca.sin(a) * ca.cos(b) - 0.25
    return ca.vertcat(
        shared + ca.sqrt(a) * ca.exp(-b) + ca.log(a) + ca.log10(a + 1) + ca.tan(0.3 * b),
        shared * (ca.asin(0.5 * a) + ca.acos(0.5 * b) + ca.atan(a - b) + ca.atan2(a, -b))
        + ca.sinh(a)
        - ca.cosh(b)
        + ca.tanh(u[0])
        + ca.fabs(b - 1)
        + ca.fmin(a, b)
        + ca.fmax(a, u[0])
        + a**b
        + a**2
        + b**3.5
        + 2 * a
        + 1 / b
        - (-a)
        - 3.5e-300 * w[0]
        + a ** (-1.5)
        + (a * b) ** 2 * (1 + w[0]) / (a - -2),
    )


def _small_kwargs(**over: Any) -> dict[str, Any]:
    kw: dict[str, Any] = dict(
        name="small",
        states=["a", "b"],
        inputs=[{"name": "v", "unit": "V"}],
        perturbations=["d"],
        outputs=["y"],
        x_min=[0.5, 0.6],
        x_max=[1.5, 1.9],
        u_min=[-1.0],
        u_max=[1.0],
        w_bar=[0.1],
        mpc={"horizon": 3, "Q": 1.0, "R": 0.1, "T": 10.0},
        design={"setpoints": {"region": {"min": [0.6], "max": [1.4]}}},
    )
    kw.update(over)
    return kw


@pytest.mark.parametrize("kind", [ca.SX, ca.MX])
def test_a_discrete_plant_with_every_operation_is_exact(kind) -> None:
    x, u, w = kind.sym("x", 2), kind.sym("u"), kind.sym("w")
    f = _every_operation(x, u, w)
    spec = spec_from_casadi(
        f, x[0], symbols=(x, u, w), continuous=False, **_small_kwargs(states=["a", "b"])
    )
    assert spec.dynamics.kind == "discrete"
    assert [name for name, _ in spec.definitions] == ["t1"]  # the shared value
    again = parse_spec(spec_to_yaml(spec))
    plant = build_plant(again)
    user = ca.Function("user", [x, u, w], [f])
    xs, us, ws = _samples(again, 1000)
    want = np.asarray(user.map(len(xs))(xs.T, us.T, ws.T)).T
    _assert_same(plant.step_many(xs, us, ws), want)
    _assert_same(plant.output_many(xs, us)[:, 0], xs[:, 0])


def test_deep_and_long_expressions_become_definitions() -> None:
    x, u, w = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("w")
    acc = x[0]
    for k in range(300):  # nested 300 deep: beyond the parser's limit when inlined
        acc = ca.sin(acc) * (1 + 1e-3 * k * x[1]) + u * w
    spec = spec_from_casadi(
        ca.vertcat(acc, x[1]), x[0], symbols=(x, u, w), continuous=False, **_small_kwargs()
    )
    assert len(spec.definitions) >= 300 // MAX_INLINE_DEPTH
    plant = build_plant(parse_spec(spec_to_yaml(spec)))
    user = ca.Function("user", [x, u, w], [ca.vertcat(acc, x[1])])
    xs, us, ws = _samples(spec, 200)
    _assert_same(plant.step_many(xs, us, ws), np.asarray(user.map(200)(xs.T, us.T, ws.T)).T)


def _refused(**kw: Any) -> SpecError:
    f = kw.pop("f")
    h = kw.pop("h")
    with pytest.raises(SpecError) as info:
        spec_from_casadi(f, h, **_small_kwargs(**kw))
    err = info.value
    assert "\n" not in str(err)
    assert str(err).startswith("small: ")
    return err


X, U, W = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("w")
GOOD_F = ca.vertcat(-X[0] + U, -X[1] + W)
SYMS = (X, U, W)


def test_wrong_sizes_are_refused() -> None:
    err = _refused(f=ca.vertcat(GOOD_F, X[0]), h=X[0], symbols=SYMS, Ts=1.0)
    assert err.field == "dynamics.rhs" and "returns 3 value(s), expected 2" in err.message
    err = _refused(f=GOOD_F, h=X, symbols=SYMS, Ts=1.0)
    assert err.field == "outputs" and "returns 2 value(s), expected 1" in err.message
    fun = ca.Function("f", [X, U], [-X])
    err = _refused(f=fun, h=X[0], symbols=SYMS, Ts=1.0)
    assert "Function (x, u, w)" in err.message
    fun = ca.Function("f", [ca.SX.sym("x", 3), U, W], [ca.SX.zeros(2)])
    assert "has 3 entries, expected 2" in _refused(f=fun, h=X[0], Ts=1.0).message
    assert "give its symbols" in _refused(f=GOOD_F, h=X[0], Ts=1.0).message


@pytest.mark.parametrize(
    "over, field, words",
    [
        ({"x_max": [1.5, np.inf]}, "constraints.x.max[1]", "finite number, got inf"),
        ({"u_min": [np.nan]}, "constraints.u.min[0]", "finite number, got nan"),
        ({"x_min": [0.5, 2.0]}, "constraints.x", "empty box"),
        ({"x_min": [0.5]}, "constraints.x.min", "expected 2 numbers, got 1"),
        ({"w_bar": [-0.1]}, "perturbations[0].bound", ">= 0"),
        ({"states": ["a", "a"]}, "states[1].name", "already used"),
        ({"states": ["a", "2b"]}, "states[1].name", "not a valid name"),
        ({"inputs": ["sqrt"]}, "inputs[0].name", "reserved"),
        ({"Ts": None}, "dynamics.Ts", "required"),
        ({"continuous": False, "Ts": 1.0}, "dynamics.Ts", "only for continuous"),
        ({"parameters": {"k": np.inf}}, "parameters.k", "finite"),
        ({"mpc": {"horizon": 3, "Q": 1.0, "R": -1.0, "T": 1.0}}, "mpc.R", "positive definite"),
    ],
)
def test_bad_data_is_refused_by_the_yaml_validator(over, field, words) -> None:
    kw = {"f": GOOD_F, "h": X[0], "symbols": SYMS, "Ts": 1.0, **over}
    err = _refused(**kw)
    assert (err.field, words in err.message) == (field, True), str(err)


def test_operations_outside_the_grammar_are_named() -> None:
    err = _refused(f=ca.vertcat(ca.floor(X[0]), X[1]), h=X[0], symbols=SYMS, Ts=1.0)
    assert err.field == "dynamics.rhs" and "OP_FLOOR" in err.message and "sqrt" in err.message
    err = _refused(f=GOOD_F, h=ca.if_else(X[0] > 1, X[0], X[1]), symbols=SYMS, Ts=1.0)
    assert err.field == "outputs" and "h: " in err.message and "OP_" in err.message
    assert "OP_ERF" in _refused(f=GOOD_F, h=ca.erf(X[0]), symbols=SYMS, Ts=1.0).message


def test_non_finite_constants_free_symbols_and_perturbed_outputs_are_refused() -> None:
    err = _refused(f=ca.vertcat(np.inf * X[0], X[1]), h=X[0], symbols=SYMS, Ts=1.0)
    assert err.field == "dynamics.rhs" and "non-finite constant inf" in err.message
    k = ca.SX.sym("k")
    err = _refused(f=ca.vertcat(k * X[0], X[1]), h=X[0], symbols=SYMS, Ts=1.0)
    assert "'k'" in err.message and "parameters" in err.message
    err = _refused(f=GOOD_F, h=X[0] + W, symbols=SYMS, Ts=1.0)
    assert err.field == "outputs[0].expr" and "unknown name 'd'" in err.message  # as in YAML


def test_a_small_plant_from_casadi_designs_and_its_artifact_reparses(tmp_path) -> None:
    x, u, w, y = (ca.MX.sym(s) for s in ("x", "u", "w", "y"))
    f = ca.Function("f", [x, u, w], [-0.5 * ca.sqrt(x) + (1 + w) * u])
    h = ca.Function("h", [x, u], [x])
    spec = spec_from_casadi(
        f,
        h,
        name="tank",
        states=[{"name": "level", "unit": "m"}],
        inputs=[{"name": "q", "unit": "m/s"}],
        perturbations=[{"name": "w", "unit": "1"}],
        outputs=[{"name": "y", "unit": "m"}],
        x_min=[0.1],
        x_max=[2.0],
        u_min=[0.0],
        u_max=[1.0],
        w_bar=[0.02],
        Ts=0.5,
        time_unit="s",
        mpc={"horizon": 3, "Q": 1.0, "R": 0.1, "T": 10.0},
        design={
            "lipschitz": {"method": "sampled", "grid": 3, "random": 2000, "local_starts": 0},
            "terminal": {"zeta": [0.9], "lmi_grid": 5, "check_grid": 9, "rho_samples": 50},
            "setpoints": {"region": {"min": [0.2], "max": [1.8]}, "grid": 21},
        },
        steady_state=(ca.Function("gx", [y], [y]), ca.Function("gu", [y], [0.5 * ca.sqrt(y)])),
    )
    design, _ = design_all(spec)
    path = os.fspath(tmp_path / "tank.h5")
    save_design(path, design)
    back = load_design(path)
    assert back.spec.text == spec.text
    again = parse_spec(back.spec.text, source="artifact")
    assert again.dynamics.rhs == ("-0.5*sqrt(level) + (1 + w)*q",)
    assert again.steady_state.u == ("0.5*sqrt(y)",)
    ys = np.linspace(0.3, 1.7, 7)[:, None]
    xs, us = build_plant(again).closed_form(ys.T)
    x_next = build_plant(again).step_many(np.asarray(xs).T, np.asarray(us).T, np.zeros((7, 1)))
    np.testing.assert_allclose(x_next, ys, atol=1e-12)  # an equilibrium of the RK4 step


def _random_tree(rng: np.random.Generator, leaves: list[Any], depth: int) -> Any:
    """A random expression of the grammar's operations over ``leaves`` and constants."""
    if depth == 0 or rng.random() < 0.2:
        if rng.random() < 0.3:
            return float(rng.choice([-2.5, -1.0, 0.5, 2.0, 3.0, 1e-3, 7.25e5, 1.0 / 3.0]))
        return leaves[int(rng.integers(len(leaves)))]
    a = _random_tree(rng, leaves, depth - 1)
    b = _random_tree(rng, leaves, depth - 1)
    unary = [ca.sin, ca.cos, ca.atan, ca.tanh, lambda v: -v, lambda v: v**2, ca.fabs]
    positive = [ca.sqrt, ca.log, ca.exp, lambda v: v**1.5, lambda v: 1 / v]
    binary = [
        lambda p, q: p + q,
        lambda p, q: p - q,
        lambda p, q: p * q,
        lambda p, q: p / (1 + q**2),
        ca.fmin,
        ca.fmax,
        ca.atan2,
        lambda p, q: (1 + p**2) ** ca.sin(q),
    ]
    pick = rng.random()
    if pick < 0.3:
        return unary[int(rng.integers(len(unary)))](a)
    if pick < 0.45:  # an argument made positive first, as a model would
        return positive[int(rng.integers(len(positive)))](1.5 + ca.sin(a))
    return binary[int(rng.integers(len(binary)))](a, b)


@pytest.mark.parametrize("seed", range(4))
def test_random_expressions_parse_back_exactly(seed: int) -> None:
    """Random trees (shared leaves, nested precedence, negative constants) through the
    YAML text evaluate to the same floats as the CasADi graph they came from."""
    rng = np.random.default_rng(seed)
    x, u, w = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("w")
    leaves = [x[0], x[1], u, w]
    f = ca.vertcat(*[sum(_random_tree(rng, leaves, 6) for _ in range(12)) for _ in range(2)])
    spec = spec_from_casadi(f, x[0], symbols=(x, u, w), continuous=False, **_small_kwargs())
    plant = build_plant(parse_spec(spec_to_yaml(spec)))
    user = ca.Function("user", [x, u, w], [f])
    xs, us, ws = _samples(spec, 300)
    want = np.asarray(user.map(300)(xs.T, us.T, ws.T)).T
    assert np.isfinite(want).all()
    _assert_same(plant.step_many(xs, us, ws), want)


def test_lists_of_entries_and_mixed_kinds() -> None:
    spec = spec_from_casadi(
        [-X[0] + U, 2.5], X[0], symbols=SYMS, Ts=1.0, **_small_kwargs(name="lists")
    )
    assert spec.dynamics.rhs == ("v - a", "2.5")
    fx = ca.Function("h", [X, U], [X[1]])
    spec = spec_from_casadi(GOOD_F, fx, symbols=SYMS, Ts=1.0, **_small_kwargs())
    assert spec.output_exprs == ("b",)
    mx = ca.MX.sym("x", 2)
    err = _refused(f=ca.vertcat(mx[0], mx[1]), h=X[0], symbols=SYMS, Ts=1.0)
    assert err.field == "dynamics.rhs" and "of one kind" in err.message
