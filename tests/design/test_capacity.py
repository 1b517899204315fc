"""Perturbation capacity: s* brackets the threshold of the design in the scale of w̄, checked
by calling ``design_all`` directly at s* and at s* (1 + tol); the budget counts attempts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rnmpct_cli.design import Capacity, design_all, perturbation_capacity, scaled_spec
from rnmpct_cli.errors import DesignError, DesignFailure, SpecError
from rnmpct_cli.model.spec import parse_spec, spec_from_dict


def _tiny(bound: float) -> dict:
    """A 1-state discrete plant x+ = 0.9 x + 0.1 u + 0.05 x^2 + w, one try per design: the
    tubes grow with w̄ until the tightened constraints leave no admissible setpoint."""
    return {
        "name": "tiny",
        "states": [{"name": "x", "unit": "1"}],
        "inputs": [{"name": "u", "unit": "1"}],
        "perturbations": [{"name": "w", "unit": "1", "bound": bound}],
        "outputs": [{"name": "y", "unit": "1", "expr": "x"}],
        "dynamics": {"type": "discrete", "next": {"x": "0.9*x + 0.1*u + 0.05*x**2 + w"}},
        "constraints": {"x": {"min": [-1.0], "max": [1.0]}, "u": {"min": [-2.0], "max": [2.0]}},
        "mpc": {"horizon": 2, "Q": 1.0, "R": 0.1, "T": 10.0},
        "steady_state": {"x": {"x": "y"}, "u": {"u": "(0.1*y - 0.05*y**2)/0.1"}},
        "design": {
            "lipschitz": {"method": "sampled", "grid": 5, "random": 2000, "local_starts": 0},
            "terminal": {"zeta": [0.9], "lmi_grid": 5, "check_grid": 9, "rho_samples": 200},
            "setpoints": {"region": {"min": [-0.5], "max": [0.5]}, "grid": 41},
            "max_tries": 1,
        },
    }


def _designs(spec) -> bool:
    try:
        design_all(spec)
    except DesignError:
        return False
    return True


@pytest.fixture(scope="module")
def above() -> tuple:
    """A spec that designs at scale 1: the search goes up, then bisects."""
    spec = spec_from_dict(_tiny(0.4))
    return spec, perturbation_capacity(spec, tol=0.05, max_attempts=20)


@pytest.fixture(scope="module")
def below() -> tuple:
    """A spec that fails at scale 1: the search goes down, then bisects."""
    spec = spec_from_dict(_tiny(1.2))
    return spec, perturbation_capacity(spec, tol=0.1, max_attempts=20)


@pytest.mark.parametrize("case", ["above", "below"])
def test_s_star_brackets_the_threshold(case, request) -> None:
    spec, cap = request.getfixturevalue(case)
    assert isinstance(cap, Capacity) and cap.converged
    assert 0 < cap.s_star < cap.s_fail < math.inf
    assert cap.s_fail == pytest.approx(cap.s_star * (1 + cap.tol), rel=1e-12)
    # independently: design_all itself at both scales
    assert _designs(scaled_spec(spec, cap.s_star))
    with pytest.raises(DesignError) as info:
        design_all(scaled_spec(spec, cap.s_star * (1 + cap.tol)))
    assert info.value.reason is cap.reason
    np.testing.assert_allclose(cap.w_bar_star, cap.s_star * spec.w_bar)


def test_the_search_direction_and_its_record(above, below) -> None:
    spec, cap = above
    assert cap.trials[0].scale == 1.0 and cap.trials[0].designed
    assert cap.s_star >= 1.0
    assert cap.attempts == len(cap.trials) <= 20
    assert cap.trials[0].design is not None and cap.trials[0].design.level is not None
    low_spec, low = below
    assert low.trials[0].scale == 1.0 and not low.trials[0].designed
    assert low.trials[0].reason in set(DesignFailure)
    assert low.s_star < 1.0
    # every trial's bounds are its scale times the spec's; no scale is tried twice
    for sp, c in ((spec, cap), (low_spec, low)):
        for t in c.trials:
            np.testing.assert_allclose(t.w_bar, t.scale * sp.w_bar)
        assert len({t.scale for t in c.trials}) == len(c.trials)


def test_the_budget_counts_attempts() -> None:
    spec = spec_from_dict(_tiny(0.4))
    cap = perturbation_capacity(spec, tol=0.05, max_attempts=2)
    assert cap.attempts == 2 and not cap.converged
    assert cap.s_star >= 1.0  # scale 1 designed; the next step failed or designed


def test_a_check_that_refuses_counts_as_a_failure() -> None:
    spec = spec_from_dict(_tiny(0.4))
    cap = perturbation_capacity(spec, max_attempts=3, check=lambda d, p: ["refused"])
    assert cap.s_star == 0.0 and cap.reason is DesignFailure.CHECKS_FAILED
    assert "refused" in cap.message and cap.trials[0].design is not None


def test_the_level_scan_takes_part_in_every_attempt() -> None:
    """With the certified level scan of ``rnmpct design all`` (``level_scan``), s* is the
    scale at which that command designs: a scan that certifies no level refuses every
    scale (NOT_CERTIFIED), one that does not apply (None) leaves s* as without it, and the
    scan runs on the tries that passed their check."""
    from rnmpct_cli.design.certified import CertifiedLevel, CertifiedOutcome

    spec = spec_from_dict(_tiny(0.4))
    scanned: list[float] = []

    def none_certified(d, plant):
        scanned.append(float(d.spec.w_bar[0]))
        rho = float(d.level.rho)
        return CertifiedLevel(CertifiedOutcome.NONE, 0.0, rho, (rho,), 0, -1.0, -1.0, 1)

    cap = perturbation_capacity(
        spec, max_attempts=3, check=lambda d, p: [], level_scan=none_certified
    )
    assert cap.s_star == 0.0 and cap.reason is DesignFailure.NOT_CERTIFIED
    assert scanned and scanned[0] == pytest.approx(0.4)
    plain = perturbation_capacity(spec, tol=0.05, max_attempts=4, check=lambda d, p: [])
    same = perturbation_capacity(
        spec, tol=0.05, max_attempts=4, check=lambda d, p: [], level_scan=lambda d, p: None
    )
    assert same.s_star == plain.s_star > 0.0


def test_scaled_spec_and_bad_input() -> None:
    spec = spec_from_dict(_tiny(0.4))
    half = scaled_spec(spec, 0.5)
    np.testing.assert_allclose(half.w_bar, 0.5 * spec.w_bar)
    assert np.array_equal(half.x_max, spec.x_max)
    # its text is the scaled spec's: parsed again it gives the same bounds bit for bit
    assert half.sha256 != spec.sha256 and "multiplied by 0.5" in half.text
    again = parse_spec(half.text, half.source)
    assert np.array_equal(again.w_bar, half.w_bar) and np.array_equal(again.Q, spec.Q)
    with pytest.raises(SpecError):
        perturbation_capacity(spec_from_dict(_tiny(0.0)))
    with pytest.raises(ValueError):
        perturbation_capacity(spec, tol=0.0)
    with pytest.raises(ValueError):
        scaled_spec(spec, -1.0)


def test_a_failure_of_the_lmi_at_every_try_stops_the_search() -> None:
    """zeta = 1e-4 is infeasible for x+ ~ 0.9 x + 0.1 u with |u| bounded by the LMI fit:
    every try fails at the LMI, which does not use w̄, so one attempt settles s* = 0."""
    data = _tiny(0.4)
    data["design"]["terminal"]["zeta"] = [1e-4]
    data["design"]["max_tries"] = 1
    spec = spec_from_dict(data)
    seen: list[DesignFailure] = []
    with pytest.raises(DesignError):
        design_all(spec, on_failure=seen.append)
    cap = perturbation_capacity(spec, max_attempts=5)
    assert seen and all(r.is_lmi for r in seen)
    assert cap.independent_of_w and cap.converged and cap.attempts == 1
    assert cap.s_star == 0.0 and cap.reason.is_lmi
    assert cap.trials[0].try_reasons == tuple(seen)


def test_design_diagnose_prints_s_star_and_what_binds_above_it(
    tmp_path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`rnmpct design diagnose`: the printed s* designs with its checks (design_and_verify at
    that scale accepts), the printed failing scale does not, and the reason is typed."""
    import re

    import yaml

    from rnmpct_cli.cli import main
    from rnmpct_cli.io import load_design
    from rnmpct_cli.model.plant import build_plant
    from rnmpct_cli.verify import design_and_verify, failed_checks

    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(_tiny(1.2)), encoding="utf-8")
    with pytest.raises(SystemExit) as info:
        main(["design", "diagnose", str(path), "--attempts", "12", "--tol", "0.1"])
    assert info.value.code in (0, None)
    out = capsys.readouterr().out
    s_star = float(re.search(r"s\* = ([0-9.e+-]+): w_bar = \[", out).group(1))
    fail = re.search(r"at s = ([0-9.e+-]+): ([a-z_]+): ", out)
    spec = spec_from_dict(_tiny(1.2))
    design, _ = design_and_verify(scaled_spec(spec, s_star))
    assert failed_checks(design, build_plant(design.spec)) == [] and 0 < s_star < 1
    DesignFailure(fail.group(2))  # a typed reason
    # the command it prints designs at the exact s* and the artifact holds the scaled spec
    exact = re.search(r"design it: rnmpct design all \S+ --w-scale ([0-9.e+-]+) -o", out)
    assert exact is not None and float(exact.group(1)) == pytest.approx(s_star, rel=1e-3)
    art = tmp_path / "at_s_star.h5"
    with pytest.raises(SystemExit) as info:
        main(["design", "all", str(path), "--w-scale", exact.group(1), "-o", str(art)])
    assert info.value.code in (0, None), capsys.readouterr().out
    scaled = load_design(art).spec
    assert np.array_equal(scaled.w_bar, spec.w_bar * float(exact.group(1)))
    assert "multiplied by" in scaled.text
    try:  # above s*: no try finishes, or the finished one fails its checks
        worse, _ = design_all(scaled_spec(spec, float(fail.group(1))), check=failed_checks)
    except DesignError:
        return
    assert failed_checks(worse, build_plant(worse.spec)) != []
