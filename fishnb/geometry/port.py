"""Flat refractive port: air -> glass -> water, exact in both directions.

The air-side glass surface is the plane ``normal . x = distance`` (world
frame, ``normal`` pointing from the cameras into the water); the water-side
surface is ``thickness`` further.  ``thickness = 0`` is a bare air-water
interface.

Back-projection is two ray-plane intersections with Snell's law.  Forward
projection has no closed form (Agrawal et al. 2012 reduce it to a
12th-degree polynomial, see :mod:`fishnb.geometry.polynomial`); here it is a
fixed number of Newton steps on one unknown: the ray, the camera centre, the
normal and the point all lie in the plane of incidence, so the ray is fixed
by ``x = tan(theta_air)`` alone, and

    f(x) = h_air x + sum_i h_i mu_i x / sqrt(1 + (1 - mu_i^2) x^2) - r = 0,

with ``h_i`` the layer thicknesses along the normal, ``mu_i = n_air / n_i``
and ``r`` the point's distance from the normal line through the camera.
``f`` is increasing and concave for ``x >= 0`` (each glass/water term
saturates), so Newton from ``x = 0`` climbs monotonically to the root and
can never leave the domain.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.typing import ArrayLike
from jaxtyping import Array, Bool, Float

from fishnb.geometry.camera import Camera, direction_to_pixel, pixel_to_direction

# Newton steps for the forward projection.  Convergence is monotone, then
# quadratic: 5 steps reach float64 precision (1e-12 px) over a 2448x2048 image
# for cameras 20-60 mm from the glass and points 1-2000 mm behind it; 7 keep a
# margin for wider lenses.  The tests check the round trip with 5.
NEWTON_STEPS = 7


class FlatPort(eqx.Module):
    """A flat glass pane (or a bare water surface when ``thickness = 0``).

    Attributes:
        normal: unit normal, from the cameras into the water (world frame).
        distance: the air-side surface is ``normal . x = distance`` (mm).
        thickness: glass thickness (mm), may be 0.
        n_air, n_glass, n_water: refractive indices (``n_glass, n_water >= n_air``).
    """

    normal: Float[ArrayLike, "3"]
    distance: Float[ArrayLike, ""]
    thickness: Float[ArrayLike, ""]
    n_air: Float[ArrayLike, ""]
    n_glass: Float[ArrayLike, ""]
    n_water: Float[ArrayLike, ""]

    @classmethod
    def create(cls, normal=(0.0, 0.0, 1.0), distance=40.0, thickness=10.0, n_air=1.0, n_glass=1.5, n_water=1.333):
        f = lambda value: jnp.asarray(value, dtype=float)
        return cls(f(normal).reshape(3), f(distance), f(thickness), f(n_air), f(n_glass), f(n_water))


class Ray(NamedTuple):
    """Rays in water: they start on the water-side glass surface."""

    origin: Float[ArrayLike, "*batch 3"]
    direction: Float[ArrayLike, "*batch 3"]
    valid: Bool[ArrayLike, "*batch"]


def refract(
    d: Float[ArrayLike, "*batch 3"], normal: Float[ArrayLike, "3"], mu: Float[ArrayLike, ""]
) -> tuple[Float[Array, "*batch 3"], Bool[Array, "*batch"]]:
    """Snell's law in vector form.

    ``d`` is a unit direction with ``normal . d > 0`` (``normal`` points along
    the propagation), ``mu = n_from / n_to``.  The refracted direction is
    ``mu d + (cos_t - mu cos_i) normal`` with ``cos_t = sqrt(1 - mu^2 (1 -
    cos_i^2))``; total internal reflection gives NaN and ``valid = False``.
    """
    cos_i = d @ normal
    cos_t2 = 1.0 - mu**2 * (1.0 - cos_i**2)
    valid = (cos_t2 >= 0.0) & (cos_i > 0.0)
    cos_t = jnp.sqrt(jnp.where(valid, cos_t2, 1.0))
    out = mu * d + (cos_t - mu * cos_i)[..., None] * normal
    return jnp.where(valid[..., None], out, jnp.nan), valid


def camera_glass_distance(camera: Camera, port: FlatPort) -> Float[Array, ""]:
    """Distance (mm) from the camera centre to the air-side glass surface, along the normal."""
    return port.distance - port.normal @ camera.centre_world


def backproject(camera: Camera, port: FlatPort | None, uv_px: Float[ArrayLike, "*batch 2"]) -> Ray:
    """Rays in water for pixels (in air from the camera centre when ``port`` is None).

    Invalid (NaN) where the pixel cannot be undistorted, the ray runs parallel
    to or away from the glass, or the camera is not on the air side.
    """
    d_air, valid = pixel_to_direction(camera, uv_px)
    centre = camera.centre_world
    if port is None:
        return Ray(jnp.broadcast_to(centre, d_air.shape), d_air, valid)
    normal = port.normal
    h_air = camera_glass_distance(camera, port)
    cos_air = d_air @ normal
    valid = valid & (cos_air > 0.0) & (h_air > 0.0)
    cos_air = jnp.where(valid, cos_air, 1.0)
    p_air_glass = centre + (h_air / cos_air)[..., None] * d_air
    d_glass, ok_glass = refract(d_air, normal, port.n_air / port.n_glass)
    p_glass_water = p_air_glass + (port.thickness / (d_glass @ normal))[..., None] * d_glass
    d_water, ok_water = refract(d_glass, normal, port.n_glass / port.n_water)
    valid = valid & ok_glass & ok_water
    nan = jnp.nan
    return Ray(
        jnp.where(valid[..., None], p_glass_water, nan),
        jnp.where(valid[..., None], d_water, nan),
        valid,
    )


def _safe_norm(v: Float[ArrayLike, "*batch 3"]) -> Float[Array, "*batch"]:
    """Euclidean norm whose gradient at zero is zero instead of NaN."""
    sq = jnp.sum(v * v, axis=-1)
    positive = sq > 0.0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


class IncidencePlane(NamedTuple):
    """A water point in the camera's plane-of-incidence coordinates."""

    h_air: Float[ArrayLike, "*batch"]  # camera -> air-side surface, along the normal
    h_water: Float[ArrayLike, "*batch"]  # water-side surface -> point, along the normal
    radial_mm: Float[ArrayLike, "*batch"]  # point's distance from the normal line through the camera
    radial_dir: Float[ArrayLike, "*batch 3"]  # unit direction of that offset (0 on the line)
    valid: Bool[ArrayLike, "*batch"]


def incidence_plane(camera: Camera, port: FlatPort, p_world: Float[ArrayLike, "*batch 3"]) -> IncidencePlane:
    """Decompose points into depth along the normal and radial offset from the camera's normal line."""
    v = p_world - camera.centre_world
    n = port.normal
    along = v[..., 0] * n[0] + v[..., 1] * n[1] + v[..., 2] * n[2]
    h_air = camera_glass_distance(camera, port)
    h_water = along - h_air - port.thickness
    offset = v - along[..., None] * port.normal
    radial = _safe_norm(offset)
    radial_dir = offset / jnp.where(radial > 0, radial, 1.0)[..., None]
    valid = (h_air > 0.0) & (h_water > 0.0)
    return IncidencePlane(jnp.broadcast_to(h_air, h_water.shape), h_water, radial, radial_dir, valid)


def solve_air_slope(port: FlatPort, plane: IncidencePlane, steps: int = NEWTON_STEPS) -> Float[Array, "*batch"]:
    """``x = tan(theta_air)`` of the ray that reaches the point, by Newton from ``x = 0``."""
    mu_glass, mu_water = port.n_air / port.n_glass, port.n_air / port.n_water
    a_glass, a_water = 1.0 - mu_glass**2, 1.0 - mu_water**2
    # Invalid points get harmless values so that no NaN reaches a gradient.
    h_air = jnp.where(plane.valid, plane.h_air, 1.0)
    h_water = jnp.where(plane.valid, plane.h_water, 1.0)
    radial = jnp.where(plane.valid, plane.radial_mm, 0.0)
    c_glass, c_water = port.thickness * mu_glass, h_water * mu_water

    x = jnp.zeros_like(radial)
    for _ in range(steps):  # unrolled: XLA fuses all steps into one loop over the points
        # Each layer adds c x / sqrt(q) to f and c / q^(3/2) to f'.
        x2 = x * x
        inv_glass = jax.lax.rsqrt(1.0 + a_glass * x2)
        inv_water = jax.lax.rsqrt(1.0 + a_water * x2)
        f = x * (h_air + c_glass * inv_glass + c_water * inv_water) - radial
        df = h_air + c_glass * inv_glass**3 + c_water * inv_water**3
        x = x - f / df
    return x


def air_direction(port: FlatPort, plane: IncidencePlane, slope: Float[ArrayLike, "*batch"]) -> Float[Array, "*batch 3"]:
    """Unit direction in air of the ray with ``tan(theta_air) = slope`` in the plane of incidence."""
    d = port.normal + slope[..., None] * plane.radial_dir
    return d / jnp.sqrt(1.0 + slope * slope)[..., None]


def project(
    camera: Camera, port: FlatPort | None, p_world: Float[ArrayLike, "*batch 3"], steps: int = NEWTON_STEPS
) -> tuple[Float[Array, "*batch 2"], Bool[Array, "*batch"]]:
    """Exact pixels of points in water seen through the port (pinhole in air when ``port`` is None).

    Invalid (NaN) for points on the camera side of the water-side surface,
    cameras on the water side of the glass, and rays behind the camera.
    """
    if port is None:
        return direction_to_pixel(camera, p_world - camera.centre_world)
    plane = incidence_plane(camera, port, p_world)
    slope = solve_air_slope(port, plane, steps)
    uv, in_front = direction_to_pixel(camera, air_direction(port, plane, slope))
    valid = plane.valid & in_front
    return jnp.where(valid[..., None], uv, jnp.nan), valid
