"""What the runtime loop does when something goes wrong, and the deadline monitor.

The policies (``docs/runtime.md`` states them for the operator):

* **deadline**: the solve of a sample may take ``budget_fraction`` of the sample period
  ``Ts / time_scale``; a later point is discarded and the shifted plan of Lemma 1 applied
  (:attr:`~rnmpct_cli.control.types.SolveStatus.FALLBACK_DEADLINE`), and counted.
* **bad state** (not finite, wrong length, outside the node map's plausibility range): no
  solve; the last applied input is held (the controller's safe action ``u_s(y_s*)`` before
  any input was applied), status INVALID_INPUT; after ``max_bad_samples`` consecutive bad
  states the loop stops (:attr:`StopReason.BAD_VALUES`).
* **bad target**: the last valid target is used instead (a bad state's hold when there
  is none yet); counted, never a reason to stop.
* **lost connection** (an OPC UA or socket error, or no new sample for two periods plus
  ``stale_timeout`` seconds): disconnect, then reconnect after the delays of
  :func:`backoff_delays`; when every attempt fails the loop stops
  (:attr:`StopReason.CONNECTION_LOST`). A reconnection is counted and the next sample is
  the plant's current one.
* **SIGINT / SIGTERM**: the sample in progress is finished, the log closed, the session
  closed (:attr:`StopReason.SIGNAL`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np


class RuntimeEvent(enum.IntFlag):
    """What happened at one sample (bit flags: the ``events`` dataset of the sample log)."""

    NONE = 0
    """Nothing unusual."""
    BAD_STATE = 1
    """The measured state was a bad value: the last input was held."""
    BAD_TARGET = 2
    """The target was a bad value: the last valid one was used."""
    DEADLINE_MISSED = 4
    """The solve overran its budget (``solve_time > budget``)."""
    RECONNECTED = 8
    """The first sample after a reconnection."""


class StopReason(enum.Enum):
    """Why the runtime loop ended, and the exit code of ``rnmpct run``."""

    COMPLETED = "completed"
    """The requested number of samples was done (exit code 0)."""
    SIGNAL = "signal"
    """SIGINT or SIGTERM (exit code 0: a requested stop)."""
    CONNECTION_LOST = "connection_lost"
    """Every reconnection attempt failed (exit code 3)."""
    BAD_VALUES = "bad_values"
    """Too many consecutive bad states (exit code 3)."""

    @property
    def exit_code(self) -> int:
        """0 for a completed or requested stop, 3 for a stop by the failure policy."""
        return 0 if self in (StopReason.COMPLETED, StopReason.SIGNAL) else 3


@dataclass(frozen=True)
class RuntimePolicy:
    """The runtime loop's limits (``docs/runtime.md``).

    Attributes
    ----------
    budget_fraction : float
        Share of the sample period ``Ts / time_scale`` the solve may take (``inf``: no
        deadline monitor).
    max_bad_samples : int
        Consecutive bad states tolerated (input held); one more stops the loop.
    retries : int
        Reconnection attempts after a lost connection (and connection attempts at start).
    backoff_initial : float
        Seconds before the first attempt; doubled at each further one ...
    backoff_max : float
        ... up to this many seconds.
    stale_timeout : float
        Seconds without a new sample (lockstep), beyond two sample periods, before the
        connection is deemed lost.
    request_timeout : float
        Seconds an OPC UA request may take before it counts as a lost connection.
    """

    budget_fraction: float = 0.5
    max_bad_samples: int = 10
    retries: int = 5
    backoff_initial: float = 0.5
    backoff_max: float = 5.0
    stale_timeout: float = 10.0
    request_timeout: float = 4.0

    def validate(self) -> None:
        """Raise ValueError on a limit out of range."""
        if not self.budget_fraction > 0:
            raise ValueError(f"budget fraction must be > 0, got {self.budget_fraction}")
        if self.max_bad_samples < 0 or self.retries < 0:
            raise ValueError("max_bad_samples and retries must be >= 0")
        for name in ("backoff_initial", "backoff_max", "stale_timeout", "request_timeout"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


def backoff_delays(policy: RuntimePolicy) -> list[float]:
    """Seconds to wait before each reconnection attempt: ``min(b0 · 2^i, b_max)``.

    Parameters
    ----------
    policy : RuntimePolicy
        ``retries`` attempts, ``backoff_initial`` b0 and ``backoff_max`` b_max.

    Returns
    -------
    list of ``retries`` floats (the total wait is bounded by ``retries · b_max``).
    """
    return [min(policy.backoff_initial * 2.0**i, policy.backoff_max) for i in range(policy.retries)]


def check_vector(values: object, size: int, lo: np.ndarray, hi: np.ndarray) -> str:
    """Why a value read from the plant is bad ("" when it is good).

    Parameters
    ----------
    values : object
        What was read (a list of numbers, hopefully).
    size : int
        Its expected length.
    lo, hi : (size,) arrays
        Plausibility range (inclusive).

    Returns
    -------
    str
        "" or the reason: not numeric, wrong length, not finite, out of range.
    """
    try:
        arr = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return "not numeric"
    if arr.size != size:
        return f"expected {size} numbers, got {arr.size}"
    if not np.isfinite(arr).all():
        return "not finite"
    out = np.flatnonzero((arr < lo) | (arr > hi))
    if out.size:
        i = int(out[0])
        return f"component {i} = {arr[i]:g} outside [{lo[i]:g}, {hi[i]:g}]"
    return ""


class DeadlineMonitor:
    """The solve budget of every sample, and the count of the samples that overran it.

    Parameters
    ----------
    period : float
        The sample period in (scaled) seconds, ``Ts / time_scale``.
    fraction : float
        Share of it the solve may take (``inf``: no limit).
    """

    def __init__(self, period: float, fraction: float) -> None:
        self.period = float(period)
        self.fraction = float(fraction)
        self.misses = 0
        """Samples whose solve overran the budget."""

    @property
    def budget(self) -> float | None:
        """Seconds the solve may take (None: no limit), passed to ``TrackingMPC.step``."""
        return None if np.isinf(self.fraction) else self.fraction * self.period

    def miss(self) -> None:
        """Count one sample whose input was not its solve's (the deadline passed first)."""
        self.misses += 1

    def record(self, solve_time: float) -> bool:
        """Count one sample; True when its solve overran the budget.

        Parameters
        ----------
        solve_time : float
            ``StepResult.solve_time`` of the sample (seconds).
        """
        budget = self.budget
        missed = budget is not None and solve_time > budget
        if missed:
            self.miss()
        return missed


__all__ = [
    "DeadlineMonitor",
    "RuntimeEvent",
    "RuntimePolicy",
    "StopReason",
    "backoff_delays",
    "check_vector",
]
