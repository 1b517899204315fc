"""Affine-arithmetic enclosures against dense sampling (soundness) and their convergence."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from rnmpct_cli.certify.affine import AffineEvaluator
from rnmpct_cli.certify.interval import IntervalEvaluator


def _rk4_haldane() -> tuple[ca.SX, ca.SX]:
    """One RK4 step of a Haldane-law substrate balance: the rate recurs through four
    stages, the dependency problem of natural interval extension."""
    z = ca.SX.sym("z", 3)
    x, s, d = z[0], z[1], z[2]

    def rhs(s_: ca.SX) -> ca.SX:
        return d * (20.0 - s_) - 0.48 * s_ / (1.2 + s_ + s_**2 / 22.0) * x / 0.4

    h = 0.25
    k1 = rhs(s)
    k2 = rhs(s + h / 2 * k1)
    k3 = rhs(s + h / 2 * k2)
    k4 = rhs(s + h * k3)
    return z, s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


@pytest.fixture(scope="module")
def functions() -> tuple[ca.Function, list[str]]:
    z = ca.SX.sym("z", 3)
    x, y, w = z[0], z[1], z[2]
    zr, step = _rk4_haldane()
    step = ca.substitute(step, zr, z)
    exprs = [
        ca.sqrt(x + 2) * ca.exp(y) / (1 + x * x),
        ca.log(x + 3) - ca.sin(y) * ca.cos(w),
        ca.tanh(x * y) + ca.atan(w) + x**3 - y**5 / (2 + w),
        0.48 * y / (1.2 + y + y**2 / 22) * (1 - w / 50),
        x * y - y * x + 1 / (4 + w),
        step,
        ca.gradient(step, z)[1],
    ]
    return ca.Function("f", [z], [ca.vertcat(*exprs)]), [str(e)[:30] for e in exprs]


def _sampled_range(f: ca.Function, lo: np.ndarray, hi: np.ndarray, rng: np.random.Generator):
    n, d = lo.shape
    corners = np.array(np.meshgrid(*[[0.0, 1.0]] * d, indexing="ij")).reshape(d, -1).T
    t = np.concatenate([rng.random((n, 300, d)), np.broadcast_to(corners, (n, *corners.shape))], 1)
    pts = lo[:, None, :] + t * (hi - lo)[:, None, :]
    v = np.array(f(pts.reshape(-1, d).T)).reshape(f.size1_out(0), n, -1)
    return v.min(axis=2).T, v.max(axis=2).T


@pytest.mark.parametrize("width", [2.0, 0.3, 0.02])
def test_affine_enclosures_contain_every_sample_and_lie_inside_the_natural_ones(
    functions, width
) -> None:
    f, _ = functions
    rng = np.random.default_rng(11)
    lo = np.column_stack(
        [rng.uniform(0.5, 1.5, 200), rng.uniform(1.0, 8.0, 200), rng.uniform(0.0, 0.3, 200)]
    )
    hi = lo + width * np.array([1.0, 2.0, 0.1])
    aff = AffineEvaluator(f).evaluate_flat_detailed(lo, hi)
    nat = IntervalEvaluator(f).evaluate_flat_detailed(lo, hi)
    vmin, vmax = _sampled_range(f, lo, hi, rng)
    ok = ~aff.domain.any(axis=1)
    assert ok.all()
    assert np.all(aff.lo <= vmin) and np.all(aff.hi >= vmax)
    assert np.all(aff.lo >= nat.lo) and np.all(aff.hi <= nat.hi)


def test_affine_excess_width_is_second_order_where_natural_is_first_order(functions) -> None:
    """On the RK4 step and its derivative the natural enclosure's excess width shrinks
    like the box width, the affine one like its square."""
    f, _ = functions
    rng = np.random.default_rng(3)
    c = np.column_stack(
        [rng.uniform(3.0, 7.0, 50), rng.uniform(2.0, 10.0, 50), rng.uniform(0.05, 0.3, 50)]
    )
    excess = {}
    for w in (0.04, 0.004):
        lo, hi = c - w * np.array([1.0, 1.0, 0.01]), c + w * np.array([1.0, 1.0, 0.01])
        vmin, vmax = _sampled_range(f, lo, hi, rng)
        a = AffineEvaluator(f).evaluate_flat_detailed(lo, hi)
        n = IntervalEvaluator(f).evaluate_flat_detailed(lo, hi)
        cols = [5, 6]
        excess[w] = (
            np.median(((a.hi - a.lo) - (vmax - vmin))[:, cols], axis=0),
            np.median(((n.hi - n.lo) - (vmax - vmin))[:, cols], axis=0),
        )
    ratio_aff = excess[0.004][0] / excess[0.04][0]
    ratio_nat = excess[0.004][1] / excess[0.04][1]
    assert np.all(ratio_nat > 0.05)  # first order: about 0.1
    assert np.all(ratio_aff < 0.03)  # second order: about 0.01


def test_affine_keeps_a_denominator_away_from_its_pole() -> None:
    """``1/(x² − 2x + 1.6)`` on x in [0.5, 1.5]: the natural denominator is [-1.15, 2.85]
    (a pole); the affine one is 0.6 ± 0.5, so the result is finite and not flagged and
    contains the true range [1/0.85, 1/0.6]."""
    z = ca.SX.sym("z", 1)
    f = ca.Function("f", [z], [1 / (z[0] ** 2 - 2 * z[0] + 1.6)])
    lo, hi = np.array([[0.5]]), np.array([[1.5]])
    nat = IntervalEvaluator(f).evaluate_flat_detailed(lo, hi)
    aff = AffineEvaluator(f).evaluate_flat_detailed(lo, hi)
    assert nat.singular[0, 0] and not np.isfinite(nat.hi[0, 0])
    assert not aff.singular[0, 0] and not aff.domain[0, 0]
    assert aff.lo[0, 0] <= 1 / 0.85 and 1 / 0.6 <= aff.hi[0, 0] <= 10.0 + 1e-9
