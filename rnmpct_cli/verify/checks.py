"""Verification of a design: every numerically checkable assumption of the paper.

:func:`verify_design` runs the one function per assumption of
:mod:`rnmpct_cli.verify.assumptions` and, with ``certify=True``, replaces the sampled checks
by certified ones (:mod:`rnmpct_cli.verify.certified`) wherever it can, flagging loudly
where it cannot. :func:`design_and_verify` is the design iteration accepting a design only
when all checks pass.
"""

from __future__ import annotations

from collections.abc import Callable

from ..certify import MAX_BOXES
from ..design.pipeline import design_all
from ..design.types import Design
from ..executor import Executor
from ..model.plant import Plant
from ..model.spec import PlantSpec
from .assumptions import (
    ass1_lipschitz,
    ass2_constraint_sets,
    ass3_steady_state,
    ass4_feedback,
    ass5_6_tube_sequences,
    ass7_level,
    ass7_sets_in_Z,
    ass7_terminal_conditions,
    ass8_costs,
    ass9_setpoints,
    ass10_offset_vs_terminal,
    lmi_linearised,
    sample_setpoints,
    tubes_nonempty,
)
from .certified import certified_checks
from .evidence import Check
from .level_scan import certified_level_scan

#: the design groups every check needs
GROUPS = ("gain", "lipschitz", "tubes", "setpoints", "level")


def sampled_checks(design: Design, plant: Plant, n_resample: int = 20_000) -> list[Check]:
    """The exact, by-construction and sampled checks of every assumption, in a fixed order.

    Parameters
    ----------
    design : Design
        The design to check; an incomplete one gives the single failing check
        ``design.complete``.
    plant : Plant
        Its plant.
    n_resample : int
        Fresh samples of ``X × U × W`` for the re-check of the Lipschitz tables.

    Returns
    -------
    list of Check
    """
    missing = [k for k in GROUPS if getattr(design, k) is None]
    if missing:
        return [
            Check(
                "design.complete",
                "-",
                False,
                -1.0,
                "exact",
                "missing groups: " + ", ".join(missing),
            )
        ]
    yt = sample_setpoints(design, plant)
    return [
        *ass2_constraint_sets(design),
        *ass1_lipschitz(design, plant, n_resample),
        *ass5_6_tube_sequences(design),
        *tubes_nonempty(design),
        *ass3_steady_state(plant, yt),
        *ass4_feedback(),
        *lmi_linearised(design, plant, yt),
        *ass7_level(design),
        *ass7_sets_in_Z(design, plant, yt),
        *ass7_terminal_conditions(design, plant, yt),
        *ass8_costs(design),
        *ass9_setpoints(design, plant),
        *ass10_offset_vs_terminal(design, yt),
    ]


def verify_design(
    design: Design,
    plant: Plant,
    n_resample: int = 20_000,
    *,
    certify: bool = False,
    max_boxes: int = MAX_BOXES,
    progress: Callable[[str], None] | None = None,
    executor: Executor | None = None,
) -> list[Check]:
    """All numerically checkable assumptions (Assumptions 1-10, Algorithms
    ``alg:lipschitz``, ``alg:F_R``, ``alg:terminal_ingredients``) for a complete design.

    Parameters
    ----------
    design : Design
        The design to check.
    plant : Plant
        Its plant.
    n_resample : int
        Fresh samples of ``X × U × W`` for the re-check of the Lipschitz tables.
    certify : bool
        Replace the sampled checks by certified ones where the interval branch and bound
        succeeds (:func:`~rnmpct_cli.verify.certified.certified_checks`); a check that
        cannot be certified keeps its sampled margin and says ``NOT CERTIFIED``.
    max_boxes : int
        Box budget of each directional branch and bound of the certification (its bounds
        stay sound when it runs out; the conditions then left open are reported as not
        certified, with the boxes left unsettled).
    progress : callable, optional
        Receives a short message before each certification step.
    executor : Executor, optional
        Where the directional branch and bound bounds its boxes
        (:mod:`rnmpct_cli.executor`; default: in this process); the result is the same.

    Returns
    -------
    list of Check
        One per condition, in a fixed order.
    """
    checks = sampled_checks(design, plant, n_resample)
    if certify:
        checks = certified_checks(
            design, plant, checks, max_boxes=max_boxes, progress=progress, executor=executor
        )
    return checks


def failed_checks(design: Design, plant: Plant) -> list[str]:
    """The names of the failed (sampled) checks of ``design``: the acceptance test of
    :func:`design_and_verify`.

    Parameters
    ----------
    design : Design
        A finished design.
    plant : Plant
        Its plant.

    Returns
    -------
    list of str
    """
    return [c.name for c in verify_design(design, plant) if not c.passed]


def _quiet(_msg: str) -> None:
    """Discard a progress message."""


def design_and_verify(
    spec: PlantSpec,
    report: Callable[[str], None] = _quiet,
    max_tries: int | None = None,
    executor: Executor | None = None,
) -> tuple[Design, list[str]]:
    """The design iteration of the appendix, accepting a design only when every check of
    :func:`verify_design` passes (:func:`rnmpct_cli.design.pipeline.design_all` with
    :func:`failed_checks`) and, where `verify` certifies with the y-box bounds alone, at a
    level they certify (:func:`~.level_scan.certified_level_scan`).

    Parameters
    ----------
    spec : PlantSpec
        The validated spec to design for.
    report : callable
        Progress sink, one line per step and per failed try.
    max_tries : int, optional
        At most this many tries (default: the spec's ``design.max_tries``).
    executor : Executor, optional
        Where the Lipschitz sampling runs (:mod:`rnmpct_cli.executor`; default: in this
        process); the design is the same.

    Returns
    -------
    design : Design
        The first design whose checks all pass, else the last finished one.
    log : list of str
        One line per try (the failed checks named).
    """
    return design_all(
        spec,
        report=report,
        max_tries=max_tries,
        check=failed_checks,
        executor=executor,
        level_scan=certified_level_scan,
    )
