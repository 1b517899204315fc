"""Plans and the fallback of Lemma 1 (recursive feasibility).

When the solve of P_Np(x, y_t) fails or its point is rejected by the check, the controller
applies the shifted previous plan: if ``(v_0, …, v_{N_p−1}, y_s)`` was feasible at the
previous sample, Lemma 1 (``lem:rnmpct_robust_feasibility``) states that

    (v_1, …, v_{N_p−1}, v_f(y_s)),   v_f(y_s) = u_s(y_s),   with the SAME y_s,

is feasible at the perturbed successor state. Its prediction is recomputed from the
measured ``x``; it becomes the previous plan of the next sample.
"""

from __future__ import annotations

import threading
from typing import NamedTuple

import numpy as np


class Plan(NamedTuple):
    """A plan ``(v, y_s)`` with its steady state and its nominal prediction (immutable; a
    tuple because the controller makes one per sample).

    Attributes
    ----------
    v : (N, m) the corrections v_0 .. v_{N−1}.
    y_s, x_s, u_s : (p,), (n,), (m,) the artificial steady output, state and input.
    x_pred : (N+1, n) the nominal prediction from the state it was made for.
    """

    v: np.ndarray
    y_s: np.ndarray
    x_s: np.ndarray
    u_s: np.ndarray
    x_pred: np.ndarray


def shifted_corrections(plan: Plan) -> np.ndarray:
    """The corrections of the shifted plan of Lemma 1: ``(v_1, …, v_{N−1}, u_s(y_s))``.

    Parameters
    ----------
    plan : the previous plan (v (N, m), u_s (m,)).

    Returns
    -------
    (N, m) array.
    """
    return np.vstack([plan.v[1:], plan.u_s[None, :]])


class SampleDeadline:
    """The race between one sample's solve and its deadline, decided once, under a lock.

    A loop that must apply an input by a deadline runs :meth:`TrackingMPC.step` in a worker
    thread with this object and, when the deadline passes first, calls :meth:`expire` and
    applies :meth:`TrackingMPC.fallback_input` at once; the step calls :meth:`settle` when
    its solve returns. Whichever comes first decides: an expired step discards its point
    and applies the same shifted plan of Lemma 1 (status FALLBACK_DEADLINE), so the input
    the plant got and the controller's plan agree.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._expired: bool | None = None

    def expire(self) -> bool:
        """The deadline has passed: True when it came before the solve returned."""
        with self._lock:
            if self._expired is None:
                self._expired = True
            return self._expired

    def settle(self) -> bool:
        """The solve has returned: True when the deadline had expired before."""
        with self._lock:
            if self._expired is None:
                self._expired = False
            return self._expired


__all__ = ["Plan", "SampleDeadline", "shifted_corrections"]
