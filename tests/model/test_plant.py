"""The discrete plant against a hand-written RK4, its Jacobians against finite differences,
and the steady-state maps against the hand-derived four-tank equilibrium."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import four_tank_steady_state

from rnmpct_cli.model.plant import build_plant, steady_state


def _rk4_numpy(x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    S, g, ga, gb = 0.06, 9.81, 0.3 + w[0], 0.4 + w[1]
    a = np.array([1.31e-4, 1.51e-4, 9.27e-5, 8.82e-5])

    def f(h: np.ndarray) -> np.ndarray:
        q = np.sqrt(2 * g * h)
        return np.array(
            [
                -a[0] / S * q[0] + a[2] / S * q[2] + ga / (3600 * S) * u[0],
                -a[1] / S * q[1] + a[3] / S * q[3] + gb / (3600 * S) * u[1],
                -a[2] / S * q[2] + (1 - gb) / (3600 * S) * u[1],
                -a[3] / S * q[3] + (1 - ga) / (3600 * S) * u[0],
            ]
        )

    h = 15.0
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_discrete_map_is_one_rk4_step(plant) -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.uniform(0.2, 1.3, 4)
        u = rng.uniform(0, 3.2, 2)
        w = rng.uniform(-0.005, 0.005, 2)
        np.testing.assert_allclose(plant.step(x, u, w), _rk4_numpy(x, u, w), rtol=1e-13)


def test_step_many_matches_step(plant) -> None:
    rng = np.random.default_rng(1)
    X, U, W = rng.uniform(0.3, 1.2, (7, 4)), rng.uniform(0, 3, (7, 2)), np.zeros((7, 2))
    many = plant.step_many(X, U, W)
    for i in range(7):
        np.testing.assert_allclose(many[i], plant.step(X[i], U[i], W[i]), rtol=1e-15)


def test_jacobians_match_finite_differences(plant) -> None:
    rng = np.random.default_rng(2)
    x, u, w = rng.uniform(0.3, 1.2, 4), rng.uniform(0.5, 3, 2), rng.uniform(-0.005, 0.005, 2)
    fx, fu, fw = (np.asarray(v) for v in plant.jac(x, u, w))
    for M, which in ((fx, 0), (fu, 1), (fw, 2)):
        args = [x, u, w]
        for j in range(args[which].size):
            h = 1e-6
            ap, am = [a.copy() for a in args], [a.copy() for a in args]
            ap[which][j] += h
            am[which][j] -= h
            fd = (plant.step(*ap) - plant.step(*am)) / (2 * h)
            np.testing.assert_allclose(M[:, j], fd, rtol=1e-6, atol=1e-9)


def test_closed_form_steady_state_matches_hand_derivation(plant) -> None:
    ys = np.array([[0.65, 0.65], [0.35, 0.35], [0.9, 0.75], [0.6, 0.75]])
    ss = steady_state(plant, ys)
    x, q = four_tank_steady_state(ys)
    assert ss.ok.all()
    np.testing.assert_allclose(ss.x, x, rtol=1e-12)
    np.testing.assert_allclose(ss.u, q, rtol=1e-12)
    # and it is a fixed point of the discrete map
    np.testing.assert_allclose(plant.step_many(ss.x, ss.u, np.zeros((4, 2))), ss.x, atol=1e-14)


def test_newton_steady_state_without_closed_form(spec) -> None:
    bare = build_plant(replace(spec, steady_state=None))
    assert bare.closed_form is None
    ys = np.random.default_rng(3).uniform(0.4, 1.0, (50, 2))
    x, q = four_tank_steady_state(ys)
    feasible = (q > 0).all(axis=1) & (x <= 1.3).all(axis=1)
    ss = steady_state(bare, ys[feasible])
    assert ss.ok.all()
    np.testing.assert_allclose(ss.x, x[feasible], atol=1e-8)
    np.testing.assert_allclose(ss.u, q[feasible], atol=1e-7)


def test_a_repeated_steady_state_query_is_answered_from_the_cache(spec, monkeypatch) -> None:
    from rnmpct_cli.model import plant as plant_module

    bare = build_plant(replace(spec, steady_state=None))
    ys = np.random.default_rng(4).uniform(0.5, 0.9, (12, 2))
    first = steady_state(bare, ys)
    calls: list[int] = []
    newton = plant_module._newton_steady_state
    monkeypatch.setattr(
        plant_module,
        "_newton_steady_state",
        lambda p, y, tol: calls.append(y.shape[0]) or newton(p, y, tol=tol),
    )
    first.x[:] = np.nan  # the caller's copy: the cache keeps its own
    again = steady_state(bare, ys)
    assert calls == []
    x, q = four_tank_steady_state(ys)
    np.testing.assert_allclose(again.x, x, atol=1e-8)
    np.testing.assert_allclose(again.u, q, atol=1e-7)
    # another grid, or another tolerance, is solved anew; a new plant has its own cache
    steady_state(bare, ys[:5])
    steady_state(bare, ys, tol=1e-9)
    steady_state(build_plant(replace(spec, steady_state=None)), ys)
    assert calls == [5, 12, 12]
    for k in range(plant_module.STEADY_CACHE_SIZE + 3):
        steady_state(bare, ys[: 1 + k % 12] + 1e-3 * k)
    assert len(bare.steady_cache) == plant_module.STEADY_CACHE_SIZE


def test_linearise_matches_jac(plant) -> None:
    x = np.array([[0.6, 0.6, 0.6, 0.6], [0.4, 0.8, 0.5, 0.9]])
    u = np.array([[1.5, 2.0], [1.0, 3.0]])
    A, B = plant.linearise(x, u)
    for i in range(2):
        fx, fu, _ = plant.jac(x[i], u[i], [0, 0])
        np.testing.assert_allclose(A[i], np.asarray(fx), rtol=1e-14)
        np.testing.assert_allclose(B[i], np.asarray(fu), rtol=1e-14)


def test_linearise_at_no_point_is_empty(plant) -> None:
    A, B = plant.linearise(np.zeros((0, plant.n)), np.zeros((0, plant.m)))
    assert A.shape == (0, plant.n, plant.n) and B.shape == (0, plant.n, plant.m)


LINEAR_SPEC = """
name: decay
states: [{name: x, unit: "1"}]
inputs: [{name: u, unit: "1"}]
perturbations: [{name: w, unit: "1", bound: 0.1}]
outputs: [{name: y, unit: "1", expr: x}]
parameters: {a: 6.0}
dynamics: {type: continuous, integrator: rk4, Ts: 0.5, substeps: 1, rhs: {x: -a*x + u + w}}
constraints: {x: {min: [-1], max: [1]}, u: {min: [-1], max: [1]}}
mpc: {horizon: 2, Q: [1], R: [1], T: [10]}
design: {setpoints: {region: {min: [-0.5], max: [0.5]}}}
"""


def _rk4_growth(z: float) -> float:
    """The RK4 amplification of dx/dt = λx over one step, z = λh."""
    return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24


def test_discretisation_error_is_the_refinement_difference_of_rk4() -> None:
    """dx/dt = −a x + u + w: with c = (u + w)/a, x⁺ − c = G(z)(x − c), so the difference of
    one and two RK4 steps is |G(−aTs) − G(−aTs/2)²| |x − c| at the reported sample."""
    from rnmpct_cli.model.plant import discretisation_error
    from rnmpct_cli.model.spec import parse_spec

    spec = parse_spec(LINEAR_SPEC)
    chk = discretisation_error(spec, samples=500, tolerance=0.01)
    a, Ts = 6.0, 0.5
    c = (chk.u[0] + chk.w[0]) / a
    by_hand = abs(_rk4_growth(-a * Ts) - _rk4_growth(-a * Ts / 2) ** 2) * abs(chk.x[0] - c)
    assert chk.error == pytest.approx(by_hand, rel=1e-9)  # half-width of X is 1
    assert chk.error > 0.1 and chk.substeps == 1
    # the suggestion is the first doubling below the tolerance, over the box (|x − c| ≤ 1.3)
    for s in (2, 4, 8, 16, 32, 64):
        z = -a * Ts / s
        if abs(_rk4_growth(z) ** s - _rk4_growth(z / 2) ** (2 * s)) * 1.34 <= 0.01:
            break
    fine = discretisation_error(replace(spec, dynamics=replace(spec.dynamics, substeps=s)))
    assert chk.suggested <= s and fine.error <= 0.01
    assert (
        discretisation_error(replace(spec, dynamics=replace(spec.dynamics, kind="discrete")))
        is None
    )


def test_the_shipped_plants_integrate_accurately(spec) -> None:
    from rnmpct_cli.model.plant import discretisation_error

    chk = discretisation_error(spec)
    assert chk.error < 1e-4 and chk.suggested == spec.dynamics.substeps


def _three_branch_spec():
    from rnmpct_cli.model.spec import load_spec

    return load_spec(Path(__file__).parents[1] / "data" / "three_branches.yaml")


def test_the_admissible_branch_is_found_from_a_poor_guess() -> None:
    """x³ − 3x = z = u = y has three equilibria for |y| < 2; X keeps x in [1, 2.5], where
    only the largest root lies. Newton from the guess x = −1.6 lands on the smallest root;
    the multi-start returns the admissible one, equal to the largest real root of the cubic."""
    from rnmpct_cli.model.plant import equilibrium_branches

    spec = _three_branch_spec()
    plant = build_plant(spec)
    ys = np.linspace(-1.5, 1.5, 31)[:, None]
    ss = steady_state(plant, ys)
    assert ss.ok.all()
    for y, x, u in zip(ys[:, 0], ss.x, ss.u, strict=True):
        roots = np.roots([1.0, 0.0, -3.0, -y])
        largest = max(r.real for r in roots if abs(r.imag) < 1e-9)
        assert x[0] == pytest.approx(largest, abs=1e-8)
        assert x[1] == pytest.approx(y, abs=1e-10) and u[0] == pytest.approx(y, abs=1e-10)
    branches = equilibrium_branches(plant, np.array([0.5]))
    want = np.sort(np.roots([1.0, 0.0, -3.0, -0.5]).real)
    assert branches.shape == (3, 3)
    np.testing.assert_allclose(np.sort(branches[:, 0]), want, atol=1e-8)
    assert 1.0 <= branches[0, 0] <= 2.5  # the admissible branch first
