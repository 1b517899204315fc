"""Lipschitz tables against a brute-force finite-difference Jacobian on a dense sample."""

from __future__ import annotations

import numpy as np
import pytest

from rnmpct_cli.design.lipschitz import (
    compute_lipschitz,
    domain_box,
    jacobian_blocks,
    sample_points,
)


def _fd_blocks(plant, K: np.ndarray, Z: np.ndarray, h: float = 1e-7) -> np.ndarray:
    """|[f_x + f_u K, f_u, f_w]| by central differences at the rows of Z, max over rows."""
    n, m, r = plant.n, plant.m, plant.r

    def f(Zp: np.ndarray) -> np.ndarray:
        return plant.step_many(Zp[:, :n], Zp[:, n : n + m], Zp[:, n + m :])

    cols = []
    for j in range(n + m + r):
        Zp, Zm = Z.copy(), Z.copy()
        Zp[:, j] += h
        Zm[:, j] -= h
        cols.append((f(Zp) - f(Zm)) / (2 * h))
    J = np.stack(cols, axis=2)  # (N, n, n+m+r): [f_x, f_u, f_w]
    J[:, :, :n] = J[:, :, :n] + J[:, :, n : n + m] @ K  # chain rule of u = K x + c
    return np.abs(J).max(axis=0)


@pytest.fixture(scope="module")
def brute(plant, reference):
    lo, hi = domain_box(plant)
    # stay h inside the box so that the differences never leave it; the maxima lie on the
    # grid's vertices here (150k random points on top of grid 4 give the same table)
    Z, *_ = sample_points(lo + 1e-6, hi - 1e-6, grid=3, n_random=20_000, seed=2024)
    return _fd_blocks(plant, reference.gain.K, Z)


def test_reference_tables_bound_the_brute_force_maximum(reference, brute) -> None:
    lt = reference.lipschitz
    table = np.hstack([lt.L_x, lt.L_v, lt.L_w])
    # upper bounds: never below the sampled finite-difference maximum (FD error ~1e-8)
    assert np.all(table >= brute - 1e-7), np.argwhere(table < brute - 1e-7)
    # and not far above it: within 2 % where the entry is not negligible
    big = brute > 1e-3
    assert np.all(table[big] <= 1.02 * brute[big]), (table / np.maximum(brute, 1e-12))[big]


def test_structural_zeros_come_out_zero(reference, plant) -> None:
    lt = reference.lipschitz
    _, zero = jacobian_blocks(plant, reference.gain.K)
    # four-tank: tank 3 is fed only by pump B (and w2), tank 4 only by pump A (and w1)
    n = plant.n
    expected = np.zeros_like(zero)
    expected[2, n + 0] = expected[3, n + 1] = True
    expected[2, n + 2 + 0] = expected[3, n + 2 + 1] = True
    assert np.array_equal(zero, expected)
    assert np.all(np.hstack([lt.L_x, lt.L_v, lt.L_w])[zero] == 0.0)


def test_reference_tables_are_certified_within_one_percent(reference) -> None:
    lt = reference.lipschitz
    assert lt.method == "certified"
    assert lt.certified_converged.all()
    nz = lt.lower > 0
    assert np.all(lt.upper >= lt.lower)
    assert np.all(lt.upper[nz] <= 1.01 * lt.lower[nz] * (1 + 1e-12))


def test_sampled_method_inflates_by_its_margin(cheap_spec, plant, reference) -> None:
    opts = cheap_spec.design.lipschitz
    lt = compute_lipschitz(plant, reference.gain.K, opts, method="sampled")
    np.testing.assert_allclose(lt.upper, np.where(lt.structural_zero, 0, lt.lower * 1.01))
    assert lt.n_samples == lt.n_vertices + lt.n_grid + lt.n_random
    # every recorded argmax lies in the box and attains the recorded value
    lo, hi = domain_box(plant)
    fun, _ = jacobian_blocks(plant, reference.gain.K)
    n, cols = plant.n, plant.n + plant.m + plant.r
    for i in range(n):
        for j in range(cols):
            if lt.structural_zero[i, j]:
                continue
            z = lt.argmax[i, j]
            assert np.all(z >= lo) and np.all(z <= hi)
            val = abs(float(np.asarray(fun(z))[j * n + i, 0]))
            assert val == pytest.approx(lt.lower[i, j], rel=1e-12)


def test_paper_tables_are_below_the_true_supremum(plant) -> None:
    """The paper's printed L_x / L_w (for its K) are below the sup over X x U x W in places:
    the tool must show it. Brute force with the paper's K at 20 000 points."""
    from conftest import PAPER_K, PAPER_LW, PAPER_LX

    lo, hi = domain_box(plant)
    Z, *_ = sample_points(lo + 1e-6, hi - 1e-6, grid=2, n_random=20_000, seed=7)
    J = _fd_blocks(plant, PAPER_K, Z)
    below_x = PAPER_LX < J[:, :4] - 1e-6
    below_w = PAPER_LW < J[:, 6:] - 1e-6
    assert below_x[np.diag_indices(4)].any()  # e.g. the diagonal entries
    assert below_x.sum() + below_w.sum() >= 3


def test_an_unbounded_certified_entry_is_refused_by_name(plant) -> None:
    """A table with one infinite entry is an error naming it (never an inf table)."""
    from rnmpct_cli.design.lipschitz import unbounded_entries
    from rnmpct_cli.errors import DesignError, DesignFailure

    n, m, r = plant.n, plant.m, plant.r
    upper = np.ones((n, n + m + r))
    lower = 0.5 * upper
    unbounded_entries(plant, upper, lower, 10)  # finite: nothing to say
    upper[1, n] = np.inf  # d f_h2 / d (first input)
    with pytest.raises(DesignError) as info:
        unbounded_entries(plant, upper, lower, 123)
    assert info.value.reason is DesignFailure.LIPSCHITZ_UNBOUNDED
    msg = str(info.value)
    s = plant.spec
    assert f"1 of {upper.size} entries stay unbounded after 123 boxes" in msg
    assert f"L_v[{s.states[1].name}, {s.inputs[0].name}]" in msg and "sampled maximum 0.5" in msg
    assert "inf" not in msg and "nan" not in msg


# ---- certified tables that converge on smooth plants; a true pole refused by name ----

DATA = __import__("pathlib").Path(__file__).parents[1] / "data"


def _plant(name: str):
    from rnmpct_cli.model.plant import build_plant
    from rnmpct_cli.model.spec import load_spec

    return build_plant(load_spec(DATA / f"{name}.yaml"))


def _dense_grid_max(plant, K: np.ndarray, per_axis: int) -> np.ndarray:
    """Brute force: central differences of the discretised map on a dense grid of the box
    (its vertices included, 1e-6 inside so that the differences stay in the box)."""
    lo, hi = domain_box(plant)
    axes = [np.linspace(a + 1e-6, b - 1e-6, per_axis) for a, b in zip(lo, hi, strict=True)]
    Z = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, lo.size)
    return _fd_blocks(plant, K, Z)


@pytest.fixture(scope="module", params=["monod_chemostat", "sqrt_tanks"])
def smooth_case(request):
    plant = _plant(request.param)
    K = np.zeros((plant.m, plant.n))
    tables = compute_lipschitz(plant, K, plant.spec.design.lipschitz)
    return request.param, plant, K, tables


def test_certified_tables_of_smooth_plants_are_finite_and_within_1_percent(smooth_case) -> None:
    """A Monod law (pole -K_s outside the box) and square-root outflows (levels down to
    0.5 cm), both through the RK4 stages: every certified entry is finite, bounds the
    brute-force grid maximum and is within 1 % of it."""
    name, plant, K, tables = smooth_case
    grid = _dense_grid_max(plant, K, 22 if plant.n + plant.m + plant.r == 4 else 12)
    upper = tables.upper
    assert np.all(np.isfinite(upper)), name
    assert np.all(tables.certified_converged | tables.structural_zero), name
    assert np.all(upper >= grid - 1e-7), (name, upper - grid)
    big = grid > 1e-3
    assert np.all(upper[big] <= 1.01 * grid[big] * (1 + 2e-3)), (name, upper / grid)


def test_certified_tables_are_the_same_on_a_second_run(smooth_case) -> None:
    name, plant, K, tables = smooth_case
    if name != "sqrt_tanks":
        pytest.skip("one plant is enough (the search is deterministic)")
    again = compute_lipschitz(plant, K, plant.spec.design.lipschitz)
    assert np.array_equal(again.upper, tables.upper)
    assert again.certified_boxes == tables.certified_boxes


def test_a_true_pole_inside_the_box_is_refused_naming_entry_and_subexpression() -> None:
    """``u / (x - 1)`` with x in [0, 2]: no budget makes the table finite; the error names
    the entry and the division whose denominator interval contains 0."""
    from rnmpct_cli.errors import DesignError, DesignFailure

    plant = _plant("pole_inside")
    K = np.zeros((plant.m, plant.n))
    with pytest.raises(DesignError) as info:
        compute_lipschitz(plant, K, plant.spec.design.lipschitz)
    assert info.value.reason is DesignFailure.LIPSCHITZ_UNBOUNDED
    msg = str(info.value)
    assert "after 20000 boxes" in msg and "L_x[x, x]" in msg
    assert "reaches the pole of division" in msg or "reaches the pole of 1/x" in msg
    assert "-1)" in msg and "on the box x in [" in msg
    assert "nan" not in msg and "inf" not in msg
