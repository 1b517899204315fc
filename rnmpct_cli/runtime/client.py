"""The runtime loop: :class:`~rnmpct_cli.control.controller.TrackingMPC` on an OPC UA plant.

Every sample: read the state and the target (:class:`~.nodes.NodeMap`), check them
(:func:`~.policies.check_vector`), solve within the deadline monitor's budget
(:class:`~.policies.DeadlineMonitor`), write ``u``, acknowledge the sample (lockstep) and
append the sample to the log (:class:`~.samplelog.SampleLog`). What happens on a bad
value, a lost connection or a signal is :mod:`~.policies`'s; ``docs/runtime.md`` is the
operator's page. With the handshake nodes the loop follows the plant's sample counter
(each ``x_k`` is read once, ``u_k`` written once, the plant advances once: the run equals
:func:`rnmpct_cli.simulate` for the same scenario); without them it samples on its own
clock every ``Ts / time_scale`` seconds.
"""

from __future__ import annotations

import asyncio
import logging
import math
import signal
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..control.controller import TrackingMPC
from ..control.fallback import SampleDeadline
from ..control.types import SolveStatus, StepResult
from ..design.types import Design
from ._extra import require_asyncua
from .nodes import NodeMap, NodeMapError, default_node_map
from .policies import (
    DeadlineMonitor,
    RuntimeEvent,
    RuntimePolicy,
    StopReason,
    backoff_delays,
    check_vector,
)
from .samplelog import SampleLog


@dataclass(frozen=True)
class RunSummary:
    """How a runtime run ended.

    Attributes
    ----------
    stop_reason : StopReason
        Why it ended (``stop_reason.exit_code`` is the exit code of ``rnmpct run``).
    samples : int
        Samples logged.
    deadline_misses : int
        Samples whose solve overran the budget.
    bad_states, bad_targets : int
        Samples with a bad measured state (input held) / a bad target (last one used).
    reconnects : int
        Successful reconnections.
    output : Path
        The sample log.
    message : str
        The last connection or bad-value problem ("" if none).
    """

    stop_reason: StopReason
    samples: int
    deadline_misses: int
    bad_states: int
    bad_targets: int
    reconnects: int
    output: Path
    message: str = ""


class _Stale(Exception):
    """No new sample within the stale timeout."""


class _Stopped(Exception):
    """A stop was requested while waiting."""


def _connection_errors() -> tuple[type[BaseException], ...]:
    from asyncua import ua

    return (OSError, TimeoutError, asyncio.TimeoutError, ConnectionError, ua.UaError, _Stale)


class _Session:
    """One OPC UA client session with the nodes of a map resolved."""

    def __init__(self, url: str, node_map: NodeMap, timeout: float) -> None:
        self.url, self.map, self.timeout = url, node_map, timeout
        self.client = None

    def _node(self, text: str, ns: int | None):
        from asyncua import ua

        if not text.startswith("ns=") and ns is not None:
            text = f"ns={ns};{text}"
        return self.client.get_node(ua.NodeId.from_string(text))

    async def connect(self) -> None:
        """Connect and resolve (and read once) every node; an unknown node or namespace is
        a :class:`~.nodes.NodeMapError`."""
        from asyncua import Client, ua

        self.client = Client(self.url, timeout=self.timeout)
        await self.client.connect()
        m = self.map
        try:
            ns = await self.client.get_namespace_index(m.namespace) if m.namespace else None
        except ValueError:
            await self.disconnect()
            raise NodeMapError(f"{self.url}: no namespace {m.namespace!r} on the server") from None
        self.read_nodes = [self._node(t, ns) for t in ((m.sample,) if m.lockstep else ())]
        self.read_nodes += [self._node(t, ns) for t in (*m.state, *m.target)]
        self.u_nodes = [self._node(t, ns) for t in m.input]
        self.ack_node = self._node(m.ack, ns) if m.lockstep else None
        try:
            await self.client.read_values(self.read_nodes + self.u_nodes)
            # write each node in its own type (a PLC's input may be a Float, its ack an Int32)
            self.u_types = [await n.read_data_type_as_variant_type() for n in self.u_nodes]
            if self.ack_node is not None:
                self.ack_type = await self.ack_node.read_data_type_as_variant_type()
        except ua.UaStatusCodeError as exc:
            await self.disconnect()
            raise NodeMapError(f"{self.url}: a node of the map cannot be read: {exc}") from None

    async def read(self) -> tuple[int, list, list]:
        """``(k, x, y_t)``, the counter first (−1 without handshake), in ONE request."""
        vals = await self.client.read_values(self.read_nodes)
        n = len(self.map.state)
        if self.map.lockstep:
            k, vals = int(vals[0]), vals[1:]
        else:
            k = -1
        return k, vals[:n], vals[n:]

    async def write(self, u: np.ndarray, k: int) -> None:
        """The inputs, then (lockstep) the acknowledgement ``k``: two requests, in order."""
        from asyncua import ua

        floats = (ua.VariantType.Double, ua.VariantType.Float)
        vals = [
            ua.Variant(float(v) if t in floats else round(float(v)), t)
            for v, t in zip(u, self.u_types, strict=True)
        ]
        await self.client.write_values(self.u_nodes, vals)
        if self.ack_node is not None:
            await self.client.write_values([self.ack_node], [ua.Variant(int(k), self.ack_type)])

    async def disconnect(self) -> None:
        client, self.client = self.client, None
        if client is not None:
            try:
                await asyncio.wait_for(client.disconnect(), self.timeout)
            except Exception:  # the connection is gone already: nothing to close
                pass


class _Loop:
    """State of one run of :func:`run_opcua` (counters, last input, last target)."""

    def __init__(
        self,
        design: Design,
        url: str,
        node_map: NodeMap,
        log: SampleLog,
        steps: int | None,
        period: float,
        policy: RuntimePolicy,
        controller: TrackingMPC,
        notify: Callable[[str], None],
    ) -> None:
        self.design, self.url, self.map, self.log = design, url, node_map, log
        self.steps, self.period, self.policy, self.ctrl = steps, period, policy, controller
        self.notify = notify
        self.monitor = DeadlineMonitor(period, policy.budget_fraction)
        self.counts = {"deadline_misses": 0, "bad_states": 0, "bad_targets": 0, "reconnects": 0}
        self.stop = asyncio.Event()
        self.session = _Session(url, node_map, policy.request_timeout)
        self.last_k: int | None = None
        self.last_res: StepResult | None = None
        self.last_target: np.ndarray | None = None
        self.consecutive_bad = 0
        self.lost_in_a_row = 0
        self.message = ""
        self.pending = RuntimeEvent.NONE
        # solves run in one worker thread (CasADi releases the GIL while it solves), so
        # the loop can write the fallback at the deadline; early_input is that fallback
        self.worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rnmpct-solve")
        self.early_input: np.ndarray | None = None
        spec = design.spec
        self.n, self.m, self.p = spec.n, spec.m, spec.p
        self.h = controller.plant.h

    # ------------------------------------------------------------------ connection

    async def _sleep(self, seconds: float) -> None:
        """Sleep, or raise :class:`_Stopped` as soon as a stop is requested."""
        try:
            await asyncio.wait_for(self.stop.wait(), max(seconds, 0.0))
        except TimeoutError:
            return
        raise _Stopped

    async def connect(self, first: bool) -> bool:
        """(Re)connect with the backoff of the policy; False when every attempt failed."""
        errors = _connection_errors()
        delays = backoff_delays(self.policy)
        attempts = [0.0, *delays] if first else delays
        for i, delay in enumerate(attempts):
            if delay:
                self.notify(f"reconnecting in {delay:g} s (attempt {i + int(not first)})")
            await self._sleep(delay)
            try:
                await self.session.connect()
                if not first:
                    self.counts["reconnects"] += 1
                    self.pending |= RuntimeEvent.RECONNECTED
                    self.notify(f"reconnected to {self.url}")
                return True
            except errors as exc:
                self.message = f"cannot connect to {self.url}: {_describe(exc)}"
                await self.session.disconnect()
        return False

    async def next_sample(self) -> tuple[int, list, list]:
        """Wait for the next sample (a new counter value, or the next clock tick) and
        read it."""
        loop = asyncio.get_running_loop()
        if not self.map.lockstep:
            now = loop.time()
            ticks = math.floor((now - self.t0) / self.period) + 1 if self.last_res else 0
            await self._sleep(self.t0 + ticks * self.period - now)
            return await self.session.read()
        poll = min(max(self.period / 20.0, 0.001), 0.1)
        patience = 2.0 * self.period + self.policy.stale_timeout
        deadline = loop.time() + patience
        while True:
            k, x, y_t = await self.session.read()
            if k != self.last_k:
                return k, x, y_t
            if loop.time() > deadline:
                raise _Stale(f"no new sample for {patience:g} s")
            await self._sleep(poll)

    # ------------------------------------------------------------------ one sample

    async def decide_and_write(self, k: int, x_raw: list, yt_raw: list) -> tuple:
        """:meth:`decide` for sample ``k``, then write its input. With a solve budget the
        solve runs in the worker thread; when the budget passes first, the shifted plan of
        Lemma 1 (:meth:`TrackingMPC.fallback_input`) is written at once, and the step,
        sharing the :class:`~rnmpct_cli.control.fallback.SampleDeadline`, returns that same
        input (FALLBACK_DEADLINE) when its solve ends. Returns ``decide``'s tuple."""
        budget = self.monitor.budget
        if budget is None:
            out = self.decide(x_raw, yt_raw)
            await self.session.write(out[0].u, k)
            return out
        deadline = SampleDeadline()
        self.early_input = None  # decide sets this sample's fallback before it solves
        loop = asyncio.get_running_loop()
        job = loop.run_in_executor(self.worker, self.decide, x_raw, yt_raw, deadline)
        try:
            out = await asyncio.wait_for(asyncio.shield(job), budget)
        except TimeoutError:
            early = self.early_input
            if early is not None and deadline.expire():
                await self.session.write(early, k)
                out = await job
                res, x, y_t, events = out
                return res, x, y_t, int(events | RuntimeEvent.DEADLINE_MISSED)
            out = await job
        await self.session.write(out[0].u, k)
        return out

    def decide(
        self, x_raw: list, yt_raw: list, deadline: SampleDeadline | None = None
    ) -> tuple[StepResult, np.ndarray, np.ndarray, int]:
        """The input of one sample by the policies: ``(result, x, y_t, events)`` (counted by
        :meth:`count` once the input is written)."""
        m = self.map
        events = RuntimeEvent.NONE
        bad_x = check_vector(x_raw, self.n, m.state_min, m.state_max)
        bad_y = check_vector(yt_raw, self.p, m.target_min, m.target_max)
        x = _as_row(x_raw, self.n)
        y_t = _as_row(yt_raw, self.p)
        if bad_y:
            events |= RuntimeEvent.BAD_TARGET
            self.message = f"bad target ({bad_y})"
            if self.last_target is not None:
                y_t = self.last_target
        else:
            self.last_target = y_t
        if bad_x or (bad_y and self.last_target is None):
            if bad_x:
                events |= RuntimeEvent.BAD_STATE
                self.message = f"bad state ({bad_x})"
            return self._hold(x, y_t, self.message), x, y_t, int(events)
        self.early_input = self.ctrl.fallback_input(x, y_t) if deadline is not None else None
        res = self.ctrl.step(x, y_t, budget=self.monitor.budget, deadline=deadline)
        budget = self.monitor.budget
        if budget is not None and res.solve_time > budget:
            events |= RuntimeEvent.DEADLINE_MISSED
        return res, x, y_t, int(events)

    def count(self, events: int, solve_time: float) -> None:
        """Count the events of a sample whose input was written."""
        if events & RuntimeEvent.BAD_TARGET:
            self.counts["bad_targets"] += 1
        if events & RuntimeEvent.BAD_STATE:
            self.counts["bad_states"] += 1
            self.consecutive_bad += 1
        else:
            self.consecutive_bad = 0
        if events & RuntimeEvent.DEADLINE_MISSED:
            self.monitor.miss()
            self.counts["deadline_misses"] = self.monitor.misses

    def _hold(self, x: np.ndarray, y_t: np.ndarray, why: str) -> StepResult:
        """Hold the last applied input (the controller's safe action before any)."""
        if self.last_res is None:
            return self.ctrl.step(np.full(self.n, np.nan), y_t)
        last = self.last_res
        return StepResult(
            u=last.u.copy(), y_s=last.y_s.copy(), x_s=last.x_s.copy(), u_s=last.u_s.copy(),
            v=last.v.copy(), x_pred=last.x_pred.copy(), status=SolveStatus.INVALID_INPUT,
            iterations=0, solve_time=0.0, max_violation=float("inf"), cost=float("nan"),
            message=f"input held: {why}",
        )  # fmt: skip

    def output(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        if not np.isfinite(x).all():
            return np.full(self.p, np.nan)
        return np.asarray(self.h(x, u), dtype=float).reshape(-1)

    # ------------------------------------------------------------------ the loop

    async def run(self) -> StopReason:
        loop = asyncio.get_running_loop()
        self.t0 = loop.time()
        errors = _connection_errors()
        if not await self.connect(first=True):
            return StopReason.CONNECTION_LOST
        while True:
            if self.steps is not None and self.log.samples >= self.steps:
                await self._final_state()
                return StopReason.COMPLETED
            if self.stop.is_set():
                return StopReason.SIGNAL
            try:
                k, x_raw, yt_raw = await self.next_sample()
                res, x, y_t, events = await self.decide_and_write(k, x_raw, yt_raw)
            except errors as exc:
                self.message = f"connection lost: {_describe(exc)}"
                self.notify(self.message)
                await self.session.disconnect()
                self.lost_in_a_row += 1  # reconnected but still no sample: bounded too
                if self.lost_in_a_row > self.policy.retries or not await self.connect(False):
                    return StopReason.CONNECTION_LOST
                continue
            self.lost_in_a_row = 0
            self.count(events, res.solve_time)
            events |= int(self.pending)
            self.pending = RuntimeEvent.NONE
            self.last_k, self.last_res = k, res
            self.log.append(
                x=x, u=res.u, y=self.output(x, res.u), y_s=res.y_s, y_t=y_t,
                status=int(res.status), solve_time=res.solve_time,
                iterations=res.iterations, sample=k, events=events,
                wall_time=loop.time() - self.t0,
                budget=self.monitor.budget if self.monitor.budget is not None else np.inf,
                counters=self.counts,
            )  # fmt: skip
            if self.consecutive_bad > self.policy.max_bad_samples:
                return StopReason.BAD_VALUES

    async def _final_state(self) -> None:
        """Lockstep: read the state the last input led to (x gets T + 1 rows)."""
        if not self.map.lockstep:
            return
        try:
            _, x_raw, _ = await self.next_sample()
        except (_Stopped, *_connection_errors()):
            return
        self.log.append_final_state(_as_row(x_raw, self.n))


def _as_row(values: object, size: int) -> np.ndarray:
    """A read vector as (size,) floats, NaN when it is not numeric or of another length."""
    try:
        arr = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return np.full(size, np.nan)
    return arr if arr.size == size else np.full(size, np.nan)


def _describe(exc: BaseException) -> str:
    text = str(exc).splitlines()[0][:200] if str(exc) else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def run_opcua(
    design: Design,
    url: str,
    output: str | Path,
    *,
    node_map: NodeMap | None = None,
    steps: int | None = None,
    time_scale: float = 1.0,
    policy: RuntimePolicy | None = None,
    artifact_sha256: str = "",
    command_line: str = "",
    controller: TrackingMPC | None = None,
    notify: Callable[[str], None] | None = None,
) -> RunSummary:
    """Run the robust MPC for tracking on an OPC UA plant until done, stopped or failed.

    Parameters
    ----------
    design : Design
        The design (its spec gives ``Ts`` and the dimensions).
    url : str
        The server, ``opc.tcp://HOST:PORT[/path]``.
    output : path-like
        The sample log (:class:`~.samplelog.SampleLog`, readable by ``read_results``).
    node_map : NodeMap, optional
        The nodes (default: :func:`~.nodes.default_node_map`, those of plant-server).
    steps : int, optional
        Stop after this many samples (default: run until a signal or a failure).
    time_scale : float
        The plant runs this many times faster than real time: the period is
        ``Ts / time_scale`` (the deadline's budget scales with it).
    policy : RuntimePolicy, optional
        Deadline, bad-value and reconnection limits.
    artifact_sha256 : str
        SHA-256 of the artifact (a root attribute of the log).
    command_line : str
        The command (a root attribute of the log).
    controller : TrackingMPC, optional
        A controller to reuse (:meth:`~TrackingMPC.wait_compiled` first: the compiled
        derivative functions, then a reset).
    notify : callable, optional
        Called with a one-line message on every connection event.

    Returns
    -------
    RunSummary
        Never raises on a plant-side problem; a map that does not fit the server is a
        :class:`~.nodes.NodeMapError`.
    """
    require_asyncua()
    logging.getLogger("asyncua").setLevel(logging.CRITICAL)
    if not time_scale > 0:
        raise ValueError(f"time_scale must be > 0, got {time_scale}")
    if steps is not None and steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    policy = policy if policy is not None else RuntimePolicy()
    policy.validate()
    spec = design.spec
    node_map = node_map if node_map is not None else default_node_map(spec)
    ctrl = controller if controller is not None else TrackingMPC(design)
    ctrl.wait_compiled()  # a plant gets the compiled solver from its first sample (resets)
    period = spec.dynamics.Ts / time_scale
    log = SampleLog(
        output, spec, artifact_sha256, command_line,
        name=url, attrs={"url": url, "time_scale": float(time_scale),
                         "budget_fraction": float(policy.budget_fraction)},
    )  # fmt: skip
    state = _Loop(design, url, node_map, log, steps, period, policy, ctrl, notify or _quiet)

    async def main() -> StopReason:
        loop = asyncio.get_running_loop()
        handled = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, state.stop.set)
                handled.append(sig)
            except (NotImplementedError, RuntimeError):  # not the main thread / platform
                pass
        try:
            return await state.run()
        except _Stopped:
            return StopReason.SIGNAL
        finally:
            await state.session.disconnect()
            state.worker.shutdown(wait=True)
            for sig in handled:
                loop.remove_signal_handler(sig)

    reason: StopReason | None = None
    try:
        reason = asyncio.run(main())
    finally:  # also on an error (a map that does not fit the server): the log says so
        counts = {**state.counts, "samples": log.samples}
        log.close(reason.value if reason is not None else "error", counts)
    return RunSummary(
        stop_reason=reason,
        samples=log.samples,
        deadline_misses=state.counts["deadline_misses"],
        bad_states=state.counts["bad_states"],
        bad_targets=state.counts["bad_targets"],
        reconnects=state.counts["reconnects"],
        output=Path(output),
        message=state.message,
    )


def _quiet(message: str) -> None:
    """The default ``notify``: say nothing."""


__all__ = ["RunSummary", "run_opcua"]
