"""The exact projection and back-projection on numpy batches of any size, in fixed-size chunks.

``jax.jit`` compiles once per input shape; the synthetic aquarium projects a
different number of points in every frame, so it feeds the geometry chunks
of exactly ``CHUNK`` points (``SMALL_CHUNK`` for small batches; the last one
padded) and compiles each function twice per process.
"""

import jax
import numpy as np

from fishnb.geometry.port import backproject
from fishnb.rig import StereoRig

CHUNK, SMALL_CHUNK = 8192, 1024
_backproject = jax.jit(backproject)


def _chunks(values: np.ndarray, fill: np.ndarray):
    """Chunks of ``CHUNK`` rows (``SMALL_CHUNK`` for small batches), padded with ``fill``: ``(count, padded)``."""
    size = SMALL_CHUNK if len(values) <= SMALL_CHUNK else CHUNK
    for start in range(0, max(len(values), 1), size):
        part = values[start : start + size]
        padded = np.empty((size, values.shape[1]))
        padded[: len(part)] = part
        padded[len(part) :] = fill
        yield len(part), padded


def project_both(rig: StereoRig, p_world) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact pixels of ``(n, 3)`` world points in both cameras: ``uv_left, uv_right, valid_left, valid_right``."""
    p_world = np.asarray(p_world, float).reshape(-1, 3)
    parts = [[], [], [], []]
    for count, padded in _chunks(p_world, np.array([0.0, 0.0, 500.0])):
        for store, value in zip(parts, rig.project(padded)):
            store.append(np.asarray(value)[:count])
    return tuple(np.concatenate(p) for p in parts)


def backproject_rays(camera, port, uv_px) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rays in water of ``(n, 2)`` pixels: ``origin (n, 3), direction (n, 3), valid (n,)`` (NaN where invalid)."""
    uv_px = np.nan_to_num(np.asarray(uv_px, float).reshape(-1, 2))
    centre = np.asarray(camera.K)[:2, 2]
    parts = [[], [], []]
    for count, padded in _chunks(uv_px, centre):
        ray = _backproject(camera, port, padded)
        for store, value in zip(parts, (ray.origin, ray.direction, ray.valid)):
            store.append(np.asarray(value)[:count])
    return tuple(np.concatenate(p) for p in parts)
