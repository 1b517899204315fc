"""Sweeps: many closed-loop runs in local worker processes or on a dask cluster.

:func:`run_sweep` runs the scenarios through the same function (:func:`_run_chunk`) on
either, each worker building the controller once; since every run starts with
:meth:`~rnmpct_cli.control.controller.TrackingMPC.reset`, and the solvers are
deterministic, the recorded trajectories do not depend on where or after what a run was
executed (only the wall-clock ``solve_time`` does).
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import hashlib
import multiprocessing as mp
import os
import pickle
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..control.controller import TrackingMPC
from ..control.jit import CompileState
from ..design.types import Design
from ..model.plant import Plant, build_plant
from .closed_loop import simulate
from .results import RunResult
from .scenarios import Scenario

# The controller of this worker process (per thread, under dask's threaded workers): a
# cache, not state a result depends on (every run resets the controller), kept at module
# level because a process-pool initializer and the tasks after it share nothing else.
_LOCAL = threading.local()

# CasADi's symbolic layer (non-atomic reference counts on shared nodes, plugin loading) and
# IPOPT's MUMPS (Fortran global state) are not thread-safe: two threads of one process
# building or solving at once can crash the process (seen as a segfault in nlpsol under a
# threaded dask worker). All CasADi work of a process therefore runs under this one lock;
# threads of a worker take turns, processes run in parallel.
_CASADI_LOCK = threading.Lock()


def _controller_for(design_ref: Any) -> tuple[Design, Plant, TrackingMPC]:
    """The worker's (thread's) controller, built once per design reference."""
    cache: dict[Any, tuple[Design, Plant, TrackingMPC]] = getattr(_LOCAL, "cache", None) or {}
    _LOCAL.cache = cache
    key = design_ref if isinstance(design_ref, str) else design_fingerprint(design_ref)
    if key not in cache:
        design = _load(design_ref)
        plant = build_plant(design.spec)
        cache.clear()  # one design per worker at a time
        cache[key] = (design, plant, TrackingMPC(design, plant))
    return cache[key]


def design_fingerprint(design: Design) -> str:
    """SHA-256 of the pickled design: equal for copies of one design sent to a worker.

    Parameters
    ----------
    design : Design
        The design.
    """
    return hashlib.sha256(pickle.dumps(design, protocol=4)).hexdigest()


def _load(design_ref: Any) -> Design:
    if isinstance(design_ref, Design):
        return design_ref
    from ..io.artifact import load_design  # the artifact module is optional at import time

    return load_design(design_ref)


def _run_chunk(design_ref: Any, chunk: Sequence[tuple[int, Scenario]]) -> list[tuple[int, Any]]:
    """Run scenarios with this worker's controller; returns ``(index, RunResult)`` pairs."""
    with _CASADI_LOCK:
        design, plant, ctrl = _controller_for(design_ref)
        return [
            (i, simulate(design, plant, s.x0, s.y_t, s.w, controller=ctrl, name=s.name))
            for i, s in chunk
        ]


def _exit_when_orphaned(parent_pid: int, interval: float = 0.2) -> None:
    """Poll ``os.getppid()``; end this process at once when it is no longer ``parent_pid``.

    A worker whose parent was killed (``kill -9`` of ``rnmpct simulate``) is re-parented
    (to init or a subreaper) and would otherwise keep running, and keep the resource
    tracker alive, until its tasks ran out. ``os._exit`` skips cleanup handlers on purpose:
    there is nobody left to report to. Portable (no ``prctl``), and the interval only
    decides how soon an orphan ends, never a result.
    """
    while os.getppid() == parent_pid:
        time.sleep(interval)
    os._exit(1)


def watch_parent(parent_pid: int) -> threading.Thread:
    """Start a daemon thread that ends this process when its parent ``parent_pid`` dies.

    Parameters
    ----------
    parent_pid : int
        The PID of the process that started this one (checked at once: a parent that died
        before the call ends this process too).

    Returns
    -------
    threading.Thread
        The watcher (a daemon: it never keeps the process alive).
    """
    watcher = threading.Thread(
        target=_exit_when_orphaned, args=(parent_pid,), name="rnmpct-parent-watch", daemon=True
    )
    watcher.start()
    return watcher


def _worker_init(design_ref: Any, parent_pid: int | None = None) -> None:
    if parent_pid is not None:
        watch_parent(parent_pid)
    with _CASADI_LOCK:
        _controller_for(design_ref)  # build the controller once, before the first task


def _chunks(
    scenarios: Sequence[Scenario], workers: int, per_worker: int = 2
) -> list[list[tuple[int, Scenario]]]:
    idx = list(enumerate(scenarios))
    k = max(1, min(len(idx), workers * per_worker))
    size = -(-len(idx) // k)
    return [idx[i : i + size] for i in range(0, len(idx), size)]


#: Chunks queued per helper process (:func:`_run_local`): the one it runs and the next, so
#: that a helper never idles until this process, busy with a chunk of its own, hands over
#: more (with one, a helper waited about half a chunk per chunk: 1.2 s of a 5.7 s sweep).
IN_FLIGHT = 2

#: Samples (runs × steps) of a sweep per extra local worker process (:func:`default_workers`).
SAMPLES_PER_WORKER = 20_000


def default_workers(runs: int, steps: int, cores: int) -> int:
    """The number of local worker processes of a sweep when none is asked for.

    ``workers`` counts this process: :func:`run_sweep` runs chunks here from the first
    moment and starts ``workers − 1`` helpers, which take chunks once started. A forked
    helper (Linux) starts with this process's controller; a spawned one costs about 1-1.5 s
    of CPU before its first sample (interpreter, imports, CasADi, the controller); a
    four-tank sample costs about 0.2-0.3 ms, so a helper pays once it has a few seconds of
    work. Rule (deterministic, never timed): one extra worker per
    ``SAMPLES_PER_WORKER`` samples (20,000: about 5 s of CPU, several times a helper's
    start), at most ``cores`` and ``runs``, at least 1; ``--workers N`` overrides it. The
    100 × 400 ``--w-grid`` sweep (40,000 samples) gets 2 workers on an idle 2-core
    machine. ``rnmpct simulate`` passes :func:`idle_cores` as ``cores``: a second worker
    only where a core is free (benchmarks/bench_sweep.py measures 1 against 2 workers
    side by side).

    Parameters
    ----------
    runs : int
        Number of runs.
    steps : int
        Samples per run.
    cores : int
        Cores of the machine.
    """
    return max(1, min(cores, runs, 1 + (runs * steps) // SAMPLES_PER_WORKER))


def _runnable_tasks() -> float | None:
    """Runnable tasks of the machine now (the median of 5 reads of ``/proc/loadavg``, 10 ms
    apart, this process included), else the 1-minute load average, else None."""
    reads = []
    for i in range(5):
        try:
            with open("/proc/loadavg") as fh:
                reads.append(int(fh.read().split()[3].split("/")[0]))
        except (OSError, ValueError, IndexError):
            break
        if i < 4:
            time.sleep(0.01)
    if reads:
        return float(np.median(reads))
    try:
        return os.getloadavg()[0] + 1.0  # this process is about to run
    except OSError:
        return None


def idle_cores(cores: int | None = None) -> int:
    """The cores a sweep can use without taking them from other work: ``cores`` minus the
    runnable tasks of other processes, at least 1.

    On a machine busy with other jobs a second worker does not get a core of its own
    (CPU time is shared between sessions, so it only splits this one's share) and its
    start-up is lost (the kernel's autogroup scheduling): measured here under a load
    average of 9-12, 100 runs of 100 samples took 1.32 × the wall time and 1.34 × the CPU
    with two workers, 100 runs of 400 samples 0.85 × and 0.95 × (within the noise of
    such a machine). Read once, before the sweep; it decides how
    many processes share the work, never a result (runs are bit-for-bit identical for any
    worker count).

    Parameters
    ----------
    cores : int, optional
        Cores of the machine (default ``os.cpu_count()``).

    Returns
    -------
    int
        Between 1 and ``cores``.
    """
    total = cores if cores is not None else (os.cpu_count() or 1)
    tasks = _runnable_tasks()
    if tasks is None:
        return max(1, total)
    others = max(0.0, tasks - 1.0)  # this process is one of them
    return max(1, min(total, int(np.floor(total - others + 0.5))))


def run_sweep(
    design_path_or_design: str | os.PathLike[str] | Design,
    scenarios: Sequence[Scenario],
    workers: int,
    scheduler: Any = None,
    progress: Callable[[int], None] | None = None,
) -> list[RunResult]:
    """Run ``scenarios`` and return their results in scenario order.

    Parameters
    ----------
    design_path_or_design : an artifact path (made absolute, loaded with
        ``rnmpct_cli.io.artifact.load_design`` in each worker, so it must be readable there)
        or a :class:`Design` (pickled to the workers; scattered once to a dask cluster).
    scenarios : the runs.
    workers : number of local worker processes, this one included (``workers <= 1``: run
        in this process only; else this process and ``workers − 1`` helper processes).
        With ``scheduler``, only the chunking (``8 × workers`` tasks) depends on it.
    progress : called with the number of runs finished, as chunks complete.
    scheduler : a dask.distributed scheduler address (e.g. ``"tcp://127.0.0.1:8786"``) or
        a ``dask.distributed.Client``; then the tasks run on that cluster (dask is
        imported only here, an optional dependency).

    Notes
    -----
    The scenarios are cut into at most ``8 × workers`` contiguous chunks (tasks) for a
    cluster, ``25 × workers`` locally (a local chunk costs about a millisecond to hand
    over, and the last one is the tail where only one process still works). This
    process runs chunks from the end of the list from the start (its imports are done);
    the helpers are processes forked from this one once its controller is built (on Linux,
    :func:`_pool_context`; they inherit that controller and no thread), else ``spawn``-ed
    ones that build their controller once (pool initializer, cached per process and
    thread by the design's fingerprint); they take chunks from the front,
    :data:`IN_FLIGHT` queued each (:func:`_run_local`), and run every chunk they are given;
    each also watches its parent (:func:`watch_parent`) and ends when the parent dies, even
    by ``kill -9``, so neither workers nor the multiprocessing resource tracker outlive it.
    The dask path runs the same :func:`_run_chunk`. Each run starts with
    :meth:`TrackingMPC.reset`, which gives the solver fresh memory, so the results are
    bit-for-bit identical across both paths and any chunking, except the wall-clock
    ``solve_time``.
    """
    ref: Any = design_path_or_design
    if isinstance(ref, str | os.PathLike):  # workers may run in another directory
        ref = os.path.abspath(os.fspath(ref))
    scenarios = list(scenarios)
    if not scenarios:
        return []
    per_worker = 8 if scheduler is not None else 25
    chunks = _chunks(scenarios, max(1, workers), per_worker=per_worker)
    tick = progress if progress is not None else (lambda _k: None)
    if scheduler is not None:
        out = _run_dask(ref, chunks, scheduler, tick)
    elif workers <= 1:
        out = []
        for ch in chunks:
            out += _run_chunk(ref, ch)
            tick(len(ch))
    else:
        out = _run_local(ref, chunks, workers, tick)
    out.sort(key=lambda t: t[0])
    return [res for _, res in out]


def _pool_context(ref: Any) -> Any:
    """The multiprocessing context of the helpers: ``fork`` on Linux when this thread is
    the process's only one, once its controller is built (under the CasADi lock, before
    any helper exists) and not waiting for its compiled derivatives; else ``spawn``.

    A forked helper starts with this process's controller, compiled functions and caches
    (about 1-1.5 s of CPU less per helper than a spawned one, which imports the package,
    loads the design and builds the controller again before its first sample). A forked
    child keeps only the forking thread, and a lock another thread held at the fork would
    stay held in it forever (the terminal's, a logging handler's): with other threads
    running (a threaded host such as a test runner or a GUI) the helpers are spawned;
    ``rnmpct simulate`` runs none (its progress bar is redrawn without a thread). A
    controller still compiling (:class:`CompileState.COMPILING`) holds its compiler's
    child process, which a forked copy cannot wait for: those helpers are spawned too.
    Every run starts with :meth:`TrackingMPC.reset` (a fresh solver instance), and the
    caches replay bit-identical values, so how helpers start changes no result.
    """
    if (
        not sys.platform.startswith("linux")
        or "fork" not in mp.get_all_start_methods()
        or threading.active_count() > 1
    ):
        return mp.get_context("spawn")
    with _CASADI_LOCK:
        _, _, ctrl = _controller_for(ref)
    if ctrl.compile_state is CompileState.COMPILING:
        return mp.get_context("spawn")
    return mp.get_context("fork")


def _run_local(
    ref: Any,
    chunks: list[list[tuple[int, Scenario]]],
    workers: int,
    tick: Callable[[int], None],
) -> list:
    """The chunks run by this process and ``workers - 1`` helper processes.

    This process (whose imports and controller are ready) runs chunks from the end of the
    list while the helpers (forked with this controller, or spawned: then about a second
    of CPU each before their first chunk, :func:`_pool_context`), once started, take chunks
    from its front, :data:`IN_FLIGHT` chunks queued per helper (the one it runs and the
    next: a helper never waits for this process to finish a chunk of its own before it
    gets more), so that no chunk waits for a worker still starting and the tail is at most
    :data:`IN_FLIGHT` chunks. Who runs a chunk changes no result
    (every run starts with :meth:`TrackingMPC.reset`).
    """
    pending = collections.deque(chunks)
    out: list = []
    ctx = _pool_context(ref)
    with cf.ProcessPoolExecutor(
        max_workers=workers - 1,
        mp_context=ctx,
        initializer=_worker_init,
        initargs=(ref, os.getpid()),
    ) as ex:
        flying: dict[cf.Future, int] = {}

        def collect(done: set[cf.Future]) -> None:
            for f in done:
                out.extend(f.result())
                tick(flying.pop(f))
            while pending and len(flying) < IN_FLIGHT * (workers - 1):
                ch = pending.popleft()
                flying[ex.submit(_run_chunk, ref, ch)] = len(ch)

        collect(set())
        while pending:
            ch = pending.pop()
            out.extend(_run_chunk(ref, ch))
            tick(len(ch))
            collect({f for f in flying if f.done()})
        while flying:
            done, _ = cf.wait(flying, return_when=cf.FIRST_COMPLETED)
            collect(done)
    return out


def _run_dask(
    ref: Any,
    chunks: list[list[tuple[int, Scenario]]],
    scheduler: Any,
    tick: Callable[[int], None],
) -> list:
    try:
        from dask.distributed import Client
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "run_sweep(scheduler=...) needs dask.distributed: pip install 'rnmpct[dask]'"
        ) from exc
    own = not isinstance(scheduler, Client)
    client = Client(scheduler) if own else scheduler
    try:
        dref = client.scatter(ref, broadcast=True) if isinstance(ref, Design) else ref
        futs = [client.submit(_run_chunk, dref, ch, pure=False) for ch in chunks]
        out = []
        for f, ch in zip(futs, chunks, strict=True):
            out += f.result()
            tick(len(ch))
        return out
    finally:
        if own:
            client.close()


__all__ = [
    "SAMPLES_PER_WORKER",
    "default_workers",
    "design_fingerprint",
    "idle_cores",
    "run_sweep",
    "watch_parent",
]
