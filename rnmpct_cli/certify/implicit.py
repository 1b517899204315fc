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

import dataclasses
import functools
import threading
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..design.types import Design
from ..model.plant import Plant, steady_state, steady_state_equations
from .forms import MeanValue
from .functions import (
    StateFunctions,
    TerminalFunctions,
    YBoxData,
    interval_ms,
    lambda_mu_points,
    weyl_lambda_mu,
)
from .implicit_forms import (
    ImplicitEhat,
    ImplicitMS,
    ImplicitXU,
    chain,
    chain2_mag,
    ehat_expression,
    hessian_evaluator,
)
from .interval import IntervalEvaluator
from .rounding import (
    INF,
    UNIT_ROUNDOFF,
    BoolArray,
    FloatArray,
    cmatmul,
    down,
    imatvec,
    up,
)

#: ε-inflation steps tried per box before it counts as not enclosed (then it is bisected)
INFLATION_STEPS = 12
#: contraction steps ``Z ← K(Z) ∩ Z`` after a success (each keeps the zero)
REFINE_STEPS = 3
#: y-boxes whose enclosures one :class:`ImplicitSteadyState` keeps (the searches that share
#: it bound the same boxes; beyond this many, new boxes are computed but not kept): about
#: ``8 (4 k + k² + 2)`` bytes of enclosures and 100 bytes of index per box (k = n + m),
#: 90 MB at k = 6
CACHE_BOXES = 200_000
#: refinement steps of the entrywise bound of ``|dz/dy|`` (:meth:`ImplicitSteadyState.derivative`)
DERIVATIVE_STEPS = 4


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
    preconditioner : numpy.ndarray
        Shape (N, n+m, n+m): the preconditioner ``C ≈ ∂G/∂z(z_c)⁻¹`` of each box (zero where
        there is no centre).
    """

    zlo: FloatArray
    zhi: FloatArray
    ok: BoolArray
    centre: FloatArray
    contraction: FloatArray
    preconditioner: FloatArray


class ImplicitSteadyState:
    """Krawczyk enclosures of ``y ↦ (g_x(y), g_u(y))`` for one plant, built once: the
    implicit implementation of the steady-state enclosure seam (:meth:`box`; the closed-form
    one is :class:`~.functions.ClosedFormSteadyState`), and of ``d(x_s, u_s)/dy``
    (:meth:`derivative`).

    The enclosures of the boxes it was asked for are kept (up to :data:`CACHE_BOXES` boxes,
    keyed by the box bounds): the searches that share one instance (Ass. 3, 9, the LMIs,
    the terminal certificates, ``L_g``) solve Newton and the Krawczyk test once per box.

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
        dGy = ca.densify(ca.vec(ca.jacobian(G, y)))
        self._Gy = IntervalEvaluator(ca.Function("ss_Gy", [z, y], [dGy]))
        self._Gy_numeric = ca.Function("ss_Gy_n", [z, y], [dGy])
        # ∂G/∂y is constant (G = ((f − x)/d_x, (h − y)/d_y)): then d²z/dy² = −J⁻¹ G_zz[z', z']
        self._gy_constant = not ca.depends_on(dGy, ca.vertcat(z, y))
        hz = [ca.hessian(G[i], z)[0] for i in range(self.nz)]
        self._Gzz = IntervalEvaluator(
            ca.Function("ss_Gzz", [z, y], [ca.densify(ca.vertcat(*[ca.vec(h) for h in hz]))])
        )
        # the kept enclosures: batches as computed, and box key -> (batch, row)
        self._batches: list[SteadyStateBoxes] = []
        self._index: dict[bytes, tuple[int, int]] = {}
        # one enclosure at a time: the searches call it from several threads, and both the
        # cache above and CasADi's symbolic steps (the Newton solve's Jacobian) are not
        # thread-safe (two threads segfaulted in casadi.jacobian)
        self._lock = threading.Lock()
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
            :func:`rnmpct_cli.model.plant.steady_state` (the admissible branch), and then
            each box is solved once per instance (cache).

        Returns
        -------
        SteadyStateBoxes
        """
        with self._lock:
            return self._enclose_cached(ylo, yhi, centre)

    def _enclose_cached(
        self, ylo: FloatArray, yhi: FloatArray, centre: FloatArray | None
    ) -> SteadyStateBoxes:
        """:meth:`enclose` under the instance's lock."""
        ylo = np.atleast_2d(np.asarray(ylo, dtype=float))
        yhi = np.atleast_2d(np.asarray(yhi, dtype=float))
        if centre is not None:
            return self._enclose(ylo, yhi, centre)
        if ylo.shape[0] == 0:
            k, z = self.nz, np.zeros((0, self.nz))
            return SteadyStateBoxes(
                z, z.copy(), np.zeros(0, bool), z.copy(), np.zeros(0), np.zeros((0, k, k))
            )
        keys = [a.tobytes() + b.tobytes() for a, b in zip(ylo, yhi, strict=True)]
        first: dict[bytes, int] = {}
        for i, key in enumerate(keys):
            if key not in self._index:
                first.setdefault(key, i)
        fresh: dict[bytes, int] = {}
        batches = self._batches
        if first:
            rows = np.fromiter(first.values(), dtype=np.intp, count=len(first))
            new = self._enclose(ylo[rows], yhi[rows], None)
            fresh = dict(zip(first, range(len(first)), strict=True))
            room = max(CACHE_BOXES - len(self._index), 0)
            batches = [*self._batches, new]
            if room:  # keep the batch (at most one batch beyond the bound)
                self._batches.append(new)
                for key in list(fresh)[:room]:
                    self._index[key] = (len(batches) - 1, fresh[key])
        last = len(batches) - 1
        where = [(last, fresh[key]) if key in fresh else self._index[key] for key in keys]
        b_of = np.fromiter((w[0] for w in where), dtype=np.intp, count=len(where))
        r_of = np.fromiter((w[1] for w in where), dtype=np.intp, count=len(where))
        names = [f.name for f in dataclasses.fields(SteadyStateBoxes)]
        cols: dict[str, FloatArray] = {}
        for b in np.unique(b_of):
            sel = np.flatnonzero(b_of == b)
            part = batches[int(b)]
            for name in names:
                arr = getattr(part, name)
                if name not in cols:
                    cols[name] = np.empty((len(keys), *arr.shape[1:]), dtype=arr.dtype)
                cols[name][sel] = arr[r_of[sel]]
        return SteadyStateBoxes(*(cols[name] for name in names))

    def box(self, ylo: FloatArray, yhi: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The seam of the terminal certificates: enclosures of ``[x_s; u_s](Y_b)``,
        ``±inf`` where the Krawczyk test failed.

        Parameters
        ----------
        ylo, yhi : numpy.ndarray
            Shape (N, p): the y-boxes.

        Returns
        -------
        lo, hi : numpy.ndarray
            Shape (N, n+m).
        """
        ss = self.enclose(ylo, yhi)
        return (
            np.where(ss.ok[:, None], ss.zlo, -INF),
            np.where(ss.ok[:, None], ss.zhi, INF),
        )

    def derivative(self, ylo: FloatArray, yhi: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Enclosures of ``dz/dy = −J⁻¹ ∂G/∂y`` (``z = (x_s, u_s)``, ``J = ∂G/∂z``) over the
        y-boxes, through the Krawczyk preconditioner of each box.

        For every ``J ∈ [J](Z)`` and ``B ∈ −[∂G/∂y](Z, Y_b)``, ``X = J⁻¹B`` solves
        ``X = CB + (I − CJ)X``; with ``E = |I − C[J](Z)|`` (entrywise magnitude) and
        ``ν = ‖E‖_∞ < 1``, each column obeys ``‖X_j‖_∞ ≤ ‖(CB)_j‖_∞ / (1 − ν)``, refined
        :data:`DERIVATIVE_STEPS` times by ``|X| ≤ |CB| + E|X|`` (each step keeps a bound);
        then ``X ∈ [CB] ± E U``. Outward rounded; ``±inf`` where the box is not enclosed or
        ``ν ≥ 1``.

        Parameters
        ----------
        ylo, yhi : numpy.ndarray
            Shape (N, p): the y-boxes.

        Returns
        -------
        lo, hi : numpy.ndarray
            Shape (N, n+m, p).
        """
        ss = self.enclose(ylo, yhi)
        N, k, p = ylo.shape[0], self.nz, self.p
        ok = ss.ok.copy()
        zlo = np.where(ok[:, None], ss.zlo, 0.0)
        zhi = np.where(ok[:, None], ss.zhi, 0.0)
        C = np.where(ok[:, None, None], ss.preconditioner, 0.0)
        Jlo, Jhi = self._jacobian(zlo, zhi)
        cjlo, cjhi = cmatmul(C, Jlo, Jhi)
        eye = np.eye(k)
        E = np.maximum(np.abs(down(eye - cjhi)), np.abs(up(eye - cjlo)))
        nu = up(np.sum(E, axis=2) * (1 + 2 * (k + 1) * UNIT_ROUNDOFF)).max(axis=1)
        (gylo,), (gyhi,), dom = self._Gy.evaluate([zlo, ylo], [zhi, yhi], return_domain=True)
        # vec is column-major: entry (i, j) of the (k, p) matrix at j k + i
        blo = -gyhi.reshape(N, p, k).transpose(0, 2, 1)
        bhi = -gylo.reshape(N, p, k).transpose(0, 2, 1)
        cblo, cbhi = cmatmul(C, blo, bhi)
        cbm = np.maximum(np.abs(cblo), np.abs(cbhi))
        ok &= ~dom & (nu < 1.0) & np.isfinite(cbm).all(axis=(1, 2))
        ok &= np.isfinite(E).all(axis=(1, 2))
        E = np.where(ok[:, None, None], E, 0.0)
        cbm = np.where(ok[:, None, None], cbm, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            col = up(cbm.max(axis=1) / down(1.0 - np.where(ok, nu, 0.0))[:, None])  # (N, p)
        U = np.broadcast_to(col[:, None, :], (N, k, p)).copy()
        EU = np.zeros_like(U)
        for _ in range(DERIVATIVE_STEPS + 1):
            EU = cmatmul(E, U, U)[1]
            U = np.minimum(U, up(cbm + EU))
        lo = np.where(ok[:, None, None], down(cblo - EU), -INF)
        hi = np.where(ok[:, None, None], up(cbhi + EU), INF)
        return lo, hi

    def second_derivative(self, ylo: FloatArray, yhi: FloatArray) -> FloatArray:
        """Bounds of ``|∂²z/∂y_k∂y_l|`` over the y-boxes, (N, n+m, p, p).

        ``∂G/∂y`` is constant, so differentiating ``J z' = −∂G/∂y`` once more gives
        ``J z''_kl = −Σ_ab ∂²G/∂z_a∂z_b z'_ak z'_bl``: ``|V| ≤ Σ_ab |G_zz| |z'| |z'|`` over
        the box, then ``|z''| = |J⁻¹ V|`` bounded as in :meth:`derivative` (the column
        bound through ``ν``, refined by ``|X| ≤ |C||V| + E|X|``). ``inf`` where the box is
        not enclosed, ``ν ≥ 1`` or ``∂G/∂y`` is not constant.

        Parameters
        ----------
        ylo, yhi : numpy.ndarray
            Shape (N, p): the y-boxes.

        Returns
        -------
        numpy.ndarray
            Shape (N, n+m, p, p).
        """
        N, k, p = ylo.shape[0], self.nz, self.p
        ss = self.enclose(ylo, yhi)
        dlo, dhi = self.derivative(ylo, yhi)
        ok = ss.ok & np.isfinite(dlo).all(axis=(1, 2)) & np.isfinite(dhi).all(axis=(1, 2))
        if not self._gy_constant:
            ok &= False
        zlo = np.where(ok[:, None], ss.zlo, 0.0)
        zhi = np.where(ok[:, None], ss.zhi, 0.0)
        (hlo,), (hhi,), dom = self._Gzz.evaluate([zlo, ylo], [zhi, yhi], return_domain=True)
        Hm = np.maximum(np.abs(hlo), np.abs(hhi)).reshape(N, k, k, k)  # [i, b, a], symmetric
        ok &= ~dom & np.isfinite(Hm).all(axis=(1, 2, 3))
        Hm = np.where(ok[:, None, None, None], Hm, 0.0)
        D = np.where(ok[:, None, None], np.maximum(np.abs(dlo), np.abs(dhi)), 0.0)
        grow = 1.0 + 4.0 * (2 * k + 2) * UNIT_ROUNDOFF
        V = up(np.einsum("niab,nak,nbl->nikl", Hm, D, D) * grow)  # (N, k, p, p)
        E, nu, C = self._residual_matrix(ss, ok)
        ok &= nu < 1.0
        CV = up(np.einsum("nij,njkl->nikl", np.abs(C), V) * grow)
        CV = np.where(ok[:, None, None, None], CV, 0.0).reshape(N, k, p * p)
        U = self._inverse_bound(E, np.where(ok, nu, 0.0), CV)
        U = U.reshape(N, k, p, p)
        return np.where(ok[:, None, None, None], U, INF)

    def _residual_matrix(
        self, ss: SteadyStateBoxes, ok: BoolArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``E = |I − C [J](Z)|`` (N, k, k), ``ν ≥ ‖E‖_∞`` (N,) and C (zero where not ok)."""
        k = self.nz
        zlo = np.where(ok[:, None], ss.zlo, 0.0)
        zhi = np.where(ok[:, None], ss.zhi, 0.0)
        C = np.where(ok[:, None, None], ss.preconditioner, 0.0)
        Jlo, Jhi = self._jacobian(zlo, zhi)
        cjlo, cjhi = cmatmul(C, Jlo, Jhi)
        eye = np.eye(k)
        E = np.maximum(np.abs(down(eye - cjhi)), np.abs(up(eye - cjlo)))
        E = np.where(ok[:, None, None] & np.isfinite(E), E, INF)
        nu = up(np.sum(E, axis=2) * (1 + 2 * (k + 1) * UNIT_ROUNDOFF)).max(axis=1)
        nu = np.where(np.isnan(nu), INF, nu)
        return np.where(np.isfinite(E), E, 0.0), nu, C

    @staticmethod
    def _inverse_bound(E: FloatArray, nu: FloatArray, R: FloatArray) -> FloatArray:
        """``U ≥ |X|`` (N, k, c) for every ``X = R' + (I − CJ) X`` with ``|R'| ≤ R`` and
        ``|I − CJ| ≤ E``, ``‖E‖_∞ ≤ ν < 1``: ``‖X_j‖_∞ ≤ ‖R_j‖_∞/(1 − ν)``, refined
        :data:`DERIVATIVE_STEPS` times by ``U ← min(U, R + E U)``."""
        N, k, c = R.shape
        with np.errstate(divide="ignore", invalid="ignore"):
            col = up(R.max(axis=1) / down(1.0 - nu)[:, None])  # (N, c)
        U = np.broadcast_to(col[:, None, :], (N, k, c)).copy()
        for _ in range(DERIVATIVE_STEPS):
            EU = cmatmul(E, U, U)[1]
            U = np.minimum(U, up(R + EU))
        return U

    def derivative_points(self, ys: FloatArray) -> FloatArray:
        """Floating-point ``dz/dy`` at the numerical steady states of the points (samples:
        not certified).

        Parameters
        ----------
        ys : numpy.ndarray
            Shape (N, p): the points.

        Returns
        -------
        numpy.ndarray
            Shape (N, n+m, p); NaN where no steady state was found.
        """
        N, k, p = ys.shape[0], self.nz, self.p
        st = steady_state(self.plant, ys)
        z = np.where(st.ok[:, None], np.hstack([st.x, st.u]), 0.0)
        _, Jv = self._eqs.map(N)(z.T, ys.T)
        J = np.asarray(Jv.full(), dtype=float).reshape(k, N, k).transpose(1, 0, 2)
        Gy = np.asarray(self._Gy_numeric.map(N)(z.T, ys.T), dtype=float)
        Gy = Gy.T.reshape(N, p, k).transpose(0, 2, 1)
        out = np.full((N, k, p), np.nan)
        for i in np.flatnonzero(st.ok):
            try:
                out[i] = -np.linalg.solve(J[i], Gy[i])
            except np.linalg.LinAlgError:
                continue
        return out

    def _enclose(
        self, ylo: FloatArray, yhi: FloatArray, centre: FloatArray | None
    ) -> SteadyStateBoxes:
        """:meth:`enclose` of the boxes, without the cache."""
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
        C = np.where(okc[:, None, None], C, 0.0)
        return SteadyStateBoxes(out_lo, out_hi, ok, centre_out, norm, C)


@dataclass(frozen=True, eq=False)
class LambdaMu:
    """Per y-box bounds (N,) each: ``lam ≥ max ‖M‖₂²``, ``mu ≤ min λ_min(S)``."""

    lam: FloatArray
    mu: FloatArray


def _masked_ms(
    glo: FloatArray, ghi: FloatArray, n: int
) -> tuple[tuple[FloatArray, ...], FloatArray, FloatArray]:
    """``[M]``, ``[S]`` (:func:`~.functions.interval_ms`) and λ̄_b, μ_b
    (:func:`~.functions.weyl_lambda_mu`) from the enclosures ``[vec M; vec S]`` (N, 2n²);
    ``λ̄_b = inf`` / ``μ_b = -inf`` where a box's enclosure is not finite (its steady states
    are not enclosed)."""
    ok = np.isfinite(glo).all(axis=1) & np.isfinite(ghi).all(axis=1)
    mats = interval_ms(np.where(ok[:, None], glo, 0.0), np.where(ok[:, None], ghi, 0.0), n)
    lam, mu = weyl_lambda_mu(*mats)
    lam = np.where(ok & np.isfinite(lam), lam, INF)
    mu = np.where(ok & np.isfinite(mu), mu, -INF)
    return mats, lam, mu


class ImplicitMatrices(StateFunctions):
    """``M = P^{1/2} A_K P^{-1/2}`` and ``S = C − MᵀM`` (``C = I − P^{-1/2} Q P^{-1/2}``) of
    the linearisation at the steady states, enclosed over y-boxes without a closed form:
    as functions of ``z = (x_s, u_s)`` (natural ∩ mean-value) over the Krawczyk
    enclosure of the box's steady states; with the pieces of :class:`~.functions.StateFunctions`
    and the seam ``steady`` (:class:`ImplicitSteadyState`), the interface of the closed-form
    :class:`~.functions.TerminalFunctions` that :func:`~.linear.certify_linear`, the y-box
    certificate (:mod:`.ybox`) and the remainder bound (:mod:`.remainder`) use.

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
    steady : ImplicitSteadyState, optional
        The enclosures of the steady states, shared with other certificates (and their
        cache); a new one by default.
    """

    def __init__(
        self,
        plant: Plant,
        K: FloatArray,
        P: FloatArray,
        Q: FloatArray,
        steady: ImplicitSteadyState | None = None,
    ) -> None:
        super().__init__(plant, K, P, Q)
        n = plant.n
        self.plant = plant
        self.steady = steady if steady is not None else ImplicitSteadyState(plant)
        z = ca.SX.sym("z", n + plant.m)
        fx, fu, _ = plant.jac(z[:n], z[n:], ca.DM.zeros(plant.r))
        AK = fx + ca.mtimes(fu, ca.DM(self.K))
        M = ca.mtimes([ca.DM(self.H), AK, ca.DM(self.G)])
        S = ca.DM(self.C) - ca.mtimes(M.T, M)
        ms = ca.vertcat(ca.vec(M), ca.vec(S))
        self.ms_z = MeanValue(ms, z)
        self.numeric = ca.Function("ms_z", [z], [ca.vec(M), ca.vec(S)])
        self._ms_expr, self._z = ms, z
        # the y-forms of the directional certificate, by the chain rule (implicit_forms)
        self.xu = ImplicitXU(self.steady)
        self.ms = ImplicitMS(self.ms_z, self.steady)

    @functools.cached_property
    def ehat(self) -> ImplicitEhat:
        """``(y, ξ; s) ↦ ê`` (:class:`~.implicit_forms.ImplicitEhat`; built on first use:
        only the directional certificate needs it)."""
        e, z, xi, s = ehat_expression(self.plant, self.K, self.H, self.G)
        return ImplicitEhat(MeanValue(e, ca.vertcat(z, xi), s), self.steady, self.n, self.p)

    @functools.cached_property
    def _ms_hess(self) -> IntervalEvaluator:
        """The z-Hessians of the entries of ``vec M`` (for ``|∂²M/∂y²|``)."""
        return hessian_evaluator(self._ms_expr[: self.n * self.n], self._z)

    @classmethod
    def for_design(
        cls, design: Design, plant: Plant, steady: ImplicitSteadyState | None = None
    ) -> ImplicitMatrices:
        """The ingredients of a design: its ``gain.K``, ``gain.P`` and ``spec.Q``.

        Parameters
        ----------
        design : Design
            Needs ``gain``.
        plant : Plant
            Its steady-state equations (``p = m``).
        steady : ImplicitSteadyState, optional
            Shared enclosures of the steady states.

        Returns
        -------
        ImplicitMatrices
        """
        return cls(plant, design.gain.K, design.gain.P, design.spec.Q, steady)

    def lambda_mu(self, ylo: FloatArray, yhi: FloatArray) -> LambdaMu:
        """λ̄_b, μ_b on the y-boxes (N, p) alone (what :func:`~.linear.certify_linear` and
        the y-box certificate read), from ``[M]``, ``[S]`` over the Krawczyk enclosures;
        ``inf`` / ``-inf`` where the steady states of a box are not enclosed.

        Parameters
        ----------
        ylo, yhi : numpy.ndarray
            Shape (N, p): the y-boxes.

        Returns
        -------
        LambdaMu
        """
        glo, ghi, _, _ = self.ms.enclose_z(ylo, yhi)
        _, lam, mu = _masked_ms(glo, ghi, self.n)
        return LambdaMu(lam, mu)

    def matrices(self, ylo: FloatArray, yhi: FloatArray) -> YBoxData:
        """Interval ``[M]``, ``[S]``, ``∂M/∂y``, ``|∂²M/∂y²|`` and the bounds λ̄_b, μ_b on
        y-boxes (N, p), as :meth:`~.functions.TerminalFunctions.matrices`: over the
        Krawczyk enclosure ``Z_b`` of the box's steady states, the y-derivatives by the
        chain rule (:mod:`.implicit_forms`); ``λ̄_b = inf`` / ``μ_b = -inf`` where the steady
        states of a box are not enclosed.

        Parameters
        ----------
        ylo, yhi : numpy.ndarray
            Shape (N, p): the y-boxes.

        Returns
        -------
        YBoxData
        """
        n, p = self.n, self.p
        N, nn = ylo.shape[0], n * n
        glo, ghi, jlo, jhi = self.ms.enclose_z(ylo, yhi)
        (Mlo, Mhi, Slo, Shi), lam, mu = _masked_ms(glo, ghi, n)
        dlo, dhi = self.steady.derivative(ylo, yhi)
        mlo, mhi = chain(jlo[:, :nn], jhi[:, :nn], dlo, dhi)  # (N, n², p)
        dMlo = mlo.reshape(N, n, n, p).transpose(0, 2, 1, 3)
        dMhi = mhi.reshape(N, n, n, p).transpose(0, 2, 1, 3)
        zlo, zhi = self.steady.box(ylo, yhi)
        zok = np.isfinite(zlo).all(axis=1) & np.isfinite(zhi).all(axis=1)
        k = self.n + self.plant.m
        res = self._ms_hess.evaluate_flat_detailed(
            np.where(zok[:, None], zlo, 0.0), np.where(zok[:, None], zhi, 0.0)
        )
        hm = np.where(res.domain, INF, np.maximum(np.abs(res.lo), np.abs(res.hi)))
        hm = np.where(zok[:, None], hm, INF).reshape(N, nn, k, k)
        d2 = chain2_mag(
            hm,
            np.maximum(np.abs(jlo[:, :nn]), np.abs(jhi[:, :nn])),
            np.maximum(np.abs(dlo), np.abs(dhi)),
            self.steady.second_derivative(ylo, yhi),
        )
        d2M = d2.reshape(N, n, n, p, p).transpose(0, 2, 1, 3, 4)
        return YBoxData(Mlo, Mhi, Slo, Shi, dMlo, dMhi, lam, mu, d2M)

    def numeric_lambda_mu(self, ys: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Floating-point ``‖M‖₂²`` and ``λ_min(S)`` at the numerical steady states of
        ``ys`` (N, p) (samples: not certified); (N,) each."""
        st = steady_state(self.plant, ys)
        z = np.hstack([st.x, st.u])
        lam, mu = lambda_mu_points(*self.numeric.map(len(ys))(z.T), self.n)
        return np.where(st.ok, lam, np.nan), np.where(st.ok, mu, np.nan)


#: the terminal ingredients of either implementation of the steady-state seam
TerminalIngredients = TerminalFunctions | ImplicitMatrices


def terminal_matrices(
    plant: Plant,
    K: FloatArray,
    P: FloatArray,
    Q: FloatArray,
    steady: ImplicitSteadyState | None = None,
) -> TerminalFunctions | ImplicitMatrices | None:
    """The terminal ingredients for one ``(plant, K, P, Q)``, the enclosures of ``M``, ``S``
    and of the steady states over y-boxes among them: through the closed form
    (:class:`~.functions.TerminalFunctions`) when the plant has one, else over the Krawczyk
    enclosures (:class:`ImplicitMatrices`); None without either (``p != m``).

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
    steady : ImplicitSteadyState, optional
        Without a closed form: shared enclosures of the steady states (a new one by
        default).

    Returns
    -------
    TerminalFunctions or ImplicitMatrices or None
    """
    if plant.closed_form is not None:
        return TerminalFunctions(plant, K, P, Q)
    if plant.p == plant.m:
        return ImplicitMatrices(plant, K, P, Q, steady)
    return None


def design_terminal_functions(
    design: Design, plant: Plant, steady: ImplicitSteadyState | None = None
) -> TerminalFunctions | ImplicitMatrices | None:
    """:func:`terminal_matrices` of a design: its ``gain.K``, ``gain.P`` and ``spec.Q``.

    Parameters
    ----------
    design : Design
        Needs ``gain``.
    plant : Plant
        The plant.
    steady : ImplicitSteadyState, optional
        Without a closed form: shared enclosures of the steady states.

    Returns
    -------
    TerminalFunctions or ImplicitMatrices or None
    """
    g = design.gain
    return terminal_matrices(plant, g.K, g.P, design.spec.Q, steady)
