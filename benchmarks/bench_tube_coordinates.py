"""How much a change of coordinates z = T x could shrink the tube's growth (issue 9, item 6).

    python benchmarks/bench_tube_coordinates.py [SPEC ...] [--samples N] [--starts S]

The tubes of the paper grow like ``ρ(L_x)``, ``L_x = sup |f_x + f_u K|`` entrywise over
``X × U × W``. In coordinates ``z = T x`` the table is ``sup |T (f_x + f_u K) T⁻¹|``. For each
spec (default: every plant of ``configs/corpus/`` and the shipped ``configs/*.yaml``) this
prints the growth ``ρ(max_i |T A_K,i T⁻¹|)`` over the same Jacobian samples
(:func:`~rnmpct_cli.design.tube_gain.box_jacobians`, in coordinates scaled by the half-widths
of X and U) for

* ``plain``: K of the terminal LMI (the first ζ of the spec's list that solves), T = I;
* ``modal``: that K, T the real modal basis of ``A + B K`` at the centre of the region;
* ``opt T``: that K, T minimising the growth (Nelder-Mead from I and ``--starts`` - 1
  perturbations of I; a lower estimate of what any T could reach for this K);
* ``lp K``: K of :func:`~rnmpct_cli.design.tube_gain.tube_gain` (the LP), T = I;
* ``lp K + opt T``: the LP's K, then T optimised as above.

No design is made: this measures only the quantity a transformed construction would act on.
Sampled values (lower bounds of the suprema), so the figures are estimates, not designs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rnmpct_cli.design import steady_linearisations, tube_gain  # noqa: E402
from rnmpct_cli.design.pipeline import spec_zetas, step_gain  # noqa: E402
from rnmpct_cli.design.tube_gain import box_jacobians  # noqa: E402
from rnmpct_cli.design.types import Design  # noqa: E402
from rnmpct_cli.errors import DesignError  # noqa: E402
from rnmpct_cli.model import build_plant, load_spec  # noqa: E402


def _rho(M: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def growth(AK: np.ndarray, T: np.ndarray) -> float:
    """``ρ(max_i |T AK_i T⁻¹|)`` for samples ``AK`` (N, n, n); inf for a singular T."""
    try:
        Ti = np.linalg.inv(T)
    except np.linalg.LinAlgError:
        return float("inf")
    if not np.isfinite(Ti).all() or np.linalg.cond(T) > 1e8:
        return float("inf")
    return _rho(np.abs(T[None] @ AK @ Ti[None]).max(axis=0))


def modal_basis(AK: np.ndarray) -> np.ndarray:
    """``T = V⁻¹`` with V the real modal basis of ``AK`` (n, n): real eigenvectors, and
    ``(Re v, Im v)`` for each complex pair; columns of unit length."""
    ev, V = np.linalg.eig(AK)
    cols: list[np.ndarray] = []
    used: set[int] = set()
    for k in np.argsort(-np.abs(ev)):
        if k in used:
            continue
        used.add(int(k))
        if abs(ev[k].imag) > 1e-12:
            rest = [j for j in range(ev.size) if j not in used]
            j = min(rest, key=lambda j: abs(ev[j] - np.conj(ev[k])))
            used.add(j)
            cols += [V[:, k].real, V[:, k].imag]
        else:
            cols.append(V[:, k].real)
    Vr = np.array(cols).T
    return np.linalg.inv(Vr / np.linalg.norm(Vr, axis=0))


def optimal_basis(AK: np.ndarray, starts: int, seed: int = 0) -> tuple[np.ndarray, float]:
    """The T of smallest :func:`growth` found by Nelder-Mead from I and perturbed I."""
    n = AK.shape[1]
    rng = np.random.default_rng(seed)
    best_T, best = np.eye(n), growth(AK, np.eye(n))
    for s in range(starts):
        t0 = np.eye(n) + (0.0 if s == 0 else 0.1) * rng.standard_normal((n, n))
        res = minimize(
            lambda t: growth(AK, t.reshape(n, n)),
            t0.ravel(),
            method="Nelder-Mead",
            options={"maxiter": 400 * n * n, "xatol": 1e-7, "fatol": 1e-9},
        )
        if res.fun < best:
            best_T, best = res.x.reshape(n, n), float(res.fun)
    return best_T, best


def measure(path: Path, samples: int, starts: int) -> str:
    """One row of the table (markdown)."""
    t0 = time.perf_counter()
    spec = load_spec(path)
    plant = build_plant(spec)
    K, why = None, ""
    for zeta in spec_zetas(spec, plant)[0]:  # the first zeta of the spec's (or plant's) list
        try:
            K = step_gain(Design(spec), plant, zeta, tube=False).gain.K
            break
        except DesignError as exc:
            why = exc.reason.value
    if K is None:
        return f"| {spec.name} | {spec.n} | LMI fails at every zeta: `{why}` | | | | | |"
    dx = 0.5 * (spec.x_max - spec.x_min)
    du = 0.5 * (spec.u_max - spec.u_min)
    A, B = box_jacobians(plant, n_random=samples)
    At = A / dx[None, :, None] * dx[None, None, :]
    Bt = B / dx[None, :, None] * du[None, None, :]

    def scaled_loop(K: np.ndarray) -> np.ndarray:
        return At + Bt @ (K / du[:, None] * dx[None, :])[None]

    AK = scaled_loop(K)
    sp = spec.design.setpoints
    _, Ac, Bc = steady_linearisations(plant, (0.5 * (sp.region_min + sp.region_max))[None])
    modal = (
        growth(AK, modal_basis((Ac[0] + Bc[0] @ K) / dx[:, None] * dx[None, :]))
        if len(Ac)
        else float("nan")
    )
    _, opt = optimal_basis(AK, starts)
    K_lp = tube_gain(plant, K, n_random=samples).K
    AK_lp = scaled_loop(K_lp)
    _, opt_lp = optimal_basis(AK_lp, starts)
    return (
        f"| {spec.name} | {spec.n} | {growth(AK, np.eye(spec.n)):.4g} | {modal:.4g} "
        f"| {opt:.4g} | {growth(AK_lp, np.eye(spec.n)):.4g} | {opt_lp:.4g} "
        f"| {time.perf_counter() - t0:.0f} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("specs", nargs="*", type=Path)
    ap.add_argument("--samples", type=int, default=1500, help="random Jacobian samples")
    ap.add_argument("--starts", type=int, default=4, help="Nelder-Mead starts")
    args = ap.parse_args()
    specs = args.specs or sorted((ROOT / "configs" / "corpus").glob("*.yaml")) + sorted(
        (ROOT / "configs").glob("*.yaml")
    )
    print("| plant | n | plain | modal T | opt T | lp K | lp K + opt T | s |")
    print("|---|---|---|---|---|---|---|---|")
    for path in specs:
        print(measure(path, args.samples, args.starts), flush=True)


if __name__ == "__main__":
    main()
