"""Tests of rnmpct_cli.control.solver: the phase-1 problem with compiled derivative
functions, and built from the wrapped problem, gives the plain one's solution bit for bit."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import paper_design

from rnmpct_cli.control import ControllerOptions, TrackingMPC
from rnmpct_cli.control.jit import CompileState
from rnmpct_cli.control.solver import Phase1


def test_phase1_compiled_derivatives_change_no_bit() -> None:
    design, plant = paper_design()
    ctrl = TrackingMPC(design, plant)
    lay = ctrl.layout
    fast = Phase1(ctrl.nlp, lay, ctrl.options)
    slow = Phase1(ctrl.nlp, lay, ControllerOptions(compile=False))
    assert slow._compile is None
    if fast._compile is None or fast._compile.result(wait=True) is None:
        pytest.skip("no C compiler: nothing compiled")
    assert fast._compile.state is CompileState.READY
    x0 = np.array(design.spec.scenario.x0, dtype=float)
    outs = []
    for p1 in (fast, slow):
        fun = p1.fresh()  # fast: the compiled functions from here on
        rows = []
        for yt in ([0.65, 0.65], [0.35, 0.35]):
            fun.ins[0][:] = np.concatenate([ctrl._cold_guess(x0), x0, yt])
            fun()
            rows.append(fun.outs[0].copy())
        outs.append(np.array(rows))
    assert fast._compile is None  # swapped in
    assert np.isfinite(outs[0]).all()
    assert outs[0].tobytes() == outs[1].tobytes()


def test_phase1_of_the_wrapped_problem_changes_no_bit() -> None:
    """fresh() builds its instances from wrapped_problem (MX calls of one SX function):
    the same solutions bit for bit as instances of the SX expressions themselves."""
    design, plant = paper_design()
    ctrl = TrackingMPC(design, plant)
    p1 = Phase1(ctrl.nlp, ctrl.layout, ControllerOptions(compile=False))
    x0 = np.array(design.spec.scenario.x0, dtype=float)
    assert isinstance(p1._wrapped["x"], ca.MX) and isinstance(p1._problem["x"], ca.SX)
    outs = []
    for problem in (p1._wrapped, p1._problem):
        p1._wrapped = problem  # fresh() builds from this one
        fun = p1.fresh()
        rows = []
        for yt in ([0.65, 0.65], [0.35, 0.35], [0.65, 0.65]):  # the last: a hot start
            fun.ins[0][:] = np.concatenate([ctrl._cold_guess(x0), x0, yt])
            fun()
            rows.append(fun.outs[0].copy())
        outs.append(np.array(rows))
    assert np.isfinite(outs[0]).all()
    assert outs[0].tobytes() == outs[1].tobytes()
