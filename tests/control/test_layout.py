"""Tests of rnmpct_cli.control.layout: the blocks of the decision vector, the constraints and
the wrapped solver call, checked against the NLP actually built (rnmpct_cli.control.ocp)."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
from conftest import paper_design

from rnmpct_cli.control.layout import Blocks, OcpLayout, shift_stages
from rnmpct_cli.control.ocp import OcpData, build_nlp


def test_blocks_are_contiguous_and_skip_empty_ones() -> None:
    b = Blocks.of(("a", 3), ("none", 0), ("b", 2), ("c", 1))
    assert b.size == 6
    assert (b["a"], b["b"], b["c"]) == (slice(0, 3), slice(3, 5), slice(5, 6))
    assert "none" not in b and "a" in b
    vec = b.pack(b=[[7.0], [8.0]], c=9.0)
    assert vec.tolist() == [0, 0, 0, 7, 8, 9]
    parts = b.split(vec)
    assert list(parts) == ["a", "b", "c"] and parts["b"].tolist() == [7, 8]
    parts["a"][:] = 1.0  # views, not copies
    assert vec[:3].tolist() == [1, 1, 1]
    with pytest.raises(KeyError):
        b.pack(none=1.0)


def test_shift_stages_moves_blocks_one_stage_earlier() -> None:
    a = np.arange(8.0)
    shift_stages(a[2:8], 3, last=np.array([-1.0, -2.0]))
    assert a.tolist() == [0, 1, 4, 5, 6, 7, -1, -2]
    shift_stages(a[2:8], 3)  # last block kept
    assert a.tolist() == [0, 1, 6, 7, -1, -2, -1, -2]


@pytest.fixture(scope="module")
def case():
    return paper_design()


@pytest.mark.parametrize("multiple", [False, True])
@pytest.mark.parametrize("closed_form", [True, False])
def test_layout_matches_the_nlp(case, multiple: bool, closed_form: bool) -> None:
    """Sizes and the bounds of every block of g and z are those of P_Np."""
    design, plant = case
    if not closed_form:
        plant = dataclasses.replace(plant, closed_form=None)
    data = OcpData.from_design(design)
    n, m, p, N, k = plant.n, plant.m, plant.p, data.N, data.A.shape[0]
    lay = OcpLayout.build(n, m, p, N, k, multiple=multiple, closed_form=closed_form)
    nlp = build_nlp(data, plant, lay)
    assert lay.z.size == nlp.problem["x"].numel() == nlp.lbx.size
    assert lay.g.size == nlp.problem["g"].numel() == nlp.lbg.size == nlp.ubg.size
    extra = 0 if closed_form else n + m
    assert lay.z.size == N * m + multiple * N * n + p + extra
    assert ("x_hat" in lay.z) is multiple and ("x_s" in lay.z) is not closed_form
    g = lay.g
    assert np.array_equal(nlp.lbg[g["inputs"]], data.u_lo[:N].reshape(-1))
    assert np.array_equal(nlp.ubg[g["inputs"]], data.u_hi[:N].reshape(-1))
    assert nlp.ubg[g["terminal"]].tolist() == [data.rho]
    assert np.array_equal(nlp.ubg[g["setpoints"]], data.b)
    assert np.isneginf(nlp.lbg[g["setpoints"]]).all()
    rows = nlp.ubg[lay.state_rows()].reshape(N, n)
    if multiple:  # the defects are equalities; the state bounds are on z
        assert not rows.any() and not nlp.lbg[lay.state_rows()].any()
        ub = nlp.ubx[lay.z["x_hat"]].reshape(N, n)
        assert np.array_equal(ub[:-1], data.x_hi[1:N]) and np.array_equal(ub[-1], data.x_max)
    else:
        assert np.array_equal(rows[:-1], data.x_hi[1:N]) and np.array_equal(rows[-1], data.x_max)
    assert np.array_equal(nlp.lbx[lay.z["y_s"]], data.vertices.min(axis=0))
    assert ("steady" in g) is not closed_form
    assert lay.out.size == 2 * lay.z.size + lay.g.size + n + 2 * m + 2 + (N + 1) * n
    assert lay.arg.size == 2 * lay.z.size + lay.g.size + n + p


def test_pack_places_a_plan(case) -> None:
    design, plant = case
    N, n, m, p = design.N, plant.n, plant.m, plant.p
    lay = OcpLayout.build(n, m, p, N, 4, multiple=True, closed_form=False)
    v = np.arange(N * m, dtype=float).reshape(N, m)
    xh = 100 + np.arange(N * n, dtype=float).reshape(N, n)
    z = lay.pack(v, xh, np.array([7.0, 8.0]), np.full(n, 3.0), np.full(m, 4.0))
    assert np.array_equal(z[lay.z["v"]].reshape(N, m), v)
    assert np.array_equal(z[lay.z["x_hat"]].reshape(N, n), xh)
    assert z[lay.z["y_s"]].tolist() == [7, 8]
    assert (z[lay.z["x_s"]] == 3).all() and (z[lay.z["u_s"]] == 4).all()
    single = OcpLayout.build(n, m, p, N, 4, multiple=False, closed_form=True)
    zs = single.pack(v, xh, np.array([7.0, 8.0]), np.full(n, 3.0), np.full(m, 4.0))
    assert zs.size == N * m + p and zs[-p:].tolist() == [7, 8]


def test_staged_layout_and_order_give_the_ocp_structure(case) -> None:
    """The staged formulation: y_s copied to every stage, and an order of variables and
    constraints in which each gap row couples stage j to stage j+1 only (HPIPM's form)."""
    design, plant = case
    data = OcpData.from_design(design)
    n, m, p, N, k = plant.n, plant.m, plant.p, data.N, data.A.shape[0]
    lay = OcpLayout.build(n, m, p, N, k, multiple=False, closed_form=True, staged=True)
    assert lay.multiple and lay.staged
    assert lay.z.size == N * (m + n + p) + p and lay.g.size == N * (n + m + p) + 1 + k
    nlp = build_nlp(data, plant, lay)
    assert nlp.problem["x"].numel() == lay.z.size and nlp.problem["g"].numel() == lay.g.size
    assert np.array_equal(np.sort(nlp.order_z), np.arange(lay.z.size))
    assert np.array_equal(np.sort(nlp.order_g), np.arange(lay.g.size))
    assert not nlp.lbg[lay.g["copies"]].any() and not nlp.ubg[lay.g["copies"]].any()
    # stage of every variable in solver order: y_s,0 and v_0 stage 0, then (x̂_j, y_s,j), v_j
    var_stage = np.concatenate(
        [np.zeros(p + m, int), np.repeat(np.arange(1, N), n + p + m), np.full(n + p, N)]
    )
    jac = ca.jacobian(
        nlp.problem["g"][nlp.order_g.tolist()], nlp.problem["x"][nlp.order_z.tolist()]
    )
    rows, cols = jac.sparsity().get_triplet()
    per_row: dict[int, set[int]] = {}
    for r, c in zip(rows, cols, strict=True):
        per_row.setdefault(r, set()).add(int(var_stage[c]))
    stages = [sorted(per_row[r]) for r in sorted(per_row)]
    assert all(s[-1] - s[0] <= 1 for s in stages)  # no row reaches beyond the next stage
    # the copies are y_s: packing a plan repeats y_s into every copy
    z = lay.pack(np.zeros((N, m)), np.zeros((N, n)), np.array([0.6, 0.7]), np.zeros(n), np.zeros(m))
    assert np.array_equal(z[lay.z["y_s_copies"]].reshape(N, p), np.tile([0.6, 0.7], (N, 1)))
