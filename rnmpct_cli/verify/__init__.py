"""Verification of a design against the paper's assumptions, with the evidence each rests on.

:func:`verify_design` gives one :class:`Check` per condition (one function per assumption in
:mod:`~rnmpct_cli.verify.assumptions`; certified replacements of the sampled ones in
:mod:`~rnmpct_cli.verify.certified`); :func:`run_verification` wraps them in a
:class:`Verification` (evidence counts, strict mode) that :func:`render_report` writes as a
Markdown certificate; :func:`design_and_verify` designs until every check passes.
"""

from .certificate import Verification, render_report, run_verification, strict_checks
from .certified import certified_checks
from .checks import design_and_verify, failed_checks, sampled_checks, verify_design
from .evidence import Check, Evidence
from .level_scan import certified_level_scan, point_bounds_hold

__all__ = [
    "Check",
    "Evidence",
    "Verification",
    "certified_checks",
    "certified_level_scan",
    "design_and_verify",
    "failed_checks",
    "point_bounds_hold",
    "render_report",
    "run_verification",
    "sampled_checks",
    "strict_checks",
    "verify_design",
]
