"""Tests of rnmpct_cli.sim.sweep: sweeps in local worker processes, in this process and on a
dask cluster give the same runs, bit for bit (solve times apart)."""

from __future__ import annotations

import pytest
from conftest import paper_design

from rnmpct_cli.control import TrackingMPC
from rnmpct_cli.design.types import Design
from rnmpct_cli.model.plant import Plant
from rnmpct_cli.sim import (
    SAMPLES_PER_WORKER,
    RunResult,
    Scenario,
    constant_w_scenarios,
    default_workers,
    paper_grid,
    random_w_scenarios,
    run_sweep,
    runs_identical,
    simulate,
)


@pytest.fixture(scope="module")
def case() -> tuple[Design, Plant, TrackingMPC]:
    design, plant = paper_design()
    return design, plant, TrackingMPC(design, plant)


def _scenarios(design: Design) -> list[Scenario]:
    sched = [([0.65, 0.65], 25), ([0.60, 0.75], 25)]
    scen = constant_w_scenarios(
        design.spec, paper_grid(design.spec.w_bar)[[0, 45, 99]], schedule=sched
    )
    return [*scen, random_w_scenarios(design.spec, 1, seed=2, schedule=sched)[0]]


@pytest.fixture(scope="module")
def local_sweep(case) -> list[RunResult]:
    """The scenarios of :func:`_scenarios` run by two spawned local worker processes."""
    design, _, _ = case
    return run_sweep(design, _scenarios(design), workers=2)


def test_sweep_local_processes_match_in_process(case, local_sweep) -> None:
    design, plant, _ = case
    scen = _scenarios(design)
    local = local_sweep
    inproc = run_sweep(design, scen, workers=1)
    assert [r.name for r in local] == [s.name for s in scen]
    assert all(runs_identical(a, b) for a, b in zip(local, inproc, strict=True))
    # and equal to a plain simulate() on a fresh controller
    ref = simulate(design, plant, scen[2].x0, scen[2].y_t, scen[2].w)
    assert runs_identical(local[2], ref)


def test_sweep_dask_matches_local_processes(case, local_sweep) -> None:
    pytest.importorskip("dask.distributed")
    from dask.distributed import Client, LocalCluster

    design, _, _ = case
    scen = _scenarios(design)
    local = local_sweep
    with (
        LocalCluster(
            n_workers=1,
            threads_per_worker=2,
            processes=False,
            host="127.0.0.1",
            protocol="tcp",
            dashboard_address=None,
        ) as cluster,
        Client(cluster) as client,
    ):
        remote = run_sweep(design, scen, workers=2, scheduler=cluster.scheduler_address)
        via_client = run_sweep(design, scen, workers=1, scheduler=client)
    assert len(remote) == len(scen)
    for a, b, c in zip(local, remote, via_client, strict=True):
        assert runs_identical(a, b) and runs_identical(a, c)


def _orphan_parent(conn) -> None:
    """A process whose child watches it (``watch_parent``) and would otherwise sleep on."""
    import os
    import time

    from rnmpct_cli.sim.sweep import watch_parent

    me = os.getpid()
    child = os.fork()
    if child == 0:
        watch_parent(me)
        time.sleep(3600)
        os._exit(0)
    conn.send(child)
    time.sleep(3600)


def test_a_watching_worker_ends_when_its_parent_is_killed() -> None:
    import multiprocessing as mp
    import os
    import signal

    psutil = pytest.importorskip("psutil")
    ctx = mp.get_context("fork")
    mine, theirs = ctx.Pipe()
    parent = ctx.Process(target=_orphan_parent, args=(theirs,))
    parent.start()
    child = psutil.Process(mine.recv())
    assert child.ppid() == parent.pid and child.is_running()
    os.kill(parent.pid, signal.SIGKILL)
    parent.join()
    try:  # a hang guard, not a timing claim: the watcher polls every 0.2 s
        child.wait(timeout=60)
    except psutil.TimeoutExpired:
        child.kill()
        pytest.fail("the orphaned worker outlived its parent")
    except psutil.NoSuchProcess:
        pass
    assert not child.is_running() or child.status() == psutil.STATUS_ZOMBIE


def test_a_watching_worker_with_a_live_parent_stays() -> None:
    import os
    import threading

    from rnmpct_cli.sim.sweep import watch_parent

    th = watch_parent(os.getppid())  # this process's parent is alive: nothing happens
    assert th.daemon and th.is_alive()
    assert isinstance(th, threading.Thread)


def test_default_workers_grows_with_the_samples_only() -> None:
    """One worker (this process) until a sweep has SAMPLES_PER_WORKER samples, then one
    more per SAMPLES_PER_WORKER; never more than the cores or the runs, never 0."""
    assert SAMPLES_PER_WORKER == 20_000
    assert default_workers(1, 400, 8) == 1
    assert default_workers(49, 400, 2) == 1  # 19,600 samples
    assert default_workers(50, 400, 2) == 2  # 20,000 samples
    assert default_workers(100, 400, 2) == 2  # --w-grid: 40,000 samples, this process + 1
    assert default_workers(100, 400, 1) == 1
    assert default_workers(3, 10**6, 8) == 3
    assert default_workers(1000, 400, 64) == 1 + 400_000 // SAMPLES_PER_WORKER
    assert default_workers(0, 0, 2) == 1


def test_a_sweep_shared_by_this_process_and_helpers_covers_every_chunk_once(case) -> None:
    """workers=2: this process and a spawned helper take chunks from the two ends of one
    list; every run comes back exactly once, in scenario order, equal to the in-process
    runs, and the progress counts add up to the number of runs (whoever ran them)."""
    design, _, _ = case
    sched = [([0.65, 0.65], 6)]
    grid = paper_grid(design.spec.w_bar)[::17]  # 6 runs: 6 chunks of 1
    scen = constant_w_scenarios(design.spec, grid, schedule=sched)
    ticks: list[int] = []
    shared = run_sweep(design, scen, workers=2, progress=ticks.append)
    alone = run_sweep(design, scen, workers=1)
    assert [r.name for r in shared] == [s.name for s in scen]
    assert sum(ticks) == len(scen)
    assert all(runs_identical(a, b) for a, b in zip(shared, alone, strict=True))


@pytest.mark.parametrize(
    "tasks, cores, idle",
    [(1.0, 2, 2), (None, 2, 2), (2.0, 2, 1), (11.0, 2, 1), (1.0, 8, 8), (4.0, 8, 5), (0.0, 1, 1)],
)
def test_idle_cores_leaves_the_cores_other_tasks_run_on(monkeypatch, tasks, cores, idle) -> None:
    """cores − (runnable tasks − this process), between 1 and the cores; no reading: all."""
    from rnmpct_cli.sim import sweep

    monkeypatch.setattr(sweep, "_runnable_tasks", lambda: tasks)
    assert sweep.idle_cores(cores) == idle


def test_runnable_tasks_counts_at_least_this_process() -> None:
    from rnmpct_cli.sim.sweep import _runnable_tasks

    tasks = _runnable_tasks()
    assert tasks is None or tasks >= 1.0  # this process runs while it reads


_FORK_PROBE = """
import concurrent.futures as cf, os, sys
from rnmpct_cli.sim import sweep

def probe(ref):
    return id(sweep._controller_for(ref)[2])

ref = sys.argv[1]
ctx = sweep._pool_context(ref)
mine = probe(ref)
with cf.ProcessPoolExecutor(1, mp_context=ctx, initializer=sweep._worker_init,
                            initargs=(ref, os.getpid())) as ex:
    theirs = ex.submit(probe, ref).result()
print(ctx.get_start_method(), mine == theirs)
"""


def test_helpers_are_forked_with_this_process_controller(tmp_path) -> None:
    """On Linux, in a process with no other thread (as ``rnmpct simulate``), the helpers
    are forked once the controller is built: a helper finds that very controller (the same
    object, not a rebuilt one) in its cache. Run in a fresh interpreter: a test runner's
    own threads make this process spawn its helpers (checked below)."""
    import subprocess
    import sys
    import threading
    from pathlib import Path

    from rnmpct_cli.sim import sweep

    art = Path(__file__).resolve().parents[2] / "artifacts" / "four_tank.h5"
    probe = tmp_path / "probe.py"
    probe.write_text(_FORK_PROBE)
    out = subprocess.run(
        [sys.executable, str(probe), str(art)], capture_output=True, text=True, check=True
    ).stdout.split()
    if sys.platform.startswith("linux"):
        assert out == ["fork", "True"]
    else:
        assert out[0] == "spawn"
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:  # another thread running here: spawned helpers
        assert sweep._pool_context(str(art)).get_start_method() == "spawn"
    finally:
        stop.set()
        other.join()
