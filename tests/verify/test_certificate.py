"""The certificate: evidence counts, the strict verdict and the Markdown report."""

from __future__ import annotations

import re

import pytest

from rnmpct_cli.verify import (
    Check,
    Evidence,
    Verification,
    render_report,
    run_verification,
    strict_checks,
)

E = Evidence


def _v(*checks: Check, strict: bool = False) -> Verification:
    return Verification("toy", "abc", 3, strict_checks(checks) if strict else checks, strict)


CHECKS = (
    Check("exact", "Ass. 2", True, 1.0, "exact", "w", E.EXACT),
    Check("built", "Ass. 4", True, 0.0, "by construction", "b", E.BY_CONSTRUCTION),
    Check("cert", "Ass. 7.5", True, 0.1, "certified", "c", E.CERTIFIED),
    Check("samp", "Ass. 3", True, 0.2, "sampled (9)", "s", E.SAMPLED),
)


def test_by_construction_is_not_counted_among_the_passing_checks() -> None:
    v = _v(*CHECKS)
    assert v.passed and v.failed == []
    assert v.summary() == "all 3 checks pass; 1 more hold by construction"
    assert v.evidence_counts == {E.EXACT: 1, E.BY_CONSTRUCTION: 1, E.CERTIFIED: 1, E.SAMPLED: 1}
    assert _v(*CHECKS[:1]).summary() == "all 1 checks pass"


def test_strict_fails_exactly_the_sampled_checks_and_the_failures() -> None:
    bad = Check("bad", "Ass. 8.1", False, -1.0, "exact", "q", E.EXACT)
    v = _v(*CHECKS, bad, strict=True)
    assert v.failed == ["samp", "bad"]
    assert v.summary() == "FAILED 2 check(s): samp, bad"
    assert "sampled only" in v.checks[3].detail
    assert _v(*CHECKS[:3], strict=True).passed


def test_report_has_one_row_per_check_and_plain_numbers() -> None:
    text = render_report(_v(*CHECKS, strict=True), "a.h5")
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and "---" not in ln]
    assert len(rows) == 1 + len(CHECKS)
    assert "| samp | Ass. 3 | **FAIL** | 0.2 | sampled |" in text
    assert "| built | Ass. 4 | PASS | 0 | by construction |" in text
    assert "Evidence: exact 1, by construction 1, certified 1, sampled 1." in text
    assert "FAILED 1 check(s): samp (strict mode" in text
    assert text.startswith("# Verification certificate: toy\n")
    assert "spec sha256 `abc`, horizon N_p = 3." in text


@pytest.fixture(scope="module")
def sampled(reference, plant) -> Verification:
    return run_verification(reference, plant, certify=False)


def test_the_reference_passes_sampled_and_strict_refuses_it(reference, plant, sampled):
    assert sampled.passed
    assert sampled.summary() == "all 15 checks pass; 6 more hold by construction"
    assert sampled.horizon == reference.N and sampled.spec_sha256 == reference.spec.sha256
    strict = Verification(
        *(getattr(sampled, f) for f in ("spec_name", "spec_sha256")),
        sampled.horizon,
        strict_checks(sampled.checks),
        True,
    )
    assert set(strict.failed) == {c.name for c in sampled.checks if c.evidence is E.SAMPLED}


def test_reference_report_prints_no_numpy_reprs_nor_negative_zero(sampled) -> None:
    text = render_report(sampled, "four_tank.h5")
    assert "np." not in text
    assert not re.search(r"\| -0 \|", text)
    assert "| ass4.feedback_law | Ass. 4 | PASS | 0 | by construction |" in text


def test_the_certificate_names_the_tool_the_file_and_the_date() -> None:
    from rnmpct_cli import __version__

    v = _v(*CHECKS, strict=False)
    text = render_report(v, "a.h5", "ab" * 32, "2026-12-16 12:00:00 UTC")
    assert f"Artifact `a.h5` (file sha256 `{'ab' * 32}`)" in text
    assert f"Issued by rnmpct {__version__} on 2026-12-16 12:00:00 UTC." in text
    plain = render_report(v, "a.h5")
    assert "file sha256" not in plain and f"Issued by rnmpct {__version__}." in plain


def test_report_prints_plain_numbers() -> None:
    import numpy as np

    from rnmpct_cli.verify.evidence import index_text

    worst = np.unravel_index(np.int64(0), (4, 4))  # (np.int64(0), np.int64(0))
    checks = (
        Check("a", "Ass. 1", True, np.float64(-0.0), "m", f"worst {index_text(worst)}"),
        Check("b", "Ass. 2", True, np.float64(-1e-9) + 1e-9, "m", "d"),
    )
    text = render_report(_v(*checks), "art.h5", "", "")
    rows = [ln for ln in text.splitlines() if ln.startswith("| a |") or ln.startswith("| b |")]
    assert rows[0].split(" | ")[3] == "0" and "worst (0, 0)" in rows[0]
    assert rows[1].split(" | ")[3] == "0"
    assert "np." not in text and not re.search(r"(?<![\w.])-0(?![\w.])", text)
