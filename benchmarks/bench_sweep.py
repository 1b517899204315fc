"""Speed benchmark: the paper's 100-run sweep ``rnmpct simulate ART --w-grid`` (issue 10, item 5).

    python benchmarks/bench_sweep.py [--steps N] [--repeat R] [--baseline DIR]

Runs, alternately and each as a fresh process (as a user runs it), on
``artifacts/four_tank.h5``:

* ``rnmpct simulate ART --w-grid --workers 1``: the baseline, one process;
* ``rnmpct simulate ART --w-grid --workers K``: K is the default worker count of the full
  sweep (``default_workers(100, 400, cores)``: this process and one spawned helper on a
  2-core machine), or ``--workers K``;
* with ``--baseline DIR`` (another checkout of the package, e.g. ``git archive REV
  rnmpct_cli | tar -x -C DIR``), the same two commands run by that code.

Prints, per variant, the median (and smallest) wall and CPU seconds (the process and its
workers, from ``getrusage``), their ratios to ``--workers 1`` of this code measured in
this run and, with a baseline, this code's wall against the baseline's at the same
worker count; the load average before and after (the machine is shared: read the
ratios, not the seconds), the issue's target (5 s wall for 100 runs x 400 samples) and
whether every results file holds the same runs as the first's, bit for bit (solve times
apart: ``runs_identical``; a baseline's file of schema version 2 is read in its groups
layout). ``--split`` adds where the wall of one run with K workers goes (import, load,
controller, sweep, write, summary), measured in a fresh process as the CLI runs them, for
this code and, with ``--baseline``, for the baseline, one after the other. ``uptime`` is
printed before and after.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rnmpct_cli.sim import default_workers, read_results, runs_identical  # noqa: E402

ARTIFACT = ROOT / "artifacts" / "four_tank.h5"
TARGET_S = 5.0


def run(cmd: list[str], env: dict[str, str], cwd: Path) -> tuple[float, float]:
    """(wall, CPU) seconds of one command, its children included."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, cwd=cwd, capture_output=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None, help="samples per run (default: 400)")
    ap.add_argument("--repeat", type=int, default=1, help="alternations of the variants")
    ap.add_argument("--baseline", type=Path, default=None, help="another checkout to compare")
    ap.add_argument(
        "--workers", type=int, default=None, help="of the second variant (default: the rule's)"
    )
    ap.add_argument("--split", action="store_true", help="the wall of each phase of one run")
    args = ap.parse_args()
    cores = os.cpu_count() or 1
    workers = args.workers or default_workers(100, 400, cores)  # the full sweep's count
    steps = [] if args.steps is None else ["--steps", str(args.steps)]
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    ours = [sys.executable, "-m", "rnmpct_cli", "simulate", str(ARTIFACT), "--w-grid", *steps]
    first = "one process (--workers 1)"
    variants = {
        first: ([*ours, "--workers", "1"], env, ROOT),
        f"--workers {workers}": ([*ours, "--workers", str(workers)], env, ROOT),
    }
    if args.baseline is not None:
        # run in the baseline's folder: `python -m` puts the working directory first on
        # sys.path, before PYTHONPATH (from ROOT it would import this checkout)
        base = args.baseline.resolve()
        benv = {**env, "PYTHONPATH": str(base)}
        variants["baseline, --workers 1"] = ([*ours, "--workers", "1"], benv, base)
        variants[f"baseline, --workers {workers}"] = (
            [*ours, "--workers", str(workers)],
            benv,
            base,
        )
    print("uptime before:", uptime())
    load0 = os.getloadavg()
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in variants}
    with tempfile.TemporaryDirectory() as tmp:
        outs = {k: Path(tmp) / f"v{i}.h5" for i, k in enumerate(variants)}
        for _ in range(args.repeat):
            for name, (cmd, e, cwd) in variants.items():
                times[name].append(run([*cmd, "-o", str(outs[name])], e, cwd))
        ref = read_results(outs[first]).runs
        same = {}
        for name, path in outs.items():
            runs = read_results(path).runs
            same[name] = len(runs) == len(ref) and all(
                runs_identical(a, b) for a, b in zip(runs, ref, strict=True)
            )
    load1 = os.getloadavg()
    print(f"load average before {load0[0]:.2f}, after {load1[0]:.2f}; cores {os.cpu_count()}")
    print(f"runs: 100 x {args.steps or 400} samples; target {TARGET_S:g} s wall (100 x 400)")
    base_wall = np.median([w for w, _ in times[first]])
    base_cpu = np.median([c for _, c in times[first]])
    med = {}
    for name, ts in times.items():
        wall, cpu = np.median([w for w, _ in ts]), np.median([c for _, c in ts])
        med[name] = wall
        print(
            f"{name:30s} wall {wall:7.2f} s (min {min(w for w, _ in ts):6.2f}, "
            f"x{wall / base_wall:.3f})  CPU {cpu:7.2f} s (min {min(c for _, c in ts):6.2f}, "
            f"x{cpu / base_cpu:.3f})  same runs: {same[name]}"
        )
    if args.baseline is not None:
        for k in ("1", str(workers)):
            ours_w = med[first if k == "1" else f"--workers {k}"]
            ratio = ours_w / med[f"baseline, --workers {k}"]
            print(f"this code / baseline, --workers {k}: wall x{ratio:.3f}")
    if args.split:
        split(workers, args.steps, ROOT, "this code")
        if args.baseline is not None:
            split(workers, args.steps, args.baseline.resolve(), "baseline")
    print("uptime after:", uptime())
    return 0 if all(same.values()) else 1


def uptime() -> str:
    """The machine's ``uptime`` line (its load averages), or the load averages alone."""
    try:
        done = subprocess.run(["uptime"], capture_output=True, text=True, check=True)
        return done.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "load average {:.2f}, {:.2f}, {:.2f}".format(*os.getloadavg())


_SPLIT = """
import time, sys
t0 = time.perf_counter()
import rnmpct_cli.cli  # noqa: F401  (what `rnmpct` imports before it parses)
from rnmpct_cli.io.artifact import file_sha256, load_design
from rnmpct_cli.sim import Results, expand_schedule, run_sweep, scenario_set, summary, write_results
from rnmpct_cli.sim import sweep
t1 = time.perf_counter()
art, workers, steps, out = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
d = load_design(art)
s = d.spec
t2 = time.perf_counter()
sweep._controller_for(art)
t3 = time.perf_counter()
total = sum(k for _, k in s.scenario.setpoints)
scale = 1.0 if steps == "-" else int(steps) / total
sched = [(y, max(1, round(k * scale))) for y, k in s.scenario.setpoints]
scen = scenario_set(s, s.scenario.x0, expand_schedule(sched, s.p), w=None, w_grid=True,
                    w_random=0, w_vertices=0, seed=0)
res = run_sweep(art, scen, workers=workers)
t4 = time.perf_counter()
write_results(out, Results.from_spec(res, s), file_sha256(art), "bench")
t5 = time.perf_counter()
try:
    from rnmpct_cli.sim.results import summaries
    rows = summaries(res, d)
except ImportError:  # a baseline without it
    rows = [summary(r, d) for r in res]
t6 = time.perf_counter()
print(f"import {t1 - t0:.2f}  load {t2 - t1:.2f}  controller {t3 - t2:.2f}  "
      f"sweep {t4 - t3:.2f}  write {t5 - t4:.2f}  summary {t6 - t5:.2f}  total {t6 - t0:.2f} s")
"""


def split(workers: int, steps: int | None, root: Path, label: str) -> None:
    """Print the wall of each phase of one sweep with ``workers`` (a fresh process) of the
    package in ``root`` (run there: ``python -c`` puts the working directory first)."""
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if root != ROOT:
        env["PYTHONPATH"] = str(root)
    with tempfile.TemporaryDirectory() as tmp:
        args = [str(ARTIFACT), str(workers), "-" if steps is None else str(steps)]
        cmd = [sys.executable, "-c", _SPLIT, *args, str(Path(tmp) / "s.h5")]
        done = subprocess.run(cmd, check=True, env=env, cwd=root, capture_output=True, text=True)
    print(f"split, {label}, --workers {workers}: {done.stdout.strip()}")


if __name__ == "__main__":
    raise SystemExit(main())
