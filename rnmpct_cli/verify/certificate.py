"""The verification certificate: the checks of a design, their evidence, the strict verdict
and the Markdown report."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

from .._format import number_text as num
from .._version import __version__
from ..certify import MAX_BOXES
from ..design.types import Design
from ..executor import Executor
from ..model.plant import Plant, build_plant
from .checks import verify_design
from .evidence import Check, Evidence


def strict_checks(checks: Sequence[Check]) -> tuple[Check, ...]:
    """Strict mode: a passing check whose evidence is ``SAMPLED`` fails.

    Parameters
    ----------
    checks : sequence of Check

    Returns
    -------
    tuple of Check
        ``checks`` with every passing sampled check set to failed (its detail says why);
        the others unchanged.
    """
    return tuple(
        replace(c, passed=False, detail=c.detail + " (sampled only: strict mode)")
        if c.passed and c.evidence is Evidence.SAMPLED
        else c
        for c in checks
    )


@dataclass(frozen=True)
class Verification:
    """The verified checks of one design (strict mode already applied when ``strict``).

    Attributes
    ----------
    spec_name : str
        Name of the plant spec.
    spec_sha256 : str
        Hash of the spec the design was made from.
    horizon : int
        Prediction horizon N_p of the design.
    checks : tuple of Check
        One per condition, in the order of :func:`~rnmpct_cli.verify.checks.verify_design`.
    strict : bool
        Whether sampled evidence was refused (:func:`strict_checks`).
    """

    spec_name: str
    spec_sha256: str
    horizon: int
    checks: tuple[Check, ...]
    strict: bool = False

    @property
    def failed(self) -> list[str]:
        """Names of the failed checks."""
        return [c.name for c in self.checks if not c.passed]

    @property
    def passed(self) -> bool:
        """Whether every check passed."""
        return not self.failed

    @property
    def evidence_counts(self) -> dict[Evidence, int]:
        """How many checks rest on each kind of evidence (every member, possibly 0)."""
        return {e: sum(c.evidence is e for c in self.checks) for e in Evidence}

    @property
    def not_certified(self) -> list[Check]:
        """The checks that certification could not settle (their reason in ``not_certified``)."""
        return [c for c in self.checks if c.not_certified]

    def summary(self) -> str:
        """One line: the failed checks, or how many pass as evidence and how many more hold
        by construction (those are not counted as evidence)."""
        if self.failed:
            return f"FAILED {len(self.failed)} check(s): {', '.join(self.failed)}"
        n_bc = self.evidence_counts[Evidence.BY_CONSTRUCTION]
        text = f"all {len(self.checks) - n_bc} checks pass"
        return text + (f"; {n_bc} more hold by construction" if n_bc else "")


def run_verification(
    design: Design,
    plant: Plant | None = None,
    *,
    certify: bool = True,
    strict: bool = False,
    max_boxes: int = MAX_BOXES,
    progress: Callable[[str], None] | None = None,
    executor: Executor | None = None,
) -> Verification:
    """Verify a design (:func:`~rnmpct_cli.verify.checks.verify_design`) into a certificate.

    Parameters
    ----------
    design : Design
        The design to verify.
    plant : Plant, optional
        Its plant (built from ``design.spec`` when omitted).
    certify : bool
        Replace the sampled checks by certified ones where possible.
    strict : bool
        Fail every check whose evidence is sampled (:func:`strict_checks`).
    max_boxes : int
        Box budget of each directional branch and bound of the certification (work, not
        seconds: the same design gives the same certificate on any machine).
    progress : callable, optional
        Receives a short message before each certification step.
    executor : Executor, optional
        Where the directional branch and bound bounds its boxes
        (:mod:`rnmpct_cli.executor`): in this process by default, or on a dask cluster
        (:func:`~rnmpct_cli.executor.connect_scheduler`; its workers build the plant from
        ``design.spec``). The checks are the same either way.

    Returns
    -------
    Verification
    """
    checks = verify_design(
        design,
        plant if plant is not None else build_plant(design.spec),
        certify=certify,
        max_boxes=max_boxes,
        progress=progress,
        executor=executor,
    )
    return Verification(
        design.spec.name,
        design.spec.sha256,
        design.N,
        strict_checks(checks) if strict else tuple(checks),
        strict,
    )


def render_report(
    verification: Verification, artifact: str, artifact_sha256: str = "", issued: str = ""
) -> str:
    """The Markdown certificate: one table row per check, the summary and evidence counts.

    Its header names the tool version and, when given, the artifact's file hash and the
    date of issue.

    Parameters
    ----------
    verification : Verification
        The checks and their evidence.
    artifact : str
        How to name the verified artifact (e.g. its path).
    artifact_sha256 : str
        SHA-256 of the artifact file ("": not stated).
    issued : str
        Date and time of issue, e.g. ISO 8601 in UTC ("": not stated).

    Returns
    -------
    str
        The Markdown text (ending with a newline).
    """
    v = verification
    lines = [
        f"# Verification certificate: {v.spec_name}",
        "",
        f"Artifact `{artifact}`"
        + (f" (file sha256 `{artifact_sha256}`)" if artifact_sha256 else "")
        + f", spec sha256 `{v.spec_sha256}`, horizon N_p = {v.horizon}.",
        "",
        f"Issued by rnmpct {__version__}" + (f" on {issued}" if issued else "") + ".",
        "",
        "| check | reference | result | margin | evidence | how it was checked | detail |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in v.checks:
        res = "PASS" if c.passed else "**FAIL**"
        lines.append(
            f"| {c.name} | {c.reference} | {res} | {num(c.margin)} | {c.evidence} | {c.method} "
            f"| {c.detail} |"
        )
    counts = v.evidence_counts
    lines += [
        "",
        v.summary() + (" (strict mode: sampled evidence fails)" if v.strict else "") + ".",
        "",
        "Evidence: " + ", ".join(f"{e.value} {n}" for e, n in counts.items()) + ".",
        "",
        "*certified*: a sound bound over the whole set (outward-rounded interval arithmetic "
        "over a partition covering it). *by construction*: holds for every design the "
        "pipeline builds (re-evaluated, not counted as evidence). *sampled*: evidence from "
        "the stated number of points, not a proof.",
    ]
    return "\n".join(lines) + "\n"
