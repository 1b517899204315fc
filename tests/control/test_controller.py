"""Tests of rnmpct_cli.control.controller: the online problem P_Np(x, y_t) and its fallback.

The design is a stand-in built from the paper's published values (section 4): K, P (its P
symmetrised), the L_x table, the F(0) row of the F/R table and ρ = 0.1273, with Y_t the
part of the box [0.35, 0.95]² whose steady states are admissible with room for the
terminal set (:func:`rnmpct_cli.design.given.design_from_tables`). The paper's printed F(0)
is used instead of L_w w̄ because the paper's L_w table is NOT an upper bound for this
plant: ∂f_3/∂w_2 ≈ Ts q_b / (3600 S) reaches 0.069 q_b, i.e. 0.2778 > 0.2675 at q_b = 4
(see ``test_published_F0_bounds_the_one_step_spread`` in tests/sim/test_closed_loop.py).

Every solution is checked with code independent of the controller's NLP: the nominal
prediction is re-simulated with ``plant.step`` (numpy loop) from the returned ``v``, ``y_s``
and the stage bounds, the terminal ellipsoid and ``A y_s <= b`` are evaluated here.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
from conftest import paper_design

from rnmpct_cli.control import (
    FALLBACK_STATUSES,
    ControllerOptions,
    SolveStatus,
    StepResult,
    TrackingMPC,
)
from rnmpct_cli.control.types import choose_shooting
from rnmpct_cli.design.types import Design
from rnmpct_cli.model.plant import Plant, build_plant, steady_state

TOL = 1e-6


@pytest.fixture(scope="module")
def case() -> tuple[Design, Plant]:
    return paper_design()


@pytest.fixture(scope="module")
def ctrl(case) -> TrackingMPC:
    design, plant = case
    return TrackingMPC(design, plant)


# --------------------------------------------------------------------------------------
# independent checks


def independent_violation(design: Design, plant: Plant, x: np.ndarray, res: StepResult) -> float:
    """Largest violation of P_Np's constraints by (res.v, res.y_s) at x, recomputed here."""
    tb, K, P = design.tubes, design.gain.K, design.gain.P
    poly = design.setpoints.polytope
    N = tb.horizon
    ss = steady_state(plant, res.y_s[None, :])
    assert ss.ok[0]
    xs, us = ss.x[0], ss.u[0]
    worst = max(np.abs(xs - res.x_s).max(), np.abs(us - res.u_s).max())
    xk = np.array(x, dtype=float)
    for j in range(N):
        uk = K @ (xk - xs) + res.v[j]
        if j == 0:  # the applied input, projected on U
            ref = np.clip(uk, design.spec.u_min, design.spec.u_max)
            worst = max(worst, np.abs(ref - res.u).max())
        else:  # stage 0 state is the measurement; Z_pi(j) state bounds for j >= 1
            worst = max(worst, (tb.x_lo[j] - xk).max(), (xk - tb.x_hi[j]).max())
        worst = max(worst, (tb.u_lo[j] - uk).max(), (uk - tb.u_hi[j]).max())
        xk = plant.step(xk, uk, np.zeros(plant.r))
    d = xk - xs
    worst = max(worst, float(d @ P @ d) - design.level.rho)
    worst = max(worst, (poly.A @ res.y_s - poly.b).max())
    return float(worst)


def states_to_check(design: Design, plant: Plant) -> list[np.ndarray]:
    """The paper's x0 and perturbed steady states of a few Y_t points."""
    rng = np.random.default_rng(3)
    V = design.setpoints.polytope.vertices
    centre = V.mean(axis=0)
    ys = np.array([centre, 0.7 * centre + 0.3 * V[0], 0.7 * centre + 0.3 * V[3]])
    ss = steady_state(plant, ys)
    out = [design.spec.scenario.x0.copy()]
    for xs in ss.x:
        out.append(xs + rng.uniform(-0.05, 0.05, size=xs.size))
    return out


TARGETS = [np.array([0.65, 0.65]), np.array([0.35, 0.35]), np.array([0.95, 0.35])]


# --------------------------------------------------------------------------------------


def test_solution_meets_every_tightened_constraint(case, ctrl) -> None:
    design, plant = case
    for x in states_to_check(design, plant):
        for yt in TARGETS:
            ctrl.reset()
            res = ctrl.step(x, yt)
            assert res.status is SolveStatus.SOLVED, res.message
            viol = independent_violation(design, plant, x, res)
            assert viol <= TOL, (x, yt, viol)
            assert res.max_violation <= TOL
            # the prediction reported is the nominal rollout from the measured state
            assert np.array_equal(res.x_pred[0], x)
            assert res.v.shape == (design.N, plant.m)
            assert res.x_pred.shape == (design.N + 1, plant.n)


def test_solution_agrees_with_ipopt(case, ctrl) -> None:
    """sqpmethod's point is the optimum: IPOPT on the same NLP finds the same cost."""
    design, plant = case
    ip = TrackingMPC(design, plant, ControllerOptions(solver="ipopt", tol=1e-10))
    for x in states_to_check(design, plant)[:3]:
        for yt in TARGETS[:2]:
            ctrl.reset()
            ip.reset()
            a, b = ctrl.step(x, yt), ip.step(x, yt)
            assert a.status is SolveStatus.SOLVED and b.status is SolveStatus.SOLVED
            assert abs(a.cost - b.cost) <= 1e-6 * max(1.0, abs(b.cost))
            assert np.abs(a.y_s - b.y_s).max() <= 1e-5
            assert np.abs(a.u - b.u).max() <= 1e-4


def test_single_shooting_and_no_closed_form_agree(case, ctrl) -> None:
    """The same problem with x̂ eliminated, and with x_s, u_s as variables + equalities."""
    design, plant = case
    no_cf = dataclasses.replace(plant, closed_form=None)
    others = [
        TrackingMPC(design, plant, ControllerOptions(shooting="single")),
        TrackingMPC(design, no_cf),
    ]
    x = design.spec.scenario.x0
    for yt in TARGETS[:2]:
        ctrl.reset()
        ref = ctrl.step(x, yt)
        for other in others:
            other.reset()
            res = other.step(x, yt)
            assert res.status is SolveStatus.SOLVED, res.message
            assert np.abs(res.u - ref.u).max() <= 1e-6
            assert np.abs(res.y_s - ref.y_s).max() <= 1e-7
            assert independent_violation(design, plant, x, res) <= TOL


def test_staged_and_single_shooting_closed_loops_agree(case, ctrl) -> None:
    """The staged formulation (multiple shooting, y_s carried as a state, HPIPM) and the
    default (single shooting, qpOASES) drive the same closed loop to solver tolerance."""
    design, plant = case
    if not ca.has_conic("hpipm"):
        pytest.skip("no HPIPM in this casadi")
    staged = TrackingMPC(design, plant, ControllerOptions(shooting="staged"))
    assert staged.shooting == "staged" and ctrl.shooting == "single"
    w = np.array([0.005, -0.005])
    for yt in TARGETS[:2]:
        xa, ra = _closed_loop(ctrl, plant, design.spec.scenario.x0, yt, w, 25)
        xb, rb = _closed_loop(staged, plant, design.spec.scenario.x0, yt, w, 25)
        assert [r.status for r in ra] == [r.status for r in rb]
        assert np.abs(np.array(xa) - np.array(xb)).max() <= 1e-6
        for a, b in zip(ra, rb, strict=True):  # inputs (pump flows ~ 2): 1e-6 relative
            assert np.abs(a.u - b.u).max() <= 1e-6 * max(1.0, np.abs(a.u).max())
        assert all(
            independent_violation(design, plant, x, r) <= TOL
            for x, r in zip(xb[:-1], rb, strict=True)
        )


def test_rule_chooses_the_formulation_by_size(case) -> None:
    """Single shooting while its dense Hessian is small, staged beyond; staged needs a
    closed form and HPIPM."""
    assert choose_shooting(4, 2, 2, True, True) == "single"
    assert choose_shooting(19, 2, 2, True, True) == "single"  # (19·2 + 2)² = 1600
    assert choose_shooting(20, 2, 2, True, True) == "staged"
    assert choose_shooting(64, 2, 2, False, True) == "single"
    assert choose_shooting(64, 2, 2, True, False) == "single"
    design, plant = case
    no_cf = dataclasses.replace(plant, closed_form=None)
    with pytest.raises(ValueError, match="closed form"):
        TrackingMPC(design, no_cf, ControllerOptions(shooting="staged"))


def _closed_loop(
    ctrl: TrackingMPC, plant: Plant, x0: np.ndarray, yt: np.ndarray, w: np.ndarray, steps: int
) -> tuple[list[np.ndarray], list[StepResult]]:
    ctrl.reset()
    xs, out = [np.array(x0, dtype=float)], []
    for _ in range(steps):
        res = ctrl.step(xs[-1], yt)
        out.append(res)
        xs.append(plant.step(xs[-1], res.u, w))
    return xs, out


def test_injected_failure_uses_shifted_previous_plan(case) -> None:
    """Lemma 1: (v_1, …, v_{N−1}, u_s(y_s)), same y_s, prediction from the new x."""
    design, plant = case
    N = design.N
    fail = {20, 21, 22}
    ctrl = TrackingMPC(design, plant, fail_at=fail)
    w = np.array([0.005, -0.005])
    xs, res = _closed_loop(ctrl, plant, design.spec.scenario.x0, np.array([0.65, 0.65]), w, 40)
    for k, r in enumerate(res):
        if k in fail:
            assert r.status is SolveStatus.FALLBACK_SOLVER_FAILED
            prev = res[k - 1]
            assert np.array_equal(r.y_s, prev.y_s)
            assert np.array_equal(r.v[: N - 1], prev.v[1:])
            assert np.allclose(r.v[N - 1], prev.u_s, rtol=0, atol=1e-14)
            assert np.array_equal(r.x_pred[0], xs[k])
            assert np.isfinite(r.u).all()
            # the shifted plan is feasible for the perturbed state (Lemma 1)
            assert independent_violation(design, plant, xs[k], r) <= TOL
        else:
            assert r.status is SolveStatus.SOLVED
    X = np.array(xs)
    assert (X >= design.spec.x_min).all() and (X <= design.spec.x_max).all()
    U = np.array([r.u for r in res])
    assert (U >= design.spec.u_min).all() and (U <= design.spec.u_max).all()


def test_force_failure_and_reset(case) -> None:
    design, plant = case
    ctrl = TrackingMPC(design, plant)
    x = design.spec.scenario.x0
    yt = np.array([0.65, 0.65])
    first = ctrl.step(x, yt)
    ctrl.force_failure(2)
    x1 = plant.step(x, first.u, np.zeros(2))
    assert ctrl.step(x1, yt).status is SolveStatus.FALLBACK_SOLVER_FAILED
    assert ctrl.step(x1, yt).status is SolveStatus.FALLBACK_SOLVER_FAILED
    assert ctrl.step(x1, yt).status is SolveStatus.SOLVED
    assert ctrl.step_index == 4
    ctrl.reset()
    assert ctrl.step_index == 0
    again = ctrl.step(x, yt)  # a fresh solver: the very same first step, bit for bit
    assert np.array_equal(again.u, first.u) and np.array_equal(again.v, first.v)


def test_rejected_point_falls_back_and_infeasible_start_is_safe(case) -> None:
    """A point that fails the independent check is not applied; without a previous plan
    the documented safe action u = clip_U(u_s(y_s*)) is applied, never NaN."""
    design, plant = case
    spec = design.spec
    strict = TrackingMPC(design, plant, ControllerOptions(violation_tol=-1.0))
    yt = np.array([0.35, 0.35])
    res = strict.step(spec.scenario.x0, yt)
    assert res.status is SolveStatus.INFEASIBLE_START
    ys_star = strict.best_steady_output(yt)
    _, us = strict.steady(ys_star)
    assert np.allclose(res.y_s, ys_star) and np.allclose(res.u, np.clip(us, spec.u_min, spec.u_max))
    assert np.isfinite(res.u).all() and np.isfinite(res.x_pred).all()

    ctrl = TrackingMPC(design, plant)
    x = spec.scenario.x0
    good = ctrl.step(x, yt)
    ctrl.options = dataclasses.replace(ctrl.options, violation_tol=-1.0)
    x1 = plant.step(x, good.u, np.zeros(2))
    res = ctrl.step(x1, yt)
    assert res.status is SolveStatus.FALLBACK_CONSTRAINT_VIOLATION
    assert res.status in FALLBACK_STATUSES
    assert np.array_equal(res.y_s, good.y_s)
    assert "violates" in res.message


def test_non_finite_measurement_never_raises(case, ctrl) -> None:
    design, _ = case
    ctrl.reset()
    res = ctrl.step(np.full(4, np.nan), np.array([0.65, 0.65]))
    assert res.status is SolveStatus.INVALID_INPUT
    assert np.isfinite(res.u).all()
    assert (res.u >= design.spec.u_min).all() and (res.u <= design.spec.u_max).all()


def test_timing_stats(case) -> None:
    design, plant = case
    ctrl = TrackingMPC(design, plant)
    _closed_loop(ctrl, plant, design.spec.scenario.x0, np.array([0.65, 0.65]), np.zeros(2), 5)
    st = ctrl.timing_stats()
    assert st["count"] == 5
    assert 0 < st["solve_median"] <= st["step_median"] + 1e-3
    assert len(ctrl.timing.solve) == 5


def test_options_are_validated(case) -> None:
    design, plant = case
    with pytest.raises(ValueError, match="solver"):
        TrackingMPC(design, plant, ControllerOptions(solver="snopt"))
    with pytest.raises(ValueError, match="shooting"):
        TrackingMPC(design, plant, ControllerOptions(shooting="collocation"))
    with pytest.raises(ValueError, match="shooting"):  # "auto" was another name of "single"
        ControllerOptions(shooting="auto").validate()
    assert ControllerOptions().shooting == "rule"


def test_compiled_derivatives_change_no_bit_of_the_closed_loop(case) -> None:
    """The derivative functions and the plan check compiled to C (the default, when a C
    compiler exists) and the uncompiled ones give the very same closed loop, bit for bit
    (the check's violation and cost too)."""
    design, plant = case
    fast = TrackingMPC(design, plant)
    slow = TrackingMPC(design, plant, ControllerOptions(compile=False))
    assert not slow.compiled and slow.compile_state is None
    if not fast.wait_compiled():
        pytest.skip("no C compiler: nothing compiled")
    assert slow._checker.function.class_name() == "SXFunction"
    assert fast._checker.function.class_name() == "External"  # compiled with the derivatives
    w = np.array([0.005, -0.005])
    for yt in TARGETS[:2]:
        xa, ra = _closed_loop(fast, plant, design.spec.scenario.x0, yt, w, 30)
        xb, rb = _closed_loop(slow, plant, design.spec.scenario.x0, yt, w, 30)
        assert np.array_equal(np.array(xa), np.array(xb))
        assert [r.iterations for r in ra] == [r.iterations for r in rb]
        assert all(
            np.array_equal(a.v, b.v) and a.status is b.status for a, b in zip(ra, rb, strict=True)
        )
        bits = [np.array([r.max_violation, r.cost]).tobytes() for r in (*ra, *rb)]
        assert bits[: len(ra)] == bits[len(ra) :]


def test_repeated_cold_start_is_the_same_as_a_fresh_one(case) -> None:
    """A cold start seen before (every run of a sweep begins at the same x0) is looked up;
    the step is the one a fresh controller computes, iterations and message included."""
    design, plant = case
    x, yt = design.spec.scenario.x0, np.array([0.65, 0.65])
    ctrl = TrackingMPC(design, plant)
    first = ctrl.step(x, yt)
    for other in states_to_check(design, plant)[1:]:  # other cold starts in between
        ctrl.reset()
        ctrl.step(other, TARGETS[1])
    ctrl.reset()
    again = ctrl.step(x, yt)
    fresh = TrackingMPC(design, plant).step(x, yt)
    for res in (again, fresh):
        assert res.status is first.status and res.iterations == first.iterations
        assert res.message == first.message
        assert np.array_equal(res.u, first.u) and np.array_equal(res.v, first.v)
        assert np.array_equal(res.x_pred, first.x_pred) and res.cost == first.cost


@pytest.mark.parametrize(
    "x, y_t, why",
    [
        (np.ones(3), np.array([0.65, 0.65]), "x: expected 4 numbers, got 3"),
        (np.ones((2, 4)), np.array([0.65, 0.65]), "x: expected 4 numbers, got 8"),
        ("not a state", np.array([0.65, 0.65]), "x is not numeric"),
        (None, [0.65, 0.65], "x: expected 4 numbers, got 1"),
        ([0.5, 0.5, 0.5, 0.5], np.array([0.65, 0.65, 0.1]), "y_t: expected 2 numbers, got 3"),
        ([0.5, 0.5, 0.5, 0.5], [np.inf, 0.65], "non-finite y_t"),
    ],
)
def test_bad_input_is_a_status_not_an_exception(case, ctrl, x, y_t, why) -> None:
    """Wrong length, not numeric or not finite: INVALID_INPUT with the safe action of the
    (repaired) target, and the plan of the previous sample is kept for the next one."""
    design, plant = case
    spec = design.spec
    ctrl.reset()
    good = ctrl.step(spec.scenario.x0, np.array([0.65, 0.65]))
    assert good.status is SolveStatus.SOLVED
    res = ctrl.step(x, y_t)
    assert res.status is SolveStatus.INVALID_INPUT
    assert why in res.message
    assert np.isfinite(res.u).all() and res.u.shape == (spec.m,)
    assert (res.u >= spec.u_min).all() and (res.u <= spec.u_max).all()
    # the safe action u_s(y_s*) recomputed here: y_s* of the (partly replaced) target
    yt = np.asarray(y_t, dtype=float).reshape(-1) if why.startswith(("x", "non")) else None
    if yt is not None:
        centre = design.setpoints.polytope.vertices.mean(axis=0)
        ys = ctrl.best_steady_output(np.where(np.isfinite(yt), yt, centre))
        assert np.allclose(res.y_s, ys)
        assert np.allclose(res.u, np.clip(ctrl.steady(ys)[1], spec.u_min, spec.u_max))
    # the plan survived: a failure at the next sample applies its Lemma-1 shift
    ctrl.force_failure(1)
    x1 = plant.step(spec.scenario.x0, good.u, np.zeros(plant.r))
    nxt = ctrl.step(x1, np.array([0.65, 0.65]))
    assert nxt.status is SolveStatus.FALLBACK_SOLVER_FAILED
    assert np.array_equal(nxt.v, np.vstack([good.v[1:], good.u_s[None, :]]))


def test_budget_discards_a_late_point_and_falls_back(case, ctrl) -> None:
    """budget=0: every solve is late. The first sample has no plan, so its point is applied
    (SOLVED, solve_time > 0); every later one applies the Lemma-1 shift of the one before."""
    design, plant = case
    spec = design.spec
    yt = np.array([0.65, 0.65])
    ctrl.reset()
    x = spec.scenario.x0
    first = ctrl.step(x, yt, budget=0.0)
    assert first.status is SolveStatus.SOLVED and first.solve_time > 0.0
    prev = first
    for _ in range(3):
        x = plant.step(x, prev.u, np.zeros(plant.r))
        res = ctrl.step(x, yt, budget=0.0)
        assert res.status is SolveStatus.FALLBACK_DEADLINE and res.status in FALLBACK_STATUSES
        assert "over its budget" in res.message and res.solve_time > 0.0
        assert np.array_equal(res.v, np.vstack([prev.v[1:], prev.u_s[None, :]]))
        assert np.array_equal(res.y_s, first.y_s)
        assert independent_violation(design, plant, x, res) <= TOL
        prev = res
    # an infinite budget never discards; a negative one is a programming error
    ctrl.reset()
    assert ctrl.step(spec.scenario.x0, yt, budget=np.inf).status is SolveStatus.SOLVED
    with pytest.raises(ValueError, match="budget"):
        ctrl.step(spec.scenario.x0, yt, budget=-1.0)


def test_phase1_skips_ipopt_only_where_it_fails_anyway(reference) -> None:
    """The reference design starts infeasible at the spec's x0 (7 samples, IPOPT's
    Infeasible_Problem_Detected): with the phase-1 test the closed loop is the same bit for
    bit, the infeasible samples are decided by phase 1, and a second run (its first
    phase-1 solve remembered) repeats the first."""
    design = reference
    plant = build_plant(design.spec)
    x0, yt = design.spec.scenario.x0, design.spec.scenario.setpoints[0][0]
    w = np.array([0.005, -0.005])
    ref = TrackingMPC(design, plant, ControllerOptions(phase1_margin=None))
    fast = TrackingMPC(design, plant)
    xa, ra = _closed_loop(ref, plant, x0, np.asarray(yt, float), w, 10)
    xb, rb = _closed_loop(fast, plant, x0, np.asarray(yt, float), w, 10)
    infeasible = [r.status is SolveStatus.INFEASIBLE_START for r in ra]
    assert 0 < sum(infeasible) < 10  # starts infeasible, then enters the feasible region
    assert [r.status for r in ra] == [r.status for r in rb]
    assert np.array_equal(np.array(xa), np.array(xb))
    for a, b, inf in zip(ra, rb, infeasible, strict=True):
        assert np.array_equal(a.u, b.u)
        assert ("phase 1" in b.message) is inf and "phase 1" not in a.message
        assert ("Infeasible_Problem_Detected" in a.message) is inf
    xc, rc = _closed_loop(fast, plant, x0, np.asarray(yt, float), w, 10)
    assert np.array_equal(np.array(xb), np.array(xc))
    assert [r.message for r in rb] == [r.message for r in rc]
    assert [r.iterations for r in rb] == [r.iterations for r in rc]


def test_cold_guess_is_built_only_where_used_and_once_per_start(reference) -> None:
    """From the spec's x0 (infeasible for 7 samples) the cold guess is built for the run's
    first phase-1 start and for the IPOPT cold start at the first feasible sample, not at
    the infeasible samples in between; a second run from the same x0 takes the first one
    from memory. Each run equals the run of a fresh controller, bit for bit."""
    design = reference
    plant = build_plant(design.spec)
    x0, yt = design.spec.scenario.x0, np.asarray(design.spec.scenario.setpoints[0][0], float)
    ctrl = TrackingMPC(design, plant)
    built: list[np.ndarray] = []
    at = ctrl._cold_guess_at
    ctrl._cold_guess_at = lambda x: (built.append(x.copy()), at(x))[1]  # type: ignore[method-assign]
    for w in (np.array([0.005, -0.005]), np.array([-0.01, 0.01])):
        before = len(built)
        xs, res = _closed_loop(ctrl, plant, x0, yt, w, 10)
        xf, rf = _closed_loop(TrackingMPC(design, plant), plant, x0, yt, w, 10)
        k = next(i for i, r in enumerate(res) if r.status is not SolveStatus.INFEASIBLE_START)
        assert 0 < k < 10
        new = built[before:]
        starts = [x0, xs[k]] if before == 0 else [xs[k]]
        assert len(new) == len(starts)
        assert all(np.array_equal(a, b) for a, b in zip(new, starts, strict=True))
        assert np.array_equal(np.array(xs), np.array(xf))
        assert [(r.status, r.iterations) for r in res] == [(r.status, r.iterations) for r in rf]


def test_step_brief_is_step_without_the_full_result(case) -> None:
    """step_brief gives the u, y_s, status, iterations of step() on the same inputs, and
    leaves the controller in the same state (the next samples agree too): over solved
    samples, injected failures (the fallback), a non-finite measurement and both targets."""
    design, plant = case
    fail = {5, 6}
    full = TrackingMPC(design, plant, fail_at=fail)
    brief = TrackingMPC(design, plant, fail_at=fail)
    w = np.array([0.004, -0.002])
    seen = set()
    for yt in TARGETS[:2]:
        full.reset()
        brief.reset()
        x = np.array(design.spec.scenario.x0, dtype=float)
        for k in range(14):
            xin = np.full_like(x, np.nan) if k == 9 else x
            a, b = full.step(xin, yt), brief.step_brief(xin, yt)
            assert b.status is a.status and b.iterations == a.iterations
            assert np.array_equal(b.u, a.u) and np.array_equal(b.y_s, a.y_s)
            assert b.solve_time >= 0.0
            seen.add(a.status)
            x = plant.step(x, a.u, w)
    assert {SolveStatus.SOLVED, SolveStatus.FALLBACK_SOLVER_FAILED} <= seen
    assert SolveStatus.INVALID_INPUT in seen
