"""Cross products of numpy batches of 3-vectors, without ``np.cross``'s per-call overhead.

``np.cross`` moves axes and checks shapes on every call, which costs more
than the arithmetic on the short arrays the synthetic aquarium builds (a
leaf's centreline, a fish's quads).  :func:`cross` does the same
multiplications and subtractions in the same order, so the results are
bit for bit those of ``np.cross``.
"""

import numpy as np


def cross(a, b) -> np.ndarray:
    """``a x b`` of 3-vectors ``(..., 3)`` (shapes broadcast)."""
    a, b = np.asarray(a), np.asarray(b)
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1], a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2], a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)
