"""One function per assumption of the paper: the exact, by-construction and sampled checks.

Each function returns the :class:`~rnmpct_cli.verify.evidence.Check` s of one assumption of a
complete design (gain, Lipschitz tables, tubes, Y_t and terminal level). The sampled ones are
evidence, not proof: :mod:`rnmpct_cli.verify.certified` replaces them by certified bounds
where it can. Conditions that hold by construction of the pipeline are still re-evaluated
(an artifact may be inconsistent) but carry ``Evidence.BY_CONSTRUCTION``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .._format import number_text as num
from ..certify.rounding import LINALG_SAFETY, down, up
from ..design.gain import lmi_residuals
from ..design.level import TerminalChecker
from ..design.lipschitz import domain_box, entry_table, eval_chunks, jacobian_blocks
from ..design.setpoints import steady_margins
from ..design.tubes import initial_spread, tube_sequences
from ..design.types import Design, terminal_inflation
from ..model.plant import Plant, SteadyStates, steady_state
from ..sets.polytope import region_grid
from .evidence import Check, Evidence, index_text, measured

SAMPLED, BY_CONSTRUCTION = Evidence.SAMPLED, Evidence.BY_CONSTRUCTION


@dataclass(frozen=True, eq=False)
class SetpointSamples:
    """Samples of Y_t shared by the sampled checks.

    Attributes
    ----------
    y : (M, p) ndarray
        Vertices, edge midpoints and 2000 uniform interior points of Y_t (seed 7).
    steady : SteadyStates
        ``x_s = g_x(y)``, ``u_s = g_u(y)`` at those points.
    """

    y: np.ndarray
    steady: SteadyStates


def sample_setpoints(design: Design, plant: Plant) -> SetpointSamples:
    """The shared samples of Y_t of a design (see :class:`SetpointSamples`).

    Parameters
    ----------
    design : Design
        A design with ``setpoints``.
    plant : Plant
        Its plant (for the steady states).

    Returns
    -------
    SetpointSamples
    """
    y = design.setpoints.polytope.interior_samples(2000, seed=7)
    return SetpointSamples(y, steady_state(plant, y))


def ass2_constraint_sets(design: Design) -> list[Check]:
    """Assumption 2: X and U are closed with non-empty interior (every box width > 0).

    Parameters
    ----------
    design : Design
        Its spec gives the boxes X (``x_min``, ``x_max``) and U (``u_min``, ``u_max``).

    Returns
    -------
    list of Check
        ``ass2.constraint_sets``, margin the smallest width of the boxes X, U (exact).
    """
    spec = design.spec
    widths = np.concatenate([spec.x_max - spec.x_min, spec.u_max - spec.u_min])
    return [
        measured(
            "ass2.constraint_sets",
            "Ass. 2",
            widths.min(),
            "exact",
            "smallest width of the boxes X, U",
        )
    ]


def lipschitz_slack(table: np.ndarray, J: np.ndarray) -> tuple[float, tuple]:
    """Smallest relative slack of a Lipschitz table over values it must bound.

    ``(table - J) / J`` entrywise where ``J > 0``; where ``J = 0`` the slack is 0 for a
    non-negative entry and -1 otherwise.

    Parameters
    ----------
    table : (n, n+m+r) ndarray
        ``[L_x, L_v, L_w]``.
    J : (n, n+m+r) ndarray
        Values the table must bound (largest sampled ``|∂f/∂z|``, or certified bounds).

    Returns
    -------
    (float, tuple)
        The smallest slack and the index of its entry.
    """
    safe = np.where(J > 0, J, 1.0)
    rel = np.where(J > 0, (table - J) / safe, np.where(table >= 0, 0.0, -1.0))
    return float(rel.min()), np.unravel_index(np.argmin(rel), rel.shape)


def ass1_lipschitz(design: Design, plant: Plant, n_resample: int = 20_000) -> list[Check]:
    """Assumption 1 and Algorithm ``alg:lipschitz``: the tables bound the Jacobian entries.

    The tables ``L = [L_x, L_v, L_w]`` must satisfy ``L_ij ≥ sup_{X×U×W} |∂f_i/∂z_j|`` for the
    closed-loop map ``z = (x, v, w) ↦ f(x, Kx + v, w)``.

    Parameters
    ----------
    design : Design
        Its gain ``K`` and its tables ``lipschitz``.
    plant : Plant
        The model ``f`` whose Jacobian entries the tables bound.
    n_resample : int
        Fresh uniform samples of ``X × U × W`` (seed 12345).

    Returns
    -------
    list of Check
        ``ass1.lipschitz_upper_bound`` (sampled: smallest relative slack over the fresh
        samples), ``ass1.lipschitz_structural_zeros`` (by construction: the entries whose
        Jacobian is identically zero are zero) and ``ass1.lipschitz_gain`` (by construction:
        the tables were computed for the design's K).
    """
    g, lt = design.gain, design.lipschitz
    fun, zero = jacobian_blocks(plant, g.K)
    lo, hi = domain_box(plant)
    Z = lo + np.random.default_rng(12345).random((n_resample, lo.size)) * (hi - lo)
    J = entry_table(np.abs(eval_chunks(fun, Z)).max(axis=0), plant.n)
    table = np.hstack([lt.L_x, lt.L_v, lt.L_w])
    slack, worst = lipschitz_slack(table, J)
    return [
        measured(
            "ass1.lipschitz_upper_bound",
            "Ass. 1, alg:lipschitz",
            slack,
            f"{lt.method}; re-sampled ({n_resample} fresh points)",
            f"min relative slack of L over fresh samples, worst entry {index_text(worst)}",
            SAMPLED,
        ),
        measured(
            "ass1.lipschitz_structural_zeros",
            "Ass. 1",
            -np.abs(table[zero]).sum() if zero.any() else 0.0,
            "exact",
            "structurally zero entries are zero",
            BY_CONSTRUCTION,
        ),
        measured(
            "ass1.lipschitz_gain",
            "alg:lipschitz",
            -np.abs(lt.K - g.K).max(),
            "exact",
            "tables computed for the design's K",
            BY_CONSTRUCTION,
        ),
    ]


def ass5_6_tube_sequences(design: Design) -> list[Check]:
    """Assumptions 5-6 via Algorithm ``alg:F_R``: the stored F and R follow from the tables.

    ``F(0) = L_w w̄``, ``F(j) = L_x F(j−1)``, ``R(j+1) = R(j) + F(j)``, recomputed from the
    design's tables (which is how the pipeline builds them: by construction).

    Parameters
    ----------
    design : Design
        A design with ``lipschitz`` and ``tubes``.

    Returns
    -------
    list of Check
        ``lemma.F_R_consistency``: margin ``1e-12`` minus the largest deviation.
    """
    lt, tb = design.lipschitz, design.tubes
    F, R = tube_sequences(lt.L_x, initial_spread(lt.L_w, design.spec.w_bar), tb.horizon)
    dev = max(np.abs(F - tb.F).max(), np.abs(R - tb.R).max())
    mono = np.abs(tb.R[1:] - (tb.R[:-1] + tb.F[:-1])).max() if tb.horizon else 0.0
    return [
        measured(
            "lemma.F_R_consistency",
            "Ass. 5-6, alg:F_R",
            1e-12 - max(dev, mono),
            "exact",
            "F(0)=L_w w, F(j)=L_x F(j-1), R(j+1)=R(j)+F(j)",
            BY_CONSTRUCTION,
        )
    ]


def tubes_nonempty(design: Design) -> list[Check]:
    """The tightened constraint sets ``Z_π(j)`` of eq. (rnmpct_restricted_constraints) are
    non-empty.

    Parameters
    ----------
    design : Design
        Its tubes give the stage-j tightened boxes.

    Returns
    -------
    list of Check
        ``tubes.nonempty``: the smallest width of a tightened box over ``j = 0..N_p``.
    """
    tb = design.tubes
    gaps = np.minimum((tb.x_hi - tb.x_lo).min(axis=1), (tb.u_hi - tb.u_lo).min(axis=1))
    return [
        measured(
            "tubes.nonempty",
            "Z_pi(j), eq. (rnmpct_restricted_constraints)",
            gaps.min(),
            "exact",
            "smallest width of a tightened box over j",
        )
    ]


def ass3_steady_state(plant: Plant, yt: SetpointSamples) -> list[Check]:
    """Assumption 3: the steady-state map ``y_s ↦ (g_x, g_u)`` is regular on Y_t.

    The Jacobian ``J = [[f_x − I, f_u], [h_x, h_u]]`` at ``(g_x(y_s), g_u(y_s))`` must be
    non-singular; sampled as its inverse condition number ``σ_min/σ_max``.

    Parameters
    ----------
    plant : Plant
        Gives the Jacobian expression.
    yt : SetpointSamples
        Setpoints of Y_t and their steady states, where ``J`` is evaluated.

    Returns
    -------
    list of Check
        ``ass3.steady_state_jacobian`` (sampled; -1 when a steady state was not found).
    """
    ss = yt.steady
    Jf = ca.Function("J", [plant.x, plant.u], [plant.steady_state_jacobian_expr()])
    smin = np.inf
    N = len(yt.y)
    if N:
        # one mapped evaluation and one batched SVD (the same values as point by point)
        r, c = Jf.size_out(0)
        out = np.asarray(Jf.map(N)(np.asarray(ss.x).T, np.asarray(ss.u).T), dtype=float)
        Ms = out.reshape(r, N, c).transpose(1, 0, 2)  # (N, r, c)
        sv = np.linalg.svd(Ms, compute_uv=False)
        ratio = sv[:, -1] / sv[:, 0] if r == c else sv[:, -1]
        smin = float(ratio.min())
    return [
        measured(
            "ass3.steady_state_jacobian",
            "Ass. 3, Remark (Jacobian)",
            smin - 1e-10 if ss.ok.all() else -1.0,
            f"sampled ({len(yt.y)})",
            "min inverse condition number of [[A-I, B], [C, D]] on Y_t",
            SAMPLED,
        )
    ]


def ass4_feedback() -> list[Check]:
    """Assumption 4: the policy ``π = K(x − g_x(y_s)) + v`` is uniformly continuous and its
    steady input ``v_s = g_u(y_s)`` unique: true of a linear law, by construction.

    Returns
    -------
    list of Check
        ``ass4.feedback_law``.
    """
    return [
        measured(
            "ass4.feedback_law",
            "Ass. 4",
            0.0,
            "by construction",
            "pi = K(x - g_x(y_s)) + v, v_s = g_u(y_s)",
            BY_CONSTRUCTION,
        )
    ]


def lmi_linearised(design: Design, plant: Plant, yt: SetpointSamples) -> list[Check]:
    """Algorithm ``alg:terminal_ingredients``: the gain LMIs at linearisations over Y_t.

    ``A_Kᵀ P A_K ⪯ ζ P`` (contraction) and ``A_Kᵀ P A_K − P + Q + KᵀRK ⪯ 0`` (eq.
    (rnmpct_lyap_ineq) linearised), with ``A_K = A + BK`` at the admissible steady states of
    the samples of Y_t and of the grid of the candidate region.

    Parameters
    ----------
    design : Design
        Gives K, P, ζ, the weights Q, R and the grid of the candidate region.
    plant : Plant
        Linearised at the admissible steady states.
    yt : SetpointSamples
        Setpoints of Y_t added to the grid.

    Returns
    -------
    list of Check
        ``lmi.contraction`` and ``lmi.lyapunov_decrease`` (sampled; residuals relative to
        ``λ_max(P)``, tolerance 1e-7).
    """
    spec, g = design.spec, design.gain
    opts = spec.design
    grid = region_grid(
        opts.setpoints.region_min, opts.setpoints.region_max, opts.terminal.check_grid
    )
    mg = steady_margins(design, plant, np.concatenate([yt.y, grid]))
    ok = mg.ok & (mg.margin0 >= 0)
    A, B = plant.linearise(mg.xs[ok], mg.us[ok])
    c_res, d_res = lmi_residuals(g.K, g.P, A, B, spec.Q, spec.R, g.zeta)
    method = f"LMI residual at {len(A)} linearisations on Y_t and the admissible grid"
    return [
        measured(
            "lmi.contraction",
            "alg:terminal_ingredients (A_K' P A_K <= zeta P)",
            -c_res.max(),
            method,
            f"-max eig(A_K'PA_K - zeta P)/max eig(P), zeta={num(g.zeta, 'g')}",
            SAMPLED,
            tol=1e-7,
        ),
        measured(
            "lmi.lyapunov_decrease",
            "eq. (rnmpct_lyap_ineq), linearised",
            -d_res.max(),
            method,
            "-max eig(A_K'PA_K - P + Q + K'RK)/max eig(P)",
            SAMPLED,
            tol=1e-7,
        ),
    ]


def ass7_level(design: Design) -> list[Check]:
    """Assumption 7: a positive terminal level, and 7.4 ``X_f ⊕ F(N_p−1) ⊆ Ω``.

    7.4 holds when ``√ρ_Ω ≥ √ρ + c`` with ``c = max_{|e| ≤ F(N_p−1)} ‖e‖_P``; the pipeline
    defines ``ρ_Ω`` by that equality (by construction).

    Parameters
    ----------
    design : Design
        A design with ``gain``, ``tubes`` and ``level``.

    Returns
    -------
    list of Check
        ``ass7.rho_positive`` (exact) and ``ass7.4_xf_plus_F_in_omega`` (by construction).
    """
    lv = design.level
    return [
        measured(
            "ass7.rho_positive",
            "Ass. 7",
            lv.rho - 1e-12,
            "exact",
            f"rho = {num(lv.rho, '.6g')} ({lv.status})",
        ),
        measured(
            "ass7.4_xf_plus_F_in_omega",
            "Ass. 7.4",
            np.sqrt(lv.rho_omega) - np.sqrt(lv.rho) - terminal_inflation(design) + 1e-12,
            "exact (vertices)",
            "sqrt(rho_Omega) - sqrt(rho) - max_{|e|<=F(N-1)} |e|_P",
            BY_CONSTRUCTION,
        ),
    ]


def ass7_sets_in_Z(design: Design, plant: Plant, yt: SetpointSamples) -> list[Check]:
    """Assumptions 7.2-7.3: ``Ω(y_s) ⊆ Z_π(N_p−1)`` and ``X_f(y_s) ⊆ Z_π(N_p)`` on Y_t.

    By the support function of the ellipsoids: the room of ``(x_s, u_s)`` in the tightened
    box, in units of ``√level``, must be at least ``√ρ_Ω = √ρ + c`` and ``√ρ``.

    Parameters
    ----------
    design : Design
        Gives the tightened boxes, K, P, ρ and the inflation ``c``.
    plant : Plant
        For the steady states of the samples.
    yt : SetpointSamples
        Setpoints where the room is measured.

    Returns
    -------
    list of Check
        ``ass7.2_omega_in_Z`` and ``ass7.3_xf_in_Z`` (sampled).
    """
    mg = steady_margins(design, plant, yt.y)
    s = np.sqrt(design.level.rho)
    method = f"support function, sampled Y_t ({len(yt.y)})"
    return [
        measured(
            "ass7.2_omega_in_Z",
            "Ass. 7.2",
            np.min(mg.s_omega) - (s + terminal_inflation(design)),
            method,
            "min over y_s of room - sqrt(rho_Omega), in sqrt(level)",
            SAMPLED,
        ),
        measured(
            "ass7.3_xf_in_Z",
            "Ass. 7.3",
            np.min(mg.s_xf) - s,
            method,
            "min over y_s of room - sqrt(rho), in sqrt(level)",
            SAMPLED,
        ),
    ]


def ass7_terminal_conditions(design: Design, plant: Plant, yt: SetpointSamples) -> list[Check]:
    """Assumption 7.5 ``f(Ω) ⊆ X_f`` and the decrease eq. (rnmpct_lyap_ineq) on Ω.

    ``max_Ω V_f(x⁺ − x_s) ≤ ρ`` and ``V_f(x⁺ − x_s) − V_f(x − x_s) + ℓ(x − x_s, 0) ≤ 0`` for
    ``x ∈ Ω(y_s)``, ``x⁺ = f(x, K(x − x_s) + u_s, 0)``, sampled over setpoints (the vertices
    of Y_t and about 80 more) times 500 directions, then locally maximised; the worst of
    these and of the design's own level samples at the same ρ (``design.level``'s margins)
    is reported, so that a violation found while designing is never hidden.

    Parameters
    ----------
    design : Design
        Gives K, P, ρ, ρ_Ω and the vertices of Y_t.
    plant : Plant
        The nonlinear model ``f``.
    yt : SetpointSamples
        Setpoints of Y_t, of which the vertices and about 80 more are used.

    Returns
    -------
    list of Check
        ``ass7.5_invariance`` and ``ass7.lyapunov_decrease`` (sampled; failing, not
        checked, when ``ρ = 0``).
    """
    g, lv = design.gain, design.level
    names = ("ass7.5_invariance", "ass7.lyapunov_decrease")
    if lv.rho <= 0:
        return [
            Check(names[0], "Ass. 7.5", False, -np.inf, "not checked", "rho = 0", SAMPLED),
            Check(names[1], "Ass. 7", False, -np.inf, "not checked", "rho = 0", SAMPLED),
        ]
    nv = len(design.setpoints.polytope.vertices)
    y = yt.y
    pick = np.concatenate([y[:nv], y[nv :: max(1, len(y) // 80)]])
    sv = steady_state(plant, pick)
    checker = TerminalChecker(plant, g.K, g.P)
    mc, md, _ = checker.worst(sv.x, sv.u, lv.rho, lv.rho_omega, n_dirs=500)
    method = f"sampled ({len(pick)} setpoints x 500 directions) + local max"
    # the level step's own samples at this rho (same quantities) are evidence too: a
    # violation it found is never hidden by a sample here that missed it
    own = (-float(lv.margin_invariance), -float(lv.margin_decrease))
    if all(np.isfinite(own)):
        mc, md = max(mc, own[0]), max(md, own[1])
        method += "; with the design's level samples"
    return [
        measured(
            names[0],
            "Ass. 7.5 (f(Omega) in X_f)",
            -mc,
            method,
            "rho - max V_f(x+ - x_s) over Omega",
            SAMPLED,
        ),
        measured(
            names[1],
            "Ass. 7, eq. (rnmpct_lyap_ineq)",
            -md,
            method,
            "-max(V_f(x+) - V_f(x) + l(x - x_s, 0))/rho_Omega on Omega",
            SAMPLED,
        ),
    ]


def ass8_costs(design: Design) -> list[Check]:
    """Assumption 8: the stage and terminal costs are bounded below by ``K∞`` functions.

    For quadratic costs ``α_ℓ(|x|) = λ_min(Q)|x|²`` and ``α_f(|x|) = λ_min(P)|x|²``: both
    minimum eigenvalues must be positive.

    Parameters
    ----------
    design : Design
        Gives Q (its spec) and P (its gain).

    Returns
    -------
    list of Check
        ``ass8.stage_cost_definite`` and ``ass8.terminal_cost_definite`` (exact).
    """
    return [
        measured(
            "ass8.stage_cost_definite",
            "Ass. 8.1",
            np.linalg.eigvalsh(design.spec.Q).min(),
            "exact",
            "min eig(Q) (alpha_l(|x|) = min eig(Q)|x|^2)",
        ),
        measured(
            "ass8.terminal_cost_definite",
            "Ass. 8.2",
            np.linalg.eigvalsh(design.gain.P).min(),
            "exact",
            "min eig(P)",
        ),
    ]


def ass9_setpoints(design: Design, plant: Plant) -> list[Check]:
    """Assumption 9: Y_t is convex, bounded and admissible (eq. (rnmpct_feasible_setpoints)).

    Every ``y_s ∈ Y_t`` has ``(x_s, u_s)`` in ``Z_π(N_p)`` shrunk by ε; Y_t is an
    H-polytope cut inside the candidate box (convex and bounded by construction).

    Parameters
    ----------
    design : Design
        Gives Y_t, the tubes and ε.
    plant : Plant
        For the steady states of the fresh samples.

    Returns
    -------
    list of Check
        ``ass9.setpoints_admissible`` (sampled: the vertices and 5000 fresh interior points,
        seed 99) and ``ass9.setpoints_bounded`` (by construction: finite vertices).
    """
    poly = design.setpoints.polytope
    fresh = poly.interior_samples(5000, seed=99)
    mf = steady_margins(design, plant, fresh)
    return [
        measured(
            "ass9.setpoints_admissible",
            "Ass. 9.1",
            np.where(mf.ok, mf.margin0, -np.inf).min(),
            f"vertices + sampled ({len(fresh)})",
            "min slack of (x_s, u_s) in Z_pi(N_p) shrunk by epsilon",
            SAMPLED,
        ),
        measured(
            "ass9.setpoints_bounded",
            "Ass. 9.1",
            1.0 if np.isfinite(poly.vertices).all() else -1.0,
            "exact",
            "H-representation with finite vertices (convex by construction)",
            BY_CONSTRUCTION,
        ),
    ]


def offset_vs_terminal_b1(T: np.ndarray, P: np.ndarray, L_g: float, *, outward: bool = False):
    """Assumption 10's ``b1 = λ_min(T) / (4 λ_max(P) L_g²)`` for quadratic ``V_O``, ``V_f``.

    Parameters
    ----------
    T : (p, p) ndarray
        Weight of the offset cost ``V_O(y) = ‖y − y_t‖²_T``.
    P : (n, n) ndarray
        Terminal weight.
    L_g : float
        A Lipschitz constant of ``g_x`` on Y_t (floored at 1e-12).
    outward : bool
        Make the result a lower bound of ``b1`` despite rounding: ``λ_min(T)`` is lowered
        and ``λ_max(P)`` raised by ``LINALG_SAFETY ‖·‖_F`` (LAPACK's symmetric eigenvalues
        are accurate to a small multiple of ``ε ‖A‖``, an absolute error: a relative
        widening of the eigenvalue itself would not cover an ill-conditioned ``T``), and
        the quotient is rounded down.

    Returns
    -------
    float
    """
    lam_T = float(np.linalg.eigvalsh(T).min())
    lam_P = float(np.linalg.eigvalsh(P).max())
    L = max(L_g, 1e-12)
    if not outward:
        return lam_T / (4 * lam_P * L**2)
    lam_T = float(down(lam_T - LINALG_SAFETY * np.linalg.norm(T)))
    lam_P = float(up(lam_P + LINALG_SAFETY * np.linalg.norm(P)))
    return float(down(lam_T / up(4.0 * up(lam_P * up(L * L)))))


def ass10_offset_vs_terminal(design: Design, yt: SetpointSamples) -> list[Check]:
    """Assumption 10: ``b1 > 0`` (:func:`offset_vs_terminal_b1`) with a sampled ``L_g``.

    ``L_g`` is the largest ratio ``|Δx_s| / |Δy_s|`` over consecutive samples: a lower bound
    of the Lipschitz constant of ``g_x``, so the sampled ``b1`` is optimistic.

    Parameters
    ----------
    design : Design
        Gives T (its spec) and P (its gain).
    yt : SetpointSamples
        Consecutive setpoints and their steady states give ``L_g``.

    Returns
    -------
    list of Check
        ``ass10.offset_vs_terminal`` (sampled).
    """
    dx = np.diff(np.asarray(yt.steady.x), axis=0)
    dy = np.diff(yt.y, axis=0)
    nz = np.linalg.norm(dy, axis=1) > 1e-9
    L_g = float((np.linalg.norm(dx, axis=1)[nz] / np.linalg.norm(dy, axis=1)[nz]).max())
    return [
        measured(
            "ass10.offset_vs_terminal",
            "Ass. 10 (b1, b2 > 0)",
            offset_vs_terminal_b1(design.spec.T, design.gain.P, L_g),
            "quadratic V_O, V_f; L_g from consecutive samples of Y_t",
            f"lambda_min(T)/(4 lambda_max(P) L_g^2), L_g ~ {num(L_g, '.3g')} (sampled: a lower "
            "bound of L_g, so b1 is optimistic)",
            SAMPLED,
        )
    ]
