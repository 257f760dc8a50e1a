"""Shape buckets for jit: pad arrays to a few sizes so that few shapes - hence few compilations - occur.

A jit-compiled function compiles once per input shape.  Padding ``n`` rows to
the next of ``minimum * growth**k`` keeps the number of shapes logarithmic
in the largest ``n`` and the wasted work under ``growth`` times the real work.
Where work runs in chunks of a fixed size, or a small ``n`` is padded a
little, the next multiple of a step does (:func:`padded_multiple`).
"""

import numpy as np


def padded_size(n: int, minimum: int = 16, growth: int = 2) -> int:
    """The smallest ``minimum * growth**k >= n`` (``k >= 0``): the power of two >= ``n``, at least ``minimum``, by default."""
    size = minimum
    while size < n:
        size *= growth
    return size


def padded_multiple(n: int, step: int) -> int:
    """The smallest multiple of ``step`` that holds ``n``, at least ``step``: whole chunks of ``step`` rows."""
    return max(1, -(-n // step)) * step


def pad_rows(values: np.ndarray, size: int, fill: float = 0.0) -> np.ndarray:
    """``values`` ``(n, ...)`` as float rows ``(size, ...)``, the extra rows ``fill``."""
    out = np.full((size, *values.shape[1:]), fill, dtype=float)
    out[: len(values)] = values
    return out
