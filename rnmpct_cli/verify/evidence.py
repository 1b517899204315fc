"""What a verified condition rests on: the :class:`Evidence` enum and the :class:`Check` result."""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace

import numpy as np

from .._format import index_text as _index_text


class Evidence(enum.StrEnum):
    """How a condition was established (a ``str``: reports print the value).

    * ``EXACT``: computed in closed form from the design (an eigenvalue, a width).
    * ``BY_CONSTRUCTION``: holds for every design the pipeline builds (the condition defines
      the stored quantity, or the quantity is computed from it); re-evaluated to catch an
      inconsistent artifact, but not counted as evidence.
    * ``CERTIFIED``: a sound bound over the whole set (outward-rounded interval arithmetic
      over a partition covering it).
    * ``SAMPLED``: evaluated at finitely many points; evidence, not proof (strict mode
      fails it).
    """

    EXACT = "exact"
    BY_CONSTRUCTION = "by construction"
    CERTIFIED = "certified"
    SAMPLED = "sampled"


@dataclass(frozen=True)
class Check:
    """One verified condition of the paper.

    Attributes
    ----------
    name : str
        Stable identifier, e.g. ``"ass7.2_omega_in_Z"`` (the paper's assumption numbers).
    reference : str
        The paper's label of the condition (``"Ass. 7.2"``, ``"Lemma 1"``, ...).
    passed : bool
        Whether the condition holds (``margin >= -tol`` and finite).
    margin : float
        Signed margin, ``>= 0`` passes; its unit is named in ``detail``.
    method : str
        How the margin was obtained (free text, for the reader).
    detail : str
        What the margin measures.
    evidence : Evidence
        What the verdict rests on.
    not_certified : str
        Why certification could not settle this check (``""`` if it did or was not tried).
    """

    name: str
    reference: str
    passed: bool
    margin: float
    method: str
    detail: str
    evidence: Evidence = Evidence.EXACT
    not_certified: str = ""


def measured(
    name: str,
    reference: str,
    margin: float,
    method: str,
    detail: str,
    evidence: Evidence = Evidence.EXACT,
    tol: float = 0.0,
) -> Check:
    """A :class:`Check` that passes when ``margin`` is finite and ``margin >= -tol``.

    Parameters
    ----------
    name, reference, method, detail : str
        As in :class:`Check`.
    margin : float
        The signed margin (a NumPy scalar is converted; ``-0.0`` becomes ``0.0``).
    evidence : Evidence
        What the margin rests on.
    tol : float
        Tolerance below zero still accepted (round-off of a residual).

    Returns
    -------
    Check
    """
    m = float(margin) + 0.0  # + 0.0 turns -0.0 into 0.0 (reports print "0", not "-0")
    return Check(name, reference, bool(np.isfinite(m) and m >= -tol), m, method, detail, evidence)


def not_certified(check: Check, why: str) -> Check:
    """Keep a sampled check (its margin stays the evidence) and say why it is not certified.

    Parameters
    ----------
    check : Check
        The sampled check.
    why : str
        The reason certification could not settle it.

    Returns
    -------
    Check
        ``check`` with evidence ``SAMPLED``, ``"NOT CERTIFIED: why"`` appended to its detail
        and ``not_certified = why``.
    """
    return replace(
        check,
        detail=f"{check.detail}; NOT CERTIFIED: {why}",
        evidence=Evidence.SAMPLED,
        not_certified=why,
    )


def index_text(index: tuple) -> str:
    """An array index as plain integers, ``"(0, 3)"`` (not ``np.int64``).

    Parameters
    ----------
    index : tuple
        An index as returned by :func:`numpy.unravel_index`.

    Returns
    -------
    str
    """
    return _index_text(index)
