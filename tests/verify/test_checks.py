"""`verify_design` passes on the reference artifact, in a fixed order, and `design_and_verify`
accepts a design only when its checks pass."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import CONFIGS

from rnmpct_cli.executor import LocalExecutor
from rnmpct_cli.model.plant import build_plant
from rnmpct_cli.model.spec import load_spec
from rnmpct_cli.verify import Evidence, design_and_verify, failed_checks, verify_design
from rnmpct_cli.verify import checks as checks_module
from rnmpct_cli.verify.level_scan import certified_level_scan

#: every check of a complete design, in the order the report lists them
NAMES = [
    "ass2.constraint_sets",
    "ass1.lipschitz_upper_bound",
    "ass1.lipschitz_structural_zeros",
    "ass1.lipschitz_gain",
    "lemma.F_R_consistency",
    "tubes.nonempty",
    "ass3.steady_state_jacobian",
    "ass4.feedback_law",
    "lmi.contraction",
    "lmi.lyapunov_decrease",
    "ass7.rho_positive",
    "ass7.4_xf_plus_F_in_omega",
    "ass7.2_omega_in_Z",
    "ass7.3_xf_in_Z",
    "ass7.5_invariance",
    "ass7.lyapunov_decrease",
    "ass8.stage_cost_definite",
    "ass8.terminal_cost_definite",
    "ass9.setpoints_admissible",
    "ass9.setpoints_bounded",
    "ass10.offset_vs_terminal",
]


def test_reference_artifact_passes_every_check(reference, plant) -> None:
    checks = verify_design(reference, plant)
    assert [c.name for c in checks] == NAMES
    assert [c.name for c in checks if not c.passed] == []
    # every check says how it was obtained and carries a finite margin and a typed evidence
    assert all(c.method and np.isfinite(c.margin) for c in checks)
    assert all(isinstance(c.evidence, Evidence) for c in checks)


def test_an_incomplete_design_fails_one_check_naming_the_missing_groups(reference, plant):
    (c,) = verify_design(replace(reference, level=None, tubes=None), plant)
    assert c.name == "design.complete" and not c.passed
    assert "tubes" in c.detail and "level" in c.detail


def test_design_and_verify_accepts_by_the_failed_checks(monkeypatch, spec) -> None:
    seen = {}

    def fake_design_all(spec_, report, max_tries, check, executor, level_scan):
        seen.update(
            spec=spec_, max_tries=max_tries, check=check, executor=executor, scan=level_scan
        )
        return "design", ["log"]

    monkeypatch.setattr(checks_module, "design_all", fake_design_all)
    assert design_and_verify(spec, max_tries=3) == ("design", ["log"])
    assert seen == {
        "spec": spec,
        "max_tries": 3,
        "check": failed_checks,
        "executor": None,
        "scan": certified_level_scan,
    }
    ex = LocalExecutor(threads=2)
    design_and_verify(spec, max_tries=3, executor=ex)
    assert seen["executor"] is ex


def test_failed_checks_names_the_failures(reference, plant) -> None:
    assert failed_checks(reference, plant) == []
    lv = reference.level
    bad = replace(reference, level=replace(lv, rho_omega=lv.rho))
    assert failed_checks(bad, plant) == ["ass7.4_xf_plus_F_in_omega"]


def test_paper_config_is_flagged_by_name(cheap_spec) -> None:
    paper = load_spec(CONFIGS / "four_tank_paper.yaml")
    paper = replace(paper, design=replace(paper.design, lipschitz=cheap_spec.design.lipschitz))
    d, log = design_and_verify(paper, max_tries=1)
    failed = set(failed_checks(d, build_plant(paper)))
    # the paper's P does not satisfy the stated (linearised and nonlinear) decrease
    assert {"lmi.lyapunov_decrease", "ass7.lyapunov_decrease"} <= failed
    assert "failed" in log[-1] and "lmi.lyapunov_decrease" in log[-1]
    assert d.level.rho == pytest.approx(0.1273)
