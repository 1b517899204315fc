"""`rnmpct design all` and `rnmpct verify` of the four-tank in this process and with
``--scheduler`` on a dask.distributed cluster (issue 10, item 4).

    python benchmarks/bench_scheduler.py [--workers 2] [--no-design] [--no-verify]

Starts a ``distributed.LocalCluster`` of ``--workers`` processes of one thread each on
this machine, then runs each command (a fresh process, as a user runs it) without and with
``--scheduler``, and prints their wall times, the ratio, the machine load (before and
after) and whether the results agree: the artifacts dataset by dataset, exactly
(``rnmpct diff --rtol 0 --atol 0``; timings and dates are attributes, not compared), the
certificates line by line apart from their date of issue. On the 2-core reference machine
two local workers cannot be faster than one process (the client, the scheduler and the
workers share the two cores); a cluster of other machines is what the option is for.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "configs" / "four_tank.yaml"
ARTIFACT = ROOT / "artifacts" / "four_tank.h5"


def _rnmpct() -> list[str]:
    script = Path(sys.executable).with_name("rnmpct")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "from rnmpct_cli.cli import app; app()"]


def _timed(*args: str | Path) -> tuple[float, int]:
    t0 = time.perf_counter()
    proc = subprocess.run([*_rnmpct(), *map(str, args)], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 1):
        sys.exit(f"{' '.join(map(str, args))} failed:\n{proc.stderr}")
    return wall, proc.returncode


def _load() -> str:
    return ", ".join(f"{v:.2f}" for v in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-design", action="store_true")
    ap.add_argument("--no-verify", action="store_true")
    args = ap.parse_args()
    from dask.distributed import LocalCluster

    print(f"load average before: {_load()}")
    with (
        LocalCluster(
            n_workers=args.workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        ) as cluster,
        tempfile.TemporaryDirectory() as tmp,
    ):
        addr = cluster.scheduler_address
        out = Path(tmp)
        if not args.no_design:
            a, b = out / "local.h5", out / "dask.h5"
            t_l, _ = _timed("design", "all", SPEC, "-o", a)
            t_d, _ = _timed("design", "all", SPEC, "-o", b, "--scheduler", addr)
            same = subprocess.run(
                [*_rnmpct(), "diff", a, b, "--rtol", "0", "--atol", "0"], capture_output=True
            )
            print(
                f"design all: local {t_l:.1f} s, {args.workers} dask workers {t_d:.1f} s "
                f"(ratio {t_d / t_l:.2f}); artifacts identical: {same.returncode == 0}"
            )
        if not args.no_verify:
            reports = []
            walls = []
            for extra in ((), ("--scheduler", addr)):
                rep = out / f"report{len(reports)}.md"
                wall, _ = _timed("verify", ARTIFACT, "--report", rep, *extra)
                walls.append(wall)
                lines = rep.read_text(encoding="utf-8").splitlines()
                reports.append([ln for ln in lines if not ln.startswith("Issued by")])
            print(
                f"verify: local {walls[0]:.1f} s, {args.workers} dask workers {walls[1]:.1f} s "
                f"(ratio {walls[1] / walls[0]:.2f}); certificates identical: "
                f"{reports[0] == reports[1]}"
            )
    print(f"load average after: {_load()}")


if __name__ == "__main__":
    main()
