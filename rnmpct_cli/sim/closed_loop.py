"""One closed-loop run of the robust MPC for tracking on the true plant.

The true plant is the same discrete map as the prediction model, ``x+ = f(x, u, w)``, with
the run's perturbation ``w``; the controller is
:class:`~rnmpct_cli.control.controller.TrackingMPC`. A run records, for ``k = 0..T−1``,

    u[k] = controller(x[k], y_t[k]),   y[k] = h(x[k], u[k]),   x[k+1] = f(x[k], u[k], w[k]).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..control.controller import TrackingMPC
from ..control.jit import InPlace
from ..design.types import Design
from ..model.plant import Plant
from .results import RunResult
from .scenarios import expand_schedule


def simulate(
    design: Design,
    plant: Plant,
    x0: np.ndarray,
    setpoints_schedule: Any,
    w_sequence: np.ndarray,
    controller: TrackingMPC | None = None,
    name: str = "",
) -> RunResult:
    """One closed-loop run of the robust MPC for tracking on the true plant.

    For ``k = 0..T−1``: ``u[k] = controller(x[k], y_t[k])`` (:meth:`TrackingMPC.step_brief`),
    ``y[k] = h(x[k], u[k])`` and ``x[k+1] = f(x[k], u[k], w[k])`` (the outputs at the end,
    one evaluation of ``plant.h``).

    Parameters
    ----------
    design : the design (used to build the controller when ``controller`` is None).
    plant : the plant; ``plant.f`` with the run's ``w`` is the true plant.
    x0 : (n,) initial state.
    setpoints_schedule : (T, p) targets, or ``(y, steps)`` pairs (see :func:`expand_schedule`).
    w_sequence : (T, r) perturbations (or (r,), held constant).
    controller : a :class:`TrackingMPC` to reuse; it is :meth:`~TrackingMPC.reset` first.
    name : the run's label (``RunResult.name``).

    Returns
    -------
    RunResult with ``x[k+1] = f(x[k], u[k], w[k])`` exactly as evaluated by ``plant.f``.
    """
    n, m, p, r = plant.n, plant.m, plant.p, plant.r
    y_t = expand_schedule(setpoints_schedule, p)
    T = y_t.shape[0]
    w = np.asarray(w_sequence, dtype=float)
    if w.ndim == 1:
        w = np.tile(w.reshape(1, r), (T, 1))
    if w.shape != (T, r):
        raise ValueError(f"w_sequence: expected shape ({T}, {r}), got {w.shape}")
    ctrl = controller if controller is not None else TrackingMPC(design, plant)
    ctrl.reset()
    X = np.zeros((T + 1, n))
    U = np.zeros((T, m))
    YS = np.zeros((T, p))
    status = np.zeros(T, dtype=np.int64)
    st = np.zeros(T)
    it = np.zeros(T, dtype=np.int64)
    X[0] = np.asarray(x0, dtype=float).reshape(-1)
    # the true plant evaluated in place (InPlace): no numpy <-> DM conversions, same values
    f_eval = InPlace(plant.f)
    (fx, fu, fw), (fn,) = f_eval.ins, f_eval.outs
    # step_brief() writing u and y_s into the rows of U and YS: the same values
    step = ctrl._step_into
    for k in range(T):
        status[k], it[k], st[k] = step(X[k], y_t[k], U[k], YS[k])
        fx[:] = X[k]
        fu[:] = U[k]
        fw[:] = w[k]
        f_eval()
        X[k + 1] = fn
    Y = _outputs(plant, X[:-1], U)
    return RunResult(X, U, Y, YS, y_t, w.copy(), status, st, it, name)


def _outputs(plant: Plant, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The outputs ``y[k] = h(x[k], u[k])`` of a run, in one evaluation of ``plant.h``.

    ``plant.h`` called on the columns of ``x.T`` and ``u.T`` at once (CasADi evaluates it
    column by column, the same operations as one call per sample: the same values, bit for
    bit).

    Parameters
    ----------
    plant : Plant
        The plant.
    x : (T, n) states.
    u : (T, m) inputs.

    Returns
    -------
    (T, p) array.
    """
    if x.shape[0] == 0:
        return np.zeros((0, plant.p))
    y = np.asarray(plant.h(x.T, u.T), dtype=float).reshape(plant.p, x.shape[0])
    return np.ascontiguousarray(y.T)


__all__ = ["simulate"]
