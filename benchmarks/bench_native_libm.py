"""``verify --strict`` of a plant whose tapes hold library functions (``exp``, ``log``,
powers), against a baseline checkout (issue 10: the compiled interval interpreter's libm
rules; before them these tapes ran on the numpy interpreter).

    python benchmarks/bench_native_libm.py --baseline DIR [SPEC] [--scale S] [--rounds R]

``DIR`` is another checkout of the package (e.g. ``git archive REV | tar -x -C DIR``). The
spec (default: the Van de Vusse CSTR of the corpus, Arrhenius kinetics) is copied with its
perturbation bounds multiplied by ``--scale`` (the corpus plant designs only below its
source's bounds), designed once by ``rnmpct design all`` of this checkout, and its artifact
verified by ``rnmpct verify X.h5 --strict --report R.md`` of each checkout, alternately
(``--rounds`` times each, the order swapped every round), each a fresh process after a
warm-up that builds each checkout's compiled interpreter. Printed: the wall and CPU seconds
of every run, the ratio of the median wall and CPU times (this checkout / baseline),
whether the certificates agree apart from timings, and the machine load before and after.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_four_tank import _certificate, run_cli  # noqa: E402

DEFAULT_SPEC = ROOT / "configs" / "corpus" / "van_de_vusse.yaml"
DEFAULT_SCALE = 0.02839  # the largest scale of the corpus's capacity search that designs

_BOUND = re.compile(r"(\bbound:\s*)([0-9.eE+-]+)")


def scaled_text(text: str, scale: float) -> str:
    """The spec text with every ``bound: X`` (the perturbation bounds) multiplied by
    ``scale``."""
    return _BOUND.sub(lambda m: f"{m.group(1)}{float(m.group(2)) * scale!r}", text)


def warm_up(tree: Path) -> None:
    """Build (or load) the compiled interpreter of ``tree``'s package."""
    code = "from rnmpct_cli.certify.native import native_library as f; print(f() is not None)"
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tree,
        env={**os.environ, "PYTHONPATH": str(tree)},
        capture_output=True,
        text=True,
        check=True,
    )
    print(f"compiled interpreter of {tree}: {out.stdout.strip()}")


def main(spec: Path, scale: float, baseline: Path, rounds: int) -> None:
    print(f"load average before: {os.getloadavg()}")
    trees = {"now": ROOT, "baseline": baseline}
    for tree in trees.values():
        warm_up(tree)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / spec.name
        cfg.write_text(scaled_text(spec.read_text(), scale))
        art = Path(tmp) / "design.h5"
        wall, cpu, rc = run_cli(["design", "all", str(cfg), "-o", str(art)])
        print(f"design all {spec.name} at scale {scale}: {wall:.1f} s wall, exit {rc}")
        if rc != 0 or not art.exists():
            raise SystemExit("the design failed: nothing to verify")
        walls: dict[str, list[float]] = {k: [] for k in trees}
        cpus: dict[str, list[float]] = {k: [] for k in trees}
        codes: dict[str, set[int]] = {k: set() for k in trees}
        reports = {k: Path(tmp) / f"{k}.md" for k in trees}
        for i in range(rounds):
            order = ["now", "baseline"] if i % 2 == 0 else ["baseline", "now"]
            for label in order:
                args = ["verify", str(art), "--strict", "--report", str(reports[label])]
                wall, cpu, rc = run_cli(args, trees[label])
                walls[label].append(wall)
                cpus[label].append(cpu)
                codes[label].add(rc)
                print(
                    f"[{label}] verify --strict: {wall:.1f} s wall, {cpu:.1f} s CPU, exit {rc}"
                    f" (load {os.getloadavg()[0]:.2f})",
                    flush=True,
                )
        w = {k: statistics.median(v) for k, v in walls.items()}
        c = {k: statistics.median(v) for k, v in cpus.items()}
        print(
            f"median wall: now {w['now']:.1f} s, baseline {w['baseline']:.1f} s, "
            f"now / baseline = {w['now'] / w['baseline']:.3f}"
        )
        print(
            f"median CPU: now {c['now']:.1f} s, baseline {c['baseline']:.1f} s, "
            f"now / baseline = {c['now'] / c['baseline']:.3f}"
        )
        same = _certificate(reports["now"], art) == _certificate(reports["baseline"], art)
        print(f"exit codes: {codes}; certificates agree apart from timings: {same}")
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec", nargs="?", type=Path, default=DEFAULT_SPEC)
    ap.add_argument("--scale", type=float, default=DEFAULT_SCALE, help="factor of w_bar")
    ap.add_argument("--baseline", type=Path, required=True, help="the checkout to compare")
    ap.add_argument("--rounds", type=int, default=2, help="verify runs of each checkout")
    a = ap.parse_args()
    main(a.spec.resolve(), a.scale, a.baseline.resolve(), a.rounds)
