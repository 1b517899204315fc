"""The compiled affine ∩ natural interpreter (rnmpct_cli.certify.native_affine) against the
numpy one (rnmpct_cli.certify.affine)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from rnmpct_cli.certify import affine, native, native_affine
from rnmpct_cli.certify import interval as iv
from rnmpct_cli.certify.affine import AffineEvaluator
from rnmpct_cli.certify.interval import IntervalEvaluator
from rnmpct_cli.certify.native_affine import (
    AffineTape,
    affine_check_function,
    affine_libm_check_function,
    affine_library,
    check_boxes,
)


@pytest.fixture(scope="module")
def dll():
    lib = affine_library()
    if lib is None:
        pytest.skip("no C compiler: the numpy affine interpreter is used everywhere")
    return lib


def _rk4_step() -> ca.Function:
    """One RK4 step of a Haldane-law substrate balance and its gradient (long dependent
    chains: the affine forms matter)."""
    z = ca.SX.sym("z", 3)
    x, s, d = z[0], z[1], z[2]

    def rhs(s_: ca.SX) -> ca.SX:
        return d * (20.0 - s_) - 0.48 * s_ / (1.2 + s_ + s_**2 / 22.0) * x / 0.4

    h = 0.25
    k1 = rhs(s)
    k2 = rhs(s + h / 2 * k1)
    k3 = rhs(s + h / 2 * k2)
    k4 = rhs(s + h * k3)
    step = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("rk4", [z], [ca.vertcat(step, ca.gradient(step, z))])


def _wide_sum(k: int) -> ca.Function:
    """A function of ``k`` inputs whose every result has a linear part of ``k`` terms (the
    pairwise sums of numpy above 8 and above 128 terms)."""
    x = ca.SX.sym("x", k)
    s = ca.sum1(x * np.linspace(-1.0, 2.0, k))
    return ca.Function("wide", [x], [ca.vertcat(s * s - x[0], ca.sqrt(s * s + 1.0) / (s + 9e3))])


def _exact(got, want) -> bool:
    return all(
        np.array_equal(np.asarray(g).view(np.uint8), np.asarray(w).view(np.uint8))
        for g, w in zip(got, want, strict=True)
    )


def _both(ev: AffineEvaluator, lo: np.ndarray, hi: np.ndarray):
    c = ev.evaluate_flat_detailed(lo, hi)
    p = ev.evaluate_flat_detailed(lo, hi, native=False)
    return (c.lo, c.hi, c.domain, c.singular), (p.lo, p.hi, p.domain, p.singular)


@pytest.mark.parametrize(
    ("name", "n"),
    [("check", 1), ("check", 7), ("check", 400), ("rk4", 300), ("wide9", 50), ("wide140", 20)],
)
def test_c_is_bit_for_bit_the_numpy_affine_interpreter(dll, name: str, n: int) -> None:
    fun = {
        "check": affine_check_function,
        "rk4": _rk4_step,
        "wide9": lambda: _wide_sum(9),
        "wide140": lambda: _wide_sum(140),
    }[name]()
    ev = AffineEvaluator(fun)
    assert ev._native is not None  # runs in C
    for seed in range(3):
        lo, hi = check_boxes(np.random.default_rng(100 * seed + n), n, ev.d)
        got, want = _both(ev, lo, hi)
        assert _exact(got, want)


def test_the_check_tape_uses_every_correctly_rounded_rule_and_its_flags(dll) -> None:
    ev = AffineEvaluator(affine_check_function())
    names = {s[0] for s in ev.tape.native_steps()}
    crounded = native.NATIVE_KINDS - native.LIBM_KINDS - {"assign"}
    assert crounded <= names
    lo, hi = check_boxes(np.random.default_rng(5), 2000, ev.d)
    got, want = _both(ev, lo, hi)
    # the boxes reach the poles and the domain edges: the flags are exercised, and equal
    assert want[2].any() and want[3].any() and want[2].all(axis=0).any()
    assert _exact(got, want)
    # and the affine forms tighten some enclosures beyond the natural ones
    nat = IntervalEvaluator(affine_check_function()).evaluate_flat_detailed(lo, hi)
    assert ((got[0] > nat.lo) | (got[1] < nat.hi)).any()
    assert (got[0] >= nat.lo).all() and (got[1] <= nat.hi).all()


def test_c_encloses_sampled_values_of_the_rk4_step_and_tightens_it(dll) -> None:
    fun = _rk4_step()
    ev = AffineEvaluator(fun)
    rng = np.random.default_rng(3)
    c = np.column_stack(
        [rng.uniform(0.5, 3.0, 64), rng.uniform(0.5, 10.0, 64), rng.uniform(0.05, 0.5, 64)]
    )
    lo, hi = c * (1 - 0.01), c * (1 + 0.01)
    r = ev.evaluate_flat_detailed(lo, hi)
    pts = lo[:, None, :] + rng.random((64, 50, 3)) * (hi - lo)[:, None, :]
    vals = np.asarray(fun(pts.reshape(-1, 3).T)).reshape(4, 64, 50)
    assert (r.lo.T[:, :, None] <= vals).all() and (vals <= r.hi.T[:, :, None]).all()
    nat = IntervalEvaluator(fun).evaluate_flat_detailed(lo, hi)
    assert ((r.hi - r.lo) < 0.5 * (nat.hi - nat.lo)).mean() > 0.5


def test_libm_rules_agree_with_numpy_and_contain_sampled_points(dll) -> None:
    fun = affine_libm_check_function()
    ev = AffineEvaluator(fun)
    assert native_affine.affine_libm_ok()
    assert ev._native is not None
    names = {s[0] for s in ev.tape.native_steps()}
    assert native.LIBM_KINDS <= names
    rng = np.random.default_rng(11)
    lo, hi = check_boxes(rng, 1000, ev.d)
    got, want = _both(ev, lo, hi)
    assert native.libm_agrees(got, want)
    assert native._contains_points(fun, got, lo, hi, rng)
    # narrow boxes, where the linearisations are used: sampled points and the centres inside
    c = rng.uniform(0.2, 2.0, (300, 3))
    lo, hi = c - 1e-3, c + 1e-3
    got, _ = _both(ev, lo, hi)
    assert np.isfinite(got[0]).all() and native._contains_points(fun, got, lo, hi, rng)
    vals = np.asarray(fun(c.T)).T
    assert ((got[0] <= vals) & (vals <= got[1])).all()


def test_without_the_library_the_numpy_interpreter_gives_the_same_values(dll, monkeypatch) -> None:
    fun = _rk4_step()
    lo, hi = check_boxes(np.random.default_rng(8), 200, 3)
    with_c = AffineEvaluator(fun).evaluate_flat_detailed(lo, hi)
    monkeypatch.setattr(affine, "affine_library", lambda: None)
    ev = AffineEvaluator(fun)
    assert ev._native is None
    without = ev.evaluate_flat_detailed(lo, hi)
    assert _exact(
        (with_c.lo, with_c.hi, with_c.domain, with_c.singular),
        (without.lo, without.hi, without.domain, without.singular),
    )


def test_no_compiler_means_no_library(monkeypatch) -> None:
    monkeypatch.setattr(native_affine, "c_compiler", lambda: None)
    native_affine.affine_library.cache_clear()
    try:
        assert native_affine.affine_library() is None
        assert AffineEvaluator(_rk4_step())._native is None
    finally:
        native_affine.affine_library.cache_clear()


class _ZeroKernel:
    """A stand-in library whose kernel returns without writing: all zeros."""

    @staticmethod
    def rnmpct_affine_run(*args: object) -> int:
        return 0


def test_a_wrong_kernel_fails_the_load_checks(dll) -> None:
    assert native_affine._exact_check(dll)
    assert not native_affine._exact_check(_ZeroKernel())  # type: ignore[arg-type]
    assert not native_affine._libm_check(_ZeroKernel())  # type: ignore[arg-type]


def test_a_failed_libm_check_keeps_only_library_tapes_in_numpy(dll, monkeypatch) -> None:
    monkeypatch.setattr(native_affine, "affine_libm_ok", lambda: False)
    libm = IntervalEvaluator(affine_libm_check_function())
    assert AffineTape.of(libm) is None
    assert AffineTape.of(libm, gate=False) is not None
    assert AffineTape.of(IntervalEvaluator(_rk4_step())) is not None


def test_tapes_without_a_c_rule_keep_numpy(dll) -> None:
    z = ca.SX.sym("z", 2)
    fun = ca.Function("t", [z], [ca.vertcat(ca.tanh(z[0]) * z[1], z[0] * z[1])])
    ev = AffineEvaluator(fun)
    assert ev._native is None
    lo, hi = check_boxes(np.random.default_rng(2), 50, 2)
    got, want = _both(ev, lo, hi)
    assert _exact(got, want)


def test_an_assignment_in_the_tape_is_bit_for_bit_numpy(dll) -> None:
    # CasADi rarely emits OP_ASSIGN for SX graphs: insert one (in place, and into a fresh
    # slot read later) after every product of a small tape
    z = ca.SX.sym("z", 3)
    fun = ca.Function("a", [z], [ca.vertcat(z[0] * z[1] + z[2], (z[0] - z[2]) * z[1] * z[0])])
    ev = AffineEvaluator(fun)
    tape = ev.tape
    steps = []
    extra = tape.n_work
    for st in tape._steps:
        steps.append(st)
        if st[0] == iv._S_BINARY:
            o = st[2]
            steps.append((iv._S_ASSIGN, None, extra, o, -1, 0.0, np.array(0.0), ca.OP_ASSIGN, None))
            steps.append((iv._S_ASSIGN, None, o, extra, -1, 0.0, np.array(0.0), ca.OP_ASSIGN, None))
    tape._steps = steps
    tape.n_work = extra + 1
    assert "assign" in {s[0] for s in tape.native_steps()}
    assert ev._native is not None
    lo, hi = check_boxes(np.random.default_rng(4), 300, 3)
    got, want = _both(ev, lo, hi)
    assert _exact(got, want)
