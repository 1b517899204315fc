"""Perturbation capacity: the largest scale s of the perturbation bounds w̄ at which a spec
still designs.

A spec whose box W = {|w| <= w̄} does not design may design with ``s w̄`` for some s < 1; a
spec that designs may take more than its w̄. :func:`perturbation_capacity` searches s on the
geometric grid ``s_k = (1 + tol)^k`` (k an integer, ``s_0 = 1``): first s = 1; then steps of
about ``step`` down (after a failure) until a scale designs or s falls below ``s_min``, or up
(after a success) until one fails or the grid point ``cap`` is reached; then a bisection on
k until two neighbouring grid points bracket the threshold. So on success ``s_star`` designs
and ``s_star (1 + tol)`` fails, each by one call of
:func:`~rnmpct_cli.design.pipeline.design_all` (its own retry iteration, ``max_tries`` tries).
The budget counts these calls (design attempts), never seconds, so the result does not
depend on the machine or its load.

When every try at s = 1 fails at the terminal LMI (step 1, which does not use w̄), the
iteration would make the same tries and fail the same way at every scale: the search stops
there (``independent_of_w``, ``s_star = 0``).

The search assumes nothing about monotonicity in s: the bracket is a verified pair (a scale
that designs, the next grid point that does not), not a proof that no larger scale designs.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ..errors import DesignError, DesignFailure, SpecError
from ..model.plant import Plant
from ..model.spec import PlantSpec, perturbation_text
from .certified import CertifiedLevel, CertifiedOutcome, LevelScan
from .pipeline import CERTIFIED_CHECK, AcceptanceCheck, design_all, finished_failure
from .types import Design


def _quiet(_: str) -> None:
    return None


@dataclass(frozen=True, eq=False)
class ScaleTrial:
    """One design attempt of :func:`perturbation_capacity`.

    Attributes
    ----------
    scale : float
        The scale s of the perturbation bounds.
    w_bar : (r,) array
        The bounds tried, ``s`` times those of the spec.
    designed : bool
        The design iteration returned a design that its acceptance check passed (or, without
        a check, whose steps all succeeded).
    reason : DesignFailure or None
        Why it failed (None when it designed); when every step succeeded but the check
        refused the design, :func:`~rnmpct_cli.design.pipeline.finished_failure`
        (``INVARIANCE`` or ``CHECKS_FAILED``).
    message : str
        The failure message of the design (empty when it designed).
    design : Design or None
        The design the iteration returned (accepted or, when the check refused it, the last
        finished one); None when no try finished its steps.
    try_reasons : tuple of DesignFailure
        The typed reason of every failed try of the design iteration, in order.
    """

    scale: float
    w_bar: np.ndarray
    designed: bool
    reason: DesignFailure | None
    message: str
    design: Design | None = None
    try_reasons: tuple[DesignFailure, ...] = ()

    @property
    def independent_of_w(self) -> bool:
        """Every try failed at the terminal LMI, the step before any use of w̄: the iteration
        makes the same tries and fails the same way at every scale."""
        reasons = self.try_reasons
        return not self.designed and bool(reasons) and all(r.is_lmi for r in reasons)


@dataclass(frozen=True, eq=False)
class Capacity:
    """Result of :func:`perturbation_capacity`.

    Attributes
    ----------
    s_star : float
        The largest scale found to design (0.0 when no scale down to ``s_min`` designed).
    s_fail : float
        The smallest scale above ``s_star`` found to fail: ``s_star (1 + tol)`` when the
        bracket closed, larger when the budget ran out first; ``inf`` when no tried scale
        failed (the cap designed).
    reason : DesignFailure or None
        The binding reason: why the design failed at ``s_fail`` (None when nothing failed).
    message : str
        The failure message of the design at ``s_fail`` (empty when nothing failed).
    converged : bool
        True when the search ended by its own rule (bracket closed, cap designed, nothing
        designed down to ``s_min``, or a failure independent of w̄), False when the budget of
        attempts ran out.
    independent_of_w : bool
        The search stopped at a failure that does not depend on the scale (every try failed
        at the terminal LMI, :attr:`ScaleTrial.independent_of_w`): no scale designs.
    attempts : int
        Design attempts made (calls of :func:`~rnmpct_cli.design.pipeline.design_all`).
    w_bar : (r,) array
        The perturbation bounds of the spec (scale 1).
    tol : float
        Relative resolution of the search (the grid ratio is ``1 + tol``).
    trials : tuple of ScaleTrial
        Every attempt, in the order made.
    """

    s_star: float
    s_fail: float
    reason: DesignFailure | None
    message: str
    converged: bool
    independent_of_w: bool
    attempts: int
    w_bar: np.ndarray
    tol: float
    trials: tuple[ScaleTrial, ...]

    @property
    def w_bar_star(self) -> np.ndarray:
        """``s_star w̄``: the largest bounds found to design, (r,)."""
        return self.s_star * self.w_bar


def scaled_spec(spec: PlantSpec, scale: float) -> PlantSpec:
    """The spec with its perturbation bounds w̄ (and the scenario's constant w) multiplied by
    ``scale``.

    Its ``text`` says so (:func:`~rnmpct_cli.model.spec.perturbation_text`, which
    parses to the same w̄ bit for bit) and ``sha256`` is that text's: an artifact of a
    design of the copy embeds the scaled spec, not the file's. Every other field is the
    spec's own, in-memory changes included.

    Parameters
    ----------
    spec : PlantSpec
        The spec.
    scale : float
        The factor s >= 0.

    Returns
    -------
    PlantSpec
    """
    if not (scale >= 0 and math.isfinite(scale)):
        raise ValueError(f"scale must be finite and >= 0, got {scale}")
    w_bar = np.asarray(spec.w_bar, dtype=float) * scale
    scenario = spec.scenario
    if scenario is not None:
        scenario = replace(scenario, w=np.asarray(scenario.w, dtype=float) * scale)
    note = (
        f"{spec.source} with every perturbation bound (and the scenario's w) multiplied by "
        f"{scale!r}, written by rnmpct_cli.design.scaled_spec"
    )
    text = perturbation_text(spec.text, w_bar, None if scenario is None else scenario.w, note)
    return replace(
        spec,
        w_bar=w_bar,
        scenario=scenario,
        text=text,
        sha256=hashlib.sha256(text.encode("utf-8")).hexdigest(),
    )


def _attempt(
    spec: PlantSpec,
    scale: float,
    max_tries: int | None,
    check: AcceptanceCheck | None,
    level_scan: LevelScan | None = None,
) -> ScaleTrial:
    """One call of :func:`design_all` at ``scale``; accepted as :func:`design_all` accepts."""
    cur = scaled_spec(spec, scale)
    verdicts: list[tuple[Design, list[str]]] = []
    reasons: list[DesignFailure] = []

    refused: list[Design] = []  # tries whose certified scan certified no level

    def recording(design: Design, plant: Plant) -> list[str]:
        failed = check(design, plant)
        verdicts.append((design, failed))
        return failed

    def scanning(design: Design, plant: Plant) -> CertifiedLevel | None:
        scan = level_scan(design, plant)
        if scan is not None and scan.outcome is CertifiedOutcome.NONE:
            refused.append(design)
        return scan

    try:
        d, _ = design_all(
            cur,
            max_tries=max_tries,
            check=None if check is None else recording,
            on_failure=reasons.append,
            level_scan=None if level_scan is None else scanning,
        )
    except DesignError as exc:
        return ScaleTrial(scale, cur.w_bar, False, exc.reason, str(exc), None, tuple(reasons))
    failed = [] if check is None else next(f for dd, f in verdicts if dd is d)
    if any(dd is d for dd in refused):
        failed = [*failed, CERTIFIED_CHECK]
    if not failed:
        return ScaleTrial(scale, cur.w_bar, True, None, "", d, tuple(reasons))
    msg = "checks failed: " + ", ".join(failed)
    return ScaleTrial(scale, cur.w_bar, False, finished_failure(d, failed), msg, d, tuple(reasons))


def perturbation_capacity(
    spec: PlantSpec,
    *,
    tol: float = 0.05,
    step: float = 4.0,
    cap: float = 4.0,
    s_min: float = 1e-3,
    max_attempts: int = 12,
    max_tries: int | None = None,
    check: AcceptanceCheck | None = None,
    level_scan: LevelScan | None = None,
    report: Callable[[str], None] = _quiet,
) -> Capacity:
    """The largest scale s of the perturbation bounds at which ``spec`` designs.

    See the module doc for the search. Every attempt is one call of
    :func:`~rnmpct_cli.design.pipeline.design_all` on :func:`scaled_spec` with ``max_tries``,
    ``check`` and ``level_scan``: with :func:`rnmpct_cli.verify.failed_checks` and
    :func:`rnmpct_cli.verify.level_scan.certified_level_scan`, as ``rnmpct design all``
    accepts a design (:func:`rnmpct_cli.verify.design_and_verify`), so that s* is the scale
    at which that command designs.

    Parameters
    ----------
    spec : PlantSpec
        The spec; at least one perturbation bound must be positive.
    tol : float
        Relative resolution: the search ends when ``s_star`` designs and ``s_star (1 + tol)``
        fails.
    step : float
        Factor (> 1) of the coarse steps down from or up from s = 1.
    cap : float
        Largest scale tried (>= 1); reached only when every larger step designed.
    s_min : float
        Smallest scale tried on the way down (in (0, 1]).
    max_attempts : int
        Budget of design attempts (>= 1).
    max_tries : int or None
        Tries of each design iteration; None: ``design.max_tries`` of the spec.
    check : callable or None
        Acceptance check of a finished design (as for
        :func:`~rnmpct_cli.design.pipeline.design_all`; e.g.
        :func:`rnmpct_cli.verify.failed_checks`); None accepts once the steps succeed.
    level_scan : callable or None
        The certified level scan of a try that passed ``check`` (as for
        :func:`~rnmpct_cli.design.pipeline.design_all`; applies where ``verify`` certifies
        with the y-box bounds alone, n + p > 6); None: no scan.
    report : callable
        Receives one line per attempt.

    Returns
    -------
    Capacity

    Raises
    ------
    SpecError
        When every perturbation bound of the spec is 0 (no scale to search).
    ValueError
        When an option is out of range.
    """
    if not (tol > 0 and step > 1 and cap >= 1 and 0 < s_min <= 1 and max_attempts >= 1):
        raise ValueError("need tol > 0, step > 1, cap >= 1, 0 < s_min <= 1, max_attempts >= 1")
    w_bar = np.asarray(spec.w_bar, dtype=float)
    if not np.any(w_bar > 0):
        raise SpecError("perturbations", "every bound is 0: no scale to search", spec.source)
    ratio = 1.0 + tol
    k_step = max(1, math.ceil(math.log(step) / math.log(ratio)))
    k_cap = math.floor(math.log(cap) / math.log(ratio) + 1e-9)
    k_min = math.ceil(math.log(s_min) / math.log(ratio) - 1e-9)
    trials: dict[int, ScaleTrial] = {}
    order: list[ScaleTrial] = []

    def run(k: int) -> bool:
        scale = 1.0 if k == 0 else ratio**k
        t = _attempt(spec, scale, max_tries, check, level_scan)
        trials[k] = t
        order.append(t)
        what = "designs" if t.designed else f"fails ({t.reason.value}): {t.message}"
        report(f"scale {scale:.4g} (w_bar = {np.array2string(t.w_bar, precision=4)}): {what}")
        return t.designed

    lo: int | None = None  # largest k found to design
    hi: int | None = None  # smallest k above lo found to fail
    independent = not run(0) and trials[0].independent_of_w
    if independent:
        hi = 0  # every scale fails the same way: nothing to search
    elif trials[0].designed:
        lo = 0
        while len(order) < max_attempts and lo < k_cap:
            k = min(lo + k_step, k_cap)
            if run(k):
                lo = k
            else:
                hi = k
                break
    else:
        hi = 0
        while len(order) < max_attempts and hi > k_min:
            k = max(hi - k_step, k_min)
            if run(k):
                lo = k
                break
            hi = k
    while lo is not None and hi is not None and hi - lo > 1 and len(order) < max_attempts:
        mid = (lo + hi) // 2
        if run(mid):
            lo = mid
        else:
            hi = mid
    if lo is None:
        converged = independent or (hi is not None and hi <= k_min)
    elif hi is None:
        converged = lo >= k_cap
    else:
        converged = hi - lo == 1
    fail = trials[hi] if hi is not None else None
    return Capacity(
        s_star=0.0 if lo is None else trials[lo].scale,
        s_fail=math.inf if fail is None else fail.scale,
        reason=None if fail is None else fail.reason,
        message="" if fail is None else fail.message,
        converged=converged,
        independent_of_w=independent,
        attempts=len(order),
        w_bar=w_bar,
        tol=tol,
        trials=tuple(order),
    )
