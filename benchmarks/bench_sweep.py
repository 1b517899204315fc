"""Speed benchmark: the paper's 100-run sweep ``rnmpct simulate ART --w-grid`` (issue 10, item 5).

    python benchmarks/bench_sweep.py [--steps N] [--repeat R] [--baseline DIR]

Runs, alternately and each as a fresh process (as a user runs it), on
``artifacts/four_tank.h5``:

* ``rnmpct simulate ART --w-grid --workers 1``: the baseline, one process;
* ``rnmpct simulate ART --w-grid --workers K``: K is the default worker count of the full
  sweep (``default_workers(100, 400, cores)``: this process and one spawned helper on a
  2-core machine), or ``--workers K``;
* with ``--baseline DIR`` (another checkout of the package, e.g. ``git archive REV
  rnmpct_cli | tar -x -C DIR``), the same command run by that code, with its default
  workers.

Prints, per variant, the median wall and CPU seconds (the process and its workers, from
``getrusage``), their ratios to the baseline measured in this run, the load average
before and after (the machine is shared: read the ratios, not the seconds), the issue's
target (5 s wall for 100 runs x 400 samples) and whether every results file holds the
same runs as the baseline's, bit for bit (solve times apart: ``runs_identical``).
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


def run(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """(wall, CPU) seconds of one command, its children included."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, cwd=ROOT, capture_output=True)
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
    args = ap.parse_args()
    cores = os.cpu_count() or 1
    workers = args.workers or default_workers(100, 400, cores)  # the full sweep's count
    steps = [] if args.steps is None else ["--steps", str(args.steps)]
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    ours = [sys.executable, "-m", "rnmpct_cli", "simulate", str(ARTIFACT), "--w-grid", *steps]
    variants = {
        "one process (--workers 1)": ([*ours, "--workers", "1"], env),
        f"--workers {workers}": ([*ours, "--workers", str(workers)], env),
    }
    if args.baseline is not None:
        benv = {**env, "PYTHONPATH": str(args.baseline.resolve())}
        variants["baseline checkout, its default"] = (ours, benv)
    load0 = os.getloadavg()
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in variants}
    with tempfile.TemporaryDirectory() as tmp:
        outs = {k: Path(tmp) / f"v{i}.h5" for i, k in enumerate(variants)}
        for _ in range(args.repeat):
            for name, (cmd, e) in variants.items():
                times[name].append(run([*cmd, "-o", str(outs[name])], e))
        ref = read_results(outs["one process (--workers 1)"]).runs
        same = {}
        for name, path in outs.items():
            runs = read_results(path).runs
            same[name] = len(runs) == len(ref) and all(
                runs_identical(a, b) for a, b in zip(runs, ref, strict=True)
            )
    load1 = os.getloadavg()
    print(f"load average before {load0[0]:.2f}, after {load1[0]:.2f}; cores {os.cpu_count()}")
    print(f"runs: 100 x {args.steps or 400} samples; target {TARGET_S:g} s wall (100 x 400)")
    base_wall = np.median([w for w, _ in times["one process (--workers 1)"]])
    base_cpu = np.median([c for _, c in times["one process (--workers 1)"]])
    for name, ts in times.items():
        wall, cpu = np.median([w for w, _ in ts]), np.median([c for _, c in ts])
        print(
            f"{name:32s} wall {wall:7.2f} s (x{wall / base_wall:.3f})  "
            f"CPU {cpu:7.2f} s (x{cpu / base_cpu:.3f})  same runs: {same[name]}"
        )
    return 0 if all(same.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
