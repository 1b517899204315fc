"""Profile of the gain LMI on the cascaded tanks: all linearisations at once vs active set.

    python benchmarks/bench_gain_lmi.py [N ...] [--zeta Z] [--skip-full-above N]

For each n (default 4 6 8) the design LMI of ``configs/cascade/cascade_n{n}.yaml`` at its
``lmi_grid`` linearisations is solved with ``formulation="full"`` (the solver sees all N)
and ``formulation="active"``; prints the constraint rows the solver saw, the wall time
(the ratio full / active is the figure: both measured in this run), the outcome (typed
failure reason or status) and ``log det W``. ``--skip-full-above`` skips the full solve
for larger n (it takes minutes at n = 8).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rnmpct_cli.design import (  # noqa: E402
    lmi_rows,
    solve_design_lmi,
    spec_zetas,
    steady_linearisations,
)
from rnmpct_cli.errors import DesignError  # noqa: E402
from rnmpct_cli.model import build_plant, load_spec  # noqa: E402
from rnmpct_cli.sets.polytope import region_grid  # noqa: E402


def _solve(spec, A, B, zeta, formulation):
    t0 = time.perf_counter()
    try:
        _, _, logdet, status = solve_design_lmi(
            spec, A, B, zeta, spec.design.terminal.lmi_slack, formulation=formulation
        )
        out = f"{status}, log det W {logdet:.6f}"
    except DesignError as exc:
        status, out = "", f"FAILED {exc.reason.name}"
    return time.perf_counter() - t0, status, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sizes", nargs="*", type=int, default=[4, 6, 8])
    ap.add_argument("--zeta", type=float, default=None, help="default: the spec's first")
    ap.add_argument("--skip-full-above", type=int, default=99)
    args = ap.parse_args()
    print("load:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    for n in args.sizes:
        spec = load_spec(ROOT / "configs" / "cascade" / f"cascade_n{n}.yaml")
        plant = build_plant(spec)
        sp, t = spec.design.setpoints, spec.design.terminal
        _, A, B = steady_linearisations(
            plant, region_grid(sp.region_min, sp.region_max, t.lmi_grid)
        )
        zeta = spec_zetas(spec, plant)[0][0] if args.zeta is None else args.zeta
        N = len(A)
        t_act, st_act, out_act = _solve(spec, A, B, zeta, "active")
        k = int(st_act.split("active set ")[1].split("/")[0]) if "active set" in st_act else N
        print(
            f"n={n:2d} zeta={zeta:g} N={N}: active {t_act:7.1f} s, "
            f"{lmi_rows(n, spec.m, k):6d} rows ({k} linearisations): {out_act}",
            flush=True,
        )
        if n <= args.skip_full_above:
            t_full, _, out_full = _solve(spec, A, B, zeta, "full")
            print(
                f"       full   {t_full:7.1f} s, {lmi_rows(n, spec.m, N):6d} rows: {out_full}"
                f"   ratio full/active {t_full / t_act:.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
