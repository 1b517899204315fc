"""Benchmark: the compiled tape interpreter against the numpy one (issue 10, item 3).

    python benchmarks/bench_interval.py [--boxes 8192] [--certify]

Measured in this run (machine load from ``os.getloadavg`` before and after), on the
four-tank's terminal tapes (the committed reference artifact):

* per tape (``ê`` with its Jacobian, ``∇²φ``, the nominal map, ``∂∇²φ``, ``∂²∇²φ``,
  ``[M; S]`` with gradient): CPU seconds of one evaluation of ``--boxes`` random boxes by
  the numpy interpreter (``native=False``) and by the compiled one, their ratio, ns per box
  and instruction, and whether the two agree bit for bit (bounds and flags);
* with ``--certify``: ``certify_design`` of the artifact twice in this process, first with
  the compiled interpreter switched off (every tape in numpy), then on: wall and CPU
  seconds, the ratio, and whether the two certificates agree bit for bit (timings aside).
  Both runs use the rest of today's code; ``bench_four_tank.py --baseline DIR`` compares
  whole ``verify`` runs against another checkout.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

from rnmpct_cli.certify import certify_design, interval
from rnmpct_cli.certify.functions import TerminalFunctions
from rnmpct_cli.certify.native import native_library
from rnmpct_cli.io.artifact import load_design
from rnmpct_cli.model.plant import build_plant

ROOT = Path(__file__).resolve().parents[1]


def _same(a: object, b: object) -> bool:
    """Two certificates agree bit for bit, timings aside."""
    if dataclasses.is_dataclass(a) and dataclasses.is_dataclass(b):
        return all(
            _same(getattr(a, f.name), getattr(b, f.name))
            for f in dataclasses.fields(a)
            if f.name != "seconds"
        )
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float):
        return a.hex() == b.hex() or (a != a and b != b)
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        return a.tobytes() == b.tobytes()
    return a == b


def tapes(boxes: int) -> None:
    d = load_design(ROOT / "artifacts" / "four_tank.h5")
    fns = TerminalFunctions.for_design(d, build_plant(d.spec))
    rng = np.random.default_rng(0)
    evs = {
        "ehat+jac": fns.ehat.with_jac,
        "hess": fns.hess,
        "f_nominal": fns.fnom,
        "dhess": fns.dhess,
        "d2hess": fns.d2hess,
        "[M;S]+grad": fns.ms.grad,
    }
    head = ("tape", "instr", "numpy s", "native s", "ratio", "ns/op")
    print("{:<12} {:>6} {:>8} {:>9} {:>6} {:>6} same".format(*head))
    for name, ev in evs.items():
        c = rng.uniform(0.2, 1.0, (boxes, ev.total_in))
        r = rng.uniform(0.0, 0.01, (boxes, ev.total_in))
        lo, hi = c - r, c + r
        ev.evaluate_flat_detailed(lo[:4], hi[:4])  # warm up (builds the native tape)
        t_np, t_c = [], []
        for _ in range(2):
            t0 = time.process_time()
            a = ev.evaluate_flat_detailed(lo, hi, native=False)
            t_np.append(time.process_time() - t0)
            t0 = time.process_time()
            b = ev.evaluate_flat_detailed(lo, hi)
            t_c.append(time.process_time() - t0)
        same = all(
            x.tobytes() == y.tobytes()
            for x, y in [(a.lo, b.lo), (a.hi, b.hi), (a.domain, b.domain), (a.singular, b.singular)]
        )
        tn, tc = min(t_np), min(t_c)
        ns = tc / boxes / ev.n_instructions * 1e9
        print(
            f"{name:<12} {ev.n_instructions:>6} {tn:>8.3f} {tc:>9.3f} {tn / tc:>6.1f} {ns:>6.2f} "
            f"{same}"
        )


def certify_twice() -> None:
    d = load_design(ROOT / "artifacts" / "four_tank.h5")
    plant = build_plant(d.spec)
    results = {}
    for label, on in (("numpy interpreter", False), ("compiled interpreter", True)):
        saved = interval.native_library
        if not on:  # the benchmark's switch: every tape falls back to numpy
            interval.native_library = lambda: None  # type: ignore[assignment]
        try:
            t0, c0 = time.perf_counter(), time.process_time()
            cert = certify_design(d, plant, search_level=False)
            results[label] = (time.perf_counter() - t0, time.process_time() - c0, cert)
        finally:
            interval.native_library = saved
        w, c, _ = results[label]
        print(f"certify_design, {label:<21}: wall {w:6.1f} s  CPU {c:6.1f} s")
    (w0, c0, a), (w1, c1, b) = results.values()
    print(f"ratio numpy / compiled: wall {w0 / w1:.2f}x, CPU {c0 / c1:.2f}x")
    print(f"certificates identical bit for bit: {_same(a, b)}; {a.status}, {a.n_boxes} boxes")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boxes", type=int, default=8192)
    ap.add_argument("--certify", action="store_true")
    args = ap.parse_args(argv)
    print(f"load average before: {os.getloadavg()}")
    if native_library() is None:
        print("no compiled interpreter (no C compiler, or its self-check failed)")
        return 1
    tapes(args.boxes)
    if args.certify:
        certify_twice()
    print(f"load average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
