"""``kill -9`` at random points of ``design all`` and ``simulate``: the output is always the
old file or the complete new one (its content digest valid), no process of the killed
command outlives it (workers, the multiprocessing resource tracker), and the next run
leaves no temporary or lock file behind. 20 kills at seeded random points."""

from __future__ import annotations

import random
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rnmpct_cli.io.artifact import load_design
from rnmpct_cli.sim.results import read_results

psutil = pytest.importorskip("psutil")

ROOT = Path(__file__).resolve().parents[1]
SEED = 11
KILLS = 10  # per command: 20 in all

#: A small plant that designs in one try of a few seconds (the chemostat at a fine enough
#: step, a small perturbation and coarse grids).
FAST = {
    "substeps: 2": "substeps: 4",
    "horizon: 3": "horizon: 2",
    "bound: 0.05": "bound: 0.01",
    "w: [0.02]": "w: [0.005]",
    "design:\n": "design:\n  max_tries: 1\n"
    "  lipschitz: {method: sampled, grid: 3, random: 20000, local_starts: 1}\n"
    "  terminal: {zeta: [0.7], lmi_grid: 5, check_grid: 11, rho_samples: 400}\n",
    "    region: {min: [0.6], max: [1.5]}": "    region: {min: [0.8], max: [1.3]}\n    grid: 21",
}


def _rnmpct() -> list[str]:
    script = Path(sys.executable).with_name("rnmpct")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "rnmpct_cli"]


def _fast_spec(where: Path) -> Path:
    text = (ROOT / "tests" / "data" / "chemostat_coarse.yaml").read_text(encoding="utf-8")
    for old, new in FAST.items():
        assert old in text
        text = text.replace(old, new, 1)
    path = where / "fast.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def _children_cpu() -> float:
    """CPU seconds of this process's waited-for children (and theirs)."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _run(args: list[str], cwd: Path) -> float:
    """Run to the end; returns the CPU seconds the run used (work, not elapsed time: only
    to spread the kill points, the same on a loaded machine)."""
    c0 = _children_cpu()
    proc = subprocess.run([*_rnmpct(), *args], cwd=cwd, capture_output=True, text=True)
    assert proc.returncode in (0, 1), proc.stderr  # 1: a failed check, the file is written
    assert "Traceback" not in proc.stderr
    return _children_cpu() - c0


def _cpu(proc: subprocess.Popen) -> float:
    """CPU seconds used so far by ``proc`` and its running children (0 once it is gone)."""
    try:
        procs = [psutil.Process(proc.pid)]
        procs += procs[0].children(recursive=True)
    except psutil.NoSuchProcess:
        return 0.0
    total = 0.0
    for p in procs:
        try:
            t = p.cpu_times()
        except psutil.NoSuchProcess:
            continue
        total += t.user + t.system
    return total


def _wait_for_work(proc: subprocess.Popen, cpu: float) -> None:
    """Return once ``proc`` (with its children) has used ``cpu`` CPU seconds, or has ended;
    polls (a hang guard of 30 000 polls)."""
    for _ in range(30_000):
        if proc.poll() is not None or _cpu(proc) >= cpu:
            return
        time.sleep(0.005)


def _leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.endswith((".tmp", ".lock")))


def _kill_at_random_points(
    args: list[str],
    cwd: Path,
    work: float,
    rng: random.Random,
    check_output,
    wait_for_children: bool = False,
) -> dict[str, int]:
    """KILLS runs of ``args``, each killed with SIGKILL once it has used a random amount of
    CPU in [0, work] (``work``: the CPU seconds of a whole run; kill points counted in work,
    not elapsed time, so a loaded machine kills at the same points); with
    ``wait_for_children`` the first run is killed once it has worker processes.
    After each kill, the output is valid and no process of the run is alive."""
    figures = {"kills": 0, "orphans": 0, "corrupt": 0, "children_seen": 0}
    for _ in range(KILLS):
        proc = subprocess.Popen(
            [*_rnmpct(), *args], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        if figures["kills"] == 0 and wait_for_children:
            _wait_for_children(proc)  # one kill lands while workers run: by event, not time
        else:
            _wait_for_work(proc, rng.uniform(0.0, work))  # it may end first: nothing to kill
        try:
            children = psutil.Process(proc.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            children = []
        figures["children_seen"] += len(children)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        figures["kills"] += 1
        _gone, alive = psutil.wait_procs(children, timeout=60)  # a hang guard
        alive = [p for p in alive if _running(p)]
        figures["orphans"] += len(alive)
        for p in alive:
            p.kill()
        try:
            check_output()
        except Exception:
            figures["corrupt"] += 1
    return figures


def _wait_for_children(proc: subprocess.Popen) -> None:
    """Return once ``proc`` has a child process (or has ended); polls, 300 s hang guard."""
    for _ in range(30_000):
        if proc.poll() is not None:
            return
        try:
            if psutil.Process(proc.pid).children(recursive=True):
                return
        except psutil.NoSuchProcess:
            return
        time.sleep(0.01)


def _running(p) -> bool:
    try:
        return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


@pytest.mark.slow
def test_kills_of_design_and_simulate_leave_valid_files_no_orphans_no_leftovers(
    tmp_path: Path,
) -> None:
    rng = random.Random(SEED)
    spec = _fast_spec(tmp_path)
    art = tmp_path / "d.h5"
    w_design = _run(["design", "all", str(spec), "-o", str(art)], tmp_path)
    load_design(art, spec)
    design = _kill_at_random_points(
        ["design", "all", str(spec), "-o", str(art)],
        tmp_path,
        w_design,
        rng,
        lambda: load_design(art, spec),
    )
    _run(["design", "all", str(spec), "-o", str(art)], tmp_path)
    assert _leftovers(tmp_path) == []

    ref = tmp_path / "four_tank.h5"
    shutil.copy(ROOT / "artifacts" / "four_tank.h5", ref)
    res = tmp_path / "r.h5"
    sim = ["simulate", str(ref), "--w-random", "4", "--workers", "2", "--steps", "60"]
    w_sim = _run([*sim, "-o", str(res)], tmp_path)
    read_results(res)
    simulate = _kill_at_random_points(
        [*sim, "-o", str(res)], tmp_path, w_sim, rng, lambda: read_results(res), True
    )
    _run([*sim, "-o", str(res)], tmp_path)
    assert _leftovers(tmp_path) == []

    for figures in (design, simulate):
        assert figures["kills"] == KILLS
        assert figures["orphans"] == 0, figures
        assert figures["corrupt"] == 0, figures
    assert simulate["children_seen"] > 0  # the first kill waited for running workers
    print(f"\ndesign all: {design}\nsimulate: {simulate}")
