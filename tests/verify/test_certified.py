"""Certified replacements of the sampled checks (on the pendulum: seconds, not minutes)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rnmpct_cli.model.plant import build_plant
from rnmpct_cli.verify import Evidence, verify_design
from rnmpct_cli.verify.assumptions import offset_vs_terminal_b1
from rnmpct_cli.verify.certified import IMPLICIT_CONDITIONS, NEEDS_CLOSED_FORM


@pytest.fixture(scope="module")
def certified(pendulum) -> dict:
    """The certified checks of the pendulum design, by name."""
    _, plant, design, _ = pendulum
    return _certified(design, plant)


def _certified(design, plant) -> dict:
    checks = verify_design(design, plant, certify=True)
    return {c.name: c for c in checks}


def test_certified_lipschitz_check_catches_a_table_below_an_attained_value(pendulum) -> None:
    _, plant, design, _ = pendulum
    lt = design.lipschitz
    bad = replace(lt, L_x=0.9 * lt.L_x, L_v=0.9 * lt.L_v, L_w=0.9 * lt.L_w)
    c = _certified(replace(design, lipschitz=bad), plant)["ass1.lipschitz_upper_bound"]
    assert not c.passed and c.evidence is Evidence.CERTIFIED
    assert "not an upper bound" in c.detail


def test_without_closed_form_the_checks_are_certified_from_krawczyk_enclosures(
    pendulum, certified
) -> None:
    """The pendulum with its closed form hidden: every check that needs steady states is
    certified from the Krawczyk enclosures (Ass. 7.5 by the per-y-box bounds over their
    steady-state boxes), as with the closed form."""
    _, plant, design, _ = pendulum
    checks = _certified(design, replace(plant, closed_form=None))
    assert set(IMPLICIT_CONDITIONS) == set(NEEDS_CLOSED_FORM)
    for n in NEEDS_CLOSED_FORM:
        c, ref = checks[n], certified[n]
        assert ref.evidence is Evidence.CERTIFIED, n
        assert c.evidence is Evidence.CERTIFIED and c.passed and c.margin >= 0, (n, c)
    assert "y-box" in checks["ass7.5_invariance"].method
    # L_g over Y_t from the Krawczyk derivatives against the closed form's over its box
    b1, ref = checks["ass10.offset_vs_terminal"].margin, certified["ass10.offset_vs_terminal"]
    assert ref.evidence is Evidence.CERTIFIED and b1 == pytest.approx(ref.margin, rel=0.05)
    # the Lipschitz tables need no closed form
    assert checks["ass1.lipschitz_upper_bound"].evidence is Evidence.CERTIFIED


def test_too_large_rho_is_not_certified_and_the_certified_level_is_named(pendulum) -> None:
    _, plant, design, _ = pendulum
    lv = design.level
    big = 1.5 * lv.rho
    level = replace(lv, rho=big, rho_omega=(np.sqrt(big) + lv.inflation) ** 2)
    checks = _certified(replace(design, level=level), plant)
    c = checks["ass7.2_omega_in_Z"]
    assert not c.passed  # the sampled check already fails ...
    assert "NOT CERTIFIED" in c.detail and "largest certified rho" in c.detail
    # ... and the certified level it names is below the one asked for, near the design's
    rho_c = float(c.detail.split("largest certified rho = ")[1].split()[0])
    assert lv.rho <= rho_c < big


def test_the_certificate_is_the_same_every_run(pendulum, certified) -> None:
    """Budgets count boxes, never seconds: a second run gives the same checks, bit for bit
    (margins, details with their box counts), whatever the load of the machine."""
    _, plant, design, _ = pendulum
    again = _certified(design, plant)
    assert list(again) == list(certified)
    for name, c in certified.items():
        assert (again[name].margin, again[name].detail, again[name].method) == (
            c.margin,
            c.detail,
            c.method,
        ), name


@pytest.mark.slow  # 16 s: a verification that runs its box budget out
def test_a_spent_box_budget_is_not_certified_and_says_so(pendulum, reference) -> None:
    """On the pendulum the y-box bounds alone settle Ass. 7.5 and the decrease (the
    sign-keeping bound: no directional box, so a budget of 50 changes nothing). On the
    four-tank the directional search needs about 120 000 boxes: with 50 it runs out, and both
    conditions it decides stay sampled, flagged NOT CERTIFIED with the budget spent, the boxes
    left unsettled and the option to raise; never a certified pass."""
    _, plant, design, _ = pendulum
    checks = {c.name: c for c in verify_design(design, plant, certify=True, max_boxes=50)}
    for name in ("ass7.5_invariance", "ass7.lyapunov_decrease"):
        c = checks[name]
        assert c.evidence is Evidence.CERTIFIED and "y-box interval matrices" in c.method
        assert c.not_certified == ""
    plant4 = build_plant(reference.spec)
    checks = {c.name: c for c in verify_design(reference, plant4, certify=True, max_boxes=50)}
    for name in ("ass7.5_invariance", "ass7.lyapunov_decrease"):
        c = checks[name]
        assert c.evidence is Evidence.SAMPLED and "NOT CERTIFIED" in c.detail
        assert "box budget of 50 spent with" in c.not_certified
        assert "boxes unsettled: raise --max-boxes" in c.not_certified
    # the other searches keep their own budgets: still certified
    assert checks["ass7.2_omega_in_Z"].evidence is Evidence.CERTIFIED
    assert checks["lmi.contraction"].evidence is Evidence.CERTIFIED


def test_pendulum_is_certified_with_nothing_sampled(certified) -> None:
    assert [n for n, c in certified.items() if not c.passed] == []
    assert [n for n, c in certified.items() if c.evidence is Evidence.SAMPLED] == []
    assert sum(c.evidence is Evidence.CERTIFIED for c in certified.values()) == 10


def test_certified_b1_uses_the_certified_L_g_rounded_outward(pendulum, certified) -> None:
    _, _, design, _ = pendulum
    c = certified["ass10.offset_vs_terminal"]
    L_g = float(c.detail.split("L_g <= ")[1].split(";")[0])
    b1 = offset_vs_terminal_b1(design.spec.T, design.gain.P, L_g, outward=True)
    assert c.margin == pytest.approx(b1, rel=1e-3)  # L_g printed to 4 digits
    assert c.margin <= float(c.detail.split("sampled: ")[1])  # certified L_g >= sampled
