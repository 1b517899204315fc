"""The y-forms of the directional terminal certificate without a closed form: the
enclosures :mod:`.directional` asks of ``y ↦ (x_s, u_s)``, ``y ↦ (M, S)`` and
``(y, ξ) ↦ ê``, built from the Krawczyk enclosures of the steady states (:mod:`.implicit`)
by the chain rule.

With ``z(y) = (x_s(y), u_s(y))`` the zero of the steady-state equations in the Krawczyk box
``Z_b`` of a y-box ``Y_b``: ``z(Y_b) ⊆ Z_b``, ``z'(Y_b) ⊆ [z']`` and ``|z''(Y_b)| ≤ |z''|``
(:meth:`~.implicit.ImplicitSteadyState.derivative`, :meth:`~.implicit.ImplicitSteadyState.
second_derivative`). A function ``q(z(y))`` is then enclosed by ``[q](Z_b)``, its
y-derivative by ``[∂q/∂z](Z_b) [z']`` and its second y-derivative in magnitude by
``|∂²q/∂z²| |z'| |z'| + |∂q/∂z| |z''|``. At a point y the box ``Z`` is the Krawczyk box of
the degenerate y-box (a few ulps wide), so the products keep the cancellations along the
steady-state manifold (``(f_z − [I 0]) z' = 0``) that an enclosure over a wide Z would lose.
Every operation is outward rounded (:mod:`.rounding`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .forms import MeanValue
from .interval import IntervalEvaluator
from .rounding import (
    INF,
    UNIT_ROUNDOFF,
    BoolArray,
    FloatArray,
    clean,
    imul,
    isum,
    up,
)

if TYPE_CHECKING:
    from ..model.plant import Plant
    from .implicit import ImplicitSteadyState


@dataclass(frozen=True, eq=False)
class Detailed:
    """What :meth:`~.interval.IntervalEvaluator.evaluate_flat_detailed` gives, for the
    chain-rule forms: ``lo``, ``hi`` (N, K) and the flags ``domain``, ``singular`` (N, K)."""

    lo: FloatArray
    hi: FloatArray
    domain: BoolArray
    singular: BoolArray


@dataclass(frozen=True, eq=False)
class SecondDerivatives:
    """The part of an expansion the directional certificate reads: ``hm`` (N, k, p, p)
    ``≥ |∂²(x_s, u_s)/∂y_k∂y_l|`` over the boxes."""

    hm: FloatArray


def chain(
    jlo: FloatArray, jhi: FloatArray, dlo: FloatArray, dhi: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``[∂q/∂z] [z']``: (N, K, k) times (N, k, p) → (N, K, p), outward rounded.

    Parameters
    ----------
    jlo, jhi : numpy.ndarray
        Shape (N, K, k): ``∂q/∂z``.
    dlo, dhi : numpy.ndarray
        Shape (N, k, p): ``dz/dy``.

    Returns
    -------
    lo, hi : numpy.ndarray
        Shape (N, K, p).
    """
    plo, phi = imul(jlo[..., None], jhi[..., None], dlo[:, None], dhi[:, None])
    lo, hi = isum(plo, phi, axis=2)
    bad = np.isnan(lo) | np.isnan(hi)
    return np.where(bad, -INF, lo), np.where(bad, INF, hi)


def chain2_mag(hmag: FloatArray, jmag: FloatArray, d1: FloatArray, d2: FloatArray) -> FloatArray:
    """``|∂²q/∂y_k∂y_l| ≤ Σ_ab |q_ab| |z'_ak| |z'_bl| + Σ_a |q_a| |z''_akl|``, (N, K, p, p).

    Parameters
    ----------
    hmag : numpy.ndarray
        Shape (N, K, k, k): ``≥ |∂²q/∂z²|``.
    jmag : numpy.ndarray
        Shape (N, K, k): ``≥ |∂q/∂z|``.
    d1 : numpy.ndarray
        Shape (N, k, p): ``≥ |z'|``.
    d2 : numpy.ndarray
        Shape (N, k, p, p): ``≥ |z''|``.

    Returns
    -------
    numpy.ndarray
        Shape (N, K, p, p); ``inf`` where an input is unbounded.
    """
    k = d1.shape[1]
    grow = 1.0 + 4.0 * (2 * k + 2) * UNIT_ROUNDOFF
    with np.errstate(invalid="ignore"):
        a = np.einsum("neab,nak,nbl->nekl", hmag, d1, d1)
        b = np.einsum("nea,nakl->nekl", jmag, d2)
        out = up((a + b) * grow)
    return np.where(np.isnan(out), INF, out)


class ImplicitXU:
    """``y ↦ (x_s, u_s)`` over y-boxes from the Krawczyk enclosures (the ``xu`` of
    :class:`~.functions.TerminalFunctions`, without a closed form).

    Parameters
    ----------
    steady : ImplicitSteadyState
        The enclosures of the steady states.
    """

    def __init__(self, steady: ImplicitSteadyState) -> None:
        self.steady = steady

    def enclose(
        self, lo: FloatArray, hi: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Enclosures of ``z`` (N, k) and ``dz/dy`` (N, k, p) over the y-boxes (N, p).

        Parameters
        ----------
        lo, hi : numpy.ndarray
            Shape (N, p): the y-boxes.

        Returns
        -------
        zlo, zhi, jlo, jhi : numpy.ndarray
        """
        zlo, zhi = self.steady.box(lo, hi)
        jlo, jhi = self.steady.derivative(lo, hi)
        return zlo, zhi, jlo, jhi

    def expansion(self, lo: FloatArray, hi: FloatArray) -> SecondDerivatives:
        """``|z''|`` over the y-boxes (N, p).

        Parameters
        ----------
        lo, hi : numpy.ndarray
            Shape (N, p): the y-boxes.

        Returns
        -------
        SecondDerivatives
        """
        return SecondDerivatives(self.steady.second_derivative(lo, hi))

    def point(self, ys: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Enclosures of ``z`` at the points ``ys`` (N, p); (N, k) each.

        Parameters
        ----------
        ys : numpy.ndarray
            Shape (N, p): the points.

        Returns
        -------
        lo, hi : numpy.ndarray
        """
        return self.steady.box(ys, ys)


class _MSGrad:
    """``y ↦ [vec M; vec S; vec ∂/∂y]`` at points, as ``ms.grad`` of the closed form."""

    def __init__(self, ms: ImplicitMS) -> None:
        self.ms = ms

    def evaluate_flat_detailed(self, lo: FloatArray, hi: FloatArray) -> Detailed:
        """Enclosures at the points ``lo`` (= ``hi``, N, p): the values (N, K), then the
        y-derivatives column-major (N, K p).

        Parameters
        ----------
        lo, hi : numpy.ndarray
            Shape (N, p): degenerate boxes (points).

        Returns
        -------
        Detailed
        """
        N = lo.shape[0]
        glo, ghi, jlo, jhi = self.ms.enclose_z(lo, hi)
        dlo, dhi = self.ms.steady.derivative(lo, hi)
        ylo, yhi = chain(jlo, jhi, dlo, dhi)  # (N, K, p)
        out_lo = np.hstack([glo, ylo.transpose(0, 2, 1).reshape(N, -1)])
        out_hi = np.hstack([ghi, yhi.transpose(0, 2, 1).reshape(N, -1)])
        bad = ~(np.isfinite(out_lo) & np.isfinite(out_hi))
        return Detailed(out_lo, out_hi, bad, np.zeros_like(bad))


class ImplicitMS:
    """``y ↦ [vec M(y); vec S(y)]`` (K = 2n²) at points and its y-derivatives, as the
    ``ms`` of :class:`~.functions.TerminalFunctions`, over the Krawczyk enclosures.

    Parameters
    ----------
    ms_z : MeanValue
        ``z ↦ [vec M; vec S]``.
    steady : ImplicitSteadyState
        The enclosures of the steady states.
    """

    def __init__(self, ms_z: MeanValue, steady: ImplicitSteadyState) -> None:
        self.ms_z = ms_z
        self.steady = steady
        self.grad = _MSGrad(self)

    def enclose_z(
        self, lo: FloatArray, hi: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """``[vec M; vec S]`` (N, K) and its z-Jacobian (N, K, k) over the Krawczyk boxes
        of the y-boxes (N, p) (``±inf`` where not enclosed).

        Parameters
        ----------
        lo, hi : numpy.ndarray
            Shape (N, p): the y-boxes.

        Returns
        -------
        glo, ghi, jlo, jhi : numpy.ndarray
        """
        zlo, zhi = self.steady.box(lo, hi)
        ok = np.isfinite(zlo).all(axis=1) & np.isfinite(zhi).all(axis=1)
        a, b = np.where(ok[:, None], zlo, 0.0), np.where(ok[:, None], zhi, 0.0)
        glo, ghi, jlo, jhi = self.ms_z.enclose(a, b)
        o2, o3 = ok[:, None], ok[:, None, None]
        return (
            np.where(o2, glo, -INF),
            np.where(o2, ghi, INF),
            np.where(o3, jlo, -INF),
            np.where(o3, jhi, INF),
        )

    def point(self, ys: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Enclosures of ``[vec M; vec S]`` at the points ``ys`` (N, p); (N, K) each.

        Parameters
        ----------
        ys : numpy.ndarray
            Shape (N, p): the points.

        Returns
        -------
        lo, hi : numpy.ndarray
        """
        glo, ghi, _, _ = self.enclose_z(ys, ys)
        return glo, ghi


class _EhatWithJac:
    """``(y, ξ, s) ↦ [ê; vec ∂ê/∂(y, ξ)]`` at points, as ``ehat.with_jac``."""

    def __init__(self, ehat: ImplicitEhat) -> None:
        self.ehat = ehat

    def evaluate_flat_detailed(self, lo: FloatArray, hi: FloatArray) -> Detailed:
        """Enclosures at the points ``lo`` (= ``hi``, N, p + n + 1: ``y``, ``ξ``, ``s``):
        ``ê`` (N, n), then ``∂ê/∂(y, ξ)`` column-major (N, n (p + n)).

        Parameters
        ----------
        lo, hi : numpy.ndarray
            Shape (N, p + n + 1): degenerate boxes (points).

        Returns
        -------
        Detailed
        """
        e = self.ehat
        p, n = e.p, e.n
        N = lo.shape[0]
        flo, fhi, jlo, jhi = e.enclose(lo[:, : p + n], hi[:, : p + n], hi[0, p + n :])
        out_lo = np.hstack([flo, jlo.transpose(0, 2, 1).reshape(N, -1)])
        out_hi = np.hstack([fhi, jhi.transpose(0, 2, 1).reshape(N, -1)])
        bad = ~(np.isfinite(out_lo) & np.isfinite(out_hi))
        return Detailed(out_lo, out_hi, bad, np.zeros_like(bad))


class ImplicitEhat:
    """``(y, ξ; s) ↦ ê = P^{1/2}(φ(sGξ; y) − A_K(y) sGξ)/s`` over boxes, as the ``ehat`` of
    :class:`~.functions.TerminalFunctions`: ``ê`` as a function of ``(z, ξ)`` (natural ∩
    mean-value) over the Krawczyk box of the y-box, its y-derivative by the chain rule.

    Parameters
    ----------
    ehat_z : MeanValue
        ``(z, ξ; s) ↦ ê``.
    steady : ImplicitSteadyState
        The enclosures of the steady states.
    n, p : int
        State and output dimensions.
    """

    def __init__(self, ehat_z: MeanValue, steady: ImplicitSteadyState, n: int, p: int) -> None:
        self.ehat_z = ehat_z
        self.steady = steady
        self.n, self.p = n, p
        self.with_jac = _EhatWithJac(self)

    def enclose(
        self, lo: FloatArray, hi: FloatArray, q: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Enclosures over boxes of ``(y, ξ)`` (N, p + n) at ``s = q[0]``.

        Parameters
        ----------
        lo, hi : numpy.ndarray
            Shape (N, p + n): the boxes.
        q : numpy.ndarray
            Shape (1,): ``s``.

        Returns
        -------
        glo, ghi : numpy.ndarray
            Shape (N, n): ``ê`` (``±inf`` where a box is not enclosed).
        jlo, jhi : numpy.ndarray
            Shape (N, n, p + n): ``∂ê/∂(y, ξ)``.
        """
        p = self.p
        ylo, yhi = lo[:, :p], hi[:, :p]
        zlo, zhi = self.steady.box(ylo, yhi)
        dlo, dhi = self.steady.derivative(ylo, yhi)
        ok = np.isfinite(zlo).all(axis=1) & np.isfinite(zhi).all(axis=1)
        a = np.hstack([np.where(ok[:, None], zlo, 0.0), lo[:, p:]])
        b = np.hstack([np.where(ok[:, None], zhi, 0.0), hi[:, p:]])
        glo, ghi, jlo, jhi = self.ehat_z.enclose(a, b, q)
        k = zlo.shape[1]
        jylo, jyhi = chain(jlo[:, :, :k], jhi[:, :, :k], dlo, dhi)
        outlo = np.concatenate([jylo, jlo[:, :, k:]], axis=2)
        outhi = np.concatenate([jyhi, jhi[:, :, k:]], axis=2)
        outlo, outhi = clean(outlo, outhi)
        o2, o3 = ok[:, None], ok[:, None, None]
        return (
            np.where(o2, glo, -INF),
            np.where(o2, ghi, INF),
            np.where(o3, outlo, -INF),
            np.where(o3, outhi, INF),
        )


def ehat_expression(
    plant: Plant, K: FloatArray, H: FloatArray, G: FloatArray
) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """``ê(z, ξ; s) = H(f(x + sGξ, u + sKGξ, 0) − x − A_K(z) sGξ)/s`` with ``z = (x, u)``.

    Parameters
    ----------
    plant : Plant
        The plant.
    K : numpy.ndarray
        Shape (m, n): the gain.
    H, G : numpy.ndarray
        Shape (n, n): ``P^{1/2}`` and ``P^{-1/2}``.

    Returns
    -------
    tuple of casadi.SX
        ``ê`` (n,), the symbols ``z`` (n+m,), ``ξ`` (n,) and ``s``.
    """
    n = plant.n
    z = ca.SX.sym("z", n + plant.m)
    xi = ca.SX.sym("xi", n)
    s = ca.SX.sym("s")
    Kd, Hd, Gd = ca.DM(K), ca.DM(H), ca.DM(G)
    w0 = ca.DM.zeros(plant.r)
    x, u = z[:n], z[n:]
    fx, fu, _ = plant.jac(x, u, w0)
    AK = fx + ca.mtimes(fu, Kd)
    delta = s * ca.mtimes(Gd, xi)
    phi = plant.f(x + delta, u + ca.mtimes(Kd, delta), w0) - x
    ehat = ca.mtimes(Hd, phi - ca.mtimes(AK, delta)) / s
    return ehat, z, xi, s


def hessian_evaluator(expr: ca.SX, z: ca.SX) -> IntervalEvaluator:
    """Interval evaluator of the Hessians ``∂²q_e/∂z²`` of the entries of ``expr``, stacked
    ``(K k², )`` (each column-major).

    Parameters
    ----------
    expr : casadi.SX
        The expression q (K entries, column-major).
    z : casadi.SX
        Its variable (k entries).

    Returns
    -------
    IntervalEvaluator
    """
    q = ca.vec(expr)
    hs = [ca.vec(ca.hessian(q[e], z)[0]) for e in range(int(q.numel()))]
    return IntervalEvaluator(ca.Function("hess_q", [z], [ca.densify(ca.vertcat(*hs))]))
