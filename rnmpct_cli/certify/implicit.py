"""Certified enclosures of the implicit steady-state map over boxes of y (no closed form).

The steady states of a setpoint ``y`` are the zeros ``z = (x_s, u_s)`` of

``G(z, y) = ((f(x, u, 0) − x) / d_x, (h(x, u) − y) / d_y)``   (eq. (rnmpct_gx_gu)),

``n + m`` equations in ``n + m`` unknowns (``p = m``), scaled by the half-widths ``d_x`` of
X and ``d_y`` of the candidate setpoint region (a diagonal scaling changes no zero).
For a box ``Y_b`` of setpoints the **Krawczyk operator** of a box ``Z ∋ z_c``,

``K(Z, Y_b) = z_c − C G(z_c, Y_b) + (I − C [∂G/∂z](Z)) (Z − z_c)``,

with any non-singular preconditioner ``C`` (here ``≈ ∂G/∂z(z_c)⁻¹``), encloses every zero
in Z of every ``G(·, y)``, ``y ∈ Y_b``; when ``K(Z, Y_b) ⊂ int Z`` (componentwise strict),
every ``G(·, y)`` has **exactly one** zero in Z, it lies in ``K ∩ Z``, and every matrix of
``[∂G/∂z](Z)`` is non-singular (Krawczyk 1969; Neumaier, *Interval methods for systems of
equations*, 1990, Thm. 5.1.8). So a success on a y-box certifies, for the branch through
``z_c``, the existence and local uniqueness of the steady state (Assumption 3) and an
enclosure of ``(g_x(y), g_u(y))`` that every certificate built on steady states can use
instead of a closed form. The operator is evaluated with the outward-rounded interval
arithmetic of :mod:`.interval` and :mod:`.rounding`, so the inclusion is sound in floating
point. Boxes Z are found by ε-inflation (Rump 1983): a count of iterations, never a clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..model.plant import Plant, steady_state, steady_state_equations
from .forms import MeanValue
from .functions import TerminalFunctions, interval_ms, lambda_mu_points, weyl_lambda_mu
from .interval import IntervalEvaluator
from .rounding import (
    INF,
    UNIT_ROUNDOFF,
    BoolArray,
    FloatArray,
    cmatmul,
    down,
    imatvec,
    sqrt_factors,
    up,
)

#: ε-inflation steps tried per box before it counts as not enclosed (then it is bisected)
INFLATION_STEPS = 12
#: contraction steps ``Z ← K(Z) ∩ Z`` after a success (each keeps the zero)
REFINE_STEPS = 3


@dataclass(frozen=True, eq=False)
class SteadyStateBoxes:
    """Certified enclosures of the steady states over N boxes of y.

    Attributes
    ----------
    zlo, zhi : numpy.ndarray
        Shape (N, n+m): ``(x_s, u_s)`` of every ``y`` of box b lies in ``[zlo_b, zhi_b]``
        where ``ok_b`` (``±inf`` elsewhere).
    ok : numpy.ndarray
        Shape (N,), bool: the Krawczyk test succeeded (existence and uniqueness in the
        box, every Jacobian of the box non-singular).
    centre : numpy.ndarray
        Shape (N, n+m): the numerical steady state at the box centre (NaN where none).
    contraction : numpy.ndarray
        Shape (N,): upper bound of ``‖I − C [∂G/∂z](Z)‖_∞`` on the final box (``< 1`` is a
        quantitative regularity margin; ``inf`` where not ok).
    """

    zlo: FloatArray
    zhi: FloatArray
    ok: BoolArray
    centre: FloatArray
    contraction: FloatArray


class ImplicitSteadyState:
    """Krawczyk enclosures of ``y ↦ (g_x(y), g_u(y))`` for one plant, built once.

    Parameters
    ----------
    plant : Plant
        Needs ``p == m`` (a square steady-state system); its closed form is not used.
    """

    def __init__(self, plant: Plant) -> None:
        if plant.p != plant.m:
            raise ValueError(f"the steady-state system is not square (p = {plant.p} != m)")
        spec = plant.spec
        self.plant = plant
        self.n, self.m, self.p = plant.n, plant.m, plant.p
        self.nz = plant.n + plant.m
        # the scaled equations the Newton method of the design solves
        eqs = steady_state_equations(plant)
        z, y = ca.SX.sym("z", self.nz), ca.SX.sym("y", plant.p)
        G, J = eqs(z, y)
        self._G = IntervalEvaluator(ca.Function("ss_G", [z, y], [ca.densify(G)]))
        self._J = MeanValue(ca.densify(J), z)  # natural ∩ mean-value: converges as Z shrinks
        self._eqs = eqs
        self.scale = np.concatenate(
            [
                np.maximum(np.abs(spec.x_min), np.abs(spec.x_max)),
                np.maximum(np.abs(spec.u_min), np.abs(spec.u_max)),
            ]
        )

    # -- pieces of the operator -------------------------------------------------------

    def _jacobian(self, zlo: FloatArray, zhi: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``[∂G/∂z]`` over the boxes, (N, nz, nz) each (column-major nonzeros)."""
        N, k = zlo.shape[0], self.nz
        lo, hi, _, _ = self._J.enclose(zlo, zhi)
        lo = lo.reshape(N, k, k).transpose(0, 2, 1)
        hi = hi.reshape(N, k, k).transpose(0, 2, 1)
        bad = ~np.isfinite(lo) | ~np.isfinite(hi)
        return np.where(bad, -INF, lo), np.where(bad, INF, hi)

    def _residual(
        self, zc: FloatArray, ylo: FloatArray, yhi: FloatArray
    ) -> tuple[FloatArray, FloatArray, BoolArray]:
        """``[G](z_c, Y_b)``, (N, nz) each, and the domain flags (N,)."""
        (lo,), (hi,), dom = self._G.evaluate([zc, ylo], [zc, yhi], return_domain=True)
        return lo, hi, dom

    def krawczyk(
        self,
        zc: FloatArray,
        C: FloatArray,
        glo: FloatArray,
        ghi: FloatArray,
        zlo: FloatArray,
        zhi: FloatArray,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``K(Z) = z_c − C [G] + (I − C [J](Z)) (Z − z_c)``, outward rounded.

        Parameters
        ----------
        zc : numpy.ndarray
            Shape (N, nz): the centres (points of Z).
        C : numpy.ndarray
            Shape (N, nz, nz): the preconditioners.
        glo, ghi : numpy.ndarray
            Shape (N, nz): ``[G](z_c, Y_b)``.
        zlo, zhi : numpy.ndarray
            Shape (N, nz): the boxes Z.

        Returns
        -------
        klo, khi : numpy.ndarray
            Shape (N, nz): the enclosure ``K(Z)``.
        norm : numpy.ndarray
            Shape (N,): upper bound of ``‖I − C [J](Z)‖_∞``.
        """
        k = self.nz
        Jlo, Jhi = self._jacobian(zlo, zhi)
        cjlo, cjhi = cmatmul(C, Jlo, Jhi)
        eye = np.eye(k)
        alo, ahi = down(eye - cjhi), up(eye - cjlo)  # I − C[J]
        dlo, dhi = down(zlo - zc), up(zhi - zc)
        tlo, thi = imatvec(alo, ahi, dlo, dhi)
        cglo, cghi = cmatmul(C, glo[..., None], ghi[..., None])
        klo = down(down(zc - cghi[..., 0]) + tlo)
        khi = up(up(zc - cglo[..., 0]) + thi)
        mag = np.maximum(np.abs(alo), np.abs(ahi))
        norm = up(np.sum(mag, axis=2) * (1 + 2 * (k + 1) * UNIT_ROUNDOFF)).max(axis=1)
        bad = ~(np.isfinite(klo).all(axis=1) & np.isfinite(khi).all(axis=1))
        return klo, khi, np.where(bad | np.isnan(norm), INF, norm)

    # -- the enclosure ------------------------------------------------------------------

    def enclose(
        self, ylo: FloatArray, yhi: FloatArray, centre: FloatArray | None = None
    ) -> SteadyStateBoxes:
        """Certified enclosures of the steady states of the y-boxes.

        Parameters
        ----------
        ylo, yhi : numpy.ndarray
            Shape (N, p): the boxes of y.
        centre : numpy.ndarray, optional
            Shape (N, n+m): numerical steady states at the box centres; by default
            :func:`rnmpct_cli.model.plant.steady_state` (the admissible branch).

        Returns
        -------
        SteadyStateBoxes
        """
        ylo = np.atleast_2d(np.asarray(ylo, dtype=float))
        yhi = np.atleast_2d(np.asarray(yhi, dtype=float))
        N, k = ylo.shape[0], self.nz
        yc = 0.5 * (ylo + yhi)
        if centre is None:
            ss = steady_state(self.plant, yc)
            zc = np.where(ss.ok[:, None], np.hstack([ss.x, ss.u]), np.nan)
        else:
            zc = np.asarray(centre, dtype=float).reshape(N, k).copy()
        okc = np.isfinite(zc).all(axis=1)
        zc = np.where(okc[:, None], zc, 0.0)
        _, Jv = self._eqs.map(N)(zc.T, yc.T)
        Jc = np.asarray(Jv.full(), dtype=float).reshape(k, N, k).transpose(1, 0, 2)
        C = np.zeros((N, k, k))
        for i in np.flatnonzero(okc):
            try:
                C[i] = np.linalg.inv(Jc[i])
            except np.linalg.LinAlgError:
                okc[i] = False
        okc &= np.isfinite(C).all(axis=(1, 2))
        glo, ghi, dom = self._residual(zc, ylo, yhi)
        okc &= ~dom & np.isfinite(glo).all(axis=1) & np.isfinite(ghi).all(axis=1)
        # first box: the linear estimate |C| rad[G], inflated
        gr = np.maximum(np.abs(glo), np.abs(ghi))
        r = up(np.einsum("nab,nb->na", np.abs(C), gr))
        tiny = 1e-14 * np.maximum(np.abs(zc), self.scale) + 1e-300
        zlo, zhi = down(zc - 2.0 * r - tiny), up(zc + 2.0 * r + tiny)
        ok = np.zeros(N, dtype=bool)
        norm = np.full(N, INF)
        out_lo, out_hi = np.full((N, k), -INF), np.full((N, k), INF)
        todo = np.flatnonzero(okc)
        for _ in range(INFLATION_STEPS):
            if todo.size == 0:
                break
            klo, khi, nrm = self.krawczyk(
                zc[todo], C[todo], glo[todo], ghi[todo], zlo[todo], zhi[todo]
            )
            inside = (klo > zlo[todo]).all(axis=1) & (khi < zhi[todo]).all(axis=1)
            inside &= np.isfinite(nrm)
            done = todo[inside]
            ok[done] = True
            norm[done] = nrm[inside]
            out_lo[done] = np.maximum(klo[inside], zlo[done])
            out_hi[done] = np.minimum(khi[inside], zhi[done])
            rest = ~inside & np.isfinite(klo).all(axis=1) & np.isfinite(khi).all(axis=1)
            # ε-inflation of the hull of K(Z) and z_c
            nlo = np.minimum(klo[rest], zc[todo[rest]])
            nhi = np.maximum(khi[rest], zc[todo[rest]])
            w = nhi - nlo
            eps = 0.1 * w + tiny[todo[rest]]
            todo = todo[rest]
            zlo[todo], zhi[todo] = down(nlo - eps), up(nhi + eps)
        # contraction: Z ← K(Z) ∩ Z keeps the unique zero
        idx = np.flatnonzero(ok)
        for _ in range(REFINE_STEPS):
            if idx.size == 0:
                break
            klo, khi, nrm = self.krawczyk(
                zc[idx], C[idx], glo[idx], ghi[idx], out_lo[idx], out_hi[idx]
            )
            good = np.isfinite(klo).all(axis=1) & np.isfinite(khi).all(axis=1)
            sel = idx[good]
            out_lo[sel] = np.maximum(out_lo[sel], klo[good])
            out_hi[sel] = np.minimum(out_hi[sel], khi[good])
        centre_out = np.where(okc[:, None], zc, np.nan)
        return SteadyStateBoxes(out_lo, out_hi, ok, centre_out, norm)


@dataclass(frozen=True, eq=False)
class LambdaMu:
    """Per y-box bounds (N,) each: ``lam ≥ max ‖M‖₂²``, ``mu ≤ min λ_min(S)``."""

    lam: FloatArray
    mu: FloatArray


class ImplicitMatrices:
    """``M = P^{1/2} A_K P^{-1/2}`` and ``S = C − MᵀM`` (``C = I − P^{-1/2} Q P^{-1/2}``) of
    the linearisation at the steady states, enclosed over y-boxes without a closed form:
    as functions of ``z = (x_s, u_s)`` (natural ∩ mean-value) over the Krawczyk
    enclosure of the box's steady states; the same interface as the closed-form
    :class:`~.functions.TerminalFunctions` for :func:`~.linear.certify_linear`.

    Parameters
    ----------
    plant : Plant
        Its steady-state equations (``p = m``).
    K : numpy.ndarray
        Shape (m, n): the gain.
    P : numpy.ndarray
        Shape (n, n): the terminal weight.
    Q : numpy.ndarray
        Shape (n, n): the weight of the decrease.
    """

    def __init__(self, plant: Plant, K: FloatArray, P: FloatArray, Q: FloatArray) -> None:
        n = plant.n
        self.n = n
        self.plant = plant
        self.steady = ImplicitSteadyState(plant)
        H, G = sqrt_factors(np.asarray(P, dtype=float))
        C = np.eye(n) - G @ np.asarray(Q, dtype=float) @ G
        z = ca.SX.sym("z", n + plant.m)
        fx, fu, _ = plant.jac(z[:n], z[n:], ca.DM.zeros(plant.r))
        AK = fx + ca.mtimes(fu, ca.DM(np.asarray(K, dtype=float)))
        M = ca.mtimes([ca.DM(H), AK, ca.DM(G)])
        S = ca.DM(C) - ca.mtimes(M.T, M)
        self.ms = MeanValue(ca.vertcat(ca.vec(M), ca.vec(S)), z)
        self.numeric = ca.Function("ms_z", [z], [ca.vec(M), ca.vec(S)])

    def matrices(self, ylo: FloatArray, yhi: FloatArray) -> LambdaMu:
        """λ̄_b, μ_b on the y-boxes (N, p); ``inf`` / ``-inf`` where the steady states of a
        box are not enclosed."""
        ss = self.steady.enclose(ylo, yhi)
        zlo = np.where(ss.ok[:, None], ss.zlo, 0.0)
        zhi = np.where(ss.ok[:, None], ss.zhi, 0.0)
        glo, ghi, _, _ = self.ms.enclose(zlo, zhi)
        lam, mu = weyl_lambda_mu(*interval_ms(glo, ghi, self.n))
        lam = np.where(ss.ok & np.isfinite(lam), lam, INF)
        mu = np.where(ss.ok & np.isfinite(mu), mu, -INF)
        return LambdaMu(lam, mu)

    def numeric_lambda_mu(self, ys: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Floating-point ``‖M‖₂²`` and ``λ_min(S)`` at the numerical steady states of
        ``ys`` (N, p) (samples: not certified); (N,) each."""
        st = steady_state(self.plant, ys)
        z = np.hstack([st.x, st.u])
        lam, mu = lambda_mu_points(*self.numeric.map(len(ys))(z.T), self.n)
        return np.where(st.ok, lam, np.nan), np.where(st.ok, mu, np.nan)


def terminal_matrices(
    plant: Plant, K: FloatArray, P: FloatArray, Q: FloatArray
) -> TerminalFunctions | ImplicitMatrices | None:
    """The enclosures of ``M``, ``S`` over y-boxes for one ``(plant, K, P, Q)``: through the
    closed form (:class:`~.functions.TerminalFunctions`) when the plant has one, else over
    the Krawczyk enclosures (:class:`ImplicitMatrices`); None without either (``p != m``).

    Parameters
    ----------
    plant : Plant
        The plant.
    K : numpy.ndarray
        Shape (m, n): the gain.
    P : numpy.ndarray
        Shape (n, n): the terminal weight.
    Q : numpy.ndarray
        Shape (n, n): the weight of the decrease.

    Returns
    -------
    TerminalFunctions or ImplicitMatrices or None
    """
    if plant.closed_form is not None:
        return TerminalFunctions(plant, K, P, Q)
    if plant.p == plant.m:
        return ImplicitMatrices(plant, K, P, Q)
    return None
