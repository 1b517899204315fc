"""Per-step time of TrackingMPC against a plain casadi.Opti + IPOPT baseline.

Run as ``python benchmarks/bench_controller.py [--steps 200] [--growth-steps 80]
[--horizons 4,8,16,32,64]``.

In one process, on the four-tank case study with the paper's K, P, L_x, printed F(0) row
and ρ = 0.1273 (Y_t ⊆ [0.35, 0.95]², see ``rnmpct_cli.design.given.design_from_tables``) and
the constant perturbation w = (0.005, −0.005):

1. one closed loop driven by :class:`rnmpct_cli.control.TrackingMPC` (default options:
   sqpmethod + qpOASES, exact Hessian, warm-started primal and dual from the shifted
   previous solution);
2. the same closed loop driven by the same problem P_Np written the way most users would:
   ``casadi.Opti`` (MX), multiple shooting, IPOPT, warm-started with ``opti.set_initial``
   from the previous solution;
3. the largest difference of the two closed loops (states, outputs, inputs) and the ratio
   of the median per-step times (each step: everything from the measured state to the
   applied input);
4. the growth of the median step time with N_p in (4, 8, 16, 32, 64), for single
   shooting (qpOASES), the staged formulation (multiple shooting with y_s as a state,
   HPIPM) and the baseline, with the formulation the default ``shooting="rule"`` picks
   (``choose_shooting``, a size rule, never a timing) and whether it was the faster of the
   two here, and the ratio of the rule's step to the baseline's, measured side by side.
   Derivatives are compiled (waited for; the cache makes that once per machine) except
   single shooting beyond ``--compile-single-up-to`` (N_p = 32: 860k instructions, about
   200 s of gcc; 64: 3.3M), run with ``compile=False``: those rows say "not compiled".
   For N_p > 4 the stage bounds beyond j = 4 repeat those of stage 4 (R(j) = R(4)): the
   published tubes grow with the spectral radius 1.1 of L_x and leave no admissible
   setpoint at N_p = 32, so the padded tubes keep the problem the same size-for-size apart
   from N_p. Y_t and ρ are kept. The largest state difference of each closed loop from
   the baseline's is printed.

Times are wall-clock medians; the machine's load (``os.getloadavg``) is printed with them.
Exit code 1 when the closed loops differ by more than 1e-6 in the states.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # paper_values: the paper's printed numbers

import paper_values as paper  # noqa: E402

from rnmpct_cli.control import ControllerOptions, TrackingMPC  # noqa: E402
from rnmpct_cli.control.types import choose_shooting  # noqa: E402
from rnmpct_cli.design.tubes import tightened_bounds  # noqa: E402
from rnmpct_cli.design.types import (  # noqa: E402
    Design,
    Tubes,
)
from rnmpct_cli.model.plant import Plant, build_plant  # noqa: E402
from rnmpct_cli.model.spec import load_spec  # noqa: E402
from rnmpct_cli.sim import spec_schedule  # noqa: E402

W_RUN = np.array([0.005, -0.005])


def paper_design() -> tuple[Design, Plant]:
    spec = load_spec(ROOT / "configs" / "four_tank.yaml")
    plant = build_plant(spec)
    return paper.paper_design(spec, plant), plant


def padded(design: Design, N: int) -> Design:
    """The design with horizon N: stage bounds j > N_p repeat those of stage N_p."""
    tb, spec = design.tubes, design.spec
    n0 = tb.horizon
    idx = np.minimum(np.arange(N + 1), n0)
    F, R = tb.F[idx], tb.R[idx]
    bounds = tightened_bounds(R, design.gain.K, spec.x_min, spec.x_max, spec.u_min, spec.u_max)
    return dataclasses.replace(design, tubes=Tubes(F, R, *bounds), horizon=N)


class OptiBaseline:
    """P_Np(x, y_t) with casadi.Opti + IPOPT, warm-started with set_initial (primal)."""

    def __init__(self, design: Design, plant: Plant, tol: float = 1e-10) -> None:
        spec, tb = design.spec, design.tubes
        n, m, p, N = spec.n, spec.m, spec.p, tb.horizon
        K, P, Q, R, T = design.gain.K, design.gain.P, spec.Q, spec.R, spec.T
        poly = design.setpoints.polytope
        opti = ca.Opti()
        X = opti.variable(n, N + 1)
        V = opti.variable(m, N)
        ys = opti.variable(p)
        x0 = opti.parameter(n)
        yt = opti.parameter(p)
        xs, us = plant.closed_form(ys)
        opti.subject_to(X[:, 0] == x0)
        J = (ys - yt).T @ T @ (ys - yt)
        for j in range(N):
            u = K @ (X[:, j] - xs) + V[:, j]
            J += (X[:, j] - xs).T @ Q @ (X[:, j] - xs) + (V[:, j] - us).T @ R @ (V[:, j] - us)
            opti.subject_to(X[:, j + 1] == plant.f(X[:, j], u, np.zeros(spec.r)))
            if j >= 1:
                opti.subject_to(opti.bounded(tb.x_lo[j], X[:, j], tb.x_hi[j]))
            opti.subject_to(opti.bounded(tb.u_lo[j], u, tb.u_hi[j]))
        dN = X[:, N] - xs
        J += dN.T @ P @ dN
        opti.subject_to(dN.T @ P @ dN <= design.level.rho)
        opti.subject_to(opti.bounded(spec.x_min, X[:, N], spec.x_max))
        opti.subject_to(poly.A @ ys <= poly.b)
        opti.minimize(J)
        opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "tol": tol})
        self.opti, self.X, self.V, self.ys, self.x0, self.yt = opti, X, V, ys, x0, yt
        self.K, self.u_min, self.u_max = K, spec.u_min, spec.u_max
        self.closed_form = plant.closed_form
        self.prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.centre = poly.vertices.mean(axis=0)
        self.N, self.failures = N, 0

    def step(self, x: np.ndarray, y_t: np.ndarray) -> np.ndarray:
        o = self.opti
        o.set_value(self.x0, x)
        o.set_value(self.yt, y_t)
        if self.prev is None:  # cold start: centre of Y_t, v = u_s, x̂ = x
            _, us = self.closed_form(self.centre)
            o.set_initial(self.X, np.tile(x[:, None], (1, self.N + 1)))
            o.set_initial(self.V, np.tile(np.asarray(us), (1, self.N)))
            o.set_initial(self.ys, self.centre)
        else:
            o.set_initial(self.X, self.prev[0])
            o.set_initial(self.V, self.prev[1])
            o.set_initial(self.ys, self.prev[2])
        try:
            sol = o.solve()
            val = sol.value
        except RuntimeError:  # IPOPT failed: take its last iterate
            self.failures += 1
            val = o.debug.value
        Xv = np.asarray(val(self.X)).reshape(-1, self.N + 1)
        Vv = np.asarray(val(self.V)).reshape(-1, self.N)
        ysv = np.asarray(val(self.ys)).reshape(-1)
        self.prev = (Xv, Vv, ysv)
        xs, _ = self.closed_form(ysv)
        u = self.K @ (x - np.asarray(xs).ravel()) + Vv[:, 0]
        return np.clip(u, self.u_min, self.u_max)


def closed_loop(step, plant: Plant, x0: np.ndarray, y_t: np.ndarray) -> tuple:
    X = [np.array(x0, dtype=float)]
    U, Y, times = [], [], []
    for k in range(len(y_t)):
        t0 = time.perf_counter()
        u = step(X[-1], y_t[k])
        times.append(time.perf_counter() - t0)
        U.append(np.asarray(u, dtype=float))
        Y.append(np.asarray(plant.h(X[-1], u)).ravel())
        X.append(plant.step(X[-1], u, W_RUN))
    return np.array(X), np.array(U), np.array(Y), np.array(times)


def mpc_step(ctrl: TrackingMPC, record: list | None = None):
    """``ctrl.step`` returning only u; appends ``(status, iterations)`` to ``record``."""

    def step(x: np.ndarray, yt: np.ndarray) -> np.ndarray:
        res = ctrl.step(x, yt)
        if record is not None:
            record.append((int(res.status), res.iterations))
        return res.u

    return step


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200, help="samples of the comparison run")
    ap.add_argument("--growth-steps", type=int, default=80, help="samples per N_p")
    ap.add_argument("--no-baseline-growth", action="store_true")
    ap.add_argument("--horizons", default="4,8,16,32,64", help="N_p of the growth table")
    ap.add_argument(
        "--compile-single-up-to",
        type=int,
        default=16,
        help="largest N_p whose single-shooting derivatives are compiled (waited for)",
    )
    args = ap.parse_args()

    design, plant = paper_design()
    spec = design.spec
    y_t = spec_schedule(spec, args.steps / 400)[: args.steps]
    x0 = spec.scenario.x0

    ctrl = TrackingMPC(design, plant, ControllerOptions())
    ctrl.reset()
    rec: list[tuple[int, int]] = []
    Xm, Um, Ym, tm = closed_loop(mpc_step(ctrl, rec), plant, x0, y_t)
    status = np.array([r[0] for r in rec])
    iters = np.array([r[1] for r in rec])
    base = OptiBaseline(design, plant)
    Xo, Uo, Yo, to = closed_loop(base.step, plant, x0, y_t)
    dx, dy, du = (float(np.abs(a - b).max()) for a, b in ((Xm, Xo), (Ym, Yo), (Um, Uo)))
    med_m, med_o = float(np.median(tm)), float(np.median(to))
    st = ctrl.timing_stats()
    print(f"four-tank closed loop, {len(y_t)} samples, w = {W_RUN.tolist()}, N_p = {design.N}")
    print(
        f"  TrackingMPC (sqpmethod+qpOASES): median step {med_m * 1e3:.3f} ms "
        f"(solver call {st['solve_median'] * 1e3:.3f} ms), p95 {np.percentile(tm, 95) * 1e3:.3f}"
        f" ms, mean iterations {iters.mean():.2f}, not SOLVED {int((status != 0).sum())}"
    )
    print(
        f"  Opti + IPOPT baseline:           median step {med_o * 1e3:.3f} ms, "
        f"p95 {np.percentile(to, 95) * 1e3:.3f} ms, IPOPT failures {base.failures}"
    )
    print(f"  ratio of medians TrackingMPC / Opti+IPOPT = {med_m / med_o:.4f}")
    print(f"  closed loops: max |dx| = {dx:.3e}, max |dy| = {dy:.3e}, max |du| = {du:.3e}")
    agree = dx <= 1e-6
    print(f"  agreement of the states to 1e-6: {'PASS' if agree else 'FAIL'}")

    print("growth with N_p (padded tubes, same Y_t and rho), median step [ms]:")
    print(f"  load average {os.getloadavg()[0]:.2f}")
    print("  N_p   single (qpOASES)        staged (HPIPM)   Opti+IPOPT  rule    faster  rule/IPOPT")
    y_g = y_t[: args.growth_steps]
    horizons = [int(h) for h in args.horizons.split(",")]
    for N in horizons:
        dN = padded(design, N)
        times, loops, notes = {}, {}, {}
        for shooting in ("single", "staged"):
            comp = shooting == "staged" or N <= args.compile_single_up_to
            c = TrackingMPC(dN, plant, ControllerOptions(shooting=shooting, compile=comp))
            c.wait_compiled()
            rec_g: list[tuple[int, int]] = []
            X, _, _, t_c = closed_loop(mpc_step(c, rec_g), plant, x0, y_g)
            bad = sum(r[0] != 0 for r in rec_g)
            times[shooting], loops[shooting] = float(np.median(t_c)), X
            notes[shooting] = "" if c.compiled else " not compiled"
            notes[shooting] += f" ({bad} not solved)" if bad else ""
        rule = choose_shooting(N, spec.m, spec.p, True, True)
        faster = min(times, key=times.__getitem__)
        if args.no_baseline_growth:
            base_txt, ratio, dev = "       -", "-", ""
        else:
            b = OptiBaseline(dN, plant)
            Xb, _, _, t_b = closed_loop(b.step, plant, x0, y_g)
            tb = float(np.median(t_b))
            base_txt, ratio = f"{tb * 1e3:8.3f}", f"{times[rule] / tb:.3f}"
            dev = "  max|dx| vs IPOPT: " + ", ".join(
                f"{k} {np.abs(loops[k] - Xb).max():.1e}" for k in loops
            )
        cols = [f"{times[k] * 1e3:8.3f}{notes[k]}" for k in ("single", "staged")]
        print(
            f"  {N:3d}   {cols[0]:<22}  {cols[1]:<15}  {base_txt:>10}  {rule:<6}  "
            f"{'yes' if faster == rule else 'NO':<6}  {ratio}{dev}"
        )
    return 0 if agree else 1


if __name__ == "__main__":
    raise SystemExit(main())
