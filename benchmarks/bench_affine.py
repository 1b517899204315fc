"""Benchmark: the compiled affine ∩ natural interpreter against the numpy one (issues 9/10).

    python benchmarks/bench_affine.py [--scale 0.03] [--skip-vdv] [--skip-four-tank]

Measured in this run (machine load from ``os.getloadavg`` before and after), each figure
first with the compiled affine interpreter switched off (``AffineEvaluator`` in numpy: the
baseline), then on, in this process:

* the certified Lipschitz tables (``compute_lipschitz``, ``method="certified"``) of the
  Van de Vusse CSTR (``configs/corpus/van_de_vusse.yaml``, w̄ scaled by ``--scale``) for the
  gain ``K = 0``: wall and CPU seconds, their ratio, and whether the tables agree bit for
  bit (and how many entries differ otherwise: its tape holds ``exp``, a library function);
* ``design all configs/four_tank.yaml`` (``design_all``): wall and CPU seconds, the ratio,
  and whether the two designs agree bit for bit (timings aside; its tapes hold ``sqrt``
  only, correctly rounded: they must);
* with ``--vdv-design``: ``design all`` of the scaled Van de Vusse spec, the same figures.

Also the affine tapes themselves: seconds of one evaluation of random boxes of the Van de
Vusse Lipschitz tape by each interpreter and whether they agree bit for bit.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from rnmpct_cli.certify import affine
from rnmpct_cli.certify.native_affine import affine_library
from rnmpct_cli.design import compute_lipschitz, domain_box, jacobian_blocks, scaled_spec
from rnmpct_cli.design.pipeline import design_all
from rnmpct_cli.model import build_plant, load_spec

ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def numpy_affine() -> Iterator[None]:
    """Every ``AffineEvaluator`` in numpy (as without a C compiler) inside the block."""
    saved = affine.affine_library
    affine.affine_library = lambda: None  # type: ignore[assignment]
    try:
        yield
    finally:
        affine.affine_library = saved  # type: ignore[assignment]


def _same(a: object, b: object) -> bool:
    """Two results agree bit for bit, timings aside."""
    if dataclasses.is_dataclass(a) and dataclasses.is_dataclass(b):
        return all(
            _same(getattr(a, f.name), getattr(b, f.name))
            for f in dataclasses.fields(a)
            if f.name != "seconds"
        )
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, float) and isinstance(b, float):
        return a.hex() == b.hex() or (a != a and b != b)
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        return a.shape == b.shape and a.tobytes() == b.tobytes()
    return bool(a == b)


class _AffineClock:
    """Wall seconds spent in ``AffineEvaluator.evaluate_flat_detailed`` (patched in this
    script only)."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self.calls = 0
        self._inner = affine.AffineEvaluator.evaluate_flat_detailed

        def timed(ev: affine.AffineEvaluator, *args: Any, **kw: Any) -> Any:
            t = time.perf_counter()
            try:
                return self._inner(ev, *args, **kw)
            finally:
                self.seconds += time.perf_counter() - t
                self.calls += 1

        affine.AffineEvaluator.evaluate_flat_detailed = timed  # type: ignore[method-assign]

    def take(self) -> tuple[float, int]:
        out = (self.seconds, self.calls)
        self.seconds, self.calls = 0.0, 0
        return out


_CLOCK: _AffineClock | None = None


def _timed(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def _compare(label: str, fn: Callable[[], Any]) -> tuple[Any, Any]:
    assert _CLOCK is not None
    _CLOCK.take()
    with numpy_affine():
        a, wa, ca_ = _timed(fn)
    sa, na = _CLOCK.take()
    b, wb, cb = _timed(fn)
    sb, nb = _CLOCK.take()
    print(
        f"{label}: numpy {wa:.1f} s wall / {ca_:.1f} s CPU, C {wb:.1f} s wall / {cb:.1f} s CPU, "
        f"ratio numpy/C {wa / wb:.2f} wall, {ca_ / cb:.2f} CPU"
    )
    print(
        f"  of which in AffineEvaluator.evaluate_flat_detailed: numpy {sa:.2f} s ({na} calls), "
        f"C {sb:.2f} s ({nb} calls), ratio {sa / max(sb, 1e-9):.1f}"
    )
    return a, b


def van_de_vusse(scale: float) -> None:
    spec = scaled_spec(load_spec(ROOT / "configs" / "corpus" / "van_de_vusse.yaml"), scale)
    plant = build_plant(spec)
    K = np.zeros((plant.m, plant.n))
    opts = spec.design.lipschitz

    # the tape itself: random boxes of the Lipschitz domain
    fun, _ = jacobian_blocks(plant, K)
    lo, hi = domain_box(plant)
    ev = affine.AffineEvaluator(fun)
    print(
        f"Van de Vusse Jacobian tape: {len(ev.tape._steps)} steps, d = {ev.d}, "
        f"C: {ev._native is not None}"
    )
    rng = np.random.default_rng(0)
    for n, rel in ((64, 1e-2), (4096, 1e-3)):
        c = lo + rng.random((n, lo.size)) * (hi - lo)
        r = rel * (hi - lo) * rng.random((n, lo.size))
        blo, bhi = np.maximum(c - r, lo), np.minimum(c + r, hi)
        p, wp, _ = _timed(lambda b=blo, h=bhi: ev.evaluate_flat_detailed(b, h, native=False))
        q, wq, _ = _timed(lambda b=blo, h=bhi: ev.evaluate_flat_detailed(b, h))
        print(
            f"  {n} boxes (width {rel:g} of the box): numpy {wp * 1e3:.1f} ms, "
            f"C {wq * 1e3:.2f} ms, "
            f"ratio {wp / wq:.1f}, bit for bit: {_same(p, q)}"
        )

    a, b = _compare(
        f"Van de Vusse certified Lipschitz tables (w̄ x {scale}, K = 0)",
        lambda: compute_lipschitz(plant, K, opts, method="certified"),
    )
    same = _same(a, b)
    tabs = [(name, getattr(a, name), getattr(b, name)) for name in ("L_x", "L_v", "L_w")]
    diff = sum(int((x != y).sum()) for _, x, y in tabs)
    print(f"  tables bit for bit: {same} ({diff} entries differ)")
    for name, x, y in tabs:
        print(f"  {name} (C):", np.array2string(y, precision=6))
        if not np.array_equal(x, y):
            print(f"  {name} (numpy):", np.array2string(x, precision=6))


def van_de_vusse_design(scale: float) -> None:
    spec = scaled_spec(load_spec(ROOT / "configs" / "corpus" / "van_de_vusse.yaml"), scale)
    a, b = _compare(f"Van de Vusse design all (w̄ x {scale})", lambda: design_all(spec))
    print(f"  designs (and logs) bit for bit, timings aside: {_same(a, b)}")


def four_tank() -> None:
    spec = load_spec(ROOT / "configs" / "four_tank.yaml")
    a, b = _compare("four-tank design all", lambda: design_all(spec))
    print(f"  designs (and logs) bit for bit, timings aside: {_same(a, b)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=float, default=0.03, help="scale of the Van de Vusse w̄")
    parser.add_argument("--skip-vdv", action="store_true")
    parser.add_argument("--skip-four-tank", action="store_true")
    parser.add_argument(
        "--vdv-design", action="store_true", help="also design all of the scaled Van de Vusse"
    )
    args = parser.parse_args()
    global _CLOCK
    _CLOCK = _AffineClock()
    print(f"load before: {os.getloadavg()}")
    if affine_library() is None:
        print(
            "no compiled affine interpreter here (no C compiler or a failed check): "
            "nothing to compare"
        )
        return
    if not args.skip_vdv:
        van_de_vusse(args.scale)
    if not args.skip_four_tank:
        four_tank()
    if args.vdv_design:
        van_de_vusse_design(args.scale)
    print(f"load after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
