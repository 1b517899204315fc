"""The horizon diagnosed after a failed Ass. 7.5: its scores recomputed by hand on the
antenna of the corpus (linear nominal model, x_s = (y, 0), u_s = 0), and the design
iteration that follows it (``design.invariance_retry: horizon``) against the one that does
not (``zeta``), at a perturbation scale where the spec's horizon fails Ass. 7.5."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
from conftest import CONFIGS

from rnmpct_cli.design.capacity import scaled_spec
from rnmpct_cli.design.horizon import invariance_horizon
from rnmpct_cli.design.pipeline import (
    design_all,
    step_gain,
    step_lipschitz,
    step_setpoints,
    step_tubes,
)
from rnmpct_cli.design.types import Design
from rnmpct_cli.errors import DesignFailure
from rnmpct_cli.model.plant import build_plant
from rnmpct_cli.model.spec import InvarianceRetry, PlantSpec, load_spec
from rnmpct_cli.verify import failed_checks

SCALE = 0.0683  # of the source's w_bar: N_p = 5 fails Ass. 7.5 (docs/corpus.md)
#: the contraction factors fixed (the spec gives none, so the plant's would be tried): the
#: measured premise above is that of these
ZETAS = (0.8, 0.85, 0.9, 0.75, 0.7)


def _antenna(retry: InvarianceRetry) -> PlantSpec:
    spec = scaled_spec(load_spec(CONFIGS / "corpus" / "kothare_antenna.yaml"), SCALE)
    terminal = replace(spec.design.terminal, zeta=ZETAS)
    return replace(spec, design=replace(spec.design, invariance_retry=retry, terminal=terminal))


@pytest.fixture(scope="module")
def failed_try():
    spec = _antenna(InvarianceRetry.HORIZON)
    plant = build_plant(spec)
    d = step_gain(Design(spec, horizon=spec.horizon), plant)
    d = step_lipschitz(d, plant)
    d = step_setpoints(step_tubes(d), plant)
    return d, plant


def _by_hand(d: Design, N: int) -> tuple[int, float]:
    """Grid outputs that can hold the linearised invariance at horizon N, and c(N)."""
    spec, K, P = d.spec, d.gain.K, d.gain.P
    lt = d.lipschitz
    F = [lt.L_w @ spec.w_bar]
    for _ in range(N):
        F.append(lt.L_x @ F[-1])
    R = [np.zeros(spec.n)]
    for j in range(N):
        R.append(R[-1] + F[j])
    # c: the largest P-norm over the vertices of the box F(N-1)
    c = max(
        float(np.sqrt(e @ P @ e))
        for e in (np.array(s) * F[N - 1] for s in itertools.product((-1, 1), repeat=spec.n))
    )
    # linearised contraction: A + B K is the same matrix at every steady state
    A = np.array([[1.0, 0.1], [0.0, 1 - 0.1 * 5.05]])
    B = np.array([[0.0], [0.1 * 0.787]])
    AK = A + B @ K
    Lc = np.linalg.cholesky(P)
    rz = np.linalg.norm(Lc.T @ AK @ np.linalg.inv(Lc.T), 2)
    need = rz * c / (1 - rz)
    Pi = np.linalg.inv(P)
    sx = np.sqrt(np.diag(Pi))
    su = float(np.sqrt((K @ Pi @ K.T)[0, 0]))
    eps = spec.design.setpoints.epsilon
    KR = [float((np.abs(K) @ r)[0]) for r in R]
    count = 0
    for y in d.setpoints.grid[:, 0]:
        xs, us = np.array([y, 0.0]), 0.0
        # slack of x_s and u_s in Z_pi(j): state-wise and of the input
        gx = [np.minimum(xs - spec.x_min - R[j], spec.x_max - R[j] - xs) for j in range(N + 1)]
        gu = [min(us - spec.u_min[0] - KR[j], spec.u_max[0] - KR[j] - us) for j in range(N + 1)]
        room = [min((gx[j] / sx).min(), gu[j] / su) for j in range(N + 1)]
        m0 = min(gx[N].min(), gu[N]) - eps
        if m0 >= 0 and room[N] >= need and room[N - 1] >= need + c:
            count += 1
    return count, c


def test_the_scores_are_those_computed_by_hand(failed_try) -> None:
    d, plant = failed_try
    choice = invariance_horizon(d, plant, 6)
    assert choice is not None
    assert list(choice.horizons) == [1, 2, 3, 4, 5, 6]
    for i, N in enumerate(choice.horizons):
        count, c = _by_hand(d, int(N))
        assert choice.holding[i] == count, N
        assert choice.inflation[i] == pytest.approx(c, rel=1e-9)
    # the spec's horizon (5) leaves no setpoint an invariant level; the choice does
    assert choice.holding[4] == 0 < choice.holding[choice.horizon - 1]
    assert choice.holding[choice.horizon - 1] == choice.holding.max()


def test_the_iteration_follows_the_diagnosed_horizon() -> None:
    """Two tries each: after the failed Ass. 7.5 at N_p = 5, ``horizon`` designs at the
    diagnosed horizon (every check passes), ``zeta`` tries the next zeta and fails again."""
    seen: dict[InvarianceRetry, list[DesignFailure]] = {r: [] for r in InvarianceRetry}
    d, log = design_all(
        _antenna(InvarianceRetry.HORIZON),
        max_tries=2,
        check=failed_checks,
        on_failure=seen[InvarianceRetry.HORIZON].append,
    )
    assert seen[InvarianceRetry.HORIZON] == [DesignFailure.INVARIANCE]
    assert log[-1].endswith("all checks pass") and d.N < 5
    assert failed_checks(d, build_plant(d.spec)) == []
    d2, log2 = design_all(
        _antenna(InvarianceRetry.ZETA),
        max_tries=2,
        check=failed_checks,
        on_failure=seen[InvarianceRetry.ZETA].append,
    )
    assert seen[InvarianceRetry.ZETA] == [DesignFailure.INVARIANCE] * 2
    assert d2.N == 5 and "zeta=0.85" in log2[-1]
