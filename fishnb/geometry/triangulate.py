"""Triangulation of pixel pairs through flat ports.

Each pixel is back-projected to its ray in water; the point is the midpoint
of the shortest segment between the two rays (exact for noise-free pixels).
An optional refinement then minimises the reprojection error of that point in
both images with optimistix' Levenberg-Marquardt, through the exact forward
projection - the maximum-likelihood point for Gaussian pixel noise.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optimistix as optx
from jax.typing import ArrayLike
from jaxtyping import Array, Bool, Float

from fishnb.geometry.camera import Camera
from fishnb.geometry.port import FlatPort, Ray, backproject, project


class Triangulation(NamedTuple):
    """Triangulated points.

    Attributes:
        p_world: 3D points (mm, world frame); NaN where invalid.
        reprojection_px: reprojection error in the left and right image (px).
        ray_gap_mm: closest distance between the two rays.
        valid: both rays exist, they are not parallel, and the point lies in
            front of both cameras (beyond both ports).
    """

    p_world: Float[ArrayLike, "*batch 3"]
    reprojection_px: Float[ArrayLike, "*batch 2"]
    ray_gap_mm: Float[ArrayLike, "*batch"]
    valid: Bool[ArrayLike, "*batch"]


def closest_point(ray_a: Ray, ray_b: Ray) -> tuple[Float[Array, "*batch 3"], Float[Array, "*batch"], Bool[Array, "*batch"]]:
    """Midpoint and length of the common perpendicular of two rays.

    Solves ``min |o_a + s d_a - o_b - t d_b|`` for ``s, t``; invalid when the
    rays are (nearly) parallel or the closest points lie behind an origin.
    """
    w0 = ray_a.origin - ray_b.origin
    b = jnp.sum(ray_a.direction * ray_b.direction, -1)
    d = jnp.sum(ray_a.direction * w0, -1)
    e = jnp.sum(ray_b.direction * w0, -1)
    denom = 1.0 - b * b  # directions are unit vectors
    parallel = ~(denom > 1e-14)
    denom = jnp.where(parallel, 1.0, denom)
    s = (b * e - d) / denom
    t = (e - b * d) / denom
    p_a = ray_a.origin + s[..., None] * ray_a.direction
    p_b = ray_b.origin + t[..., None] * ray_b.direction
    valid = ray_a.valid & ray_b.valid & ~parallel & (s > 0) & (t > 0)
    midpoint = jnp.where(valid[..., None], 0.5 * (p_a + p_b), jnp.nan)
    return midpoint, jnp.linalg.norm(p_a - p_b, axis=-1), valid


def reprojection_errors(left: Camera, port_left, right: Camera, port_right, p_world, uv_left, uv_right):
    """Pixel distance between the projections of ``p_world`` and the observed pixels, per image."""
    proj_left, ok_left = project(left, port_left, p_world)
    proj_right, ok_right = project(right, port_right, p_world)
    error = jnp.stack(
        [jnp.linalg.norm(proj_left - uv_left, axis=-1), jnp.linalg.norm(proj_right - uv_right, axis=-1)], axis=-1
    )
    return error, ok_left & ok_right


def _refine(left, port_left, right, port_right, p0, uv_left, uv_right, max_steps):
    """Levenberg-Marquardt on the 4 reprojection residuals of each point (vmapped over points)."""

    def residuals(p, observed):
        uv_l, uv_r = observed
        a, _ = project(left, port_left, p)
        b, _ = project(right, port_right, p)
        return jnp.concatenate([a - uv_l, b - uv_r])

    solver = optx.LevenbergMarquardt(rtol=1e-12, atol=1e-12)

    def one(p, uv_l, uv_r):
        solution = optx.least_squares(residuals, solver, p, args=(uv_l, uv_r), max_steps=max_steps, throw=False)
        return solution.value

    flat = lambda a, k: a.reshape(-1, k)
    refined = jax.vmap(one)(flat(p0, 3), flat(uv_left, 2), flat(uv_right, 2))
    return refined.reshape(p0.shape)


def triangulate(
    left: Camera,
    port_left: FlatPort | None,
    right: Camera,
    port_right: FlatPort | None,
    uv_left: Float[ArrayLike, "*batch 2"],
    uv_right: Float[ArrayLike, "*batch 2"],
    refine: bool = False,
    max_steps: int = 20,
) -> Triangulation:
    """Triangulate pixel pairs; ``port_*`` None means that camera looks through air.

    With ``refine=True`` the midpoint is polished by Levenberg-Marquardt on the
    reprojection error (``max_steps`` iterations at most); a refined point is
    kept only where it lowers that error.
    """
    uv_left, uv_right = jnp.broadcast_arrays(jnp.asarray(uv_left, float), jnp.asarray(uv_right, float))
    ray_left = backproject(left, port_left, uv_left)
    ray_right = backproject(right, port_right, uv_right)
    p_world, gap, valid = closest_point(ray_left, ray_right)
    errors, ok = reprojection_errors(left, port_left, right, port_right, p_world, uv_left, uv_right)
    if refine:
        # A valid dummy start for invalid points keeps NaN out of the solver.
        start = jnp.where(valid[..., None], p_world, ray_left.origin + 100.0 * ray_left.direction)
        start = jnp.where(jnp.isfinite(start), start, jnp.array([0.0, 0.0, 500.0]))
        refined = _refine(left, port_left, right, port_right, start, uv_left, uv_right, max_steps)
        refined_errors, refined_ok = reprojection_errors(left, port_left, right, port_right, refined, uv_left, uv_right)
        better = refined_ok & (jnp.sum(refined_errors**2, -1) < jnp.sum(errors**2, -1))
        p_world = jnp.where(better[..., None], refined, p_world)
        errors = jnp.where(better[..., None], refined_errors, errors)
        ok = ok | better
    valid = valid & ok
    nan = jnp.nan
    return Triangulation(
        jnp.where(valid[..., None], p_world, nan), jnp.where(valid[..., None], errors, nan), gap, valid
    )
