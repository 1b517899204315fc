"""Numerical checks of the paper's assumptions on a design (``rnmpct verify``).

Every check returns a :class:`Check` with PASS/FAIL, a numeric margin (≥ 0 passes; in the
unit named in ``detail``) and how it was checked (``by construction``, ``sampled (n)``,
``exact``, ``LMI residual``). Checks that rest on sampling say so: a sampled pass is
evidence, not proof.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lipschitz import _eval_chunks, domain_box, jacobian_blocks
from .pipeline import Design, steady_margins
from .plant import Plant, steady_state
from .terminal import TerminalChecker, lmi_residuals, omega_inflation, region_grid
from .tubes import initial_spread, tube_sequences


@dataclass(frozen=True)
class Check:
    """One verified condition."""

    name: str
    reference: str
    passed: bool
    margin: float
    method: str
    detail: str


def _check(name: str, ref: str, margin: float, method: str, detail: str, tol: float = 0.0) -> Check:
    m = float(margin)
    return Check(name, ref, bool(np.isfinite(m) and m >= -tol), m, method, detail)


def verify_design(design: Design, plant: Plant, n_resample: int = 20_000) -> list[Check]:
    """All numerically checkable assumptions for a complete design."""
    spec = design.spec
    out: list[Check] = []
    g, lt, tb, sp, lv = design.gain, design.lipschitz, design.tubes, design.setpoints, design.level
    missing = [
        k
        for k in ("gain", "lipschitz", "tubes", "setpoints", "level")
        if getattr(design, k) is None
    ]
    if missing:
        out.append(
            Check(
                "design.complete",
                "-",
                False,
                -1.0,
                "exact",
                "missing groups: " + ", ".join(missing),
            )
        )
        return out

    # Ass. 2: constraint sets closed with non-empty interior
    widths = np.concatenate([spec.x_max - spec.x_min, spec.u_max - spec.u_min])
    out.append(
        _check(
            "ass2.constraint_sets",
            "Ass. 2",
            widths.min(),
            "exact",
            "smallest width of the boxes X, U",
        )
    )

    # Ass. 1 / appendix: Lipschitz tables are upper bounds — fresh samples never exceed them
    fun, zero = jacobian_blocks(plant, g.K)
    lo, hi = domain_box(plant)
    rng = np.random.default_rng(12345)
    Z = lo + rng.random((n_resample, lo.size)) * (hi - lo)
    J = np.abs(_eval_chunks(fun, Z)).max(axis=0).reshape(plant.n + plant.m + plant.r, plant.n).T
    table = np.hstack([lt.L_x, lt.L_v, lt.L_w])
    slack = table - J
    rel = np.where(J > 0, slack / np.maximum(J, 1e-300), np.where(table >= 0, 0.0, -1.0))
    worst = np.unravel_index(np.argmin(rel), rel.shape)
    out.append(
        _check(
            "ass1.lipschitz_upper_bound",
            "Ass. 1, appendix (Lipschitz)",
            rel.min(),
            f"{lt.method}; re-sampled ({n_resample} fresh points)",
            f"min relative slack of L over fresh samples, worst entry {worst}",
        )
    )
    out.append(
        _check(
            "ass1.lipschitz_structural_zeros",
            "Ass. 1",
            -np.abs(table[zero]).sum() if zero.any() else 0.0,
            "exact",
            "structurally zero entries are zero",
        )
    )
    out.append(
        _check(
            "ass1.lipschitz_gain",
            "appendix (Lipschitz)",
            -np.abs(lt.K - g.K).max(),
            "exact",
            "tables computed for the design's K",
        )
    )

    # Lemma (F/R consistency) and non-empty Z_pi(j)
    F, R = tube_sequences(lt.L_x, initial_spread(lt.L_w, spec.w_bar), tb.horizon)
    dev = max(np.abs(F - tb.F).max(), np.abs(R - tb.R).max())
    mono = (tb.R[1:] - (tb.R[:-1] + tb.F[:-1])).__abs__().max() if tb.horizon else 0.0
    out.append(
        _check(
            "lemma.F_R_consistency",
            "Ass. 5-6 via Lemma (appendix F/R)",
            1e-12 - max(dev, mono),
            "exact",
            "F(0)=L_w w, F(j)=L_x F(j-1), R(j+1)=R(j)+F(j)",
        )
    )
    gaps = np.minimum((tb.x_hi - tb.x_lo).min(axis=1), (tb.u_hi - tb.u_lo).min(axis=1))
    out.append(
        _check(
            "tubes.nonempty",
            "Z_pi(j), eq. (restricted_constraints)",
            gaps.min(),
            "exact",
            "smallest width of a tightened box over j",
        )
    )

    # Ass. 3 / Remark: Jacobian of the steady-state map non-singular on Y_t
    samples = sp.polytope.interior_samples(2000, seed=7)
    ss = steady_state(plant, samples)
    A, B = plant.linearise(ss.x, ss.u)
    import casadi as ca

    Cf = ca.Function(
        "C",
        [plant.x, plant.u],
        [ca.jacobian(plant.h_expr, plant.x), ca.jacobian(plant.h_expr, plant.u)],
    )
    smin = np.inf
    for i in range(len(samples)):
        C, D = (np.asarray(v) for v in Cf(ss.x[i], ss.u[i]))
        Mx = np.block([[A[i] - np.eye(plant.n), B[i]], [C, D]])
        sv = np.linalg.svd(Mx, compute_uv=False)
        smin = min(smin, float(sv[-1] / sv[0]) if Mx.shape[0] == Mx.shape[1] else float(sv[-1]))
    out.append(
        _check(
            "ass3.steady_state_jacobian",
            "Ass. 3, Remark (Jacobian)",
            smin - 1e-10 if ss.ok.all() else -1.0,
            f"sampled ({len(samples)})",
            "min inverse condition number of [[A-I, B], [C, D]] on Y_t",
        )
    )

    # Ass. 4: linear law u = K(x - x_s) + v: uniformly continuous, v_s = u_s unique
    out.append(
        Check(
            "ass4.feedback_law",
            "Ass. 4",
            True,
            0.0,
            "by construction",
            "pi = K(x - g_x(y_s)) + v, v_s = g_u(y_s)",
        )
    )

    # LMI residuals (linearised Lyapunov inequality and contraction)
    grid = region_grid(
        spec.design.setpoints.region_min,
        spec.design.setpoints.region_max,
        spec.design.terminal.check_grid,
    )
    pts = np.concatenate([samples, grid])
    mg = steady_margins(design, plant, pts)
    ok = mg.ok & (mg.margin0 >= 0)
    A2, B2 = plant.linearise(mg.xs[ok], mg.us[ok])
    c_res, d_res = lmi_residuals(g.K, g.P, A2, B2, spec.Q, spec.R, g.zeta)
    out.append(
        _check(
            "lmi.contraction",
            "appendix (A_K' P A_K <= zeta P)",
            -c_res.max(),
            f"LMI residual at {len(A2)} linearisations on Y_t and the admissible grid",
            f"-max eig(A_K'PA_K - zeta P)/max eig(P), zeta={g.zeta:g}",
            tol=1e-7,
        )
    )
    out.append(
        _check(
            "lmi.lyapunov_decrease",
            "eq. (lyap_ineq), linearised",
            -d_res.max(),
            f"LMI residual at {len(A2)} linearisations on Y_t and the admissible grid",
            "-max eig(A_K'PA_K - P + Q + K'RK)/max eig(P)",
            tol=1e-7,
        )
    )

    # Ass. 5
    out.append(
        _check(
            "ass5.rho_positive",
            "Ass. 5",
            lv.rho - 1e-12,
            "exact",
            f"rho = {lv.rho:.6g} ({lv.status})",
        )
    )
    infl = omega_inflation(g.P, tb.F[max(tb.horizon - 1, 0)])
    out.append(
        _check(
            "ass5.4_xf_plus_F_in_omega",
            "Ass. 5.4",
            np.sqrt(lv.rho_omega) - np.sqrt(lv.rho) - infl + 1e-12,
            "exact (vertices)",
            "sqrt(rho_Omega) - sqrt(rho) - max_{|e|<=F(N-1)} |e|_P",
        )
    )
    msY = steady_margins(design, plant, samples)
    s = np.sqrt(lv.rho)
    out.append(
        _check(
            "ass5.2_omega_in_Z",
            "Ass. 5.2",
            np.min(msY.s_omega) - (s + infl),
            f"support function, sampled Y_t ({len(samples)})",
            "min over y_s of room - sqrt(rho_Omega), in sqrt(level)",
        )
    )
    out.append(
        _check(
            "ass5.3_xf_in_Z",
            "Ass. 5.3",
            np.min(msY.s_xf) - s,
            f"support function, sampled Y_t ({len(samples)})",
            "min over y_s of room - sqrt(rho), in sqrt(level)",
        )
    )
    if lv.rho > 0:
        checker = TerminalChecker(plant, g.K, g.P)
        V = sp.polytope.vertices
        pick = np.concatenate([samples[: len(V)], samples[len(V) :: max(1, len(samples) // 80)]])
        sv = steady_state(plant, pick)
        mc, md, _ = checker.worst(sv.x, sv.u, lv.rho, lv.rho_omega, n_dirs=500)
        method = f"sampled ({len(pick)} setpoints x 500 directions) + local max"
        out.append(
            _check(
                "ass5.5_invariance",
                "Ass. 5.5 (f(Omega) in X_f)",
                -mc,
                method,
                "rho - max V_f(x+ - x_s) over Omega",
            )
        )
        out.append(
            _check(
                "ass5.lyapunov_decrease",
                "Ass. 5, eq. (lyap_ineq)",
                -md,
                method,
                "-max(V_f(x+) - V_f(x) + l(x - x_s, 0))/rho_Omega on Omega",
            )
        )
    else:
        out.append(Check("ass5.5_invariance", "Ass. 5.5", False, -np.inf, "not checked", "rho=0"))
        out.append(
            Check("ass5.lyapunov_decrease", "Ass. 5", False, -np.inf, "not checked", "rho = 0")
        )

    # Ass. 6: stage / terminal cost bounds
    out.append(
        _check(
            "ass6.stage_cost_definite",
            "Ass. 6.1",
            np.linalg.eigvalsh(spec.Q).min(),
            "exact",
            "min eig(Q) (alpha_l(|x|) = min eig(Q)|x|^2)",
        )
    )
    out.append(
        _check(
            "ass6.terminal_cost_definite",
            "Ass. 6.2",
            np.linalg.eigvalsh(g.P).min(),
            "exact",
            "min eig(P)",
        )
    )

    # Ass. 7: Y_t convex, bounded, admissible
    fresh = sp.polytope.interior_samples(5000, seed=99)
    mf = steady_margins(design, plant, fresh)
    adm = np.where(mf.ok, mf.margin0, -np.inf)
    out.append(
        _check(
            "ass7.setpoints_admissible",
            "Ass. 7.1",
            adm.min(),
            f"vertices + sampled ({len(fresh)})",
            "min slack of (x_s, u_s) in Z_pi(N_p) shrunk by epsilon",
        )
    )
    out.append(
        _check(
            "ass7.setpoints_bounded",
            "Ass. 7.1",
            1.0 if np.isfinite(sp.polytope.vertices).all() else -1.0,
            "exact",
            "H-representation with finite vertices (convex by construction)",
        )
    )

    # Ass. 8: quadratic V_O and V_f
    lam_T = np.linalg.eigvalsh(spec.T).min()
    dx = np.diff(np.asarray(ss.x), axis=0)
    dy = np.diff(samples, axis=0)
    nz = np.linalg.norm(dy, axis=1) > 1e-9
    L_g = float((np.linalg.norm(dx, axis=1)[nz] / np.linalg.norm(dy, axis=1)[nz]).max())
    b1 = lam_T / (4 * np.linalg.eigvalsh(g.P).max() * max(L_g, 1e-12) ** 2)
    out.append(
        _check(
            "ass8.offset_vs_terminal",
            "Ass. 8 (b1, b2 > 0)",
            b1,
            "exact for quadratics",
            f"lambda_min(T)/(4 lambda_max(P) L_g^2), L_g ~ {L_g:.3g} (sampled)",
        )
    )
    return out
