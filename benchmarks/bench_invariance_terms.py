"""The terms of Assumption 7.5 against the room of 7.2-7.3 at one perturbation scale.

    python benchmarks/bench_invariance_terms.py SPEC SCALE [--horizon N] [--zeta Z] [--tries K]

Runs ``design_all`` on the spec with its perturbation bounds scaled by SCALE (the sampled
checks as acceptance test; ``--horizon``/``--zeta`` fix N_p and the ζ list, ``--tries`` the try
budget) and prints, for the try it returns: N_p, ζ, √ζ_eff over the check grid, the inflation
c of Ω (``terminal_inflation``), what the linearised invariance needs
(``√ρ ≥ √ζ_eff c / (1 − √ζ_eff)``), the room √ρ_ab of Ass. 7.2-7.3 on Y_t, the margins of the
level, the tightenings R(N_p−1), R(N_p) and |K| R(N_p−1), and γ, the largest
``‖P^½ (f_x + f_u K) P^−½‖₂`` at w = 0 over uniform samples of X × U (a sampled value: the
P-norm gain a contraction bound of the deviation at N_p − 1 would use; c with it is
``min(‖F(j)‖_P, γ c_{j−1})`` from ``c_0 = ‖F(0)‖_P``). docs/corpus.md quotes its output.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rnmpct_cli.design import (  # noqa: E402
    design_all,
    invariance_root,
    scaled_spec,
    terminal_inflation,
    zeta_eff,
)
from rnmpct_cli.model import build_plant, load_spec  # noqa: E402
from rnmpct_cli.sets.ellipsoid import omega_inflation  # noqa: E402
from rnmpct_cli.verify import failed_checks  # noqa: E402


def p_norm_gain(plant, K: np.ndarray, P: np.ndarray, spec, samples: int, seed: int = 0) -> float:
    """The sampled ``max ‖Lᵀ (f_x + f_u K) L⁻ᵀ‖₂`` (P = L Lᵀ) at w = 0 over X × U."""
    x, u = plant.x, plant.u
    fx = plant.f(x, u, ca.DM.zeros(plant.r))
    J = ca.jacobian(fx, x) + ca.mtimes(ca.jacobian(fx, u), ca.DM(K))
    Lc = np.linalg.cholesky(P)
    G = ca.Function("G", [x, u], [ca.mtimes([ca.DM(Lc.T), J, ca.DM(np.linalg.inv(Lc.T))])])
    rng = np.random.default_rng(seed)
    X = spec.x_min + (spec.x_max - spec.x_min) * rng.random((samples, plant.n))
    U = spec.u_min + (spec.u_max - spec.u_min) * rng.random((samples, plant.m))
    out = np.asarray(G.map(samples)(X.T, U.T)).reshape(plant.n, samples, plant.n)
    return float(np.linalg.norm(out.transpose(1, 0, 2), 2, axis=(1, 2)).max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec", type=Path)
    ap.add_argument("scale", type=float)
    ap.add_argument("--horizon", type=int, default=None)
    ap.add_argument("--zeta", type=float, default=None)
    ap.add_argument("--tries", type=int, default=None)
    ap.add_argument("--samples", type=int, default=20_000, help="samples of X x U for gamma")
    args = ap.parse_args()
    spec = scaled_spec(load_spec(args.spec), args.scale)
    if args.horizon is not None:
        spec = replace(spec, horizon=args.horizon)
    if args.zeta is not None:
        term = replace(spec.design.terminal, zeta=(args.zeta,))
        spec = replace(spec, design=replace(spec.design, terminal=term))
    t0 = time.perf_counter()
    d, log = design_all(spec, check=failed_checks, max_tries=args.tries)
    print("\n".join(log))
    print(f"seconds {time.perf_counter() - t0:.1f}")
    plant = build_plant(spec)
    g, tb, lv = d.gain, d.tubes, d.level
    N = tb.horizon
    z = zeta_eff(d, plant)
    c = terminal_inflation(d)
    gam = p_norm_gain(plant, g.K, g.P, spec, args.samples)
    cj = omega_inflation(g.P, tb.F[0])
    for j in range(1, N):
        cj = min(omega_inflation(g.P, tb.F[j]), gam * cj)
    print(f"N_p = {N}, zeta = {g.zeta:.4g}, sqrt(zeta_eff) = {np.sqrt(z):.4g}")
    print(f"c = {c:.4g}, needs sqrt(rho) >= {invariance_root(z, c):.4g} (linearised)")
    print(f"room sqrt(rho_ab) = {np.sqrt(lv.rho_ab):.4g}, rho = {lv.rho:.4g} ({lv.status})")
    print(
        f"margins: Omega in Z {lv.margin_omega_in_Z:.3g}, X_f in Z {lv.margin_xf_in_Z:.3g}, "
        f"invariance {lv.margin_invariance:.3g}, decrease {lv.margin_decrease:.3g}"
    )
    print(f"R(N_p-1) = {np.round(tb.R[N - 1], 5)}, R(N_p) = {np.round(tb.R[N], 5)}")
    print(f"|K| R(N_p-1) = {np.round(np.abs(g.K) @ tb.R[N - 1], 5)}")
    print(
        f"gamma = {gam:.4g} (sampled, {args.samples} points); c with it = {cj:.4g}, "
        f"needs sqrt(rho) >= {invariance_root(z, cj):.4g}"
    )


if __name__ == "__main__":
    main()
