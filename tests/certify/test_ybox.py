"""The y-box certificate of Ass. 7.5 and eq. (rnmpct_lyap_ineq) (:mod:`rnmpct_cli.certify.ybox`):
its bounds against brute-force sampling of (y, ξ), on the reference four-tank design and on a
design of the six-tank cascade."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from certify_helpers import RNG_SEED, sqrt_factors

from rnmpct_cli.certify import TerminalFunctions, certify_linear, certify_terminal
from rnmpct_cli.certify.bnb import cover_boxes
from rnmpct_cli.certify.terminal import directional_budget, directional_item_bytes
from rnmpct_cli.certify.ybox import (
    DIRECTIONAL_MAX_VERTICES,
    TerminalMethod,
    box_betas,
    box_remainders,
    componentwise_margin,
    decrease_bound,
    directional_affordable,
    form_bounds,
    invariance_bound,
    weight_frames,
    weighted_margin,
    ybox_bounds,
    ybox_memory_bytes,
    ybox_search,
)
from rnmpct_cli.design.pipeline import design_all
from rnmpct_cli.design.types import terminal_inflation
from rnmpct_cli.model.plant import build_plant
from rnmpct_cli.model.spec import load_spec
from rnmpct_cli.sets.ellipsoid import rho_omega as omega_level

pytest_plugins = ["certify_fixtures"]

CASCADE6 = Path(__file__).resolve().parents[2] / "configs" / "cascade" / "cascade_n6.yaml"


@pytest.fixture(scope="module")
def cascade6():
    """A design of the six-tank cascade (about 5 s) and its plant."""
    spec = load_spec(CASCADE6)
    design, _ = design_all(spec)
    return design, build_plant(spec)


@pytest.fixture(scope="module")
def cascade6_reuse(cascade6):
    """Its terminal functions and λ̄, μ certificate, shared by the certificates below."""
    design, plant = cascade6
    fns = TerminalFunctions.for_design(design, plant)
    return {"functions": fns, "linear": certify_linear(design, plant, functions=fns)}


def _sampled(design, plant, ys, xis, s):
    """Exact (floating-point) ``‖v‖²``, ``(‖v‖² − ξᵀCξ)/‖ξ‖²``, ``‖ê‖/‖ξ‖²``, ``‖M‖₂²`` and
    ``λ_min(S)`` at the points ``(y, ξ)`` (N, p), (N, n), from the plant's own map and
    Jacobians (written independently of the certificate)."""
    K, P, Q = design.gain.K, design.gain.P, design.spec.Q
    H, G = sqrt_factors(P)
    n, N = plant.n, ys.shape[0]
    xs, us = plant.closed_form.map(N)(ys.T)
    xs, us = np.asarray(xs).T, np.asarray(us).T
    delta = s * xis @ G.T
    w0 = np.zeros((plant.r, N))
    xp = np.asarray(plant.f.map(N)((xs + delta).T, (us + delta @ K.T).T, w0)).T
    fx, fu, _ = plant.jac.map(N)(xs.T, us.T, w0)
    fx = np.asarray(fx).reshape(n, N, n).transpose(1, 0, 2)
    fu = np.asarray(fu).reshape(n, N, plant.m).transpose(1, 0, 2)
    AK = fx + fu @ K
    M = H[None] @ AK @ G[None]
    v = (xp - xs) @ H.T / s
    mxi = np.einsum("nij,nj->ni", M, xis)
    C = np.eye(n) - G @ Q @ G
    r2 = np.sum(xis * xis, axis=1)
    c = np.sum(v * v, axis=1)
    dec = (c - np.einsum("ni,ij,nj->n", xis, C, xis)) / r2
    ehat = np.linalg.norm(v - mxi, axis=1) / r2
    S = C[None] - np.transpose(M, (0, 2, 1)) @ M
    return c, dec, ehat, np.linalg.norm(M, 2, axis=(1, 2)) ** 2, np.linalg.eigvalsh(S)[:, 0]


def _points(lo, hi, n, k, rng):
    """``k`` points y uniform in the box and ξ in the unit ball, two thirds on its sphere
    (where the maxima are)."""
    ys = lo + (hi - lo) * rng.random((k, lo.size))
    xi = rng.standard_normal((k, n))
    xi /= np.linalg.norm(xi, axis=1, keepdims=True)
    rad = np.where(np.arange(k) % 3 == 0, rng.random(k) ** (1.0 / n), 1.0)
    return ys, xi * np.maximum(rad, 1e-3)[:, None]


@pytest.mark.parametrize("which", ["four_tank", "cascade6"])
def test_ybox_bounds_are_above_the_sampled_maxima(which, request):
    design, plant = request.getfixturevalue("ref" if which == "four_tank" else which)
    fns = TerminalFunctions.for_design(design, plant)
    rho = design.level.rho
    s = math.sqrt(omega_level(rho, terminal_inflation(design)))
    ylo, yhi = cover_boxes(design.setpoints.polytope, 3)
    mat = fns.matrices(ylo, yhi)
    beta = box_betas(fns, ylo, yhi, s)
    c_ub = invariance_bound(mat.lam, beta)
    m_lb = decrease_bound(mat.lam, mat.mu, beta)
    rng = np.random.default_rng(RNG_SEED)
    checked = 0
    for b in range(ylo.shape[0]):
        if not (np.isfinite(c_ub[b]) and np.isfinite(m_lb[b])):
            continue  # a box leaving the plant's domain bounds nothing (and claims nothing)
        ys, xis = _points(ylo[b], yhi[b], plant.n, 1500, rng)
        c, dec, ehat, lam, mu = _sampled(design, plant, ys, xis, s)
        ok = np.isfinite(c) & np.isfinite(dec)
        assert ok.sum() > 1000
        assert c[ok].max() <= c_ub[b]
        assert dec[ok].max() <= -m_lb[b]
        assert ehat[ok].max() <= 0.5 * beta[b]
        assert lam[ok].max() <= mat.lam[b] and mu[ok].min() >= mat.mu[b]
        checked += 1
    assert checked >= 4


def _sampled_parts(design, plant, ys, xis, s):
    """Exact (floating-point) ``M(y)`` (N, n, n), ``ê = v − Mξ`` (N, n), ``S(y)`` (N, n, n)
    and ``‖v‖²`` (N,) at the points, from the plant's own map and Jacobians."""
    K, P, Q = design.gain.K, design.gain.P, design.spec.Q
    H, G = sqrt_factors(P)
    n, N = plant.n, ys.shape[0]
    xs, us = plant.closed_form.map(N)(ys.T)
    xs, us = np.asarray(xs).T, np.asarray(us).T
    delta = s * xis @ G.T
    w0 = np.zeros((plant.r, N))
    xp = np.asarray(plant.f.map(N)((xs + delta).T, (us + delta @ K.T).T, w0)).T
    fx, fu, _ = plant.jac.map(N)(xs.T, us.T, w0)
    fx = np.asarray(fx).reshape(n, N, n).transpose(1, 0, 2)
    fu = np.asarray(fu).reshape(n, N, plant.m).transpose(1, 0, 2)
    M = H[None] @ (fx + fu @ K) @ G[None]
    v = (xp - xs) @ H.T / s
    e = v - np.einsum("nij,nj->ni", M, xis)
    C = np.eye(n) - G @ Q @ G
    S = C[None] - np.transpose(M, (0, 2, 1)) @ M
    return M, e, S, np.sum(v * v, axis=1)


@pytest.mark.parametrize("which", ["four_tank", "cascade6"])
def test_sign_keeping_bounds_are_above_the_sampled_values(which, request):
    """Each ingredient of the sign-keeping bound against brute force on many (y, ξ): the
    frames (``ξᵀWξ ≥ γ‖Z⁻¹ξ‖²`` with ``W = S`` and ``W = κ²I − MᵀM``, ``ν ≤ 1/‖Z‖``), the
    weighted remainders ``‖Z Mᵀê‖ ≤ b‖ξ‖²``, ``‖ê‖ ≤ ½β‖ξ‖²``, and the combined
    ``c_b ≥ max‖v‖²``, ``m_b``."""
    design, plant = request.getfixturevalue("ref" if which == "four_tank" else which)
    fns = TerminalFunctions.for_design(design, plant)
    rho = design.level.rho
    s = math.sqrt(omega_level(rho, terminal_inflation(design)))
    k2 = rho / (s * s)
    ylo, yhi = cover_boxes(design.setpoints.polytope, 8)
    pick = np.linspace(0, ylo.shape[0] - 1, 12).astype(int)  # boxes spread over Y_t
    ylo, yhi = ylo[pick], yhi[pick]
    mat = fns.matrices(ylo, yhi)
    fr = weight_frames(mat, fns.C, k2)
    rems = [box_remainders(fns, ylo, yhi, s, mat=mat, frames=fr)]
    c_ub, m_lb = ybox_bounds(fns, ylo, yhi, s, k2)
    rng = np.random.default_rng(RNG_SEED + 1)
    n, checked, gammas = plant.n, 0, 0
    for b in range(ylo.shape[0]):
        if not (np.isfinite(rems[0].beta[b]) and np.isfinite(rems[0].b[b]).all()):
            continue
        ys, xis = _points(ylo[b], yhi[b], n, 1500, rng)
        M, e, S, v2 = _sampled_parts(design, plant, ys, xis, s)
        ok = np.isfinite(e).all(axis=1)
        assert ok.sum() > 1000
        xi, e, M, S, v2 = xis[ok], e[ok], M[ok], S[ok], v2[ok]
        r2 = np.sum(xi * xi, axis=1)
        Mte = np.einsum("nij,ni->nj", M, e)  # Mᵀ ê
        W = (S, k2 * np.eye(n)[None] - np.transpose(M, (0, 2, 1)) @ M)
        for f in range(2):
            X = fr.Z[b, f]
            assert fr.nu[b, f] <= 1.0 / np.linalg.norm(X, 2)
            zi = np.linalg.solve(X.T, xi.T).T  # ζ = X⁻ᵀξ
            # ‖ξ‖² = ζᵀXXᵀζ ≤ Σ d_k ζ_k²
            assert (r2 <= np.sum(fr.d[b, f] * zi * zi, axis=1) * (1 + 1e-12)).all()
            if fr.gamma[b, f] > 0:
                quad = np.einsum("ni,nij,nj->n", xi, W[f], xi)
                assert (quad >= fr.gamma[b, f] * np.sum(zi * zi, axis=1) - 1e-12).all()
                gammas += 1
            for rem in rems:
                xme = Mte @ X.T  # X Mᵀ ê
                assert (np.linalg.norm(xme, axis=1) / r2).max() <= rem.b[b, f]
                assert (np.abs(xme) / r2[:, None] <= rem.bvec[b, f]).all()
        for rem in rems:
            assert (np.linalg.norm(e, axis=1) / r2).max() <= 0.5 * rem.beta[b]
        C = fns.C
        dec = (v2 - np.einsum("ni,ij,nj->n", xi, C, xi)) / r2
        assert v2.max() <= c_ub[b] and dec.max() <= -m_lb[b]
        checked += 1
    assert checked >= 4 and gammas >= 4


def test_form_bounds_against_sampled_symmetric_matrices():
    """``max |uᵀAu|`` over sampled symmetric matrices in the interval (and their
    eigenvectors) stays below :func:`form_bounds`, and the bound is no worse than either
    of its two forms."""
    rng = np.random.default_rng(RNG_SEED)
    n, k = 4, 3
    c = rng.standard_normal((2, k, n, n))
    c = 0.5 * (c + np.swapaxes(c, -1, -2))
    r = np.abs(rng.standard_normal((2, k, n, n))) * np.array([0.05, 1.0])[:, None, None, None]
    r = 0.5 * (r + np.swapaxes(r, -1, -2))
    lam = form_bounds(c, r)
    for _ in range(300):
        E = rng.uniform(-1, 1, (2, k, n, n))
        E = np.where(rng.random(E.shape) < 0.5, np.sign(E), E)
        E = np.triu(E) + np.swapaxes(np.triu(E, 1), -1, -2)  # symmetric, |E| ≤ 1
        ev = np.linalg.eigvalsh(c + r * E)
        assert (np.abs(ev).max(axis=-1) <= lam).all()
    ent = np.linalg.eigvalsh(np.abs(c) + r)[..., -1]
    weyl = np.abs(np.linalg.eigvalsh(c)).max(axis=-1) + np.linalg.eigvalsh(r)[..., -1]
    assert (lam <= np.minimum(ent, weyl) * (1 + 1e-8) + 1e-12).all()
    # a non-finite entry bounds nothing
    r[0, 0, 0, 0] = np.inf
    assert np.isinf(form_bounds(c, r)[0, 0])


def test_componentwise_margin_against_brute_force():
    """``−m ≥ max h(x) + ¼β²`` over ``Σ d_k x_k² ≥ 1`` (``h = −γ‖x‖² + 2 bᵀ|x|``) on random
    instances, sampled densely on and beyond the ellipsoid in 3 dimensions: the bound holds,
    is close to the sampled maximum (the multiplier is near the best), and is no worse than
    the Cauchy–Schwarz margin of the same data (``ν² = 1/max d``, ``b = ‖bvec‖``)."""
    rng = np.random.default_rng(RNG_SEED)
    N, n = 40, 3
    gamma = rng.uniform(0.5, 1.5, N)
    d = 1.0 / rng.uniform(0.02, 1.0, (N, n))
    bvec = rng.uniform(0.0, 0.1, (N, n)) * (rng.random((N, n)) < 0.8)
    beta = rng.uniform(0.0, 0.2, N)
    m = componentwise_margin(gamma, d, bvec, beta)
    u = rng.standard_normal((60_000, n))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    scale = np.where(np.arange(u.shape[0]) % 4 == 0, 1.0 + 2.0 * rng.random(u.shape[0]), 1.0)
    close = 0
    for i in range(N):
        x = u / np.sqrt(np.sum(d[i] * u * u, axis=1))[:, None] * scale[:, None]
        h = -gamma[i] * np.sum(x * x, axis=1) + 2.0 * np.abs(x) @ bvec[i]
        worst = h.max() + 0.25 * beta[i] ** 2
        assert worst <= -m[i]
        close += bool(-m[i] - worst <= 1e-3 * (1.0 + abs(worst)))
        nu = np.array([1.0 / math.sqrt(d[i].max())])
        b = np.array([np.linalg.norm(bvec[i])])
        old = weighted_margin(gamma[i : i + 1], nu, b, beta[i : i + 1])[0]
        assert m[i] >= old - 1e-12 * (1.0 + abs(old))
    assert close >= N - 2
    # unknown inputs bound nothing
    bad = componentwise_margin(
        np.array([-1.0, 1.0]), np.ones((2, n)), np.array([[0.1] * n, [np.inf] * n]), np.ones(2)
    )
    assert np.all(bad == -np.inf)


def test_too_large_or_too_small_rho_is_not_certified(cascade6, cascade6_reuse):
    """On the cascade the terminal conditions bind at the ends: at 20ρ part of Ω leaves the
    plant's domain (a tank level below zero: φ is undefined at sampled points), at ρ/100
    the inflation c of Ω breaks the invariance at sampled points. Neither level is
    certified, and the certified bound stays above the sampled values."""
    design, plant = cascade6
    c = terminal_inflation(design)
    rng = np.random.default_rng(RNG_SEED)
    ys = design.setpoints.polytope.interior_samples(200, seed=RNG_SEED)
    ys = np.repeat(ys, 20, axis=0)
    xi = rng.standard_normal((ys.shape[0], plant.n))
    xi /= np.linalg.norm(xi, axis=1, keepdims=True)
    rho = 20.0 * design.level.rho
    s = math.sqrt(omega_level(rho, c))
    v2, _, _, _, _ = _sampled(design, plant, ys, xi, s)
    assert np.isnan(v2).any()  # f(x_s + δ, ...) undefined at a sampled δ ∈ Ω
    cert = certify_terminal(design, plant, rho, **cascade6_reuse)
    assert cert is not None and cert.kind is TerminalMethod.YBOX
    assert not cert.invariance_certified and not cert.decrease_certified
    rho = 0.01 * design.level.rho
    s = math.sqrt(omega_level(rho, c))
    v2, _, _, _, _ = _sampled(design, plant, ys, xi, s)
    assert np.nanmax(v2) * s * s > rho  # f(Ω) ⊄ X_f at a sampled point
    cert = certify_terminal(design, plant, rho, **cascade6_reuse)
    assert cert is not None and not cert.invariance_certified
    assert cert.invariance_bound**2 >= np.nanmax(v2) * s * s


def test_cascade6_is_certified_at_its_design_level(cascade6, cascade6_reuse):
    """At the design ρ the y-box search alone certifies both conditions on the six-tank
    cascade (its bounds fail at the low vertex of chain A with Cauchy–Schwarz alone and with
    8 pieces of [0, ξ]), and the certified bounds stay on the safe side of brute force over
    Y_t's vertices and interior samples."""
    design, plant = cascade6
    rho = design.level.rho
    cert = certify_terminal(design, plant, rho, **cascade6_reuse)
    assert cert is not None and cert.kind is TerminalMethod.YBOX
    assert cert.invariance_certified and cert.decrease_certified and cert.converged
    assert cert.invariance_bound <= math.sqrt(rho) and cert.decrease_margin > 0
    poly = design.setpoints.polytope
    ys = np.vstack([poly.vertices, poly.interior_samples(100, seed=RNG_SEED)])
    ys = np.repeat(ys, 150, axis=0)
    rng = np.random.default_rng(RNG_SEED + 2)
    xi = rng.standard_normal((ys.shape[0], plant.n))
    xi /= np.linalg.norm(xi, axis=1, keepdims=True)
    s = math.sqrt(cert.rho_omega)
    v2, dec, _, _, _ = _sampled(design, plant, ys, xi, s)
    assert np.isfinite(v2).all()
    assert math.sqrt(v2.max()) * s <= cert.invariance_bound
    assert dec.max() <= -cert.decrease_margin


def test_rule_memory_and_determinism_on_the_cascade(cascade6, cascade6_reuse):
    design, plant = cascade6
    n, p, m = plant.n, plant.p, plant.m
    assert not directional_affordable(n, p) and directional_affordable(4, 2)
    assert 2 ** (4 + 2) <= DIRECTIONAL_MAX_VERTICES < 2 ** (6 + 2)
    # at 20ρ part of Ω leaves the plant's domain: the search ends after a few rounds
    runs = [certify_terminal(design, plant, 20 * design.level.rho, **cascade6_reuse) for _ in "ab"]
    a, b = runs
    assert a is not None and b is not None
    assert a.kind is TerminalMethod.YBOX and a.inner_radius == 1.0
    assert a.memory_bytes == ybox_memory_bytes(n, p, m) < 2**30
    assert a.n_boxes == a.ybox_boxes > 0
    # not certified there: the report says what the directional search would have needed
    assert not (a.invariance_certified and a.decrease_certified)
    assert a.open_boxes > 0
    assert a.directional_root_bytes == a.open_boxes * 2**n * directional_item_bytes(n, p)
    assert f"{a.open_boxes} y-boxes left open" in a.fallback_note
    keys = ("invariance_bound", "decrease_margin", "n_boxes", "unsettled", "converged")
    assert [getattr(a, k) for k in keys] == [getattr(b, k) for k in keys]
    # the directional budget is capped by its memory
    assert directional_budget(n, p) * directional_item_bytes(n, p) <= 2 * 2**30


def test_four_tank_boxes_go_to_the_directional_search(ref, linear):
    """On the four-tank the triangle inequality ``‖Mξ + ê‖ ≤ √λ̄_b + ½β_b`` fails on most
    y-boxes (the directional certificate exists for this): bounding the start boxes only
    (``bisect_boxes=False``, as when the directional fallback follows), those are left
    open, the others settle, and the margins stay below the sampled linear ones."""
    design, plant = ref
    fns = TerminalFunctions.for_design(design, plant)
    rho = design.level.rho
    rho_om = omega_level(rho, terminal_inflation(design))
    y0 = (linear.box_lo, linear.box_hi)
    res = ybox_search(
        fns, design.setpoints.polytope, math.sqrt(rho_om), rho / rho_om, y0, bisect_boxes=False
    )
    B = linear.box_lo.shape[0]
    assert res.n_boxes == B and not res.converged
    # the open boxes are start boxes; the others are settled, both conditions with margin
    assert B // 2 <= res.open_lo.shape[0] < B
    start = {row.tobytes() for row in linear.box_lo}
    assert all(row.tobytes() in start for row in res.open_lo)
    assert res.worst_c_ok <= rho / rho_om and res.worst_d_ok > 0
    assert res.worst_d <= linear.mu_sampled and res.worst_c >= linear.lambda_sampled
    assert directional_affordable(plant.n, plant.p)
