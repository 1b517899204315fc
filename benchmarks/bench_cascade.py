"""Scaling benchmark: `design all` and `verify --strict` on the cascaded tanks, n = 2..12.

    python benchmarks/bench_cascade.py [N ...] [--limit-s 600] [--limit-gb 4]

For each n (default 2 4 6 8 10 12) runs, as subprocesses, ``rnmpct design all
configs/cascade/cascade_n{n}.yaml`` and then ``rnmpct verify --strict`` on its artifact,
each killed past ``--limit-s`` seconds or ``--limit-gb`` GB of resident memory (the whole
process tree, polled every 0.2 s; the peak is the larger of the polled one and the
kernel's ``ru_maxrss`` of the child). Prints per n: wall time, peak memory and outcome of
both, the gain LMI's time and status read from the artifact, and the log-log fitted growth
exponents ``t ~ n^k`` of the runs that finished. Times are only comparable within one run
(the machine load, from ``uptime``, is printed before and after).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


@dataclass(frozen=True)
class Run:
    """One subprocess: wall seconds, peak resident MB, exit code (None: killed or crashed),
    why killed (or the exception that crashed it), the NOT CERTIFIED / FAIL lines, and the
    CPU seconds (user + system) of the process (comparable under load, unlike wall time)."""

    seconds: float
    peak_mb: float
    returncode: int | None
    killed: str
    tail: str
    cpu_s: float = float("nan")


def _tree_rss(proc: psutil.Process) -> int:
    total = 0
    for p in [proc, *proc.children(recursive=True)]:
        try:
            total += p.memory_info().rss
        except psutil.Error:
            pass
    return total


def run_limited(cmd: list[str], limit_s: float, limit_gb: float) -> Run:
    """Run ``cmd`` with a wall-time and a resident-memory limit."""
    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as out:
        child = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT)
        proc = psutil.Process(child.pid)
        peak, killed = 0, ""
        while True:
            pid, status, usage = os.wait4(child.pid, os.WNOHANG)
            if pid:
                break
            try:
                peak = max(peak, _tree_rss(proc))
            except psutil.Error:
                pass
            elapsed = time.perf_counter() - t0
            if not killed and elapsed > limit_s:
                killed = f"time > {limit_s:g} s"
            if not killed and peak > limit_gb * 2**30:
                killed = f"memory > {limit_gb:g} GB"
            if killed:
                for p in [*proc.children(recursive=True), proc]:
                    try:
                        p.kill()
                    except psutil.Error:
                        pass
            time.sleep(0.2)
        seconds = time.perf_counter() - t0
        child.returncode = os.waitstatus_to_exitcode(status)
        peak = max(peak, usage.ru_maxrss * 1024)  # ru_maxrss in KB on Linux
        out.seek(0)
        lines = out.read().decode(errors="replace").splitlines()
    tail = " | ".join(ln.strip() for ln in lines if "NOT CERTIFIED" in ln or "FAIL" in ln)
    if any(ln.startswith("Traceback") for ln in lines):
        # an uncaught exception (e.g. numpy's ArrayMemoryError) also exits 1: not a failed check
        killed = "crashed: " + lines[-1].strip()[:300]
    cpu = usage.ru_utime + usage.ru_stime
    code = None if killed else child.returncode
    return Run(seconds, peak / 2**20, code, killed, tail[:400], cpu)


def _outcome(r: Run) -> str:
    if r.killed:
        return r.killed if r.killed.startswith("crashed") else "killed: " + r.killed
    return {0: "pass", 1: "checks fail", 2: "error"}.get(r.returncode, f"exit {r.returncode}")


def _fmt(r: Run) -> str:
    return f"{r.seconds:7.1f} s ({r.cpu_s:6.1f} s CPU) {r.peak_mb:7.0f} MB  {_outcome(r)}"


def _finished(r: Run | None) -> bool:
    return r is not None and r.returncode in (0, 1)


def _gain_info(path: Path) -> str:
    from rnmpct_cli.io import load_design

    try:
        g = load_design(path).gain
    except Exception as exc:
        return f"(no artifact: {type(exc).__name__})"
    return f"LMI {g.seconds:.1f} s, zeta {g.zeta:g}, {g.status}"


def _fit(ns: list[int], ys: list[float]) -> str:
    if len(ns) < 2:
        return "n/a (fewer than 2 finished runs)"
    k, _ = np.polyfit(np.log(ns), np.log(ys), 1)
    return f"{k:.2f} (over n = {', '.join(map(str, ns))})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sizes", nargs="*", type=int, default=[2, 4, 6, 8, 10, 12])
    ap.add_argument("--limit-s", type=float, default=600.0)
    ap.add_argument("--limit-gb", type=float, default=4.0)
    ap.add_argument("--skip-verify", action="store_true")
    ap.add_argument("--workdir", type=Path, default=None, help="keep the artifacts here")
    ap.add_argument(
        "--reuse", action="store_true", help="skip the design when workdir has its artifact"
    )
    args = ap.parse_args()
    exe = str(Path(sys.executable).with_name("rnmpct"))
    print("load before:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.workdir or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for n in args.sizes:
            cfg = ROOT / "configs" / "cascade" / f"cascade_n{n}.yaml"
            art = work / f"cascade_n{n}.h5"
            if args.reuse and art.exists():
                d = None
            else:
                d = run_limited(
                    [exe, "design", "all", str(cfg), "-o", str(art)], args.limit_s, args.limit_gb
                )
            info = _gain_info(art) if art.exists() else "(no artifact)"
            v = None
            if art.exists() and not args.skip_verify:
                v = run_limited([exe, "verify", "--strict", str(art)], args.limit_s, args.limit_gb)
            rows.append((n, d, v, info))
            vtxt = "skipped" if v is None else _fmt(v)
            dtxt = "reused" if d is None else _fmt(d)
            print(f"n={n:2d}  design {dtxt}  [{info}]  verify {vtxt}", flush=True)
            for r, what in ((d, "design"), (v, "verify")):
                if r is not None and r.tail:
                    print(f"      {what}: {r.tail}", flush=True)
    print("load after:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    for what, pick in (("design", 1), ("verify", 2)):
        # runs that finished (pass or failed checks); killed runs and errors are left out
        ok = [(row[0], row[pick]) for row in rows if _finished(row[pick])]
        ns = [n for n, _ in ok]
        print(
            f"{what}: time exponent {_fit(ns, [r.seconds for _, r in ok])}; "
            f"CPU time exponent {_fit(ns, [r.cpu_s for _, r in ok])}; "
            f"memory exponent {_fit(ns, [r.peak_mb for _, r in ok])}"
        )


if __name__ == "__main__":
    main()
