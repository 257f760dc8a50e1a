"""Geometry speed in float64: forward projection, triangulation, Newton vs polynomial."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import fishnb  # noqa: F401  (float64)
from fishnb.geometry.compare import compare_forward_projection, time_call, water_points_with_pixels
from fishnb.geometry.port import project
from fishnb.geometry.triangulate import triangulate
from fishnb.synth.rig import random_rig


def run(quick: bool = False) -> dict:
    rig = random_rig(np.random.default_rng(0))
    camera, port = rig.view("left")
    n_project = 100_000 if quick else 1_000_000
    p_world, _ = water_points_with_pixels(camera, port, n_project)
    first, best, _ = time_call(eqx.filter_jit(project), camera, port, p_world, repeat=5)
    results = {
        "project_points": n_project,
        "project_points_per_s": n_project / best,
        "project_compile_s": max(first - best, 0.0),
    }

    n_pairs = 20_000 if quick else 200_000
    points, _ = water_points_with_pixels(camera, port, n_pairs, seed=1)
    uv_left, uv_right, _, _ = rig.project(points)
    args = (rig.left, rig.port_left, rig.right, rig.port_right, uv_left, uv_right)
    first, best, result = time_call(eqx.filter_jit(triangulate), *args)
    results.update(
        triangulate_pairs=n_pairs,
        triangulate_pairs_per_s=n_pairs / best,
        triangulate_compile_s=max(first - best, 0.0),
        triangulate_max_error_mm=float(jnp.nanmax(jnp.linalg.norm(result.p_world - points, axis=-1))),
    )
    n_refined = 2_000 if quick else 20_000
    noisy = (uv_left[:n_refined] + 0.5, uv_right[:n_refined] - 0.5)
    refine = eqx.filter_jit(lambda *a: triangulate(*a, refine=True))
    first, best, _ = time_call(refine, *args[:4], *noisy, repeat=2)
    results.update(triangulate_refined_pairs_per_s=n_refined / best, triangulate_refined_compile_s=max(first - best, 0.0))

    comparison = compare_forward_projection(camera, port, n_points=10_000 if quick else 100_000)
    results.update(
        newton_vs_polynomial_speedup=comparison["newton_vs_polynomial_speedup"],
        newton_max_error_px=comparison["newton_max_error_px"],
        polynomial_max_error_px=comparison["polynomial_max_error_px"],
        polynomial_points_per_s=comparison["polynomial_points_per_s"],
    )
    return results
