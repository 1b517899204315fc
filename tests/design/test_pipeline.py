"""The design iteration: its retry policy is a pure function of the typed failure reason,
``design_all`` asks its ``check`` and retries on failure; and the same library designs plants
that are not a tank (a pendulum with uncertain multiplicative damping, a CSTR) end to end."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIGS

from rnmpct_cli.design import pipeline
from rnmpct_cli.design.certified import CertifiedLevel, CertifiedOutcome
from rnmpct_cli.design.invariance_pair import InvarianceGain
from rnmpct_cli.design.level import CERTIFIED_STATUS
from rnmpct_cli.design.pipeline import (
    CERTIFIED_CHECK,
    INVARIANCE_CHECK,
    Attempt,
    design_all,
    finished_failure,
    next_attempt,
    step_tubes,
)
from rnmpct_cli.design.setpoints import steady_margins
from rnmpct_cli.errors import DesignError, DesignFailure, SpecError
from rnmpct_cli.model.plant import build_plant, steady_state
from rnmpct_cli.model.spec import InvarianceRetry, load_spec
from rnmpct_cli.sim import simulate, spec_schedule, summary
from rnmpct_cli.verify import Evidence, failed_checks, verify_design

REGION = (np.array([0.2, 0.4]), np.array([1.2, 1.4]))


def _attempt(zeta_index: int = 0, horizon: int = 4, tube: bool = True) -> Attempt:
    return Attempt((0.8, 0.85), zeta_index, horizon, REGION, tube)


def test_next_attempt_tries_the_next_zeta_first_unless_the_tube_binds() -> None:
    for reason in DesignFailure:
        if reason is DesignFailure.NOT_CERTIFIED:
            continue  # the region shrinks too: below
        nxt = next_attempt(_attempt(0, tube=False), reason, 1, 0.5, 12)
        assert nxt.region is REGION
        if reason in (DesignFailure.TUBES_EMPTY, DesignFailure.NO_ADMISSIBLE_SETPOINT):
            assert (nxt.zeta, nxt.horizon, nxt.tube) == (0.8, 4, True), reason
            fixed_k = next_attempt(_attempt(0, tube=False), reason, 1, 0.5, 12, can_retune=False)
            assert (fixed_k.zeta, fixed_k.horizon, fixed_k.tube) == (0.8, 3, False), reason
        else:
            assert (nxt.zeta, nxt.horizon, nxt.tube) == (0.85, 4, False), reason


def test_next_attempt_shortens_the_horizon_when_the_tube_binds() -> None:
    for reason in (DesignFailure.TUBES_EMPTY, DesignFailure.NO_ADMISSIBLE_SETPOINT):
        nxt = next_attempt(_attempt(1, horizon=5), reason, 1, 0.5, 12)
        assert (nxt.zeta_index, nxt.horizon) == (1, 4)
        assert nxt.region is REGION
        # at N_p = 1: another zeta, then the region shrinks at the same horizon
        at1 = next_attempt(_attempt(0, horizon=1), reason, 2, 0.5, 12)
        assert (at1.zeta_index, at1.horizon, at1.region) == (1, 1, REGION)
        last = next_attempt(_attempt(1, horizon=1), reason, 2, 0.5, 12)
        assert (last.zeta_index, last.horizon) == (0, 1)
        np.testing.assert_allclose(last.region[0], [0.45, 0.65])


def test_next_attempt_shrinks_the_region_and_lengthens_every_second_try() -> None:
    odd = next_attempt(_attempt(1), DesignFailure.CHECKS_FAILED, 1, 0.5, 12)
    np.testing.assert_allclose(odd.region[0], [0.45, 0.65])
    np.testing.assert_allclose(odd.region[1], [0.95, 1.15])
    assert (odd.zeta_index, odd.horizon) == (0, 4)
    even = next_attempt(_attempt(1), DesignFailure.LMI_INFEASIBLE, 2, 0.5, 12)
    assert (even.zeta_index, even.horizon) == (0, 5)
    capped = next_attempt(_attempt(1, horizon=12), DesignFailure.NO_TERMINAL_ROOM, 2, 0.5, 12)
    assert capped.horizon == 12


def test_after_a_failed_invariance_the_diagnosed_horizon_is_tried() -> None:
    inv = DesignFailure.INVARIANCE
    nxt = next_attempt(_attempt(0, horizon=5), inv, 1, 0.5, 12, horizon=2)
    assert (nxt.zeta_index, nxt.horizon, nxt.region) == (0, 2, REGION)
    # the same horizon again, or none diagnosed, or another reason: the next zeta
    for h, reason in ((5, inv), (None, inv), (2, DesignFailure.CHECKS_FAILED)):
        other = next_attempt(_attempt(0, horizon=5), reason, 1, 0.5, 12, horizon=h)
        assert (other.zeta_index, other.horizon) == (1, 5), (h, reason)


def test_after_a_failed_certified_scan_the_region_shrinks_with_the_next_zeta() -> None:
    """NOT_CERTIFIED: the next zeta (the first again after the last) and the region shrunk
    about its centre, at the same horizon, on every try (odd or even)."""
    for attempt in (1, 2):
        nxt = next_attempt(_attempt(0, horizon=4), DesignFailure.NOT_CERTIFIED, attempt, 0.5, 12)
        assert (nxt.zeta, nxt.horizon, nxt.tube) == (0.85, 4, True)
        np.testing.assert_allclose(nxt.region[0], [0.45, 0.65])
        np.testing.assert_allclose(nxt.region[1], [0.95, 1.15])
        again = next_attempt(nxt, DesignFailure.NOT_CERTIFIED, attempt + 1, 0.5, 12)
        assert (again.zeta, again.horizon) == (0.8, 4)
        np.testing.assert_allclose(again.region[0], [0.575, 0.775])


def test_a_refused_design_is_typed_by_its_checks_and_level(pendulum) -> None:
    _, _, design, _ = pendulum
    assert design.level.margin_invariance >= 0
    assert finished_failure(design, [INVARIANCE_CHECK]) is DesignFailure.INVARIANCE
    assert finished_failure(design, ["ass9.setpoints_admissible"]) is DesignFailure.CHECKS_FAILED
    broken = replace(design, level=replace(design.level, margin_invariance=-1e-3))
    assert finished_failure(broken, ["ass9.setpoints_admissible"]) is DesignFailure.INVARIANCE
    assert finished_failure(design, [CERTIFIED_CHECK]) is DesignFailure.NOT_CERTIFIED
    both = [CERTIFIED_CHECK, "ass9.setpoints_admissible"]
    assert finished_failure(design, both) is DesignFailure.CHECKS_FAILED


def test_a_diagnosed_zeta_is_tried_next() -> None:
    att = _attempt(0).with_next_zeta(0.93)
    assert att.zetas == (0.8, 0.93, 0.85)
    assert next_attempt(att, DesignFailure.LMI_INFEASIBLE, 1, 0.5, 12).zeta == 0.93


def test_after_a_failed_lmi_only_a_larger_zeta_is_tried() -> None:
    """The typed reason decides: after an LMI failure the next larger zeta of the list (a
    smaller one cannot be feasible), else the region shrinks; after a failure beyond the
    LMI the next zeta in list order, smaller or not."""
    att = Attempt((0.9, 0.8, 0.95, 0.7), 0, 4, REGION, False)
    for reason in (r for r in DesignFailure if r.is_lmi):
        nxt = next_attempt(att, reason, 1, 0.5, 12)
        assert (nxt.zeta, nxt.region) == (0.95, REGION), reason
        last = next_attempt(nxt, reason, 1, 0.5, 12)  # only 0.7 < 0.95 left: shrink
        assert last.zeta_index == 0 and last.region is not REGION, reason
        np.testing.assert_allclose(last.region[0], [0.45, 0.65])
    for reason in (DesignFailure.CHECKS_FAILED, DesignFailure.NO_TERMINAL_ROOM):
        assert next_attempt(att, reason, 1, 0.5, 12).zeta == 0.8, reason


def test_empty_tubes_are_typed(pendulum) -> None:
    _, _, design, _ = pendulum
    with pytest.raises(DesignError) as info:
        step_tubes(design, horizon=400)
    assert info.value.reason is DesignFailure.TUBES_EMPTY


def test_design_all_asks_its_check_and_retries_on_failure(cheap_spec) -> None:
    """A check that fails the first finished design: the next try takes the next zeta, and
    the design accepted is the one the check passed; without a check the first is taken."""
    spec = replace(cheap_spec, design=replace(cheap_spec.design, max_tries=3))
    seen = []

    def check(design, plant) -> list[str]:
        seen.append(design)
        return ["first.refused"] if len(seen) == 1 else []

    design, log = design_all(spec, check=check)
    zetas = spec.design.terminal.zeta
    assert [d.gain.zeta for d in seen] == [zetas[0], zetas[1]]
    assert design.gain.zeta == zetas[1]
    assert log[0].endswith("failed first.refused") and log[1].endswith("all checks pass")
    plain, plain_log = design_all(spec)
    assert plain.gain.zeta == zetas[0] and len(plain_log) == 1
    assert plain_log[0].endswith("steps succeeded")
    np.testing.assert_array_equal(plain.gain.K, seen[0].gain.K)  # deterministic


def test_after_a_failed_certified_scan_a_given_pair_keeps_horizon_and_region() -> None:
    """NOT_CERTIFIED with K, P chosen for the invariance: that pair at the same horizon,
    region and zeta index (the INVARIANCE retry takes the pair's horizon instead)."""
    pair = InvarianceGain(np.zeros((1, 2)), np.eye(2), 0.7, 1, 2.0, 1.0, (0.7,), (2.0,))
    att = _attempt(1, horizon=4)
    nxt = next_attempt(att, DesignFailure.NOT_CERTIFIED, 1, 0.5, 12, given=pair)
    assert nxt.given is pair and (nxt.zeta_index, nxt.horizon, nxt.tube) == (1, 4, True)
    np.testing.assert_array_equal(nxt.region[0], REGION[0])
    np.testing.assert_array_equal(nxt.region[1], REGION[1])
    inv = next_attempt(att, DesignFailure.INVARIANCE, 1, 0.5, 12, given=pair)
    assert inv.given is pair and inv.horizon == 1
    # refused again with the pair: the pair is dropped, the region shrinks, the next zeta
    again = next_attempt(nxt, DesignFailure.NOT_CERTIFIED, 2, 0.5, 12)
    assert again.given is None and again.zeta_index == 0
    np.testing.assert_allclose(again.region[0], [0.45, 0.65])


def _never_then_when(rule):
    """A level scan that certifies a try's sampled level only when ``rule(design)``."""
    scans = []

    def scan(design, plant):
        scans.append(design)
        rho = design.level.rho
        if rule(design):
            return CertifiedLevel(CertifiedOutcome.HELD, rho, rho, (rho,), 0, 1e-3, 1e-3, 1)
        return CertifiedLevel(CertifiedOutcome.NONE, 0.0, rho, (rho,), 0, -1.0, -1.0, 1)

    return scans, scan


@pytest.mark.slow
def test_after_a_failed_certified_scan_the_capacity_pair_is_tried(cheap_spec, monkeypatch):
    """NOT_CERTIFIED with ``design.invariance_retry: capacity`` (the default): the next try
    takes K and P of ``invariance_gain`` on the refused try (computed once per call) at its
    horizon and region; when that try is refused too, the region shrinks with the next zeta
    and the pair is not chosen again."""
    spec = replace(cheap_spec, design=replace(cheap_spec.design, max_tries=3))
    assert spec.design.invariance_retry is InvarianceRetry.CAPACITY
    chosen = []
    real = pipeline.invariance_gain

    def spy(design, plant, zetas=(), grid=None):
        got = real(design, plant, zetas, grid)
        chosen.append((design, got, zetas, grid))
        return got

    monkeypatch.setattr(pipeline, "invariance_gain", spy)
    scans, scan = _never_then_when(lambda d: d.gain.source == "invariance")
    design, log = design_all(spec, check=lambda d, p: [], level_scan=scan)
    assert len(chosen) == 1 and chosen[0][0] is scans[0]
    # scored over the try's candidates only (no grid of further zeta: one LMI solve each)
    assert chosen[0][2] == tuple(spec.design.terminal.zeta) and chosen[0][3] == ()
    got = chosen[0][1]
    assert got is not None  # the four-tank has a pair that scores better
    assert len(scans) == 2 and design is scans[1]
    assert design.gain.source == "invariance" and design.gain.zeta == got.zeta
    np.testing.assert_array_equal(design.gain.K, got.K)
    np.testing.assert_array_equal(design.gain.P, got.P)
    assert design.horizon == scans[0].horizon
    sp0, sp1 = scans[0].spec.design.setpoints, design.spec.design.setpoints
    np.testing.assert_array_equal(sp1.region_min, sp0.region_min)
    np.testing.assert_array_equal(sp1.region_max, sp0.region_max)
    assert log[1].endswith("K and P for the invariance: all checks pass")

    chosen.clear()
    scans, scan = _never_then_when(lambda d: False)
    kept, log = design_all(spec, check=lambda d, p: [], level_scan=scan)
    assert len(chosen) == 1 and len(scans) == 3 and kept is scans[0]
    assert [d.gain.source for d in scans] == ["lmi", "invariance", "lmi"]
    lo0 = spec.design.setpoints.region_min
    assert (scans[2].spec.design.setpoints.region_min > lo0).all()
    assert scans[2].gain.zeta == spec.design.terminal.zeta[1]


@pytest.mark.slow
def test_design_all_retries_after_a_failed_certified_scan_and_lowers_the_level(
    cheap_spec,
) -> None:
    """With ``design.invariance_retry: zeta`` the certified scan refuses the first try
    (NOT_CERTIFIED: next zeta, region shrunk) and lowers the level of the second: the
    design accepted has that level, with its sampled margins re-measured there, and the
    check ran on it."""
    opts = replace(cheap_spec.design, max_tries=3, invariance_retry=InvarianceRetry.ZETA)
    spec = replace(cheap_spec, design=opts)
    scans, checked, seen = [], [], []

    def scan(design, plant):
        scans.append(design)
        rho = design.level.rho
        if len(scans) == 1:
            return CertifiedLevel(CertifiedOutcome.NONE, 0.0, rho, (rho,), 0, -1.0, -1.0, 1)
        return CertifiedLevel(CertifiedOutcome.LOWERED, 0.49 * rho, rho, (rho,), 1, 0, 0, 1)

    def check(design, plant) -> list[str]:
        checked.append(design.level.rho)
        return []

    design, log = design_all(spec, check=check, on_failure=seen.append, level_scan=scan)
    zetas = spec.design.terminal.zeta
    assert seen == [DesignFailure.NOT_CERTIFIED]
    assert [d.gain.zeta for d in scans] == [zetas[0], zetas[1]]
    lo0 = spec.design.setpoints.region_min
    assert (scans[1].spec.design.setpoints.region_min > lo0).all()
    assert log[0].endswith("failed " + CERTIFIED_CHECK)
    assert design.level.rho == pytest.approx(0.49 * scans[1].level.rho, rel=1e-12)
    assert design.level.status == CERTIFIED_STATUS
    assert checked[-1] == design.level.rho
    assert design.level.margin_invariance != scans[1].level.margin_invariance
    off, _ = design_all(spec, check=check)
    assert off.gain.zeta == zetas[0] and len(scans) == 2  # the scan is not run

    def never(design, plant):
        scans.append(design)
        rho = design.level.rho
        return CertifiedLevel(CertifiedOutcome.NONE, 0.0, rho, (rho,), 0, -1.0, -1.0, 1)

    two = replace(spec, design=replace(spec.design, max_tries=2))
    kept, log = design_all(two, check=check, level_scan=never)
    assert len(log) == 2 and kept is scans[2]  # the first try, not the last


@pytest.mark.parametrize(
    ("reason", "bisects"),
    [
        (DesignFailure.LMI_INFEASIBLE, True),
        (DesignFailure.LMI_SOLVER_FAILURE, False),
        (DesignFailure.LMI_INACCURATE, False),
    ],
)
def test_only_a_proven_infeasible_lmi_is_bisected(cheap_spec, monkeypatch, reason, bisects):
    """After LMI_INFEASIBLE the diagnosed zeta is tried next; after a numerical failure the
    (equally ill-conditioned) bisection is skipped and the next zeta of the list is tried."""
    spec = replace(cheap_spec, design=replace(cheap_spec.design, max_tries=2))
    tried, bisected = [], []

    def failing_gain(design, plant, zeta=None, tube=False, given=None):
        tried.append(zeta)
        raise DesignError("terminal LMI: test", reason)

    def threshold(spec, plant, report):
        bisected.append(True)
        return 0.93

    monkeypatch.setattr(pipeline, "step_gain", failing_gain)
    monkeypatch.setattr(pipeline, "_zeta_after_lmi_failure", threshold)
    with pytest.raises(DesignError) as info:
        design_all(spec)
    assert info.value.reason is reason
    zetas = spec.design.terminal.zeta
    assert bool(bisected) is bisects
    assert tried == [zetas[0], 0.93 if bisects else zetas[1]]


def _assert_certified(design, plant) -> None:
    """Certified verification leaves nothing resting on samples: every check passes and is
    exact, by construction or certified (interval bounds over the whole set)."""
    checks = verify_design(design, plant, certify=True)
    assert [c.name for c in checks if not c.passed] == []
    assert [c.name for c in checks if c.evidence is Evidence.SAMPLED] == []
    assert sum(c.evidence is Evidence.CERTIFIED for c in checks) == 10


def test_pendulum_designs_and_verifies(pendulum) -> None:
    spec, plant, design, log = pendulum
    assert len(log) == 1  # the first try
    assert failed_checks(design, plant) == []
    assert design.level.rho > 0
    _assert_certified(design, plant)
    # the damping enters multiplied by omega: at rest it has no effect, so the L_w column
    # of theta is zero and that of omega is bounded by |dF/dw| ~ Ts b0/(m l^2) * max|omega|
    lw = design.lipschitz.L_w
    assert lw.shape == (2, 1)
    assert lw[1, 0] <= 1.5 * spec.dynamics.Ts * 0.5 / 0.25 * 3.0


def test_pendulum_steady_state_by_hand(pendulum) -> None:
    _, plant, design, _ = pendulum
    ys = np.linspace(-1.2, 1.2, 7)[:, None]
    ss = steady_state(plant, ys)
    np.testing.assert_allclose(ss.x[:, 0], ys[:, 0])
    np.testing.assert_allclose(ss.x[:, 1], 0.0)
    np.testing.assert_allclose(ss.u[:, 0], 1.0 * 9.81 * 0.5 * np.sin(ys[:, 0]), rtol=1e-12)
    # every vertex of Y_t (an interval) is admissible
    mg = steady_margins(design, plant, design.setpoints.polytope.vertices)
    assert np.all(mg.margin0 >= 0)


def test_pendulum_closed_loop(pendulum) -> None:
    spec, plant, design, _ = pendulum
    y_t = spec_schedule(spec)
    T = y_t.shape[0]
    w = np.random.default_rng(0).choice([-1.0, 1.0], size=(T, 1)) * spec.w_bar
    run = simulate(design, plant, spec.scenario.x0, y_t, w)
    sm = summary(run, design)
    assert sm["x_violation"] <= 0 and sm["u_violation"] <= 0
    # the unreachable target 1.6 rad (outside Y_t) is replaced by the top of Y_t
    top = design.setpoints.polytope.vertices.max()
    k = 3 * T // 4 - 1  # end of the third segment
    assert run.y_s[k, 0] == pytest.approx(top, abs=1e-6)
    assert abs(run.y[k, 0] - top) < 0.02
    # recorded data is the plant's own map
    for i in range(0, T, 37):
        np.testing.assert_allclose(
            run.x[i + 1], plant.step(run.x[i], run.u[i], run.w[i]), atol=1e-12
        )


@pytest.mark.slow
def test_cstr_designs_and_verifies() -> None:
    """An open-loop unstable exothermic CSTR with an uncertain pre-exponential factor."""
    spec = load_spec(CONFIGS / "cstr.yaml")
    plant = build_plant(spec)
    design, log = design_all(spec, check=failed_checks)
    assert log[-1].endswith("all checks pass")
    assert failed_checks(design, plant) == []
    _assert_certified(design, plant)
    # the steady state of the closed form is a fixed point of the discrete map
    V = design.setpoints.polytope.vertices
    ss = steady_state(plant, V)
    assert ss.ok.all()
    np.testing.assert_allclose(plant.step_many(ss.x, ss.u, np.zeros((len(V), 1))), ss.x, atol=1e-10)


def test_design_all_refuses_a_too_coarse_integrator() -> None:
    """A chemostat (Monod rate) at Ts = 0.5 h with two RK4 steps: a stage leaves the
    domain near S = 0 and the map is not the plant; the refusal names substeps that do."""
    from rnmpct_cli.model.plant import discretisation_error
    from rnmpct_cli.model.spec import parse_spec

    text = (Path(__file__).parents[1] / "data" / "chemostat_coarse.yaml").read_text()
    spec = parse_spec(text)
    with pytest.raises(DesignError) as info:
        design_all(spec)
    assert info.value.reason is DesignFailure.DISCRETISATION
    msg = str(info.value)
    chk = discretisation_error(spec)
    assert msg.startswith("dynamics.substeps: 2 rk4 step(s) over Ts = 0.5 differ from 4")
    assert f"substeps: {chk.suggested} brings it below 1%" in msg and chk.suggested > 2
    fixed = replace(spec, dynamics=replace(spec.dynamics, substeps=chk.suggested))
    assert discretisation_error(fixed).error <= 0.01


@pytest.mark.slow
def test_design_all_chooses_k_for_the_tube_when_the_tube_binds(pendulum) -> None:
    """Try 1 (the LMI's K) ends with empty tubes at a long horizon; try 2 keeps ζ and N_p
    and re-chooses K for the tube; a design that results uses that K, a failure is typed."""
    spec = pendulum[0]
    long = replace(spec, horizon=60, design=replace(spec.design, max_tries=3))
    lines: list[str] = []
    try:
        design, _ = design_all(long, report=lines.append)
    except DesignError as exc:
        assert exc.reason is DesignFailure.TUBES_EMPTY
        design = None
    tries = [ln for ln in lines if ln.startswith("try ")]
    assert "N_p=60" in tries[0] and "K for the tube" not in tries[0]
    assert "empty from stage" in lines[lines.index(tries[0]) + 3]
    assert "N_p=60" in tries[1] and tries[1].endswith(", K for the tube")
    gains = [ln for ln in lines if ln.startswith("  gain:")]
    assert gains[0].startswith("  gain: LMI") and gains[1].startswith("  gain: chosen for the tube")
    if design is not None:
        assert design.gain.source == "tube" and design.N in (60, 59)


@pytest.fixture(scope="module")
def pendulum_h30():
    """The pendulum at N_p = 30, sampled tables, one try per design: the LMI's K makes the
    tube grow (ρ(L_x) > 1) until Z_π(24) is empty; a K chosen for the tube keeps it."""
    spec = load_spec(CONFIGS / "pendulum.yaml")
    lip = replace(spec.design.lipschitz, method="sampled", random=5000)
    return replace(spec, horizon=30, design=replace(spec.design, lipschitz=lip, max_tries=1))


def _with_mode(spec, mode):
    term = replace(spec.design.terminal, tube_gain=mode)
    return replace(spec, design=replace(spec.design, terminal=term))


@pytest.mark.slow
def test_tube_gain_plain_fails_on_the_tube_where_lp_designs(pendulum_h30) -> None:
    """``design.terminal.tube_gain``: plain keeps the LMI's K and its one try ends with empty
    tubes; lp chooses K for the tube on the first try, a K that differs from the LMI's,
    whose tubes (recomputed here from its own tables) leave every Z_π(j) non-empty."""
    from rnmpct_cli.design.tubes import compute_tubes, empty_stages
    from rnmpct_cli.model.spec import TubeGainMode

    with pytest.raises(DesignError) as exc:
        design_all(_with_mode(pendulum_h30, TubeGainMode.PLAIN))
    assert exc.value.reason is DesignFailure.TUBES_EMPTY
    lines: list[str] = []
    design, log = design_all(_with_mode(pendulum_h30, TubeGainMode.LP), report=lines.append)
    assert log[0].startswith("try 1/1:") and ", K for the tube" in log[0]
    assert design.gain.source == "tube" and design.N == 30
    spec = design.spec
    plain_k = pipeline.step_gain(pipeline.Design(spec), build_plant(spec), tube=False).gain.K
    assert not np.allclose(design.gain.K, plain_k, rtol=0.05)
    tb = compute_tubes(
        design.lipschitz.L_x,
        design.lipschitz.L_w,
        spec.w_bar,
        design.gain.K,
        30,
        spec.x_min,
        spec.x_max,
        spec.u_min,
        spec.u_max,
    )
    assert empty_stages(tb) == [] and np.allclose(tb.R, design.tubes.R)


@pytest.mark.slow
def test_tube_gain_auto_is_the_default_and_lp_applies_to_a_single_step(pendulum_h30) -> None:
    """The default is auto (the four-tank reference is designed with it); ``step_gain``
    without ``tube`` follows the spec: lp re-chooses K, auto and plain keep the LMI's."""
    from rnmpct_cli.model.spec import TubeGainMode, parse_spec

    text = (CONFIGS / "pendulum.yaml").read_text(encoding="utf-8")
    assert parse_spec(text).design.terminal.tube_gain is TubeGainMode.AUTO
    with pytest.raises(SpecError, match=r"design\.terminal\.tube_gain: expected one of"):
        parse_spec(text.replace("lmi_slack: 0.1}", "lmi_slack: 0.1, tube_gain: best}"))
    lp = parse_spec(text.replace("lmi_slack: 0.1}", "lmi_slack: 0.1, tube_gain: lp}"))
    assert lp.design.terminal.tube_gain is TubeGainMode.LP
    power = parse_spec(text.replace("lmi_slack: 0.1}", "lmi_slack: 0.1, slack_rule: power}"))
    assert power.design.terminal.slack_rule.value == "power"
    assert parse_spec(text).design.terminal.slack_rule is None
    assert parse_spec(text).design.terminal.contraction_rule.value == "linear"
    plant = build_plant(pendulum_h30)
    d = pipeline.step_gain(pipeline.Design(_with_mode(pendulum_h30, TubeGainMode.LP)), plant)
    assert d.gain.source == "tube"
    d = pipeline.step_gain(pipeline.Design(pendulum_h30), plant)
    assert d.gain.source == "lmi"


def test_without_zeta_in_the_spec_the_tries_take_the_plants_candidates(cheap_spec, monkeypatch):
    """No design.terminal.zeta: design_all reports and tries the candidates from the LQR
    closed loops (gain.zeta_candidates), after each LMI failure the next larger one."""
    from rnmpct_cli.design.gain import lqr_spectral_radius, steady_linearisations, zeta_candidates
    from rnmpct_cli.sets.polytope import region_grid

    term = replace(cheap_spec.design.terminal, zeta=None)
    spec = replace(cheap_spec, design=replace(cheap_spec.design, terminal=term, max_tries=3))
    plant = build_plant(spec)
    sp = spec.design.setpoints
    _, A, B = steady_linearisations(plant, region_grid(sp.region_min, sp.region_max, term.lmi_grid))
    expected = zeta_candidates(lqr_spectral_radius(A, B, spec.Q, spec.R))
    tried: list[float] = []

    def failing_gain(design, plant, zeta=None, tube=False, given=None):
        tried.append(zeta)
        raise DesignError("terminal LMI: test", DesignFailure.LMI_INACCURATE)

    monkeypatch.setattr(pipeline, "step_gain", failing_gain)
    lines: list[str] = []
    with pytest.raises(DesignError) as info:
        design_all(spec, report=lines.append)
    assert info.value.reason is DesignFailure.LMI_INACCURATE
    # theta = 0.5, 0.7, 0.9, 0.35, 0.2: after 0.5 the larger zetas are those of 0.35 and 0.2
    assert expected[0] < expected[3] < expected[4] and max(expected[1:3]) < expected[0]
    assert tried == [expected[0], expected[3], expected[4]]
    assert lines[0].startswith("zeta candidates ") and "rho_K" in lines[0]
