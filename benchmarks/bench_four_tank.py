"""Speed benchmark: `design all` and `verify` of the four-tank (issue 10, item 3).

    python benchmarks/bench_four_tank.py [--no-verify] [--baseline DIR]

Prints, measured in this run (machine load from ``os.getloadavg`` before and after):

* a calibration unit: fixed numpy work shaped like the interval tape (small-array ufuncs,
  ``nextafter``) plus a matmul loop, timed before and after, so that the times below can be
  read as multiples of it on any machine and under any load;
* the Lipschitz sampling of ``design all`` (1 065 792 points of the four-tank's Jacobian
  blocks) through the reference path of before (a mapped CasADi function built per
  100 000-point chunk, values converted through Python lists) and through today's
  :func:`rnmpct_cli.design.eval_chunks`, with their ratio and whether the values agree bit
  for bit;
* the outward rounding ``up`` against ``np.nextafter`` (ratio, bit-for-bit agreement);
* the wall and CPU times of ``rnmpct design all configs/four_tank.yaml`` and of
  ``rnmpct verify`` of its artifact (each a fresh process, as a user runs them), against
  the issue's targets (8 s and 20 s on the 2-core reference machine), and in calibration
  units; whether the fresh artifact matches ``artifacts/four_tank.h5`` (``rnmpct diff`` at
  the CI's tolerance);
* with ``--baseline DIR`` (another checkout of the package, e.g. ``git archive REV | tar
  -x -C DIR``), the same two commands of that code, run alternately with ours, their time
  ratios, and whether the two certificates (``--report``) agree apart from timings.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rnmpct_cli.certify.rounding import up  # noqa: E402
from rnmpct_cli.design import domain_box, eval_chunks, jacobian_blocks  # noqa: E402
from rnmpct_cli.design.lipschitz import sample_points  # noqa: E402
from rnmpct_cli.io.artifact import load_design  # noqa: E402
from rnmpct_cli.model import build_plant, load_spec  # noqa: E402

REFERENCE = ROOT / "artifacts" / "four_tank.h5"
CI_TOLERANCE = ["--rtol", "1e-4", "--atol", "1e-9"]  # as the CI diffs a fresh design
TARGET_DESIGN_S = 8.0
TARGET_VERIFY_S = 20.0


def calibration_unit() -> float:
    """Seconds of a fixed unit of work (small-array ufunc chains as in the interval tape, and
    a dense matmul loop)."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal(64), rng.standard_normal(64)
    M = rng.standard_normal((300, 300))
    t0 = time.perf_counter()
    for _ in range(20_000):
        np.nextafter(np.fmin(a * b, a + b), np.inf)
    for _ in range(20):
        M = np.tanh(M @ M / 300.0)
    return time.perf_counter() - t0


def eval_chunks_before(fun, Z: np.ndarray, chunk: int = 100_000) -> np.ndarray:
    """The sampling path of before: a new mapped function per chunk, values via lists."""
    out = []
    for start in range(0, Z.shape[0], chunk):
        block = Z[start : start + chunk]
        mapped = fun.map(block.shape[0], "thread", 2)
        out.append(np.asarray(mapped(block.T), dtype=float).T)
    return np.concatenate(out, axis=0)


def timed(f: Callable[[], object]) -> tuple[object, float]:
    t0 = time.perf_counter()
    r = f()
    return r, time.perf_counter() - t0


def run_cli(args: list[str], tree: Path = ROOT) -> tuple[float, float, int]:
    """Wall and CPU seconds (children's user + system) and exit code of ``rnmpct ARGS`` with
    the package of ``tree`` (run from there: ``python -m`` puts the working directory first
    on the path; give absolute paths)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "rnmpct_cli", *args],
        cwd=tree,
        capture_output=True,
        text=True,
        env=env,
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode not in (0, 1):
        print(proc.stdout[-2000:], proc.stderr[-2000:])
    return wall, cpu, proc.returncode


def _certificate(path: Path, artifact: Path) -> list[str]:
    """The lines of a ``--report`` certificate without the ones that state timings or the
    date of issue, the artifact's path replaced by a placeholder."""
    text = path.read_text().replace(str(artifact), "ARTIFACT")
    return [
        ln
        for ln in text.splitlines()
        if not re.search(r"seconds|\d s\b", ln) and not ln.startswith("Issued by")
    ]


def main(do_verify: bool, baseline: Path | None) -> None:
    print(f"load average before: {os.getloadavg()}")
    unit0 = calibration_unit()
    print(f"calibration unit: {unit0:.3f} s")

    spec = load_spec(ROOT / "configs" / "four_tank.yaml")
    plant = build_plant(spec)
    ref = load_design(ROOT / "artifacts" / "four_tank.h5")
    fun, _ = jacobian_blocks(plant, ref.lipschitz.K)
    lo, hi = domain_box(plant)
    lip = spec.design.lipschitz
    Z, *_ = sample_points(lo, hi, lip.grid, lip.random, lip.seed)
    old, t_old = timed(lambda: eval_chunks_before(fun, Z))
    new, t_new = timed(lambda: eval_chunks(fun, Z))
    same = np.ascontiguousarray(old).tobytes() == np.ascontiguousarray(new).tobytes()
    print(
        f"Lipschitz sampling, {Z.shape[0]} points: before {t_old:.2f} s, now {t_new:.2f} s, "
        f"ratio {t_new / t_old:.3f}; values bit-identical: {same}"
    )
    x = np.random.default_rng(1).standard_normal(100_000)
    ref_up, t_na = timed(lambda: [np.nextafter(x, np.inf) for _ in range(50)][-1])
    our_up, t_up = timed(lambda: [up(x) for _ in range(50)][-1])
    print(
        f"outward rounding of 1e5 floats x50: nextafter {t_na:.3f} s, up {t_up:.3f} s, "
        f"ratio {t_up / t_na:.3f}; bit-identical: {np.array_equal(ref_up, our_up)}"
    )

    times: dict[str, float] = {}
    trees = [("now", ROOT)] + ([("baseline", baseline)] if baseline is not None else [])
    with tempfile.TemporaryDirectory() as tmp:
        reports = {}
        for label, tree in trees:
            art = Path(tmp) / f"{label}.h5"
            cfg = str(ROOT / "configs" / "four_tank.yaml")
            wall, cpu, rc = run_cli(["design", "all", cfg, "-o", str(art)], tree)
            print(
                f"[{label}] design all: {wall:.2f} s wall ({wall / TARGET_DESIGN_S:.2f} of the "
                f"{TARGET_DESIGN_S:.0f} s target), {cpu:.2f} s CPU, exit {rc}"
            )
            _, _, drc = run_cli(["diff", str(REFERENCE), str(art), *CI_TOLERANCE])
            print(
                f"  fresh artifact vs artifacts/four_tank.h5: {'same' if drc == 0 else 'DIFFERS'}"
            )
            times[f"{label} design"] = wall
            if do_verify:
                reports[label] = Path(tmp) / f"{label}.md"
                wall, cpu, rc = run_cli(["verify", str(art), "--report", str(reports[label])], tree)
                print(
                    f"[{label}] verify: {wall:.2f} s wall ({wall / TARGET_VERIFY_S:.2f} of the "
                    f"{TARGET_VERIFY_S:.0f} s target), {cpu:.2f} s CPU, exit {rc}"
                )
                times[f"{label} verify"] = wall
        if baseline is not None:
            for what in ("design", "verify") if do_verify else ("design",):
                r = times[f"now {what}"] / times[f"baseline {what}"]
                print(f"{what}: now / baseline = {r:.3f}")
            if do_verify:
                now = _certificate(reports["now"], Path(tmp) / "now.h5")
                same = now == _certificate(reports["baseline"], Path(tmp) / "baseline.h5")
                print(f"certificates agree apart from timings: {same}")
    unit1 = calibration_unit()
    unit = 0.5 * (unit0 + unit1)
    print(f"calibration unit after: {unit1:.3f} s (mean {unit:.3f} s)")
    print("in calibration units: " + ", ".join(f"{k} {v / unit:.1f}" for k, v in times.items()))
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-verify", action="store_true", help="time design all only")
    ap.add_argument("--baseline", type=Path, help="another checkout to time alternately")
    a = ap.parse_args()
    main(not a.no_verify, a.baseline.resolve() if a.baseline else None)
