"""The split rule of failing guards and the naming of the first failing instruction."""

from __future__ import annotations

import casadi as ca
import numpy as np

from rnmpct_cli.certify.guards import DomainGuards, FailureKind, first_failure


def _fun() -> ca.Function:
    z = ca.SX.sym("z", 3)
    # z0 is the widest coordinate, but only z1 drives the square root below 0
    return ca.Function("f", [z], [ca.sqrt(z[1] - 0.5) * z[0] + 1 / (z[2] + 2)])


def test_the_split_goes_to_the_variable_of_the_failing_guard() -> None:
    f = _fun()
    guards = DomainGuards(f)
    lo = np.array([[0.0, 0.0, 0.0], [0.0, 0.6, 0.0]])
    hi = np.array([[100.0, 1.0, 1.0], [100.0, 1.0, 1.0]])
    dims = guards.split_dims(lo, hi, np.ones_like(lo, dtype=bool))
    assert dims[0] == 1  # sqrt(z1 - 0.5) fails on z1 in [0, 1]
    assert dims[1] == -1  # no guard fails: the caller's rule applies


def test_first_failure_names_the_square_root_and_its_operand() -> None:
    f = _fun()
    fail = first_failure(f, np.array([0.0, 0.0, 0.0]), np.array([100.0, 1.0, 1.0]))
    assert fail is not None
    assert fail.operation == "OP_SQRT" and fail.kind is FailureKind.DOMAIN
    assert "z_1" in fail.operand and fail.operand_lo < 0.0 < fail.operand_hi
    text = fail.describe(["a", "b", "c"])
    assert "sqrt" in text and "(b-0.5)" in text and "nan" not in text
    assert first_failure(f, np.array([0.0, 0.6, 0.0]), np.array([100.0, 1.0, 1.0])) is None


def test_first_failure_names_a_pole() -> None:
    z = ca.SX.sym("z", 1)
    f = ca.Function("f", [z], [1 / (z[0] - 1)])
    fail = first_failure(f, np.array([0.0]), np.array([2.0]))
    assert fail is not None and fail.kind is FailureKind.POLE
    assert fail.operation in ("OP_DIV", "OP_INV") and fail.operand_lo < 0.0 < fail.operand_hi
    assert "(x-1)" in fail.describe(["x"])
