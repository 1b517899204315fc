"""rnmpct_cli.certify.directional helpers."""

from __future__ import annotations

import numpy as np
import pytest

from rnmpct_cli.certify.directional import unique_rows


@pytest.mark.parametrize(
    ("n", "k", "distinct"), [(0, 3, 1), (1, 2, 1), (5000, 2, 40), (3000, 6, 2500)]
)
def test_unique_rows_is_numpy_unique_along_rows(n: int, k: int, distinct: int) -> None:
    rng = np.random.default_rng(n + k)
    base = rng.choice([-1.5, 0.0, 0.25, 1.0, 3.0], size=(distinct, k)) + rng.integers(
        0, 3, (distinct, 1)
    )
    a = base[rng.integers(0, distinct, n)]
    rows, inv = unique_rows(a)
    want_rows, want_inv = np.unique(a, axis=0, return_inverse=True)
    assert rows.shape == want_rows.shape
    assert np.array_equal(rows, want_rows)
    assert np.array_equal(inv, want_inv.reshape(-1))
    assert np.array_equal(rows[inv], a)
    # on a strided (non-contiguous) view too
    rows2, inv2 = unique_rows(np.hstack([a, a])[:, ::2])
    assert np.array_equal(rows2[inv2], np.hstack([a, a])[:, ::2])
