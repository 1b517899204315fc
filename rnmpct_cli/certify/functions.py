"""Symbolic ingredients of the terminal certificates for one ``(plant, K, P, Q)`` and their
interval enclosures.

Notation: ``y ∈ Y_t``, ``x_s = g_x(y)``, ``u_s = g_u(y)`` (the spec's closed form),
``δ = x − x_s``, ``φ(δ; y) = f(x_s + δ, u_s + Kδ, 0) − x_s`` (``φ(0) = 0``: the closed
form is an exact equilibrium), ``A_K(y) = f_x + f_u K`` at ``(x_s, u_s)``,
``M(y) = P^{1/2} A_K P^{-1/2}``, ``S(y) = P^{-1/2}(P − Q − A_Kᵀ P A_K)P^{-1/2}``,
``e(δ) = φ(δ) − A_K δ``.
"""

from __future__ import annotations

import functools
import itertools
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from ..design.types import Design
from ..executor import fingerprint
from ..model.plant import Plant, build_plant
from ..model.spec import PlantSpec
from .forms import Expansion, MeanValue, Taylor2
from .interval import IntervalEvaluator
from .rounding import (
    INF,
    UNIT_ROUNDOFF,
    FloatArray,
    down,
    lam_min_dn,
    mid_rad,
    norm2_up,
    sqrt_factors,
    sum_up,
    up,
)
from .steady_state import NO_CLOSED_FORM, steady_state_expressions

if TYPE_CHECKING:
    from .implicit import ImplicitSteadyState


#: bytes the per-box memo of one :class:`StateFunctions` may hold (:class:`BoxMemo`): a
#: level search of van_de_vusse at s* grew it past 9 GB, beyond every stated bound
MEMO_BYTES = 512 * 2**20


class BoxMemo:
    """Per-box results of pure functions (bounds over a box, by the box's bytes), held up to
    ``limit`` bytes.

    :meth:`lookup` empties the memo first once it holds more: every value is a function of
    its key alone, so a certificate is the same, bit for bit, whether a value is remembered
    or computed again; only the work differs. The count is an estimate of the bytes of
    keys, values and their Python objects, kept under a lock: the threads of
    :func:`~.directional.parallel_box_bounds` share one memo, and a lookup never reads back
    what another thread may have emptied meanwhile.

    Parameters
    ----------
    limit : int, optional
        Bytes (default :data:`MEMO_BYTES`, read when the memo is made).
    """

    def __init__(self, limit: int | None = None) -> None:
        self.limit = int(MEMO_BYTES if limit is None else limit)
        self.nbytes = 0
        self.emptied = 0
        self._items: dict[bytes, tuple[FloatArray, ...]] = {}
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._items)

    def lookup(
        self, keys: list[bytes], compute: Callable[[list[int]], list[tuple[FloatArray, ...]]]
    ) -> list[tuple[FloatArray, ...]]:
        """The values of ``keys``: the remembered ones, the others from ``compute`` (called
        once, with the indices of the missing keys; one tuple of arrays each), remembered.

        Parameters
        ----------
        keys : list of bytes
            Keys, e.g. a tag and a box's bytes.
        compute : callable
            ``compute(missing)`` -> the values of ``keys[i]`` for ``i`` in ``missing``.

        Returns
        -------
        list of tuple of numpy.ndarray
            One value per key, in order.
        """
        with self._lock:
            if self.nbytes > self.limit:
                self._items.clear()
                self.nbytes = 0
                self.emptied += 1
            got = [self._items.get(k) for k in keys]
        missing = [i for i, v in enumerate(got) if v is None]
        if missing:
            fresh = compute(missing)
            with self._lock:
                for i, v in zip(missing, fresh, strict=True):
                    got[i] = v
                    if keys[i] not in self._items:
                        self.nbytes += len(keys[i]) + 200 + sum(160 + a.nbytes for a in v)
                    self._items[keys[i]] = v
        return got  # type: ignore[return-value]


@dataclass(frozen=True, eq=False)
class TerminalRecipe:
    """What a worker of a cluster needs to build the :class:`TerminalFunctions` of a design
    (a :class:`~rnmpct_cli.executor.Recipe`): the plant is built anew from the spec. Only
    for a closed form: the Krawczyk ingredients of a plant without one keep their solves in
    the client, so their directional search runs there.

    Attributes
    ----------
    spec : PlantSpec
        The plant spec (``build_plant(spec)``; its ``Q`` is the state weight).
    K : numpy.ndarray
        Shape (m, n): the gain.
    P : numpy.ndarray
        Shape (n, n): the terminal weight.
    """

    spec: PlantSpec
    K: FloatArray
    P: FloatArray

    @classmethod
    def for_design(cls, design: Design) -> TerminalRecipe:
        """The recipe of :meth:`TerminalFunctions.for_design` for ``design``.

        Parameters
        ----------
        design : Design
            Needs ``gain``.

        Returns
        -------
        TerminalRecipe
        """
        assert design.gain is not None
        return cls(design.spec, np.asarray(design.gain.K), np.asarray(design.gain.P))

    @functools.cached_property
    def key(self) -> str:
        """Hash of the spec, K and P."""
        return fingerprint(self.spec, self.K, self.P)

    def build(self) -> TerminalFunctions:
        """``TerminalFunctions(build_plant(spec), K, P, spec.Q)``.

        Returns
        -------
        TerminalFunctions
        """
        return TerminalFunctions(build_plant(self.spec), self.K, self.P, self.spec.Q)


class ClosedFormSteadyState:
    """The closed-form implementation of the steady-state enclosure seam: ``[x_s; u_s]``
    over y-boxes by the second-order Taylor form of the spec's closed form (the implicit
    one is :class:`~.implicit.ImplicitSteadyState`; both have :meth:`box`).

    Parameters
    ----------
    xu : Taylor2
        The enclosure of ``y ↦ [x_s; u_s]``.
    """

    def __init__(self, xu: Taylor2) -> None:
        self.xu = xu

    def box(self, ylo: FloatArray, yhi: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Enclosures ``[x_s; u_s](Y_b)``, (N, n+m) each.

        Parameters
        ----------
        ylo, yhi : numpy.ndarray
            Shape (N, p): the y-boxes.

        Returns
        -------
        lo, hi : numpy.ndarray
            Shape (N, n+m).
        """
        lo, hi, _, _ = self.xu.enclose(ylo, yhi)
        return lo, hi


class StateFunctions:
    """The ingredients of the terminal certificates that are functions of ``(x, u)`` only
    (no steady-state map): the Hessians of ``φ``, the nominal ``f`` and the factors of P.

    * ``hess``: ``(x, u) ↦ [∂²F_i(x + d, u + K d)/∂d²]_{d=0}`` (n·n·n, i-major);
    * ``H = P^{1/2}``, ``G = P^{-1/2}``, ``C = I − G Q G`` (so ``MᵀM = C − S``).

    Subclasses add ``steady``, the steady-state enclosure over y-boxes (closed form:
    :class:`TerminalFunctions`; Krawczyk: :class:`~.implicit.ImplicitMatrices`).

    Parameters
    ----------
    plant : Plant
        The plant.
    K : numpy.ndarray
        Shape (m, n): the gain.
    P : numpy.ndarray
        Shape (n, n): the terminal weight (positive definite).
    Q : numpy.ndarray
        Shape (n, n): the state weight of the stage cost.
    """

    steady: ClosedFormSteadyState | ImplicitSteadyState

    def __init__(self, plant: Plant, K: FloatArray, P: FloatArray, Q: FloatArray) -> None:
        n, m = plant.n, plant.m
        self.n, self.m, self.p = n, m, plant.p
        self.K = np.asarray(K, dtype=float)
        self.P = np.asarray(P, dtype=float)
        self.H, self.G = sqrt_factors(self.P)
        self.C = np.eye(n) - self.G @ np.asarray(Q, dtype=float) @ self.G
        Kd = ca.DM(self.K)
        w0 = ca.DM.zeros(plant.r)
        x, u = plant.x, plant.u
        d = ca.SX.sym("d", n)
        F = plant.f(x + d, u + ca.mtimes(Kd, d), w0)
        hs = [ca.substitute(ca.hessian(F[i], d)[0], d, ca.DM.zeros(n)) for i in range(n)]
        hvec = ca.vertcat(*[ca.vec(h) for h in hs])
        w = ca.vertcat(x, u)
        self.hess = IntervalEvaluator(ca.Function("hess_phi", [w], [ca.densify(hvec)]))
        # upper triangles of the n Hessians and their derivatives in w = (x, u)
        self.tri = [(i, a, b) for i in range(n) for a in range(n) for b in range(a, n)]
        htri = ca.vertcat(*[hs[i][a, b] for (i, a, b) in self.tri])
        self.fnom = IntervalEvaluator(ca.Function("f_nominal", [w], [plant.f(x, u, w0)]))
        self._htri, self._w = htri, w
        self.cache = BoxMemo()

    @functools.cached_property
    def dhess(self) -> IntervalEvaluator:
        """``w ↦ ∂(upper triangles of ∇²φ_j)/∂w`` (only the directional certificate needs
        it: built on first use, its size grows as n⁴)."""
        jt = ca.jacobian(self._htri, self._w)
        return IntervalEvaluator(ca.Function("dhess_phi", [self._w], [ca.densify(ca.vec(jt))]))

    @functools.cached_property
    def d2hess(self) -> IntervalEvaluator:
        """``w ↦ ∂²(upper triangles of ∇²φ_j)/∂w²`` (built on first use, size n⁵)."""
        jt = ca.vec(ca.jacobian(self._htri, self._w))
        d2 = ca.densify(ca.vec(ca.jacobian(jt, self._w)))
        return IntervalEvaluator(ca.Function("d2hess_phi", [self._w], [d2]))


class TerminalFunctions(StateFunctions):
    """SX ingredients of the terminal certificates for one (plant, K, P, Q), with their
    interval enclosures, through the spec's closed form (besides those of
    :class:`StateFunctions`):

    * ``ms``: ``y ↦ [vec M(y); vec S(y)]`` (2n²), natural ∩ mean-value over y-boxes;
    * ``xu``: ``y ↦ [x_s; u_s]`` (``steady``: the seam :class:`ClosedFormSteadyState`);
    * ``ehat``: ``(y, ξ; s) ↦ ê = P^{1/2}(φ(sGξ; y) − A_K sGξ)/s`` (n), with ``∂ê/∂(y, ξ)``.

    Parameters
    ----------
    plant : Plant
        Needs ``closed_form`` (raises ``ValueError`` with :data:`NO_CLOSED_FORM` without).
    K : numpy.ndarray
        Shape (m, n): the gain.
    P : numpy.ndarray
        Shape (n, n): the terminal weight (positive definite).
    Q : numpy.ndarray
        Shape (n, n): the state weight of the stage cost.
    """

    def __init__(self, plant: Plant, K: FloatArray, P: FloatArray, Q: FloatArray) -> None:
        sym = steady_state_expressions(plant)
        if sym is None:
            raise ValueError(NO_CLOSED_FORM)
        super().__init__(plant, K, P, Q)
        y, xs, us = sym
        n = self.n
        Kd, Hd, Gd = ca.DM(self.K), ca.DM(self.H), ca.DM(self.G)
        w0 = ca.DM.zeros(plant.r)
        fx, fu, _ = plant.jac(xs, us, w0)
        AK = fx + ca.mtimes(fu, Kd)
        M = ca.mtimes([Hd, AK, Gd])
        S = ca.DM(self.C) - ca.mtimes(M.T, M)
        self.ms = Taylor2(ca.vertcat(ca.vec(M), ca.vec(S)), y)
        self.ms_numeric = ca.Function("ms", [y], [ca.vec(M), ca.vec(S)])
        self.xu = Taylor2(ca.vertcat(xs, us), y)
        self.steady = ClosedFormSteadyState(self.xu)
        xi = ca.SX.sym("xi", n)
        s = ca.SX.sym("s")
        delta = s * ca.mtimes(Gd, xi)
        phi = plant.f(xs + delta, us + ca.mtimes(Kd, delta), w0) - xs
        ehat = ca.mtimes(Hd, phi - ca.mtimes(AK, delta)) / s
        self.ehat = MeanValue(ehat, ca.vertcat(y, xi), s)

    @classmethod
    def for_design(cls, design: Design, plant: Plant) -> TerminalFunctions:
        """The ingredients of a design: its ``gain.K``, ``gain.P`` and ``spec.Q``.

        Parameters
        ----------
        design : Design
            Needs ``gain``.
        plant : Plant
            Needs ``closed_form``.

        Returns
        -------
        TerminalFunctions
        """
        return cls(plant, design.gain.K, design.gain.P, design.spec.Q)

    def matrices(self, ylo: FloatArray, yhi: FloatArray) -> YBoxData:
        """Interval ``[M]``, ``[S]``, ``∂M/∂y`` and the bounds λ̄_b, μ_b on y-boxes.

        ``λ̄_b = min((‖M_c‖₂ + ‖ΔM‖₂)², corner bound)``, ``μ_b = max(λ_min(S_c) − ‖ΔS‖₂,
        corner bound)`` (Weyl; :meth:`_corner_bounds`).

        Parameters
        ----------
        ylo, yhi : numpy.ndarray
            Shape (N, p): the y-boxes.

        Returns
        -------
        YBoxData
        """
        n, p = self.n, self.p
        N = ylo.shape[0]
        ex = self.ms.expansion(ylo, yhi)
        glo, ghi, jlo, jhi = self.ms.enclose(ylo, yhi, ex)
        nn = n * n
        Mlo, Mhi, Slo, Shi = interval_ms(glo, ghi, n)
        dMlo = jlo[:, :nn, :].reshape(N, n, n, p).transpose(0, 2, 1, 3)
        dMhi = jhi[:, :nn, :].reshape(N, n, n, p).transpose(0, 2, 1, 3)
        lam, mu = weyl_lambda_mu(Mlo, Mhi, Slo, Shi)
        lam2, mu2 = self._corner_bounds(ex)
        d2M = ex.hm[:, :nn].reshape(N, n, n, p, p).transpose(0, 2, 1, 3, 4)
        return YBoxData(
            Mlo, Mhi, Slo, Shi, dMlo, dMhi, np.minimum(lam, lam2), np.maximum(mu, mu2), d2M
        )

    def lambda_mu(self, ylo: FloatArray, yhi: FloatArray) -> YBoxData:
        """The bounds λ̄_b, μ_b on y-boxes (``lam``, ``mu`` of :meth:`matrices`, which
        computes them with the rest).

        Parameters
        ----------
        ylo, yhi : numpy.ndarray
            Shape (N, p): the y-boxes.

        Returns
        -------
        YBoxData
        """
        return self.matrices(ylo, yhi)

    def _corner_bounds(self, ex: Expansion) -> tuple[FloatArray, FloatArray]:
        """λ̄_b, μ_b from the first-order expansion at the box centre plus its remainder.

        ``M(y) = A + Σ_k Δy_k B_k + R`` with ``A = M(y_c)``, ``B_k = ∂M/∂y_k(y_c)``,
        ``|R| ≤ ½ Σ_kl r_k r_l |∂²M/∂y_k∂y_l|``. ``t ↦ ‖A + Σ t_k B_k‖₂`` is convex and
        ``t ↦ λ_min(S_A + Σ t_k S_Bk)`` concave, so over the box of ``Δy`` the max / min
        is at one of the ``2^p`` corners. The enclosure radii of A, B and ‖R‖ are added
        (Weyl). Much tighter than ``‖M_c‖ + ‖ΔM‖`` when ``‖ΔM‖`` is mostly a rotation.
        """
        n, p = self.n, self.p
        N = ex.c.shape[0]
        nn = n * n
        r = ex.r
        corners = np.array(list(itertools.product([-1.0, 1.0], repeat=p)))  # (C, p)

        def parts(off: int) -> tuple[FloatArray, FloatArray, FloatArray]:
            A, Ar = mid_rad(ex.gclo[:, off : off + nn], ex.gchi[:, off : off + nn])
            B, Br = mid_rad(ex.dclo[:, off : off + nn, :], ex.dchi[:, off : off + nn, :])
            A = A.reshape(N, n, n).transpose(0, 2, 1)
            Ar = Ar.reshape(N, n, n).transpose(0, 2, 1)
            B = B.reshape(N, n, n, p).transpose(0, 2, 1, 3)
            Br = Br.reshape(N, n, n, p).transpose(0, 2, 1, 3)
            Hm = ex.hm[:, off : off + nn].reshape(N, n, n, p, p).transpose(0, 2, 1, 3, 4)
            rem = norm2_up(Ar)
            for k in range(p):
                rem = up(rem + up(r[:, k] * norm2_up(np.ascontiguousarray(Br[..., k]))))
            rr = r[:, None, None, :, None] * r[:, None, None, None, :]
            quad = sum_up(sum_up(up(Hm * rr), 4), 3)
            rem = up(rem + up(0.5 * norm2_up(quad)))
            mags = np.abs(A) + np.einsum("nijk,nk->nij", np.abs(B), r)
            rem = up(rem + 8 * UNIT_ROUNDOFF * np.sqrt((mags * mags).sum(axis=(1, 2))))
            Ts = A[:, None] + np.einsum("nijk,nk,ck->ncij", B, r, corners)
            return Ts.reshape(-1, n, n), rem, ex.ok

        Mt, remM, ok = parts(0)
        sig = norm2_up(Mt).reshape(N, -1).max(axis=1)
        lam = np.where(ok, up(up(sig + remM) ** 2), INF)
        St, remS, _ = parts(nn)
        lmin = lam_min_dn(St).reshape(N, -1).min(axis=1)
        mu = np.where(ok, down(lmin - remS), -INF)
        return np.where(np.isnan(lam), INF, lam), np.where(np.isnan(mu), -INF, mu)

    def numeric_lambda_mu(self, ys: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Floating-point ``‖M(y)‖₂²`` and ``λ_min(S(y))`` (samples: not certified).

        Parameters
        ----------
        ys : numpy.ndarray
            Shape (N, p): the points.

        Returns
        -------
        lam, mu : numpy.ndarray
            Shape (N,) each.
        """
        return lambda_mu_points(*self.ms_numeric(ys.T), self.n)


@dataclass(frozen=True, eq=False)
class YBoxData:
    """Per y-box interval data (N boxes): ``[M]``, ``[S]`` (N, n, n), ``[∂M/∂y]``
    (N, n, n, p), ``lam`` (N,) ≥ max ‖M‖₂², ``mu`` (N,) ≤ min λ_min(S), ``d2M``."""

    Mlo: FloatArray
    Mhi: FloatArray
    Slo: FloatArray
    Shi: FloatArray
    dMlo: FloatArray
    dMhi: FloatArray
    lam: FloatArray
    mu: FloatArray
    d2M: FloatArray  # (N, n, n, p, p) ≥ |∂²M/∂y_k∂y_l| (inf where M is not C² on the box)


def interval_ms(
    glo: FloatArray, ghi: FloatArray, n: int
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``[M]``, ``[S]`` (N, n, n) each from enclosures (N, 2n²) of ``[vec M; vec S]``
    (column-major vec: entry (i, j) at ``j n + i``); ``S`` is exactly symmetric, so the
    enclosures of ``S_ij`` and ``S_ji`` are intersected."""
    N, nn = glo.shape[0], n * n
    Mlo = glo[:, :nn].reshape(N, n, n).transpose(0, 2, 1)
    Mhi = ghi[:, :nn].reshape(N, n, n).transpose(0, 2, 1)
    Slo = glo[:, nn:].reshape(N, n, n).transpose(0, 2, 1)
    Shi = ghi[:, nn:].reshape(N, n, n).transpose(0, 2, 1)
    Slo = np.maximum(Slo, Slo.transpose(0, 2, 1))
    Shi = np.minimum(Shi, Shi.transpose(0, 2, 1))
    return Mlo, Mhi, Slo, Shi


def weyl_lambda_mu(
    Mlo: FloatArray, Mhi: FloatArray, Slo: FloatArray, Shi: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``λ̄_b = (‖M_c‖₂ + ‖ΔM‖₂)² ≥ max ‖M‖₂²`` and ``μ_b = λ_min(S_c) − ‖ΔS‖₂ ≤ min
    λ_min(S)`` over interval matrices (N, n, n) (Weyl), outward rounded; (N,) each."""
    Mc, Mr = mid_rad(Mlo, Mhi)
    Sc, Sr = mid_rad(Slo, Shi)
    lam = up(up(norm2_up(Mc) + norm2_up(Mr)) ** 2)
    mu = down(lam_min_dn(Sc) - norm2_up(Sr))
    return lam, mu


def lambda_mu_points(Mv: ca.DM, Sv: ca.DM, n: int) -> tuple[FloatArray, FloatArray]:
    """Floating-point ``‖M‖₂²`` and ``λ_min(S)`` (N,) each, from the mapped outputs
    ``vec M``, ``vec S`` (n², N) of N points (samples: not certified)."""
    M = np.asarray(Mv, dtype=float).T.reshape(-1, n, n).transpose(0, 2, 1)
    S = np.asarray(Sv, dtype=float).T.reshape(-1, n, n).transpose(0, 2, 1)
    lam = np.linalg.norm(M, 2, axis=(1, 2)) ** 2
    mu = np.linalg.eigvalsh(0.5 * (S + np.transpose(S, (0, 2, 1))))[:, 0]
    return lam, mu
