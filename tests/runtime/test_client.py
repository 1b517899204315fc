"""End-to-end tests of rnmpct_cli.runtime.client: the controller on an OPC UA plant over
real sockets on 127.0.0.1, against rnmpct_cli.simulate for the same scenario.

The lockstep handshake makes a run a function of its data, not of timing: the assertions
never look at elapsed time. The time scale is large so a sample takes milliseconds.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from types import SimpleNamespace

import h5py
import numpy as np
import pytest
from opcua_helpers import ARTIFACT, ThreadServer, free_port, rnmpct, wait_for_sample

from rnmpct_cli import read_results, simulate, summary
from rnmpct_cli.control import SolveStatus, TrackingMPC
from rnmpct_cli.runtime import (
    PLANT_NAMESPACE,
    PlantServer,
    RuntimeEvent,
    RuntimePolicy,
    StopReason,
    node_map_from_dict,
    run_opcua,
)
from rnmpct_cli.sim import expand_schedule

SCHEDULE = "0.65,0.65:10;0.4,0.45:10"
W = np.array([0.003, -0.002])
STEPS = 20
SCALE = 1000.0  # Ts = 15 s -> one sample every 15 ms


@pytest.fixture(scope="module")
def case(reference):
    from rnmpct_cli.model.plant import build_plant

    plant = build_plant(reference.spec)
    y_t = expand_schedule([(np.array([0.65, 0.65]), 10), (np.array([0.4, 0.45]), 10)], 2)
    x0 = reference.spec.scenario.x0
    sim = simulate(reference, plant, x0, y_t, W)
    return SimpleNamespace(design=reference, plant=plant, x0=x0, y_t=y_t, sim=sim)


@pytest.fixture(scope="module")
def ctrl(case) -> TrackingMPC:
    return TrackingMPC(case.design, case.plant)


def make_server(case, port: int, **kw) -> PlantServer:
    return PlantServer(case.plant, port, case.x0, case.y_t, W, time_scale=SCALE, **kw)


@pytest.fixture(scope="module")
def served(case):
    """One plant server in this process for the module (its start costs seconds)."""
    with ThreadServer(make_server(case, free_port())) as ts:
        yield ts


def fresh(served: ThreadServer, case, bad_samples=()) -> str:
    """Start the served scenario again at sample 0; the server's URL."""
    served.call(served.server.reset, case.x0, case.y_t, W, bad_samples)
    return served.server.url


ARRAYS = ("x", "u", "y", "y_s", "y_t", "status", "iterations")


def _read(path):
    """``(runs, attrs)`` of a sample log; a log that was closed is stamped (digest checked)."""
    results = read_results(path)
    assert results.attrs["content_check"] == "ok" and not results.unfinished
    return results.runs, results.attrs


def assert_same_run(run, sim, upto: int | None = None) -> None:
    """The first ``upto`` samples of a logged run equal a simulated one to 1e-9."""
    T = run.u.shape[0] if upto is None else upto
    for key in ARRAYS:
        a, b = getattr(run, key)[:T], getattr(sim, key)[:T]
        assert a.shape == b.shape, key
        assert np.allclose(a, b, rtol=0, atol=1e-9), (key, np.abs(a - b).max())


def test_opcua_loop_equals_simulate(case, served, tmp_path) -> None:
    """Server in this process, controller a subprocess: the logged run is simulate's."""
    design, sim = case.design, case.sim
    out = tmp_path / "run.h5"
    proc = rnmpct(
        "run", str(ARTIFACT), "--opcua", fresh(served, case), "--steps", str(STEPS),
        "--time-scale", str(SCALE), "--budget", "inf", "-o", str(out),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert f"({STEPS} samples, completed" in proc.stdout
    runs, attrs = _read(out)
    run = runs[0]
    assert run.x.shape == (STEPS + 1, design.spec.n)  # the state after the last input too
    assert_same_run(run, sim)
    assert np.allclose(run.x, sim.x, rtol=0, atol=1e-9)
    assert attrs["stop_reason"] == "completed" and attrs["samples"] == STEPS
    assert attrs["deadline_misses"] == 0 and attrs["bad_states"] == 0
    sm = summary(run, design)
    assert sm["u_violation"] <= 0
    assert sm["x_violation"] == pytest.approx(summary(sim, design)["x_violation"], abs=1e-12)
    # the states from the first accepted plan on stay in X (the constraints held)
    k0 = int(np.argmax(run.status == int(SolveStatus.SOLVED)))
    assert (run.x[k0:] >= design.spec.x_min - 1e-9).all()
    assert (run.x[k0:] <= design.spec.x_max + 1e-9).all()


def test_nan_state_holds_the_last_input(case, served, ctrl, tmp_path) -> None:
    """The server publishes a NaN state at sample 12: the input of sample 11 is held, the
    event is counted, and the plant moves on with it."""
    design, plant, sim = case.design, case.plant, case.sim
    out = tmp_path / "nan.h5"
    res = run_opcua(
        design, fresh(served, case, [12]), out, steps=STEPS, time_scale=SCALE,
        controller=ctrl, policy=RuntimePolicy(budget_fraction=np.inf),
    )  # fmt: skip
    assert res.stop_reason is StopReason.COMPLETED and res.bad_states == 1
    run = _read(out)[0][0]
    g = h5py.File(out, "r")["runs/000"]
    events, samples = g["events"][()], g["sample"][()]
    assert list(samples) == list(range(STEPS))
    assert events[12] == RuntimeEvent.BAD_STATE and (np.delete(events, 12) == 0).all()
    assert run.status[12] == SolveStatus.INVALID_INPUT
    assert np.array_equal(run.u[12], run.u[11])
    assert np.isnan(run.x[12, 0])
    assert_same_run(run, sim, upto=12)
    # the true x12 was f(x11, u11, w); the plant applied the held input to it
    x12 = plant.step(run.x[11], run.u[11], W)
    assert np.allclose(run.x[12, 1:], x12[1:], rtol=0, atol=1e-12)
    assert np.allclose(run.x[13], plant.step(x12, run.u[12], W), rtol=0, atol=1e-12)
    assert (run.status[13:] != SolveStatus.INVALID_INPUT).all()


def test_bad_target_keeps_the_last_valid_one(case, served, ctrl, tmp_path) -> None:
    """A NaN target at sample 3 (the schedule's target there equals that of sample 2): the
    last valid one is used, the event counted, and the run is still simulate's."""
    targets = case.y_t.copy()
    targets[3, 1] = np.nan
    served.call(served.server.reset, case.x0, targets, W)
    out = tmp_path / "target.h5"
    res = run_opcua(
        case.design, served.server.url, out, steps=STEPS, time_scale=SCALE, controller=ctrl,
        policy=RuntimePolicy(budget_fraction=np.inf),
    )  # fmt: skip
    assert res.bad_targets == 1 and res.bad_states == 0 and "bad target" in res.message
    run = _read(out)[0][0]
    with h5py.File(out, "r") as h5:
        events = h5["runs/000/events"][()]
    assert events[3] == RuntimeEvent.BAD_TARGET and (np.delete(events, 3) == 0).all()
    assert_same_run(run, case.sim)


def test_deadline_overrun_applies_the_shifted_plan(case, served, ctrl, tmp_path) -> None:
    """A budget no solve can meet: every solve is counted as a miss; once there is a plan
    every sample applies Lemma 1's shift, reproduced here by stepping a controller with
    budget 0 on the logged states."""
    design, plant = case.design, case.plant
    out = tmp_path / "late.h5"
    res = run_opcua(
        design, fresh(served, case), out, steps=12, time_scale=SCALE, controller=ctrl,
        policy=RuntimePolicy(budget_fraction=1e-15),
    )  # fmt: skip
    run = _read(out)[0][0]
    g = h5py.File(out, "r")["runs/000"]
    solved = run.status == int(SolveStatus.SOLVED)
    assert solved.sum() == 1  # the first plan: no certified alternative to a late point
    k0 = int(np.argmax(solved))
    assert (run.status[k0 + 1 :] == SolveStatus.FALLBACK_DEADLINE).all()
    missed = (g["events"][()] & RuntimeEvent.DEADLINE_MISSED) > 0
    assert res.deadline_misses == int(missed.sum()) == int((run.solve_time > 0).sum())
    assert missed[k0:].all()
    ref = TrackingMPC(design, plant)
    for k in range(run.u.shape[0]):
        step = ref.step(run.x[k], run.y_t[k], budget=0.0)
        assert int(step.status) == run.status[k]
        assert np.allclose(step.u, run.u[k], rtol=0, atol=1e-12)
    assert (run.x[k0:] >= design.spec.x_min - 1e-9).all()
    assert (run.x[k0:] <= design.spec.x_max + 1e-9).all()


def test_own_clock_against_a_free_running_plant(case, served, ctrl, tmp_path) -> None:
    """A map without the handshake: the controller samples on its own clock while the plant
    advances every period with the inputs it holds (as a real plant does). Timing decides
    which states are read, so only what holds for any timing is asserted."""
    design = case.design
    spec = design.spec
    names = {
        "namespace": PLANT_NAMESPACE,
        "state": [f"s=x.{v.name}" for v in spec.states],
        "target": [f"s=y_t.{v.name}" for v in spec.outputs],
        "input": [f"s=u.{v.name}" for v in spec.inputs],
    }
    out = tmp_path / "clock.h5"
    url = fresh(served, case)
    served.server.lockstep = False
    try:
        res = run_opcua(
            design, url, out, node_map=node_map_from_dict(names, spec), steps=6,
            time_scale=SCALE, controller=ctrl, policy=RuntimePolicy(budget_fraction=np.inf),
        )  # fmt: skip
    finally:
        served.server.lockstep = True
    assert res.stop_reason is StopReason.COMPLETED and res.samples == 6
    run = _read(out)[0][0]
    assert run.x.shape == (6, spec.n)  # no handshake: no final state
    with h5py.File(out, "r") as h5:
        assert (h5["runs/000/sample"][()] == -1).all()
    assert np.isfinite(run.x).all() and np.isfinite(run.u).all()
    assert (run.u >= spec.u_min).all() and (run.u <= spec.u_max).all()
    assert all(any(np.array_equal(y, t) for t in case.y_t) for y in run.y_t)
    # every input is the controller's answer to the states and targets logged before it
    ref = TrackingMPC(design, case.plant)
    for k in range(6):
        step = ref.step(run.x[k], run.y_t[k])
        assert int(step.status) == run.status[k]
        assert np.allclose(step.u, run.u[k], rtol=0, atol=1e-12)


def test_a_plant_that_stops_sampling_is_a_lost_connection(case, served, ctrl, tmp_path) -> None:
    """The acknowledgement goes to a node the plant does not watch, so the counter never
    moves: after two periods + stale_timeout the connection counts as lost; reconnecting
    does not help, and after `retries` losses in a row the loop stops (exit code 3)."""
    design, spec = case.design, case.design.spec
    names = {
        "namespace": PLANT_NAMESPACE,
        "state": [f"s=x.{v.name}" for v in spec.states],
        "target": [f"s=y_t.{v.name}" for v in spec.outputs],
        "input": [f"s=u.{v.name}" for v in spec.inputs],
        "sample": "s=sample",
        "ack": "s=u.qa",  # a Double: the ack is written in the node's own type
    }
    out = tmp_path / "stale.h5"
    res = run_opcua(
        design, fresh(served, case), out, node_map=node_map_from_dict(names, spec),
        time_scale=SCALE, controller=ctrl,
        policy=RuntimePolicy(budget_fraction=np.inf, stale_timeout=0.05, retries=2,
                             backoff_initial=0.01),
    )  # fmt: skip
    assert res.stop_reason is StopReason.CONNECTION_LOST and res.stop_reason.exit_code == 3
    assert res.samples == 1 and "no new sample" in res.message and res.reconnects == 2
    runs, attrs = _read(out)
    assert attrs["stop_reason"] == "connection_lost" and runs[0].u.shape == (1, spec.m)


def _server_proc(port: int, scale: float):
    proc = rnmpct(
        "plant-server", str(ARTIFACT), "--port", str(port), "--time-scale", str(scale),
        "--setpoints", SCHEDULE, "--w", ",".join(str(v) for v in W), wait=False,
    )  # fmt: skip
    line = proc.stdout.readline()
    assert line.startswith("serving opc.tcp://127.0.0.1"), (line, proc.poll())
    return proc


def test_sigint_stops_the_loop_cleanly(case, served, ctrl, tmp_path) -> None:
    """SIGINT (here sent to this process once the plant is at sample 5; the run has no
    sample limit) ends the sample in progress, closes the log and the session."""
    design, sim = case.design, case.sim
    out = tmp_path / "sigint.h5"
    url = fresh(served, case)

    def interrupt() -> None:
        while served.server.k < 5:
            time.sleep(0.005)
        os.kill(os.getpid(), signal.SIGINT)

    watcher = threading.Thread(target=interrupt, daemon=True)
    watcher.start()
    res = run_opcua(
        design, url, out, time_scale=SCALE, controller=ctrl,
        policy=RuntimePolicy(budget_fraction=np.inf),
    )  # fmt: skip
    watcher.join(10)
    assert res.stop_reason is StopReason.SIGNAL and res.stop_reason.exit_code == 0
    runs, attrs = _read(out)
    assert attrs["stop_reason"] == "signal" and attrs["samples"] == res.samples >= 5
    assert_same_run(runs[0], sim, upto=min(res.samples, STEPS))


def test_killed_server_reconnect_then_stop(case, tmp_path) -> None:
    """Both processes real. SIGKILL of the plant server: the controller backs off and
    reconnects to a new server on the same port (counted, flagged at its next sample, from
    the new sample 0 on); when that one goes away too and every retry fails it stops with
    exit code 3. Its log is readable, says why, and its first samples are simulate's."""
    plant, x0, y_t, sim = case.plant, case.x0, case.y_t, case.sim
    port = free_port()
    url = f"opc.tcp://127.0.0.1:{port}/rnmpct/"
    out = tmp_path / "killed.h5"
    again = ThreadServer(PlantServer(plant, port, x0, y_t, W, time_scale=100.0), deferred=True)
    with again:  # its address space is built (seconds) while the first server starts
        server = _server_proc(port, 100.0)
        try:
            assert again.built.wait(60)
            client = rnmpct(
                "run", str(ARTIFACT), "--opcua", url, "--time-scale", "100", "--budget", "inf",
                "--retries", "3", "--backoff", "0.1", "-o", str(out), wait=False,
            )  # fmt: skip
            wait_for_sample(url, 4)
        finally:
            server.kill()
            server.wait(30)
        again.listening()  # the new server listens within the first backoff
        wait_for_sample(url, 4)
    _, err = client.communicate(timeout=90)
    assert client.returncode == 3, err
    assert "connection lost" in err and "reconnecting in 0.1 s" in err and "reconnected" in err
    runs, attrs = _read(out)
    assert attrs["stop_reason"] == "connection_lost" and attrs["reconnects"] == 1
    run = runs[0]
    T = run.u.shape[0]
    assert attrs["samples"] == T and run.x.shape[0] == T
    g = h5py.File(out, "r")["runs/000"]
    samples, events = g["sample"][()], g["events"][()]
    restart = int(np.flatnonzero(np.diff(samples) < 0)[0]) + 1  # the counter starts again
    assert restart >= 4 and T - restart >= 3
    assert list(samples[:restart]) == list(range(restart))
    assert list(samples[restart:]) == list(range(T - restart))
    assert events[restart] & RuntimeEvent.RECONNECTED
    assert ((events & RuntimeEvent.RECONNECTED) > 0).sum() == 1
    assert_same_run(run, sim, upto=min(restart, STEPS))


def _main(capsys, *args: str) -> tuple[int, str, str]:
    from rnmpct_cli.cli import main

    with pytest.raises(SystemExit) as exc:
        main(list(args))
    cap = capsys.readouterr()
    return int(exc.value.code), cap.out, cap.err


def test_without_the_extra_both_commands_say_what_to_install(capsys, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "asyncua", None)  # as if not installed
    for args in (("run", str(ARTIFACT), "--opcua", "opc.tcp://127.0.0.1:1"),
                 ("plant-server", str(ARTIFACT), "--port", "1")):  # fmt: skip
        code, _, err = _main(capsys, *args)
        assert code == 2 and "pip install 'rnmpct[opcua]'" in err and err.count("\n") == 1


def test_cli_errors_and_refused_connection(capsys, tmp_path) -> None:
    """A bad map or option: one line, exit 2. Nobody listening: the start is retried per
    policy, then exit 3 with an empty but valid log."""
    bad = tmp_path / "map.yaml"
    bad.write_text("state: [s=a]\n")
    url = f"opc.tcp://127.0.0.1:{free_port()}/rnmpct/"
    code, _, err = _main(capsys, "run", str(ARTIFACT), "--opcua", url, "--nodes", str(bad))
    assert code == 2 and err.count("\n") == 1 and "map.yaml: state: expected 4 NodeIds" in err
    code, _, err = _main(capsys, "run", str(ARTIFACT), "--opcua", url, "--time-scale", "0")
    assert code == 2 and "--time-scale: must be > 0" in err
    for args, why in (
        (("--x0", "1,2"), "--x0: expected 4 finite"),
        (("--setpoints", "0.5,0.5"), "--setpoints: expected"),
        (("--time-scale", "-1"), "--time-scale: must be > 0"),
    ):
        code, _, err = _main(capsys, "plant-server", str(ARTIFACT), "--port", "1", *args)
        assert code == 2 and err.count("\n") == 1 and why in err, err
    out = tmp_path / "none.h5"
    code, _, err = _main(
        capsys, "run", str(ARTIFACT), "--opcua", url, "--retries", "1", "--backoff", "0.05",
        "-o", str(out),
    )  # fmt: skip
    assert code == 3 and "stopped: cannot connect" in err and "reconnecting in 0.05 s" in err
    runs, attrs = _read(out)
    assert attrs["stop_reason"] == "connection_lost" and runs[0].u.shape == (0, 2)


def test_the_fallback_is_written_at_the_deadline_before_the_solve_returns(
    case, served, tmp_path, monkeypatch
) -> None:
    """Solves held until the plant has received an input: once there is a plan, the loop
    writes the shifted plan of Lemma 1 when the budget passes, while the solve still runs;
    the step then returns that same input (FALLBACK_DEADLINE). Ordering, not timing: a solve
    is released by the write (or, if the loop never writes early, after 30 s: a failure)."""
    from rnmpct_cli.runtime import client as rc

    design, plant = case.design, case.plant
    ctrl = TrackingMPC(design, plant)
    released = threading.Event()
    waits: list[bool] = []
    solve = ctrl._solve

    def held(x, y_t):
        released.clear()
        out = solve(x, y_t)
        if ctrl._plan is not None:
            waits.append(released.wait(timeout=30.0))
        return out

    monkeypatch.setattr(ctrl, "_solve", held)
    written: list[np.ndarray] = []
    write = rc._Session.write

    async def recording(self, u, k):
        written.append(np.array(u, dtype=float))
        await write(self, u, k)
        released.set()

    monkeypatch.setattr(rc._Session, "write", recording)
    out = tmp_path / "held.h5"
    res = run_opcua(
        design, fresh(served, case), out, steps=12, time_scale=SCALE, controller=ctrl,
        policy=RuntimePolicy(budget_fraction=4.0),  # 60 ms: the solves before a plan fit
    )  # fmt: skip
    run = _read(out)[0][0]
    solved = run.status == int(SolveStatus.SOLVED)
    assert solved.sum() == 1  # the first plan (after the infeasible starts)
    k0 = int(np.argmax(solved))
    later = run.u.shape[0] - k0 - 1
    assert later >= 3 and len(waits) == later
    assert all(waits)  # every held solve was released by its sample's write
    assert (run.status[k0 + 1 :] == SolveStatus.FALLBACK_DEADLINE).all()
    # the held solves miss by construction; a solve before the first plan may also overrun
    # the budget on a loaded machine (it has no plan to fall back on, so it only counts)
    assert later <= res.deadline_misses <= later + k0 + 1
    np.testing.assert_array_equal(np.array(written), run.u)  # one write per sample: the log's
    ref = TrackingMPC(design, plant)
    for k in range(run.u.shape[0]):
        step = ref.step(run.x[k], run.y_t[k], budget=0.0)
        assert np.allclose(step.u, run.u[k], rtol=0, atol=1e-12)
