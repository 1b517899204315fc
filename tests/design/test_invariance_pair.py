"""K and P chosen for the invariance (``design.invariance_retry: capacity``).

Checked against independent computations: the LMIs by their eigenvalues, the inflation by
every vertex of the box, the optimum against the volume LMI's P scaled into the same room,
the linearised capacity by the hand count of :mod:`antenna_by_hand` (the antenna's nominal
model is linear), and the design iteration against the horizon retry alone."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
from antenna_case import antenna_spec, first_try, holding_by_hand

from rnmpct_cli.design import invariance_pair
from rnmpct_cli.design.gain import solve_gain_lmi
from rnmpct_cli.design.invariance_pair import (
    MAX_VERTICES,
    InvarianceGain,
    box_vertices,
    invariance_gain,
    room_gain_lmi,
)
from rnmpct_cli.design.pipeline import (
    Attempt,
    design_all,
    next_attempt,
)
from rnmpct_cli.errors import DesignFailure
from rnmpct_cli.model.plant import build_plant
from rnmpct_cli.model.spec import InvarianceRetry, PlantSpec
from rnmpct_cli.verify import failed_checks

SCALE = 0.095  # of the source's w_bar: N_p = 5 fails Ass. 7.5, and the horizon retry in 2 tries


def _antenna(retry: InvarianceRetry, scale: float = SCALE) -> PlantSpec:
    return antenna_spec(retry, scale)


@pytest.fixture(scope="module")
def failed_try():
    return first_try(_antenna(InvarianceRetry.CAPACITY))


def _lmis_hold(A, B, K, P, Q, R, zeta, tol=1e-7) -> bool:
    """The contraction and decrease LMIs at every (A_j, B_j), by eigenvalues."""
    scale = np.linalg.eigvalsh(P).max()
    for Aj, Bj in zip(A, B, strict=True):
        AK = Aj + Bj @ K
        M = AK.T @ P @ AK
        if np.linalg.eigvalsh(M - zeta * P).max() > tol * scale:
            return False
        if np.linalg.eigvalsh(M - P + Q + K.T @ R @ K).max() > tol * scale:
            return False
    return True


def _max_over_vertices(P: np.ndarray, F: np.ndarray) -> float:
    E = np.array([np.array(s) * F for s in itertools.product((-1.0, 1.0), repeat=F.size)])
    return float(np.einsum("ij,jk,ik->i", E, P, E).max())


def _two_plants() -> list[tuple[np.ndarray, np.ndarray]]:
    """Linearisations of a small uncertain plant (two vertices)."""
    A = np.array([[[1.0, 0.1], [0.0, 0.95]], [[1.0, 0.12], [0.02, 0.9]]])
    B = np.array([[[0.0], [0.1]], [[0.005], [0.12]]])
    return A, B


def test_box_vertices_are_the_distinct_corners() -> None:
    F = np.array([0.5, 0.0, 2.0])
    E = box_vertices(F)
    corners = {tuple(np.array(s) * F) for s in itertools.product((-1.0, 1.0), repeat=3)}
    assert len(E) == 4 == len(corners)
    assert {tuple(e) for e in E} == corners


def _ratio_by_hand(K, P, room_x, room_u, F) -> float:
    """Squared inflation over every vertex, in units of the largest level that fits."""
    Pi = np.linalg.inv(P)
    widths = np.concatenate([np.diag(Pi) / room_x**2, np.diag(K @ Pi @ K.T) / room_u**2])
    return _max_over_vertices(P, F) * float(widths.max())


def test_the_room_lmi_meets_the_lmis_and_beats_the_volume_lmi() -> None:
    A, B = _two_plants()
    Q, R = np.diag([1.0, 0.5]), np.array([[0.1]])
    zeta = 0.9
    room_x, room_u = np.array([0.4, 0.3]), np.array([0.5])
    F = np.array([0.0, 0.05])  # the perturbation enters the second state only
    K, P, ratio, status = room_gain_lmi(A, B, Q, R, zeta, zeta, room_x, room_u, F)
    assert status == "optimal"
    assert _lmis_hold(A, B, K, P, Q, R, zeta)
    assert ratio == pytest.approx(_ratio_by_hand(K, P, room_x, room_u, F), rel=1e-9)
    # the volume LMI's (K, P) meets the same contraction LMIs, and the ratio does not
    # depend on the scale of P: it is feasible for the room LMI, so no better
    Kv, Pv, _, _ = solve_gain_lmi(A, B, Q, R, zeta, room_x, room_u)
    assert _lmis_hold(A, B, Kv, Pv, Q, R, zeta)
    volume = _ratio_by_hand(Kv, Pv, room_x, room_u, F)
    assert ratio <= volume * (1 + 1e-5)
    assert ratio < 0.85 * volume  # and here clearly better (0.032 against 0.040): the volume
    # objective ignores F


def test_beyond_the_vertex_limit_the_s_procedure_is_sound_and_no_better(monkeypatch) -> None:
    """n = 7 with every half-width nonzero: 128 vertices > MAX_VERTICES, so the S-procedure
    bounds the inflation. Its feasible set lies inside the vertex LMIs' (every vertex of the
    box is in the ellipsoid), so the exact vertex LMIs do at least as well."""
    n = 7
    rng = np.random.default_rng(3)
    A = np.stack([0.8 * np.eye(n) + 0.05 * rng.standard_normal((n, n)) for _ in range(2)])
    B = np.stack([rng.standard_normal((n, 1)) * 0.1 for _ in range(2)])
    F = 0.01 * (1 + rng.random(n))
    args = (A, B, np.eye(n), np.eye(1), 0.9, 0.9, np.ones(n), np.ones(1), F)
    assert 2**n > MAX_VERTICES
    K, P, ratio, _ = room_gain_lmi(*args)
    assert _lmis_hold(A, B, K, P, np.eye(n), np.eye(1), 0.9)
    assert ratio == pytest.approx(_ratio_by_hand(K, P, np.ones(n), np.ones(1), F), rel=1e-9)
    monkeypatch.setattr(invariance_pair, "MAX_VERTICES", 2**n)
    _, _, exact, _ = room_gain_lmi(*args)
    assert exact <= ratio * (1 + 1e-5)


def test_the_chosen_pair_scores_by_hand_and_beats_the_tries(failed_try) -> None:
    d, plant = failed_try
    got = invariance_gain(d, plant)
    assert isinstance(got, InvarianceGain)
    assert got.horizon == 1 and got.score >= 1.0 and got.score > got.base_score
    assert got.score == max(got.scores) and got.zeta in got.zetas
    # the LMIs of the design (slack 0.1 on Q, R; the spec's slack rule on zeta) hold
    t = d.spec.design.terminal
    A = np.array([[1.0, 0.1], [0.0, 1 - 0.1 * 5.05]])[None]
    B = np.array([[0.0], [0.1 * 0.787]])[None]
    zl = got.zeta * (1 - t.contraction_rule.contraction_slack(got.zeta, t.lmi_slack))
    assert _lmis_hold(A, B, got.K, got.P, 1.1 * d.spec.Q, 1.1 * d.spec.R, zl)
    # the score by hand: some grid output holds just below it, none just above
    chosen = replace(d, gain=replace(d.gain, K=got.K, P=got.P))
    for s, holds in ((0.999 * got.score, True), (1.01 * got.score, False)):
        trial = replace(chosen, spec=replace(d.spec, w_bar=s * d.spec.w_bar))
        count, _ = holding_by_hand(trial, 1)
        assert (count > 0) is holds, s
    # and the try's own pair holds only below 1 (it failed)
    count, _ = holding_by_hand(d, 1)
    assert got.base_score < 1.0 or count > 0


def test_an_empty_grid_scores_only_the_given_zetas(failed_try) -> None:
    """``grid=()``: only ``zetas`` are solved; the best of the full grid's scores at those
    zetas is the same pair (each ζ is scored on its own)."""
    d, plant = failed_try
    full = invariance_gain(d, plant)
    assert full is not None
    only = invariance_gain(d, plant, (full.zeta, 0.999), grid=())
    assert only is not None and set(only.zetas) <= {full.zeta, 0.999}
    assert only.zeta == full.zeta and only.score == full.score
    np.testing.assert_array_equal(only.K, full.K)
    assert invariance_gain(d, plant, (), grid=()) is None  # nothing to score


def test_the_iteration_designs_with_the_chosen_pair_where_the_horizon_alone_does_not() -> None:
    seen: dict[InvarianceRetry, list[DesignFailure]] = {r: [] for r in InvarianceRetry}
    d, log = design_all(
        _antenna(InvarianceRetry.CAPACITY),
        max_tries=2,
        check=failed_checks,
        on_failure=seen[InvarianceRetry.CAPACITY].append,
    )
    assert seen[InvarianceRetry.CAPACITY] == [DesignFailure.INVARIANCE]
    assert log[-1].endswith("all checks pass"), log
    assert d.gain.source == "invariance" and d.N == 1
    assert failed_checks(d, build_plant(d.spec)) == []
    _, log2 = design_all(
        _antenna(InvarianceRetry.HORIZON),
        max_tries=2,
        check=failed_checks,
        on_failure=seen[InvarianceRetry.HORIZON].append,
    )
    assert seen[InvarianceRetry.HORIZON] == [DesignFailure.INVARIANCE] * 2, log2


def test_next_attempt_takes_the_pair_and_drops_it_on_other_failures() -> None:
    region = (np.zeros(1), np.ones(1))
    att = Attempt((0.8, 0.9), 0, 5, region)
    pair = InvarianceGain(np.zeros((1, 2)), np.eye(2), 0.5, 1, 2.0, 0.5, (0.5,), (2.0,))
    nxt = next_attempt(att, DesignFailure.INVARIANCE, 1, 0.9, 12, True, horizon=3, given=pair)
    assert nxt.given is pair and nxt.horizon == 1 and nxt.zeta_index == 0
    # a horizon retry after the pair failed again keeps it
    again = next_attempt(nxt, DesignFailure.INVARIANCE, 2, 0.9, 12, True, horizon=2)
    assert again.given is pair and again.horizon == 2
    # any other retry solves the LMIs again
    for reason in (DesignFailure.LMI_INACCURATE, DesignFailure.NO_TERMINAL_ROOM):
        assert next_attempt(nxt, reason, 2, 0.9, 12, True).given is None
