"""Accuracy and speed of the forward-projection solvers, measured the same way for both.

Used by notebook 01 and the benchmarks: random water points of known pixels
(back-projected from random pixels at random depths) are projected by the
Newton solve and by the 12th-degree polynomial; both are jit-compiled and
batched over all points, compile time is measured apart.
"""

import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from fishnb.geometry.pinhole import FIT_DEPTH_RANGE_MM
from fishnb.geometry.polynomial import project_polynomial
from fishnb.geometry.port import backproject, project


def time_call(fn, *args, repeat: int = 3) -> tuple[float, float, object]:
    """``(first call s, best of the following calls s, result)`` of a jitted function, synchronised."""
    start = time.perf_counter()
    result = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - start
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        result = jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return first, best, result


def water_points_with_pixels(camera, port, n_points: int, depth_range_mm=FIT_DEPTH_RANGE_MM, seed: int = 0):
    """Random pixels over the image, and the water points at random depths behind the glass that they see."""
    rng = np.random.default_rng(seed)
    width, height = camera.size
    uv = jnp.asarray(rng.uniform([0.0, 0.0], [width - 1.0, height - 1.0], (n_points, 2)))
    depth = jnp.asarray(rng.uniform(*depth_range_mm, n_points))
    ray = eqx.filter_jit(backproject)(camera, port, uv)
    p_world = ray.origin + (depth / (ray.direction @ port.normal))[:, None] * ray.direction
    return p_world, uv


def compare_forward_projection(camera, port, n_points: int = 100_000, repeat: int = 3, seed: int = 0) -> dict:
    """Time and error of Newton vs polynomial projection on the same points.

    Returns a dict: seconds per call (``newton_s``, ``polynomial_s``, and
    their ``*_compile_s``), points per second, the speed-up, and the max /
    median pixel error against the known pixels.
    """
    p_world, uv = water_points_with_pixels(camera, port, n_points, seed=seed)
    results = {"n_points": n_points}
    for name, fn in (("newton", project), ("polynomial", project_polynomial)):
        jitted = eqx.filter_jit(fn)
        first, best, (uv_hat, valid) = time_call(jitted, camera, port, p_world, repeat=repeat)
        error = np.linalg.norm(np.asarray(uv_hat) - np.asarray(uv), axis=-1)
        results.update(
            {
                f"{name}_s": best,
                f"{name}_compile_s": max(first - best, 0.0),
                f"{name}_points_per_s": n_points / best,
                f"{name}_max_error_px": float(np.nanmax(error)),
                f"{name}_median_error_px": float(np.nanmedian(error)),
                f"{name}_valid_fraction": float(np.mean(np.asarray(valid))),
            }
        )
    results["newton_vs_polynomial_speedup"] = results["polynomial_s"] / results["newton_s"]
    return results
