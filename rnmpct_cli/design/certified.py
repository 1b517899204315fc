"""The terminal level that the certified y-box bounds hold at: what a level scan gives
:func:`~.pipeline.design_all` (the scan itself, which needs the interval certificates, is
:func:`rnmpct_cli.verify.level_scan.certified_level_scan`, handed in by
:func:`rnmpct_cli.verify.design_and_verify`).

The level step picks ρ by sampling (:func:`~.level.terminal_level`); `verify` certifies it
with interval bounds. Where the directional certificate is affordable
(:func:`~rnmpct_cli.certify.ybox.directional_affordable`) that certificate is left to
`verify` and nothing here acts. Beyond, `verify` has only the y-box certificate
(:func:`~rnmpct_cli.certify.ybox.ybox_search`, polynomial in n), whose bounds need room:
``max ‖v‖² ≤ κ² = ρ/ρ_Ω`` with ``‖v‖² ≤ ‖M(y)‖² + (the remainder over Ω's hull)``, and the
remainder shrinks with ρ (``√ρ_Ω = √ρ + c``) while κ² does too. The scan
runs that same certificate on a geometric scan of levels from the sampled ρ down
(:data:`LEVEL_FACTOR`, :data:`LEVELS`; a level whose point bounds fail at a vertex or the
centre of Y_t is skipped without a search, since its search would leave that point open) and
returns the first level at which both Ass. 7.5 and eq. (rnmpct_lyap_ineq) are certified.
:func:`~.pipeline.design_all` keeps the sampled level when it is certified (the design is
unchanged), lowers ρ to the certified one otherwise, and fails the try with
``NOT_CERTIFIED`` when the scan certifies none. The scan is counted in levels and each search
in boxes, never in seconds; soundness rests on `verify`'s certificate of the finished design,
never on this choice.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..model.plant import Plant
from .types import Design

#: ratio of two levels of the certified scan
LEVEL_FACTOR = 0.7

#: levels of the scan (the sampled ρ down to ``LEVEL_FACTOR**(LEVELS − 1)`` ≈ 0.12 of it)
LEVELS = 7


class CertifiedOutcome(enum.Enum):
    """What a certified scan of the level found."""

    #: the sampled level is certified (kept: the design is unchanged)
    HELD = "held at the sampled level"
    #: a lower level of the scan is certified
    LOWERED = "lowered"
    #: no level of the scan is certified
    NONE = "no level certified"


@dataclass(frozen=True)
class CertifiedLevel:
    """The result of a level scan (:data:`LevelScan`).

    Attributes
    ----------
    outcome : CertifiedOutcome
        Held, lowered or none.
    rho : float
        The certified level (0.0 when none).
    rho_sampled : float
        The design's sampled level, where the scan starts.
    searched : tuple of float
        The levels a y-box search ran at, in order.
    skipped : int
        Levels skipped because their point bounds failed at a vertex or the centre of Y_t.
    invariance_margin : float
        ``√ρ − max ‖φ‖_P`` certified at ``rho`` (at the last level searched when none).
    decrease_margin : float
        The certified decrease margin there (same convention).
    n_boxes : int
        y-boxes bounded over the whole scan.
    """

    outcome: CertifiedOutcome
    rho: float
    rho_sampled: float
    searched: tuple[float, ...]
    skipped: int
    invariance_margin: float
    decrease_margin: float
    n_boxes: int


def scan_levels(rho: float) -> np.ndarray:
    """The levels of the certified scan: ``ρ · LEVEL_FACTOR**k``, ``k = 0 .. LEVELS − 1``.

    Parameters
    ----------
    rho : float
        The sampled level.

    Returns
    -------
    numpy.ndarray
        Shape (LEVELS,), decreasing.
    """
    return rho * LEVEL_FACTOR ** np.arange(LEVELS)


LevelScan = Callable[[Design, Plant], "CertifiedLevel | None"]
"""``scan(design, plant)``: the certified level of a finished design (None: no scan applies,
the design is kept as it is)."""
