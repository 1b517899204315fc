"""`rnmpct design all` and `rnmpct verify` of the four-tank in this process and with
``--scheduler`` on a dask.distributed cluster (issue 10, item 4), and two searches of the
library on their own: the certified Lipschitz table of a spec (``--lipschitz-spec``, the
fermenter of the corpus by default, with the gain ``K = 0`` and ``--max-boxes`` boxes)
and the y-box terminal certificate of the four-tank at its design level.

    python benchmarks/bench_scheduler.py [--workers 2] [--no-design] [--no-verify]
        [--no-lipschitz] [--no-terminal] [--lipschitz-spec SPEC] [--max-boxes N]

Starts a ``distributed.LocalCluster`` of ``--workers`` processes of one thread each on
this machine, then runs each command (a fresh process, as a user runs it) without and with
``--scheduler``, and prints their wall times, the ratio, the machine load (before and
after) and whether the results agree: the artifacts dataset by dataset, exactly
(``rnmpct diff --rtol 0 --atol 0``; timings and dates are attributes, not compared), the
certificates line by line apart from their date of issue; the searches field by field
(all but their ``seconds``), in this process and on the cluster (each worker builds its
functions once per process; that time is part of the figure). On the 2-core reference machine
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


def _same_fields(a: object, b: object) -> bool:
    """Whether two result dataclasses agree in every field but ``seconds`` (arrays bit for
    bit, NaN equal to NaN)."""
    import dataclasses

    import numpy as np

    for f in dataclasses.fields(a):  # type: ignore[arg-type]
        if f.name == "seconds":
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if not np.array_equal(x, y, equal_nan=True):
                return False
        elif f.name == "failures":
            if repr(x) != repr(y):
                return False
        elif x != y and not (x != x and y != y):  # NaN == NaN
            return False
    return True


def _lipschitz(addr: str, spec_path: Path, max_boxes: int) -> None:
    """The certified branch and bound of the Lipschitz table of ``spec_path`` (K = 0)."""
    import numpy as np
    from distributed import Client

    from rnmpct_cli.certify.branch_and_bound import certified_abs_sup
    from rnmpct_cli.design.lipschitz import BlocksRecipe, domain_box, jacobian_blocks
    from rnmpct_cli.executor import DaskExecutor
    from rnmpct_cli.model.plant import build_plant
    from rnmpct_cli.model.spec import load_spec

    spec = load_spec(spec_path)
    plant = build_plant(spec)
    K = np.zeros((plant.m, plant.n))
    fun, _ = jacobian_blocks(plant, K)
    lo, hi = domain_box(plant)
    kw = {"rtol": spec.design.lipschitz.margin or 0.01, "max_boxes": max_boxes}
    t0 = time.perf_counter()
    here = certified_abs_sup(fun, lo, hi, **kw)
    t_l = time.perf_counter() - t0
    with Client(addr, set_as_default=False) as client:
        ex = DaskExecutor(client)
        t0 = time.perf_counter()
        there = certified_abs_sup(fun, lo, hi, executor=ex, recipe=BlocksRecipe(spec, K), **kw)
        t_d = time.perf_counter() - t0
        ex.close()
    print(
        f"certified Lipschitz table of {spec_path.name} ({here.n_boxes} boxes): local "
        f"{t_l:.1f} s, dask {t_d:.1f} s (ratio {t_d / t_l:.2f}); identical: "
        f"{_same_fields(here, there)}"
    )


def _terminal(addr: str) -> None:
    """The y-box terminal certificate of the four-tank at its design level."""
    from distributed import Client

    from rnmpct_cli.certify.functions import TerminalFunctions
    from rnmpct_cli.certify.terminal import certify_terminal
    from rnmpct_cli.certify.ybox import TerminalMethod
    from rnmpct_cli.executor import DaskExecutor
    from rnmpct_cli.io.artifact import load_design
    from rnmpct_cli.model.plant import build_plant

    design = load_design(ARTIFACT)
    plant = build_plant(design.spec)
    rho = design.level.rho
    kw = {"method": TerminalMethod.YBOX}
    t0 = time.perf_counter()
    fns = TerminalFunctions.for_design(design, plant)
    here = certify_terminal(design, plant, rho, functions=fns, **kw)
    t_l = time.perf_counter() - t0
    with Client(addr, set_as_default=False) as client:
        ex = DaskExecutor(client)
        t0 = time.perf_counter()
        fns = TerminalFunctions.for_design(design, plant)
        there = certify_terminal(design, plant, rho, functions=fns, executor=ex, **kw)
        t_d = time.perf_counter() - t0
        ex.close()
    print(
        f"y-box terminal certificate of the four-tank ({here.ybox_boxes} y-boxes): local "
        f"{t_l:.1f} s, dask {t_d:.1f} s (ratio {t_d / t_l:.2f}); identical: "
        f"{_same_fields(here, there)}"
    )


def _load() -> str:
    return ", ".join(f"{v:.2f}" for v in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-design", action="store_true")
    ap.add_argument("--no-verify", action="store_true")
    ap.add_argument("--no-lipschitz", action="store_true")
    ap.add_argument("--no-terminal", action="store_true")
    ap.add_argument("--lipschitz-spec", type=Path, default=ROOT / "configs/corpus/fermenter.yaml")
    ap.add_argument("--max-boxes", type=int, default=20_000)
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
        if not args.no_lipschitz:
            _lipschitz(addr, args.lipschitz_spec, args.max_boxes)
        if not args.no_terminal:
            _terminal(addr)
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
