"""The offline design of the paper's appendix "Supporting algorithms", step by step.

1. ``gain``: K, P from the LMIs over the candidate setpoint region, or the spec's
   (Algorithm ``alg:terminal_ingredients``, :mod:`~rnmpct_cli.design.gain`).
2. ``lipschitz``: L_x, L_v, L_w for that K (Algorithm ``alg:lipschitz``).
3. ``tubes``: F(j), R(j) and Z_π(j), j = 0..N_p (Algorithm ``alg:F_R``, Assumptions 5-6).
4. ``setpoints``: the convex polytope Y_t of feasible setpoints (Assumption 9), leaving room
   for a terminal level at which (7.5) and eq. (rnmpct_lyap_ineq) hold
   (:mod:`~rnmpct_cli.design.setpoints`).
5. ``level``: ρ, ρ_Ω and the worst margin of every condition of Assumption 7 on Y_t
   (:mod:`~rnmpct_cli.design.level`).

:func:`design_all` runs them and iterates as the appendix suggests: when a step or a check
fails it retries with the next ζ, a smaller candidate region, or another horizon, a bounded
number of times, each try reported. The next try is a pure function of the typed failure
reason (:func:`next_attempt`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ..errors import ArtifactError, DesignError, DesignFailure
from ..executor import Executor
from ..model.plant import Plant, build_plant, discretisation_error
from ..model.spec import InvarianceRetry, PlantSpec, TubeGainMode
from ..sets.polytope import region_grid
from .certified import CertifiedOutcome, LevelScan
from .explain import explain_empty_tubes
from .gain import design_gain, plant_zetas
from .horizon import invariance_horizon
from .invariance_pair import ZETA_GRID, InvarianceGain, invariance_gain
from .level import terminal_level
from .lipschitz import compute_lipschitz
from .setpoints import Report, setpoint_design, steady_margins
from .tubes import compute_tubes, empty_stages
from .types import Design, require

AcceptanceCheck = Callable[[Design, Plant], list[str]]
"""``check(design, plant)``: the names of the checks a finished design fails (empty: accept)."""

INVARIANCE_CHECK = "ass7.5_invariance"
"""The name of the check of Assumption 7.5 (``f(Ω) ⊆ X_f``) among the failed checks."""

CERTIFIED_CHECK = "terminal.certified_level"
"""The name of the certified y-box scan of the level (:mod:`.certified`) among the failed
checks."""


def finished_failure(design: Design, failed: list[str]) -> DesignFailure:
    """The typed reason of a finished try that its acceptance check refused.

    Parameters
    ----------
    design : Design
        The finished try (with ``level``).
    failed : list of str
        The names of the checks it failed (non-empty).

    Returns
    -------
    DesignFailure
        ``NOT_CERTIFIED`` when only the certified scan (:data:`CERTIFIED_CHECK`) failed;
        ``INVARIANCE`` when the check of Assumption 7.5 (:data:`INVARIANCE_CHECK`) failed or
        the level step found it failing at every level (``margin_invariance < 0``), else
        ``CHECKS_FAILED``.
    """
    if failed == [CERTIFIED_CHECK]:
        return DesignFailure.NOT_CERTIFIED
    lv = design.level
    if INVARIANCE_CHECK in failed or (lv is not None and lv.margin_invariance < 0):
        return DesignFailure.INVARIANCE
    return DesignFailure.CHECKS_FAILED


def _quiet(_: str) -> None:
    return None


def step_gain(
    design: Design,
    plant: Plant,
    zeta: float | None = None,
    tube: bool | None = None,
    given: InvarianceGain | None = None,
) -> Design:
    """Step 1: K, P from the LMIs of Algorithm ``alg:terminal_ingredients`` (or the spec's).

    The LMIs are imposed at the steady states of a ``design.terminal.lmi_grid`` grid of the
    candidate region and checked on a ``check_grid`` grid (:func:`~.gain.design_gain`).

    Parameters
    ----------
    design : Design
        The design so far (its spec gives the region and the options).
    plant : Plant
        The plant.
    zeta : float or None
        Contraction factor ζ; None: the first of ``design.terminal.zeta`` (or of
        :func:`~.gain.plant_zetas` when the spec gives none).
    tube : bool or None
        Re-choose K for the tube (:func:`~.tube_gain.tube_gain`) and P for it; None: when
        ``design.terminal.tube_gain`` is ``lp``.
    given : InvarianceGain or None
        K and P chosen for the invariance (:func:`~.invariance_pair.invariance_gain`):
        used as they are (``source`` ``"invariance"``), at their ζ, instead of the LMIs.

    Returns
    -------
    Design
        With ``gain``; every later step, which depends on K, dropped.
    """
    spec = design.spec
    t = spec.design.terminal
    sp = spec.design.setpoints
    ys_lmi = region_grid(sp.region_min, sp.region_max, t.lmi_grid)
    z = zeta if zeta is not None else (spec_zetas(spec, plant)[0])[0]
    if tube is None:
        tube = t.tube_gain is TubeGainMode.LP
    K, P = (t.K, t.P) if given is None else (given.K, given.P)
    gain = design_gain(
        plant,
        ys_lmi,
        region_grid(sp.region_min, sp.region_max, t.check_grid),
        z if given is None else given.zeta,
        K,
        P,
        slack=t.lmi_slack,
        tube=tube and given is None,
        given="spec" if given is None else "invariance",
    )
    return replace(design, gain=gain, lipschitz=None, tubes=None, setpoints=None, level=None)


def spec_zetas(spec: PlantSpec, plant: Plant) -> tuple[tuple[float, ...], float]:
    """The contraction factors to try: ``design.terminal.zeta``, or when the spec gives none
    :func:`~.gain.plant_zetas` over the LMI grid of the candidate region.

    Parameters
    ----------
    spec : PlantSpec
        The spec (its region and ``design.terminal``).
    plant : Plant
        Its plant.

    Returns
    -------
    zetas : tuple of float
        The candidates, in the order tried.
    rho_K : float
        The LQR closed loops' spectral radius they come from (``nan`` when the spec gives
        ζ or the plant gives no reference).
    """
    t, sp = spec.design.terminal, spec.design.setpoints
    if t.zeta is not None:
        return tuple(t.zeta), float("nan")
    return plant_zetas(plant, region_grid(sp.region_min, sp.region_max, t.lmi_grid))


def step_lipschitz(
    design: Design, plant: Plant, method: str | None = None, executor: Executor | None = None
) -> Design:
    """Step 2: the Lipschitz tables of Algorithm ``alg:lipschitz`` under ``u = K x + c``.

    Parameters
    ----------
    design : Design
        With ``gain``.
    plant : Plant
        The plant.
    method : str or None
        ``"sampled"`` or ``"certified"``; None: ``design.lipschitz.method`` of the spec.
    executor : Executor, optional
        Where the sampling runs (:func:`~.lipschitz.compute_lipschitz`; default: in this
        process); the tables are the same.

    Returns
    -------
    Design
        With ``lipschitz``; tubes, setpoints and level dropped.
    """
    require(design, "gain")
    opts = design.spec.design.lipschitz
    tables = compute_lipschitz(plant, design.gain.K, opts, method, executor)
    return replace(design, lipschitz=tables, tubes=None, setpoints=None, level=None)


def step_tubes(design: Design, horizon: int | None = None) -> Design:
    """Step 3: F(j), R(j) of Algorithm ``alg:F_R`` (Assumptions 5-6) and Z_π(j).

    Parameters
    ----------
    design : Design
        With ``gain`` and ``lipschitz`` (for the same K).
    horizon : int or None
        N_p; None: the design's.

    Returns
    -------
    Design
        With ``tubes`` and ``horizon``; setpoints and level dropped.

    Raises
    ------
    DesignError
        ``TUBES_EMPTY`` when some Z_π(j), eq. (rnmpct_restricted_constraints), is empty.
    """
    require(design, "gain", "lipschitz")
    if not np.array_equal(design.lipschitz.K, design.gain.K):
        raise ArtifactError(
            "the Lipschitz tables were computed for another K: run `rnmpct design lipschitz`"
        )
    spec = design.spec
    N = horizon if horizon is not None else design.N
    tubes = compute_tubes(
        design.lipschitz.L_x,
        design.lipschitz.L_w,
        spec.w_bar,
        design.gain.K,
        N,
        spec.x_min,
        spec.x_max,
        spec.u_min,
        spec.u_max,
    )
    empty = empty_stages(tubes)
    if empty:
        why = explain_empty_tubes(spec, design.lipschitz, tubes, design.gain.K, empty[0])
        raise DesignError(
            f"the tightened constraints Z_pi(j) are empty from stage j = {empty[0]} of "
            f"N_p = {N}: {why}; shorten mpc.horizon or reduce the perturbation bound "
            "(`rnmpct design diagnose` gives the largest scale s* of w_bar that designs)",
            DesignFailure.TUBES_EMPTY,
        )
    return replace(design, tubes=tubes, setpoints=None, level=None, horizon=N)


def step_setpoints(design: Design, plant: Plant, report: Report = _quiet) -> Design:
    """Step 4: Y_t inside the admissible steady outputs, with room for the terminal set.

    Parameters
    ----------
    design : Design
        With ``gain``, ``lipschitz`` and ``tubes``.
    plant : Plant
        The plant.
    report : callable
        Receives one-line progress messages.

    Returns
    -------
    Design
        With ``setpoints`` (:func:`~.setpoints.setpoint_design`); level dropped.
    """
    return replace(design, setpoints=setpoint_design(design, plant, report), level=None)


def step_level(design: Design, plant: Plant, n_dirs: int = 400, rho: float | None = None) -> Design:
    """Step 5: ρ, the largest level with Assumption 7.2-7.5 and eq. (rnmpct_lyap_ineq) on Y_t.

    Parameters
    ----------
    design : Design
        With ``gain``, ``lipschitz``, ``tubes`` and ``setpoints``.
    plant : Plant
        The plant.
    n_dirs : int
        Sampled points of Ω per steady state (:func:`~.level.terminal_level`).
    rho : float or None
        A level chosen by the certified bounds (a :data:`~.certified.LevelScan`),
        kept with its sampled margins; None: the largest sampled level.

    Returns
    -------
    Design
        With ``level``.

    Raises
    ------
    DesignError
        ``SETPOINT_POLYTOPE`` when a sample of Y_t is not admissible.
    """
    require(design, "gain", "lipschitz", "tubes", "setpoints")
    t0 = time.perf_counter()
    samples = design.setpoints.polytope.interior_samples(
        design.spec.design.terminal.rho_samples, seed=1
    )
    mg = steady_margins(design, plant, samples)
    if not (mg.ok & (mg.margin0 >= 0)).all():
        raise DesignError(
            "Y_t contains a steady output outside the tightened constraints",
            DesignFailure.SETPOINT_POLYTOPE,
        )
    level = terminal_level(design, plant, samples, mg, n_dirs, rho)
    return replace(design, level=replace(level, seconds=time.perf_counter() - t0))


# ---------------------------------------------------------------- the iteration


@dataclass(frozen=True, eq=False)
class Attempt:
    """The settings of one try of :func:`design_all`.

    ``zetas``: the contraction factors to try in turn, ``zeta_index`` the current one,
    ``horizon`` N_p, ``region`` the candidate setpoint region ``(lo (p,), hi (p,))``,
    ``tube`` whether K is chosen for the tube (:func:`~.tube_gain.tube_gain`), ``given``
    K and P chosen for the invariance (:func:`~.invariance_pair.invariance_gain`; None: the
    LMIs of the try's ζ).
    """

    zetas: tuple[float, ...]
    zeta_index: int
    horizon: int
    region: tuple[np.ndarray, np.ndarray]
    tube: bool = False
    given: InvarianceGain | None = None

    @property
    def zeta(self) -> float:
        """The contraction factor of this try."""
        return self.zetas[self.zeta_index]

    def with_next_zeta(self, zeta: float) -> Attempt:
        """The same try with ``zeta`` inserted as the next contraction factor to try.

        Parameters
        ----------
        zeta : float
            The contraction factor (e.g. the diagnosed threshold + 0.02).

        Returns
        -------
        Attempt
        """
        i = self.zeta_index + 1
        return replace(self, zetas=(*self.zetas[:i], zeta, *self.zetas[i:]))


# Failures that no other try can change (the plant's model, not the design's choices).
_NOT_RETRIED = frozenset({DesignFailure.LIPSCHITZ_UNBOUNDED, DesignFailure.DISCRETISATION})

# Failures that the tube binds: a shorter horizon tightens less (R(N_p) shrinks with N_p).
_TUBE_BOUND = frozenset({DesignFailure.TUBES_EMPTY, DesignFailure.NO_ADMISSIBLE_SETPOINT})


def next_attempt(
    att: Attempt,
    reason: DesignFailure,
    attempt: int,
    shrink: float,
    max_horizon: int,
    can_retune: bool = True,
    horizon: int | None = None,
    given: InvarianceGain | None = None,
) -> Attempt:
    """The retry policy of :func:`design_all`: the next try after a failure, by its reason.

    * Assumption 7.5 failed (``INVARIANCE``) and K, P chosen for the invariance are given
      (``design.invariance_retry: capacity``, :func:`~.invariance_pair.invariance_gain`):
      that pair at the horizon its score assumed, with the same region.
    * The certified y-box bounds fail at every level of the scan (``NOT_CERTIFIED``,
      :mod:`.certified`; the sampled checks passed) and K, P chosen for the invariance are
      given (``design.invariance_retry: capacity``; scored over the try's ζ candidates
      only, one solve of the room LMIs each): that pair at the try's horizon and region
      (the sampled checks held there; the pair's smaller inflation of Ω against the room
      leaves the y-box bounds the linear gap ``κ² − ‖M(y)‖²`` they need).
    * The certified y-box bounds fail at every level of the scan (``NOT_CERTIFIED``) and
      no pair is given: the candidate region shrunk about its
      centre by ``shrink`` with the next ζ of the list (after the last, the first again),
      same horizon. Those bounds need a linear gap ``κ² − ‖M(y)‖²`` that the remainder over
      the hull of Ω does not use up: ζ changes K, P, ``‖M‖`` and the inflation c of Ω
      (hence κ), the smaller region keeps Ω away from the state bounds (where the
      curvature of the dynamics commonly grows) and the LMIs to fewer linearisations;
      a failed certificate costs a whole try, so both change at once.
    * Assumption 7.5 failed (``INVARIANCE``) and a horizon other than the try's is given
      (``design.invariance_retry: horizon``, :func:`~.horizon.invariance_horizon`): that
      horizon, with the same ζ and region.

    * The tube binds (``TUBES_EMPTY``, ``NO_ADMISSIBLE_SETPOINT``): first K chosen for the
      tube (``tube``, same ζ and horizon; unless the spec fixes K); then a horizon shorter
      by one with the same ζ (``R(N_p)`` and ``|K| R(N_p)`` shrink with N_p); at N_p = 1 the next
      ζ (another K, another ``L_x``); when none is left, the candidate region shrunk about
      its centre by ``shrink`` at the same horizon.
    * The terminal LMI failed (``reason.is_lmi``): the next ζ of the list that is larger
      than the failed one (the LMIs' feasible set is an interval ``[ζ*, 1)``: a smaller ζ
      cannot help); when none is left, as below after the last ζ.
    * Otherwise (the terminal room, the polytope, the checks): the next ζ while any
      is left; then the region shrunk by ``shrink``, back to the first ζ, and every second
      try a horizon longer by one (up to ``max_horizon``).

    Parameters
    ----------
    att : Attempt
        The failed try.
    reason : DesignFailure
        Why it failed.
    attempt : int
        Its number (1-based).
    shrink : float
        Region shrink factor (``design.setpoints.shrink``).
    max_horizon : int
        Bound on N_p (``design.max_horizon``).
    can_retune : bool
        False when the spec fixes K or ``design.terminal.tube_gain`` is not ``auto``
        (no switch to the tube gain then).
    horizon : int or None
        The horizon diagnosed after an ``INVARIANCE`` failure (None: not diagnosed).
    given : InvarianceGain or None
        K and P chosen after an ``INVARIANCE`` or ``NOT_CERTIFIED`` failure (None: not
        chosen).

    Returns
    -------
    Attempt
        The horizon retry after ``INVARIANCE`` keeps a given pair; every other retry solves
        the LMIs again.
    """
    if reason is DesignFailure.INVARIANCE and given is not None:
        return replace(att, given=given, horizon=given.horizon)
    if reason is DesignFailure.NOT_CERTIFIED and given is not None:
        return replace(att, given=given)
    if reason is DesignFailure.INVARIANCE and horizon is not None and horizon != att.horizon:
        return replace(att, horizon=horizon)
    att = replace(att, given=None)
    if reason is DesignFailure.NOT_CERTIFIED:
        nxt = (att.zeta_index + 1) % len(att.zetas)
        return replace(att, zeta_index=nxt, region=_shrunk(att.region, shrink))
    tube_bound = reason in _TUBE_BOUND
    if tube_bound and not att.tube and can_retune:
        return replace(att, tube=True)
    if tube_bound and att.horizon > 1:
        return replace(att, horizon=att.horizon - 1)
    if reason.is_lmi:
        larger = [i for i in range(att.zeta_index + 1, len(att.zetas)) if att.zetas[i] > att.zeta]
        if larger:
            return replace(att, zeta_index=larger[0])
    elif att.zeta_index + 1 < len(att.zetas):
        return replace(att, zeta_index=att.zeta_index + 1)
    longer = not tube_bound and attempt % 2 == 0 and att.horizon < max_horizon
    H = att.horizon + 1 if longer else att.horizon
    return Attempt(att.zetas, 0, H, _shrunk(att.region, shrink), att.tube)


def _shrunk(region: tuple[np.ndarray, np.ndarray], shrink: float) -> tuple[np.ndarray, np.ndarray]:
    """The region ``(lo, hi)`` shrunk about its centre by ``shrink``."""
    lo, hi = region
    c = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo) * shrink
    return c - half, c + half


def _certified_try(
    d: Design, plant: Plant, check: AcceptanceCheck | None, level_scan: LevelScan, report: Report
) -> tuple[Design, list[str]]:
    """The certified scan of the level of a try that passed its checks: the design unchanged
    when the scan does not apply or certifies the sampled level; its level lowered to the
    certified one (then checked again); ``[CERTIFIED_CHECK]`` failed when no level of the
    scan is certified."""
    scan = level_scan(d, plant)
    if scan is None:
        return d, []
    tried = f"{len(scan.searched)} y-box searches, {scan.skipped} levels failed at Y_t's vertices"
    if scan.searched:
        tried += f"; last margins {scan.invariance_margin:.3g}, {scan.decrease_margin:.3g}"
    if scan.outcome is CertifiedOutcome.HELD:
        report(f"  certified: the y-box bounds hold at rho = {scan.rho:.4g} ({scan.n_boxes} boxes)")
        return d, []
    if scan.outcome is CertifiedOutcome.NONE:
        report(
            f"  certified: the y-box bounds of Ass. 7.5 / the decrease fail at every level "
            f"from rho = {scan.rho_sampled:.4g} down ({tried})"
        )
        return d, [CERTIFIED_CHECK]
    report(
        f"  certified: the y-box bounds hold at rho = {scan.rho:.4g}, not at the sampled "
        f"{scan.rho_sampled:.4g} ({tried}): level lowered"
    )
    d2 = step_level(d, plant, rho=scan.rho)
    return d2, ([] if check is None else check(d2, plant))


def _run_steps(
    design: Design, plant: Plant, att: Attempt, report: Report, executor: Executor | None
) -> Design:
    """The five steps of one try, each reported."""
    d = step_gain(design, plant, att.zeta, tube=att.tube, given=att.given)
    if att.given is not None:
        report(
            f"  gain: chosen for the invariance at zeta = {att.given.zeta:.4g} (linearised "
            f"capacity {att.given.score:.3g} x w_bar at N_p = {att.given.horizon}, "
            f"{att.given.base_score:.3g} with the volume LMI's)"
        )
    elif att.tube and d.gain.source == "tube":
        report(
            f"  gain: chosen for the tube, P from the LMI ({d.gain.status}) at "
            f"zeta = {d.gain.zeta:.4g} over {d.gain.n_vertices} linearisations"
        )
    elif att.tube:
        report("  gain: no gain chosen for the tube has a terminal weight P; the LMI's K kept")
    else:
        report(f"  gain: LMI {d.gain.status} over {d.gain.n_vertices} linearisations")
    d = step_lipschitz(d, plant, executor=executor)
    report(f"  lipschitz: {d.lipschitz.method}, {d.lipschitz.n_samples} samples")
    d = step_tubes(d, att.horizon)
    d = step_setpoints(d, plant, report)
    d = step_level(d, plant)
    report(f"  terminal level rho = {d.level.rho:.4g} ({d.level.status})")
    return d


def _zeta_after_lmi_failure(spec: PlantSpec, plant: Plant, report: Report) -> float | None:
    """After a failed LMI: ``ζ* + 0.02`` (at most 0.995) with ζ* the smallest feasible ζ
    over the region of ``spec`` (:func:`~.diagnostics.lmi_zeta_threshold`), or None."""
    from .diagnostics import lmi_zeta_threshold  # a bisection of LMIs: only on failure

    zmin = lmi_zeta_threshold(spec, plant)
    if not np.isfinite(zmin):
        return None
    nxt = min(0.995, zmin + 0.02)
    report(
        f"  diagnosis: the LMIs are feasible for zeta >= {zmin:.3f}; next try with zeta = {nxt:.3f}"
    )
    return nxt


def _gain_after_invariance(
    design: Design,
    plant: Plant,
    zetas: tuple[float, ...],
    report: Report,
    why: str = "Ass. 7.5 fails",
    grid: tuple[float, ...] = ZETA_GRID,
) -> InvarianceGain | None:
    """After ``INVARIANCE`` (or ``NOT_CERTIFIED``, ``why`` says which): K, P of
    :func:`~.invariance_pair.invariance_gain` over ``zetas`` and ``grid`` (reported), or
    None when it finds none better than the try's."""
    got = invariance_gain(design, plant, zetas, grid)
    if got is None:
        report(f"  diagnosis: {why}; no K, P chosen for the invariance scores better")
        return None
    report(
        f"  diagnosis: {why}; K, P chosen for the invariance at zeta = {got.zeta:.4g} "
        f"hold the linearised condition up to {got.score:.3g} x w_bar at N_p = {got.horizon} "
        f"(the try's: {got.base_score:.3g} x)"
    )
    return got


def _horizon_after_invariance(
    design: Design, plant: Plant, max_horizon: int, report: Report
) -> int | None:
    """After ``INVARIANCE``: the horizon of :func:`~.horizon.invariance_horizon` (reported),
    or None when it scores none."""
    choice = invariance_horizon(design, plant, max_horizon)
    if choice is None:
        return None
    i = int(np.flatnonzero(choice.horizons == choice.horizon)[0])
    report(
        f"  diagnosis: Ass. 7.5 fails; linearised (zeta_eff = {choice.zeta_eff:.3f}), N_p = "
        f"{choice.horizon} leaves {choice.holding[i]} grid setpoints room for an invariant "
        f"level (c = {choice.inflation[i]:.3g}, slack {choice.slack[i]:.3g} in sqrt(level))"
    )
    return choice.horizon


def design_all(
    spec: PlantSpec,
    report: Report = _quiet,
    max_tries: int | None = None,
    check: AcceptanceCheck | None = None,
    on_failure: Callable[[DesignFailure], None] | None = None,
    executor: Executor | None = None,
    level_scan: LevelScan | None = None,
) -> tuple[Design, list[str]]:
    """The whole pipeline with the appendix's iteration.

    Each try runs the five steps (K chosen for the tube on every try when
    ``design.terminal.tube_gain`` is ``lp``, after a try the tube bound when ``auto``, never
    when ``plain``); a try that fails (a :class:`DesignError` of a step, or
    failed checks) is followed by the one :func:`next_attempt` gives for its reason; after an
    LMI proven infeasible (``LMI_INFEASIBLE``) the diagnosed smallest feasible ζ (+ 0.02) is
    tried next, after a numerical failure of the LMI the next ζ of the list; after a try on
    which Assumption 7.5 failed (``INVARIANCE``), with ``design.invariance_retry: capacity``
    first K and P chosen for the invariance (:func:`~.invariance_pair.invariance_gain`,
    once per call, when it scores the try's w̄ or more), then, and with ``horizon``, the
    horizon of :func:`~.horizon.invariance_horizon` for that try's K, P and tables.
    Failures of the plant's model (``DISCRETISATION``, ``LIPSCHITZ_UNBOUNDED``) end the
    iteration at once. With a ``level_scan``, a try that passes its checks is then scanned
    (:mod:`.certified`): kept when the scan does not apply or certifies its level, its level
    lowered to the certified one of the scan, or failed (``NOT_CERTIFIED``) when the scan
    certifies none; after the first such failure, with ``design.invariance_retry: capacity``
    (and K, P not fixed by the spec), the next try takes K and P chosen for the invariance
    at the same horizon and region (:func:`next_attempt`; once per call, shared with the
    ``INVARIANCE`` retry).

    Parameters
    ----------
    spec : PlantSpec
        The plant spec.
    report : callable
        Receives one-line progress messages.
    max_tries : int or None
        Bound on tries; None: ``design.max_tries`` of the spec.
    check : callable or None
        ``check(design, plant)`` returns the names of the failed checks of a finished
        design; None accepts a design once its own steps succeeded.
    on_failure : callable or None
        Receives the typed reason of every failed try, in order (:func:`finished_failure`
        when the check refused a finished design).
    executor : Executor, optional
        Where the Lipschitz sampling runs (:mod:`rnmpct_cli.executor`; default: in this
        process, or a dask cluster); the design is the same.
    level_scan : callable or None
        ``level_scan(design, plant)``, the certified level of a finished try
        (:data:`~.certified.LevelScan`; :func:`rnmpct_cli.verify.design_and_verify` gives
        :func:`rnmpct_cli.verify.level_scan.certified_level_scan`); None: no scan.

    Returns
    -------
    design : Design
        The first accepted design, else the first that only the certified scan refused,
        else the last finished one.
    log : list of str
        One line per try.

    Raises
    ------
    DesignError
        When no try finished its steps (with the reason of the last failure).
    """
    plant = build_plant(spec)
    check_discretisation(spec, report)
    opts = spec.design
    tries = max_tries or opts.max_tries
    t = opts.terminal
    zetas, rho_K = spec_zetas(spec, plant)
    if t.zeta is None:
        how = (
            f"from the LQR closed loops' spectral radius rho_K = {rho_K:.6g}"
            if np.isfinite(rho_K)
            else "the fixed list (no stabilising LQR solution at some linearisation)"
        )
        report(f"zeta candidates {', '.join(f'{z:.4g}' for z in zetas)}: {how}")
    att = Attempt(
        zetas if t.K is None else zetas[:1],
        0,
        spec.horizon,
        (opts.setpoints.region_min.copy(), opts.setpoints.region_max.copy()),
        t.K is None and t.tube_gain is TubeGainMode.LP,
    )
    retune = t.K is None and t.tube_gain is TubeGainMode.AUTO
    log: list[str] = []
    chosen = False  # K, P chosen for the invariance (design.invariance_retry: capacity)
    last_error: DesignError | None = None
    best: Design | None = None
    sampled: Design | None = None  # the first try refused by the certified scan alone
    for attempt in range(1, tries + 1):
        cur = _with_region(spec, att.region)
        what = (
            f"try {attempt}/{tries}: zeta={att.zeta if att.given is None else att.given.zeta:g}, "
            f"N_p={att.horizon}, "
            f"region={_fmt_region(att.region)}"
            + (", K for the tube" if att.tube and att.given is None else "")
            + (", K and P for the invariance" if att.given is not None else "")
        )
        report(what)
        horizon: int | None = None
        given: InvarianceGain | None = None
        try:
            d = _run_steps(Design(cur, horizon=att.horizon), plant, att, report, executor)
            failed = [] if check is None else check(d, plant)
            if level_scan is not None and not failed:
                d, failed = _certified_try(d, plant, check, level_scan, report)
            best = d
            if sampled is None and failed == [CERTIFIED_CHECK]:
                sampled = d
            if not failed:
                done = ": all checks pass" if check is not None else ": steps succeeded"
                log.append(what + done)
                return d, log
            log.append(what + ": failed " + ", ".join(failed))
            report("  failed checks: " + ", ".join(failed))
            last_error = DesignError(
                "checks failed: " + ", ".join(failed), finished_failure(d, failed)
            )
            if on_failure is not None:
                on_failure(last_error.reason)
            retry = opts.invariance_retry
            capacity = retry is InvarianceRetry.CAPACITY and not chosen and t.K is None
            if last_error.reason is DesignFailure.INVARIANCE:
                if capacity:
                    chosen = True  # once: its score does not depend on the try's ζ
                    given = _gain_after_invariance(d, plant, att.zetas, report)
                if given is None and retry is not InvarianceRetry.ZETA:
                    horizon = _horizon_after_invariance(d, plant, opts.max_horizon, report)
            elif last_error.reason is DesignFailure.NOT_CERTIFIED and capacity:
                chosen = True
                given = _gain_after_invariance(
                    d, plant, att.zetas, report, "the y-box bounds fail at every level", ()
                )
        except DesignError as exc:
            log.append(what + f": {exc}")
            report(f"  {exc}")
            last_error = exc
            if on_failure is not None:
                on_failure(exc.reason)
            if exc.reason in _NOT_RETRIED:
                raise
            if exc.reason is DesignFailure.LMI_INFEASIBLE and t.K is None:
                # proven infeasible: bisect for the smallest feasible zeta; after a numerical
                # failure (ill-conditioned, inaccurate) the bisection's LMIs would be just as
                # ill-conditioned, so the next zeta of the list is tried instead
                nxt = _zeta_after_lmi_failure(cur, plant, report)
                att = att if nxt is None else att.with_next_zeta(nxt)
        att = next_attempt(
            att,
            last_error.reason,
            attempt,
            opts.setpoints.shrink,
            opts.max_horizon,
            retune,
            horizon,
            given,
        )
    if sampled is not None:
        report(
            "no try is certified by the y-box bounds: the first that passes the sampled "
            "checks is kept (`rnmpct verify --strict` will fail)"
        )
        return sampled, log
    if best is not None:
        return best, log
    raise DesignError(f"design failed after {tries} tries; last: {last_error}", last_error.reason)


# relative discretisation errors (of the half-width of X) that are reported / refused
DISCRETISATION_NOTE = 0.01
DISCRETISATION_LIMIT = 0.1


def check_discretisation(spec: PlantSpec, report: Report = _quiet) -> None:
    """Refuse an integrator step too coarse for the dynamics over X × U × W.

    :func:`~rnmpct_cli.model.plant.discretisation_error` compares ``dynamics.substeps``
    steps with twice as many; above :data:`DISCRETISATION_LIMIT` of the half-width of X the
    sampled map is not the plant (and its Lipschitz constants say nothing), above
    :data:`DISCRETISATION_NOTE` a line is reported.

    Parameters
    ----------
    spec : PlantSpec
        The spec.
    report : callable
        Receives the note.

    Raises
    ------
    DesignError
        ``DISCRETISATION``, naming the sample, the state and the substeps that suffice.
    """
    chk = discretisation_error(spec, tolerance=DISCRETISATION_NOTE)
    if chk is None or chk.error <= DISCRETISATION_NOTE:
        return
    dyn = spec.dynamics
    where = (
        f"at x = {np.round(chk.x, 4).tolist()}, u = {np.round(chk.u, 4).tolist()}, "
        f"w = {np.round(chk.w, 4).tolist()}"
    )
    how = (
        f"by {chk.error:.3g} of the half-width of X"
        if np.isfinite(chk.error)
        else "by an overflow (one of them is not finite)"
    )
    fix = (
        f"substeps: {chk.suggested} brings it below {DISCRETISATION_NOTE:.0%}"
        if chk.suggested
        else f"even {64 * chk.substeps} substeps do not bring it below "
        f"{DISCRETISATION_NOTE:.0%}: there the dynamics are too stiff or run away within one "
        "sample; narrow X to the operating window or shorten Ts"
    )
    msg = (
        f"dynamics.substeps: {chk.substeps} {dyn.integrator} step(s) over Ts = {dyn.Ts:g} "
        f"differ from {2 * chk.substeps} {how} for {spec.states[chk.state].name} {where}; {fix}"
    )
    if chk.error > DISCRETISATION_LIMIT:
        raise DesignError(msg + " (the sampled map is not the plant)", DesignFailure.DISCRETISATION)
    report("  note: " + msg)


def _with_region(spec: PlantSpec, region: tuple[np.ndarray, np.ndarray]) -> PlantSpec:
    sp = replace(spec.design.setpoints, region_min=region[0], region_max=region[1])
    return replace(spec, design=replace(spec.design, setpoints=sp))


def _fmt_region(region: tuple[np.ndarray, np.ndarray]) -> str:
    return "[" + ", ".join(f"{a:.3g}..{b:.3g}" for a, b in zip(*region, strict=True)) + "]"
