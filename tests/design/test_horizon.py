"""The horizon diagnosed after a failed Ass. 7.5: its scores recomputed by hand on the
antenna of the corpus (linear nominal model, x_s = (y, 0), u_s = 0), and the design
iteration that follows it (``design.invariance_retry: horizon``) against the one that does
not (``zeta``), at a perturbation scale where the spec's horizon fails Ass. 7.5."""

from __future__ import annotations

import pytest
from antenna_case import antenna_spec, first_try, holding_by_hand

from rnmpct_cli.design.horizon import invariance_horizon
from rnmpct_cli.design.pipeline import design_all
from rnmpct_cli.errors import DesignFailure
from rnmpct_cli.model.plant import build_plant
from rnmpct_cli.model.spec import InvarianceRetry, PlantSpec
from rnmpct_cli.verify import failed_checks

SCALE = 0.0683  # of the source's w_bar: N_p = 5 fails Ass. 7.5 (docs/corpus.md)


def _antenna(retry: InvarianceRetry) -> PlantSpec:
    return antenna_spec(retry, SCALE)


@pytest.fixture(scope="module")
def failed_try():
    return first_try(_antenna(InvarianceRetry.HORIZON))


def test_the_scores_are_those_computed_by_hand(failed_try) -> None:
    d, plant = failed_try
    choice = invariance_horizon(d, plant, 6)
    assert choice is not None
    assert list(choice.horizons) == [1, 2, 3, 4, 5, 6]
    for i, N in enumerate(choice.horizons):
        count, c = holding_by_hand(d, int(N))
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
