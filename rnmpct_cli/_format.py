"""The one formatter of the numbers rnmpct prints (tables, certificates, messages).

Plain Python text whatever the input type: ``np.int64(0)`` prints ``0``, ``np.float64``
prints like a float, and a value that rounds to zero prints without a sign (``0``, never
``-0`` or ``-0.000``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np


def number_text(value: float | int | np.generic, spec: str = ".4g") -> str:
    """One number as text.

    Parameters
    ----------
    value : float, int or NumPy scalar
        The number. Integers (Python or NumPy) print as integers under the default spec;
        booleans as ``True``/``False``.
    spec : str
        A :func:`format` spec for floats (``".4g"``, ``".5f"``, ``".2e"``, ``"g"``).

    Returns
    -------
    str
        ``format(value, spec)`` without the sign of a result that reads as zero;
        ``"nan"``, ``"inf"``, ``"-inf"`` for non-finite values.
    """
    if isinstance(value, bool | np.bool_):
        return str(bool(value))
    if isinstance(value, int | np.integer) and spec == ".4g":
        return str(int(value))
    v = float(value)
    if not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    text = format(v + 0.0, spec)
    if text.startswith("-"):
        try:
            if float(text) == 0.0:
                text = text[1:]
        except ValueError:  # a spec with grouping or a suffix: keep the text
            pass
    return text


def vector_text(values: Iterable, spec: str = ".6g") -> str:
    """A vector as ``[a, b, ...]``, each entry by :func:`number_text`.

    Parameters
    ----------
    values : iterable of numbers
        A 1-D array, list or tuple.
    spec : str
        The :func:`format` spec of each entry.

    Returns
    -------
    str
    """
    return "[" + ", ".join(number_text(v, spec) for v in np.ravel(np.asarray(values))) + "]"


def index_text(index: Iterable) -> str:
    """An array index as plain integers, ``"(0, 3)"``.

    Parameters
    ----------
    index : iterable of int
        An index as returned by :func:`numpy.unravel_index` (NumPy integers).

    Returns
    -------
    str
    """
    return str(tuple(int(i) for i in index))
