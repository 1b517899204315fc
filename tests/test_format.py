"""The number formatter of everything rnmpct prints (rnmpct_cli._format)."""

from __future__ import annotations

import numpy as np
import pytest

from rnmpct_cli._format import index_text, number_text, vector_text


@pytest.mark.parametrize(
    ("value", "spec", "text"),
    [
        (np.int64(0), ".4g", "0"),
        (np.int64(-3), ".4g", "-3"),
        (7, ".4g", "7"),
        (np.int32(5), ".2f", "5.00"),
        (-0.0, ".4g", "0"),
        (np.float64(-0.0), ".4g", "0"),
        (-1e-7, ".4f", "0.0000"),  # rounds to zero: no sign
        (-4e-6, ".5f", "0.00000"),
        (-0.00004, ".3g", "-4e-05"),  # not zero: the sign stays
        (-0.5, ".4f", "-0.5000"),
        (-1e-300, ".2e", "-1.00e-300"),
        (-1e-320, ".2e", "-1.00e-320"),  # subnormal, still non-zero
        (0.257778, ".6g", "0.257778"),
        (np.float32(0.25), ".4g", "0.25"),
        (float("nan"), ".4g", "nan"),
        (float("-inf"), ".4g", "-inf"),
        (np.bool_(True), ".4g", "True"),
        (1e-12, ".4g", "1e-12"),
    ],
)
def test_number_text(value, spec: str, text: str) -> None:
    assert number_text(value, spec) == text


def test_number_text_matches_format_except_the_sign_of_zero() -> None:
    rng = np.random.default_rng(0)
    for v in rng.normal(0, 1e-3, 500) * 10.0 ** rng.integers(-6, 3, 500):
        for spec in (".4g", ".3f", ".2e"):
            ref = format(float(v), spec)
            if float(ref) == 0.0:
                ref = ref.lstrip("-")
            assert number_text(v, spec) == ref, (v, spec)


def test_vector_and_index_text() -> None:
    assert vector_text(np.array([0.35, -0.0, 0.585063123])) == "[0.35, 0, 0.585063]"
    assert vector_text([2.0, 2.0]) == "[2, 2]"
    idx = np.unravel_index(np.int64(9), (3, 4))
    assert "np." not in repr(idx) or index_text(idx) == "(2, 1)"
    assert index_text(idx) == "(2, 1)"
    assert index_text((np.int64(0),)) == "(0,)"
