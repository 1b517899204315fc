"""The compiled tape interpreter (rnmpct_cli.certify.native) against the numpy one."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from rnmpct_cli.certify import interval as iv
from rnmpct_cli.certify import native
from rnmpct_cli.certify.interval import IntervalEvaluator
from rnmpct_cli.certify.native import (
    LIBM_KINDS,
    LIBM_ULPS,
    NATIVE_KINDS,
    NativeTape,
    check_function,
    libm_agrees,
    libm_check_function,
    native_library,
    ulp_distance,
)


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


def test_library_functions_and_powers_run_in_c_tanh_keeps_numpy() -> None:
    g = _graphs()
    for name in ("exp", "pow", "cube"):
        steps = IntervalEvaluator(g[name]).native_steps()
        assert steps is not None and {s[0] for s in steps} & LIBM_KINDS
    x = ca.SX.sym("x", 2)
    assert IntervalEvaluator(ca.Function("t", [x], [ca.tanh(x[0]) * x[1]])).native_steps() is None
    steps = IntervalEvaluator(g["check"]).native_steps()
    assert steps is not None
    assert {s[0] for s in steps} <= NATIVE_KINDS - LIBM_KINDS
    # the self-check tapes use nearly every native rule, the second every libm rule
    assert len({s[0] for s in steps}) >= len(NATIVE_KINDS - LIBM_KINDS) - 1
    libm = IntervalEvaluator(libm_check_function()).native_steps()
    assert libm is not None and LIBM_KINDS - {"powc"} <= {s[0] for s in libm}
    assert "powc" in {s[0] for s in libm}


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


# ---- the library-function rules (exp, log, powers) -----------------------------------

_X = ca.SX.sym("x", 2)
#: one op per tape: (CasADi expression of x = (a, b), numpy point function, its domain)
_LIBM_OPS = {
    "exp": (ca.exp(_X[0]), lambda a, b: np.exp(a), lambda a, b: np.isfinite(a)),
    "log": (ca.log(_X[0]), lambda a, b: np.log(a), lambda a, b: a > 0),
    "powi3": (_X[0] ** 3, lambda a, b: np.power(a, 3.0), lambda a, b: np.isfinite(a)),
    "powi4": (
        _X[0] * _X[0] * _X[0] * _X[0],
        lambda a, b: np.power(a, 4.0),
        lambda a, b: np.isfinite(a),
    ),
    "powi7": (_X[0] ** 7, lambda a, b: np.power(a, 7.0), lambda a, b: np.isfinite(a)),
    "powneg3": (_X[0] ** -3, lambda a, b: np.power(a, -3.0), lambda a, b: a != 0),
    "powc2.5": (_X[0] ** 2.5, lambda a, b: np.power(a, 2.5), lambda a, b: a >= 0),
    "powc-1.5": (_X[0] ** -1.5, lambda a, b: np.power(a, -1.5), lambda a, b: a > 0),
    "pow": (ca.power(_X[0], _X[1]), lambda a, b: np.power(a, b), lambda a, b: a > 0),
    "sin": (ca.sin(_X[0]), lambda a, b: np.sin(a), lambda a, b: np.isfinite(a)),
    "cos": (ca.cos(_X[0]), lambda a, b: np.cos(a), lambda a, b: np.isfinite(a)),
    "sincos": (
        ca.sin(3.0 * _X[0]) * ca.cos(_X[1]),
        lambda a, b: np.sin(3.0 * a) * np.cos(b),
        lambda a, b: np.isfinite(a) & np.isfinite(b),
    ),
}


def _op_boxes(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Boxes of a few decades, some crossing zero, some points, some wide."""
    c = rng.choice([-1.0, 1.0], (n, 2)) * 10.0 ** rng.uniform(-3.0, 0.7, (n, 2))
    r = np.abs(c) * 10.0 ** rng.uniform(-6.0, 0.5, (n, 2)) * (rng.random((n, 2)) < 0.9)
    return c - r, c + r


@pytest.mark.parametrize("name", sorted(_LIBM_OPS))
def test_libm_rule_contains_numpy_and_exact_values_at_points_of_the_box(dll, name) -> None:
    expr, point, domain = _LIBM_OPS[name]
    ev = IntervalEvaluator(ca.Function("op", [_X], [expr]))
    steps = ev.native_steps()
    assert steps is not None and {s[0] for s in steps} & LIBM_KINDS
    rng = np.random.default_rng(11)
    lo, hi = _op_boxes(rng, 4000)
    res = ev.evaluate_flat_detailed(lo, hi)  # the C interpreter (dll is there)
    assert ev._native is not None
    checked = 0
    for t in [0.0, 1.0, *rng.random(6)]:
        pts = np.clip(lo + t * (hi - lo), lo, hi)  # rounding may leave the box
        a, b = pts[:, 0], pts[:, 1]
        with np.errstate(all="ignore"):
            v = point(a, b)
        ok = domain(a, b) & np.isfinite(v)
        assert not res.domain[ok & (lo[:, 0] > 0), 0].any()  # flags only leaving the domain
        inside = (res.lo[:, 0] <= v) & (v <= res.hi[:, 0])
        assert inside[ok].all(), name
        checked += int(ok.sum())
    assert checked > 4000
    # the exact values (mpmath, 40 digits) at the box corners inside the domain
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 40
    fns = {
        "exp": lambda a, b: mp.exp(a),
        "log": lambda a, b: mp.log(a),
        "powi3": lambda a, b: a**3,
        "powi4": lambda a, b: a**4,
        "powi7": lambda a, b: a**7,
        "powneg3": lambda a, b: a**-3,
        "powc2.5": lambda a, b: a ** mp.mpf(2.5),
        "powc-1.5": lambda a, b: a ** mp.mpf(-1.5),
        "pow": lambda a, b: mp.power(a, b),
        "sin": lambda a, b: mp.sin(a),
        "cos": lambda a, b: mp.cos(a),
        "sincos": lambda a, b: mp.sin(3 * a) * mp.cos(b),
    }
    for i in range(0, 4000, 40):
        for a, b in ((lo[i, 0], lo[i, 1]), (hi[i, 0], hi[i, 1]), (lo[i, 0], hi[i, 1])):
            if not domain(np.float64(a), np.float64(b)):
                continue
            exact = fns[name](mp.mpf(float(a)), mp.mpf(float(b)))
            assert mp.mpf(float(res.lo[i, 0])) <= exact <= mp.mpf(float(res.hi[i, 0])), name


@pytest.mark.parametrize("name", sorted(_LIBM_OPS))
def test_libm_rule_flags_and_bounds_agree_with_the_numpy_interpreter(dll, name) -> None:
    expr = _LIBM_OPS[name][0]
    ev = IntervalEvaluator(ca.Function("op", [_X], [expr]))
    rng = np.random.default_rng(5)
    lo, hi = _op_boxes(rng, 3000)
    got = ev.evaluate_flat_detailed(lo, hi)
    want = ev.evaluate_flat_detailed(lo, hi, native=False)
    assert np.array_equal(got.domain, want.domain)
    assert np.array_equal(got.singular, want.singular)
    assert (ulp_distance(got.lo, want.lo) <= LIBM_ULPS).all()
    assert (ulp_distance(got.hi, want.hi) <= LIBM_ULPS).all()
    assert libm_agrees(
        (got.lo, got.hi, got.domain, got.singular),
        (want.lo, want.hi, want.domain, want.singular),
    )


def test_libm_domain_errors_are_flagged_as_in_numpy(dll) -> None:
    cases = [  # (name, box of a, box of b, domain flag, singular flag)
        ("log", (-1.0, 2.0), (0.0, 0.0), True, True),
        ("log", (0.0, 2.0), (0.0, 0.0), True, True),
        ("log", (0.5, 2.0), (0.0, 0.0), False, False),
        ("powc2.5", (-1.0, 1.0), (0.0, 0.0), True, False),
        ("powc2.5", (0.0, 1.0), (0.0, 0.0), False, False),
        ("powc-1.5", (0.0, 1.0), (0.0, 0.0), True, True),
        ("powc-1.5", (0.5, 1.0), (0.0, 0.0), False, False),
        ("pow", (-1.0, 2.0), (1.0, 2.0), True, True),
        ("pow", (0.0, 2.0), (1.0, 2.0), False, True),
        ("pow", (0.5, 2.0), (-1.0, 2.0), False, False),
        ("powneg3", (-1.0, 1.0), (0.0, 0.0), False, True),
        ("exp", (-800.0, 800.0), (0.0, 0.0), False, False),
    ]
    for name, (al, ah), (bl, bh), dom, sing in cases:
        ev = IntervalEvaluator(ca.Function("op", [_X], [_LIBM_OPS[name][0]]))
        lo, hi = np.array([[al, bl]]), np.array([[ah, bh]])
        got = ev.evaluate_flat_detailed(lo, hi)
        want = ev.evaluate_flat_detailed(lo, hi, native=False)
        assert bool(got.domain[0, 0]) is dom, (name, al, ah)
        assert bool(got.singular[0, 0]) is sing, (name, al, ah)
        assert got.domain.tobytes() == want.domain.tobytes()
        assert got.singular.tobytes() == want.singular.tobytes()
        assert got.lo[0, 0] <= got.hi[0, 0]
    # exp over [-800, 800]: [0, inf]; log of [0, 2]: lower bound -inf
    ev = IntervalEvaluator(ca.Function("e", [_X], [ca.exp(_X[0]), ca.log(_X[1])]))
    out = ev.evaluate_flat_detailed(np.array([[-800.0, 0.0]]), np.array([[800.0, 2.0]]))
    assert out.lo[0, 0] == 0.0 and out.hi[0, 0] == np.inf and out.lo[0, 1] == -np.inf


def test_constant_integer_exponents_match_the_numpy_rule(dll) -> None:
    """The integer branches of the powc rule (CasADi turns integer exponents into sq, mul
    and inv, so only a hand-made tape reaches them) against interval._powc."""
    cs = [0.0, 1.0, 2.0, 3.0, 4.0, -1.0, -2.0, -3.0, 2.5, -1.5, 0.5]
    k = len(cs)
    names = ["input", *["powc"] * k, *["output"] * k]
    codes = {n: i for i, n in enumerate(native._OPCODE_NAMES)}
    op = np.array([codes[n] for n in names], dtype=np.int32)
    out = np.array([0, *range(1, k + 1), *range(k)], dtype=np.int32)
    a = np.array([0, *[0] * k, *range(1, k + 1)], dtype=np.int32)
    b = np.full(op.size, -1, dtype=np.int32)
    c = np.array([0.0, *cs, *[0.0] * k])
    tape = NativeTape(op, out, a, b, c, k + 1, 1, k)
    rng = np.random.default_rng(2)
    lo, hi = _op_boxes(rng, 2000)
    lo, hi = lo[:, :1], hi[:, :1]
    got = tape.run(dll, lo, hi, True)
    assert got is not None
    glo, ghi, gdom, gsing = got
    with np.errstate(all="ignore"):
        for j, cj in enumerate(cs):
            wl, wh, wv = iv._powc(lo[:, 0], hi[:, 0], cj)
            wdom = np.zeros(lo.shape[0], bool) if wv is None else wv
            assert np.array_equal(gdom[:, j], wdom), cj
            wsing = (lo[:, 0] <= 0) & (hi[:, 0] >= 0) if cj < 0 else np.zeros_like(wdom)
            assert np.array_equal(gsing[:, j], wsing), cj
            assert (
                ulp_distance(glo[:, j], np.broadcast_to(wl, glo[:, j].shape)) <= LIBM_ULPS
            ).all()
            assert (
                ulp_distance(ghi[:, j], np.broadcast_to(wh, ghi[:, j].shape)) <= LIBM_ULPS
            ).all()
            for t in (0.0, 0.3, 1.0):
                x = np.clip(lo[:, 0] + t * (hi[:, 0] - lo[:, 0]), lo[:, 0], hi[:, 0])
                v = np.power(x, cj)
                ok = np.isfinite(v) & ~gdom[:, j]
                assert ((glo[ok, j] <= v[ok]) & (v[ok] <= ghi[ok, j])).all(), cj


def test_libm_tapes_are_deterministic_across_runs_and_threads(dll) -> None:
    from concurrent.futures import ThreadPoolExecutor

    ev = IntervalEvaluator(libm_check_function())
    rng = np.random.default_rng(9)
    lo, hi = _boxes(rng, 5000, ev.total_in)
    first = ev.evaluate_flat_detailed(lo, hi)
    with ThreadPoolExecutor(2) as pool:
        again = list(pool.map(lambda _: ev.evaluate_flat_detailed(lo, hi), range(4)))
    for r in again:
        assert r.lo.tobytes() == first.lo.tobytes() and r.hi.tobytes() == first.hi.tobytes()
        assert r.domain.tobytes() == first.domain.tobytes()
    # a block boundary does not change a box's result: the boxes one at a time
    for i in (0, 127, 128, 4999):
        one = ev.evaluate_flat_detailed(lo[i : i + 1], hi[i : i + 1])
        assert one.lo.tobytes() == first.lo[i : i + 1].tobytes()


def test_libm_agreement_rejects_a_wrong_result() -> None:
    rng = np.random.default_rng(4)
    lo = rng.uniform(-2, 2, (50, 3))
    hi = lo + 1.0
    dom = np.zeros((50, 3), bool)
    ref = (lo, hi, dom, dom)
    assert libm_agrees(ref, ref)
    near = (np.nextafter(lo, -np.inf), np.nextafter(np.nextafter(hi, 9), 9), dom, dom)
    assert libm_agrees(near, ref)
    far = lo.copy()
    far[3, 1] = lo[3, 1] - 1e-12
    assert not libm_agrees((far, hi, dom, dom), ref)
    flag = dom.copy()
    flag[0, 0] = True
    assert not libm_agrees((lo, hi, flag, dom), ref)
    inf = hi.copy()
    inf[1, 2] = np.inf
    assert not libm_agrees((lo, inf, dom, dom), ref)


def test_ulp_distance_counts_the_floats_between() -> None:
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.normal(0, 10, 200), [0.0, -0.0, 5e-324, -5e-324, 1e308]])
    k = rng.integers(0, 40, x.size)
    y = x.copy()
    for _ in range(40):  # k steps up, one float at a time
        y = np.where(k > 0, np.nextafter(y, np.inf), y)
        k = k - 1
    steps = np.zeros(x.size, np.int64)
    z = x.copy()
    while (z < y).any():
        move = z < y
        z = np.where(move, np.nextafter(z, np.inf), z)
        steps += move
    assert np.array_equal(ulp_distance(x, y), steps)
    assert np.array_equal(ulp_distance(y, x), steps)
    assert ulp_distance(np.array([0.0]), np.array([-0.0]))[0] == 0
    assert ulp_distance(np.array([np.inf]), np.array([np.finfo(float).max]))[0] == 1


def test_a_failed_libm_check_keeps_only_library_tapes_in_numpy(dll, monkeypatch) -> None:
    g = _graphs()
    assert native.libm_rules_ok()
    assert NativeTape.of(IntervalEvaluator(g["exp"])) is not None
    monkeypatch.setattr(native, "libm_rules_ok", lambda: False)
    assert NativeTape.of(IntervalEvaluator(g["exp"])) is None
    assert NativeTape.of(IntervalEvaluator(g["exp"]), gate=False) is not None
    assert NativeTape.of(IntervalEvaluator(g["check"])) is not None
    ev = IntervalEvaluator(g["pow"])
    assert ev._native is None  # evaluates in numpy, the same flags
    lo, hi = _boxes(np.random.default_rng(0), 100, ev.total_in)
    assert ev.evaluate_flat_detailed(lo, hi).lo.tobytes() == (
        ev.evaluate_flat_detailed(lo, hi, native=False).lo.tobytes()
    )


def test_sin_cos_enclose_their_extrema(dll) -> None:
    ev = IntervalEvaluator(ca.Function("t", [_X], [ca.sin(_X[0]), ca.cos(_X[1])]))
    h = np.pi / 2
    lo = np.array([[h - 0.1, -0.1], [0.1, 0.1], [-1e7, 3.0], [1.0, 2 * h - 0.1]])
    hi = np.array([[h + 0.1, 0.1], [0.2, 0.2], [1e7, 3.5], [8.0, 2 * h + 0.1]])
    r = ev.evaluate_flat_detailed(lo, hi)
    assert r.hi[0, 0] == 1.0 and r.hi[0, 1] == 1.0  # sin at pi/2, cos at 0
    assert r.lo[0, 0] > 0.99 and r.lo[0, 1] > 0.99
    assert 0.09 < r.lo[1, 0] < np.sin(0.1) < np.sin(0.2) < r.hi[1, 0] < 0.2
    assert (r.lo[2, 0], r.hi[2, 0]) == (-1.0, 1.0)  # a huge box: the trivial enclosure
    assert r.lo[2, 1] == -1.0 and r.hi[2, 1] < -0.93  # cos over [3, 3.5] holds pi
    assert (r.lo[3, 0], r.hi[3, 0]) == (-1.0, 1.0) and r.lo[3, 1] == -1.0
