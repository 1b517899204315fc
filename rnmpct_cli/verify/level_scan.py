"""The certified scan of the terminal level of a finished design
(:mod:`rnmpct_cli.design.certified`): the y-box certificate that `verify` gives a design
whose directional certificate is not affordable, at the levels of
:func:`~rnmpct_cli.design.certified.scan_levels`.

:func:`~rnmpct_cli.design.pipeline.design_all` gets it from :func:`.design_and_verify`
(design/ does not import the certificates); it keeps the sampled level when it is certified,
lowers ρ to the first certified level of the scan, and fails the try with ``NOT_CERTIFIED``
when none is.
"""

from __future__ import annotations

import math

import numpy as np

from ..certify.implicit import TerminalIngredients, design_terminal_functions
from ..certify.linear import LinearCertificate, certify_linear
from ..certify.rounding import REL_SAFETY
from ..certify.terminal import certify_terminal
from ..certify.ybox import TerminalMethod, directional_affordable, ybox_bounds
from ..design.certified import CertifiedLevel, CertifiedOutcome, scan_levels
from ..design.types import Design, require, terminal_inflation
from ..model.plant import Plant
from ..sets.ellipsoid import rho_omega


def point_bounds_hold(
    fns: TerminalIngredients, ys: np.ndarray, rho: float, inflation: float
) -> bool:
    """Whether the y-box bounds at the single points ``ys`` (degenerate boxes) settle both
    conditions at level ρ: a level where one fails cannot be certified by the y-box search
    (the box holding that point fails at its centre or is left open).

    Parameters
    ----------
    fns : TerminalFunctions or ImplicitMatrices
        The certificate's ingredients.
    ys : numpy.ndarray
        Shape (N, p): points of Y_t.
    rho : float
        The level.
    inflation : float
        ``c`` of ``√ρ_Ω = √ρ + c``.

    Returns
    -------
    bool
    """
    ro = rho_omega(rho, inflation)
    kappa2 = rho / ro
    c, m = ybox_bounds(fns, ys, ys, math.sqrt(ro), kappa2)
    return bool((c <= kappa2 * (1.0 - REL_SAFETY)).all() and (m >= REL_SAFETY).all())


def certified_level_scan(
    design: Design,
    plant: Plant,
    *,
    force: bool = False,
    functions: TerminalIngredients | None = None,
    linear: LinearCertificate | None = None,
) -> CertifiedLevel | None:
    """The largest level of :func:`~rnmpct_cli.design.certified.scan_levels` at which the
    y-box certificate (:func:`~rnmpct_cli.certify.terminal.certify_terminal` with
    ``TerminalMethod.YBOX``: the certificate `verify` gives such a design) holds for Ass. 7.5 and
    eq. (rnmpct_lyap_ineq) on all of Y_t.

    Parameters
    ----------
    design : Design
        A finished design (``gain``, ``tubes``, ``setpoints``, ``level``).
    plant : Plant
        Its plant.
    force : bool
        Scan even when the directional certificate is affordable (tests; by default the
        scan is for the plants `verify` certifies with the y-box bounds alone).
    functions : TerminalFunctions or ImplicitMatrices, optional
        The design's ingredients, reused (built here if absent).
    linear : LinearCertificate, optional
        Its λ̄, μ certificate (start boxes of the searches), reused (computed if absent).

    Returns
    -------
    CertifiedLevel or None
        None when the scan does not apply: the directional certificate is affordable
        (unless ``force``), no interval ingredients exist (no closed form and ``p != m``),
        or the sampled level is not positive.
    """
    require(design, "gain", "tubes", "setpoints", "level")
    rho0 = float(design.level.rho)
    if rho0 <= 0 or (not force and directional_affordable(plant.n, plant.p)):
        return None
    fns = functions if functions is not None else design_terminal_functions(design, plant)
    if fns is None:
        return None
    if linear is None:
        linear = certify_linear(design, plant, functions=fns)
    assert linear is not None
    c = terminal_inflation(design)
    V = design.setpoints.polytope.vertices
    probes = np.vstack([V, V.mean(axis=0, keepdims=True)])
    searched: list[float] = []
    skipped, boxes = 0, 0
    inv_m = dec_m = -math.inf
    for k, level in enumerate(scan_levels(rho0)):
        lv = float(level)
        if not point_bounds_hold(fns, probes, lv, c):
            skipped += 1
            continue
        cert = certify_terminal(
            design, plant, lv, linear=linear, functions=fns, method=TerminalMethod.YBOX
        )
        assert cert is not None
        searched.append(lv)
        boxes += cert.n_boxes
        inv_m, dec_m = cert.invariance_margin, cert.decrease_margin
        if cert.invariance_certified and cert.decrease_certified:
            outcome = CertifiedOutcome.HELD if k == 0 else CertifiedOutcome.LOWERED
            return CertifiedLevel(outcome, lv, rho0, tuple(searched), skipped, inv_m, dec_m, boxes)
    return CertifiedLevel(
        CertifiedOutcome.NONE, 0.0, rho0, tuple(searched), skipped, inv_m, dec_m, boxes
    )
