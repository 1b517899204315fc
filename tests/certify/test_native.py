"""The compiled tape interpreter (rnmpct_cli.certify.native) against the numpy one."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from rnmpct_cli.certify.interval import IntervalEvaluator
from rnmpct_cli.certify.native import NATIVE_KINDS, NativeTape, check_function, native_library


def _graphs() -> dict[str, ca.Function]:
    x = ca.SX.sym("x", 3)
    a, b, c = x[0], x[1], x[2]
    return {
        "sqrt_div": ca.Function("f", [x], [ca.vertcat(ca.sqrt(a * b) / (c + 2.0), a / b - c)]),
        "tank": ca.Function(
            "g", [x], [ca.vertcat(0.3 * ca.sqrt(2 * 9.81 * a) - 0.1 * ca.sqrt(b), c * c * a)]
        ),
        "poly": ca.Function("h", [x], [ca.vertcat(a * b * c - 2 * a * b + c / 3.0, -a * (b - c))]),
        "cube": ca.Function("k", [x], [ca.vertcat(a * a * a - b, c / (a * a))]),
        "jac": ca.Function("j", [x], [ca.jacobian(ca.sqrt(a * b + c * c) / (1 + a * a), x)]),
        "exp": ca.Function("e", [x], [ca.vertcat(ca.exp(a) * b, ca.log(1 + c * c))]),
        "pow": ca.Function("p", [x], [ca.vertcat(a**2.5, ca.power(b, c))]),
        "check": check_function(),
    }


def _boxes(rng: np.random.Generator, n: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    c = rng.uniform(-2.0, 3.0, (n, k))
    r = rng.exponential(0.3, (n, k)) * (rng.random((n, k)) < 0.8)
    return c - r, c + r


@pytest.fixture(scope="module")
def dll():
    lib = native_library()
    if lib is None:
        pytest.skip("no C compiler: the numpy interpreter is used everywhere")
    return lib


@pytest.mark.parametrize("name", ["sqrt_div", "tank", "poly", "jac", "check"])
def test_native_is_bit_for_bit_the_numpy_interpreter(dll, name: str) -> None:
    ev = IntervalEvaluator(_graphs()[name])
    assert ev.native_steps() is not None
    rng = np.random.default_rng(7)
    lo, hi = _boxes(rng, 3000, ev.total_in)
    got = ev.evaluate_flat_detailed(lo, hi)
    want = ev.evaluate_flat_detailed(lo, hi, native=False)
    for g, w in [
        (got.lo, want.lo),
        (got.hi, want.hi),
        (got.domain, want.domain),
        (got.singular, want.singular),
    ]:
        assert g.shape == w.shape
        assert g.tobytes() == w.tobytes()
    # and the list-of-inputs entry point
    lo_l, hi_l, dom = ev.evaluate([lo], [hi], return_domain=True)
    assert np.concatenate(lo_l, axis=1).tobytes() == want.lo.tobytes()
    assert np.concatenate(hi_l, axis=1).tobytes() == want.hi.tobytes()
    assert np.array_equal(dom, want.domain.any(axis=1))


@pytest.mark.parametrize("name", ["sqrt_div", "tank", "poly", "jac", "exp", "pow", "cube"])
def test_enclosures_contain_sampled_values(name: str) -> None:
    fun = _graphs()[name]
    ev = IntervalEvaluator(fun)
    rng = np.random.default_rng(3)
    lo, hi = _boxes(rng, 200, ev.total_in)
    lo, hi = np.abs(lo) * 0.5 + 0.1, np.abs(lo) * 0.5 + 0.1 + (hi - lo)  # positive boxes
    res = ev.evaluate_flat_detailed(lo, hi)
    assert not res.domain.any()
    for _ in range(20):
        pts = lo + rng.random(lo.shape) * (hi - lo)
        vals = np.asarray(fun.map(pts.shape[0])(pts.T)).T.reshape(pts.shape[0], -1)
        assert (res.lo <= vals).all() and (vals <= res.hi).all()
    # tight: a point box gives an enclosure of a few ulps per operation
    pt = ev.evaluate_flat_detailed(lo, lo)
    v0 = np.asarray(fun.map(lo.shape[0])(lo.T)).T.reshape(lo.shape[0], -1)
    width = pt.hi - pt.lo
    assert (width <= 1e-9 * (1.0 + np.abs(v0))).all()


def test_library_functions_and_powers_keep_the_numpy_interpreter() -> None:
    g = _graphs()
    for name in ("exp", "pow", "cube"):
        assert IntervalEvaluator(g[name]).native_steps() is None
    steps = IntervalEvaluator(g["check"]).native_steps()
    assert steps is not None
    assert {s[0] for s in steps} <= NATIVE_KINDS
    # the self-check tape uses nearly every native rule
    assert len({s[0] for s in steps}) >= len(NATIVE_KINDS) - 1


def test_tape_arrays_match_the_evaluator(dll) -> None:
    ev = IntervalEvaluator(_graphs()["jac"])
    tape = NativeTape.of(ev)
    assert tape is not None
    assert tape.op.size == ev.n_instructions
    assert (tape.n_in, tape.n_out, tape.n_work) == (ev.total_in, ev.total_out, ev.n_work)
    # empty batches and one box
    out = tape.run(dll, np.zeros((0, 3)), np.zeros((0, 3)), True)
    assert out is not None and out[0].shape == (0, ev.total_out)
    lo = np.array([[0.5, 1.0, -0.2]])
    got = ev.evaluate_flat_detailed(lo, lo + 0.1)
    want = ev.evaluate_flat_detailed(lo, lo + 0.1, native=False)
    assert got.lo.tobytes() == want.lo.tobytes() and got.hi.tobytes() == want.hi.tobytes()
