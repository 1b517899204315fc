"""A change of units is not a different plant: the pendulum with its rate in 1e-4 rad/s and
its torque in mN m (scales 1e4 and 1e3 apart from the angle, weights rescaled to match)
designs with no manual rescaling to the same K, P, L_x, ρ and Y_t, mapped by the units."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rnmpct_cli.design.pipeline import design_all
from rnmpct_cli.model.spec import parse_spec

PENDULUM = Path(__file__).parents[2] / "configs" / "pendulum.yaml"
T = np.diag([1.0, 1e4])  # x' = T x
TU = np.diag([1e3])  # u' = TU u


def _rescaled_text() -> str:
    """configs/pendulum.yaml rewritten by hand in the new units."""
    s = PENDULUM.read_text()
    for old, new in (
        ("name: pendulum\n", "name: pendulum_rescaled\n"),
        ("    th: om\n", "    th: om/1e4\n"),
        (
            "    om: -g/l*sin(th) - b0*(1 + w)/(m*l**2)*om + tau/(m*l**2)",
            "    om: 1e4*(-g/l*sin(th) - b0*(1 + w)/(m*l**2)*om/1e4 + tau/1e3/(m*l**2))",
        ),
        ("x: {min: [-1.5, -3.0], max: [1.5, 3.0]}", "x: {min: [-1.5, -3.0e4], max: [1.5, 3.0e4]}"),
        ("u: {min: [-6.0], max: [6.0]}", "u: {min: [-6.0e3], max: [6.0e3]}"),
        ("Q: [1.0, 0.1]", "Q: [1.0, 1.0e-9]"),  # Q' = T^-T Q T^-1
        ("R: [0.1]", "R: [1.0e-7]"),  # R' = TU^-T R TU^-1
        ("u: {tau: m*g*l*sin(y)}", "u: {tau: 1e3*m*g*l*sin(y)}"),
    ):
        assert old in s, old
        s = s.replace(old, new)
    return s


@pytest.fixture(scope="module")
def rescaled():
    design, _ = design_all(parse_spec(_rescaled_text()))
    return design


def test_the_design_maps_by_the_units(pendulum, rescaled) -> None:
    _, _, a, _ = pendulum
    b = rescaled
    Ti = np.linalg.inv(T)
    rel = 1e-4  # the LMI optimum moves by ~1e-6 relative between the two scalings
    assert b.gain.zeta == a.gain.zeta and b.N == a.N
    np.testing.assert_allclose(b.gain.K, TU @ a.gain.K @ Ti, rtol=rel)
    np.testing.assert_allclose(b.gain.P, Ti.T @ a.gain.P @ Ti, rtol=rel)
    # component-wise Lipschitz constants of x' = T x: L'_ij = t_i L_ij / t_j
    t = np.diag(T)
    np.testing.assert_allclose(b.lipschitz.L_x, a.lipschitz.L_x * t[:, None] / t[None, :], rtol=rel)
    np.testing.assert_allclose(b.tubes.F, a.tubes.F * t[None, :], rtol=rel, atol=1e-12)
    assert b.level.rho == pytest.approx(a.level.rho, rel=rel)
    # the output is the angle in both: the same Y_t
    np.testing.assert_allclose(
        np.sort(b.setpoints.polytope.vertices, axis=0),
        np.sort(a.setpoints.polytope.vertices, axis=0),
        rtol=rel,
        atol=1e-9,
    )
