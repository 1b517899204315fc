"""Tests of rnmpct_cli.control.projection: NNLS and the T-weighted projection on Y_t,
against independent computations (scipy's NNLS, the enumeration of every active set)."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import nnls as scipy_nnls

from rnmpct_cli.control import project_to_polytope
from rnmpct_cli.control.projection import nnls

REFERENCE = Path(__file__).resolve().parents[2] / "artifacts" / "four_tank.h5"


def test_nnls_matches_scipy_on_random_problems() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        m, k = int(rng.integers(2, 9)), int(rng.integers(1, 25))
        E, f = rng.normal(size=(m, k)), rng.normal(size=m)
        w = nnls(E, f)
        assert (w >= 0).all()
        ours, theirs = np.linalg.norm(E @ w - f), np.linalg.norm(E @ scipy_nnls(E, f)[0] - f)
        assert ours <= theirs + 1e-10 * (1.0 + np.linalg.norm(f))


def _best_by_enumeration(A: np.ndarray, b: np.ndarray, T: np.ndarray, y: np.ndarray):
    """The projection by brute force: ``y`` when it is inside (None), else the KKT point of
    every set of at most p rows taken as equalities, the feasible one of least cost (the
    optimum has such an active set)."""
    p = y.size
    if (A @ y <= b).all():
        return None, 0.0
    Ti = np.linalg.inv(T)
    best, best_cost = None, np.inf
    for size in range(1, p + 1):
        for rows in itertools.combinations(range(A.shape[0]), size):
            Aa = A[list(rows)]
            try:
                lam = np.linalg.solve(Aa @ Ti @ Aa.T, Aa @ y - b[list(rows)])
            except np.linalg.LinAlgError:
                continue
            z = y - Ti @ Aa.T @ lam
            scale = np.abs(b).max() + np.abs(A).max() * np.abs(z).max()
            if (A @ z - b <= 1e-9 * scale).all():
                cost = (z - y) @ T @ (z - y)
                if cost < best_cost:
                    best, best_cost = z, cost
    return best, best_cost


def test_projection_is_the_enumerated_optimum_on_badly_scaled_polytopes() -> None:
    """Outputs whose scales differ by up to 10^6 (as temperatures and concentrations do):
    the result is feasible to round-off and its cost that of the best active set."""
    rng = np.random.default_rng(1)
    for _ in range(60):
        p = int(rng.integers(1, 4))
        k = int(rng.integers(p + 1, 9))
        A0, c = rng.normal(size=(k, p)), rng.normal(size=p)
        b = A0 @ c + rng.uniform(0.1, 2.0, size=k)
        M = rng.normal(size=(p, p))
        sc = 10.0 ** rng.uniform(-3, 3, size=p)
        A, T = A0 / sc, (M @ M.T + 0.1 * np.eye(p)) / np.outer(sc, sc)
        for y in c * sc + rng.normal(size=(4, p)) * 3 * sc:
            z = project_to_polytope(A, b, T, y)
            assert (A @ z - b <= 1e-12 * (1.0 + np.abs(b).max())).all()
            ref, ref_cost = _best_by_enumeration(A, b, T, y)
            if ref is None:  # y inside: the identity
                assert np.array_equal(z, y)
                continue
            cost = (z - y) @ T @ (z - y)
            assert cost <= ref_cost * (1.0 + 1e-9) + 1e-300
            assert np.allclose(z / sc, ref / sc, rtol=0, atol=1e-7)


def test_an_empty_polytope_is_refused() -> None:
    A = np.array([[1.0], [-1.0]])
    b = np.array([-1.0, -1.0])  # z <= -1 and z >= 1
    with pytest.raises(ValueError, match="empty"):
        project_to_polytope(A, b, np.eye(1), np.array([0.0]))


def test_the_online_controller_never_imports_scipy() -> None:
    """``import rnmpct_cli``, the CLI module, loading an artifact, a controller's cold
    start and a projection from outside Y_t run without scipy (its import is about half a
    second of every ``rnmpct simulate`` and of every process a sweep starts)."""
    code = textwrap.dedent(
        f"""
        import json
        import sys
        import rnmpct_cli as rn
        import rnmpct_cli.cli
        from rnmpct_cli.control import project_to_polytope
        from rnmpct_cli.sim.scenarios import spec_schedule
        d = rn.load_design({str(REFERENCE)!r})
        ctrl = rn.TrackingMPC(d)
        y_t = spec_schedule(d.spec)
        for _ in range(2):
            ctrl.step(d.spec.scenario.x0, y_t[0])
        poly = d.setpoints.polytope
        z = project_to_polytope(poly.A, poly.b, d.spec.T, poly.vertices.max(axis=0) + 1.0)
        assert (poly.A @ z <= poly.b + 1e-12).all()
        print(json.dumps(sorted(m for m in sys.modules if m.startswith("scipy."))))
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300
    )
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert not [m for m in loaded if m.split(".")[1] in ("optimize", "spatial", "special")]
