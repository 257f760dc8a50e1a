"""Why a flat port is not a pinhole: rays seen from the side, and where their water parts cross the camera's axis.

Through a flat port the water rays, continued backwards, do not meet at the
camera centre: each crosses the camera's normal line at a point that slides
with the viewing angle.  The camera is *axial* (Agrawal et al. 2012), with no
single viewpoint.  :func:`side_view` traces a fan of rays through air, glass
and water; :func:`axial_crossings` finds where the rays of real pixels cross
the axis.  :func:`fishnb.plotting.plot_refraction` and
:func:`fishnb.plotting.plot_axial_crossings` draw them.
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from fishnb.geometry.camera import Camera
from fishnb.geometry.port import FlatPort, backproject, camera_glass_distance, refract


class SideView(NamedTuple):
    """A fan of rays from a camera on the port normal, in the plane of incidence (mm)."""

    along_mm: np.ndarray  # (n, 4) camera centre, air-glass, glass-water, end in water: distance along the normal
    offset_mm: np.ndarray  # (n, 4) the same vertices' offset from the axis
    crossing_mm: np.ndarray  # (n,) where each water ray, continued backwards, meets the axis; NaN for the ray on it
    camera_glass_mm: float
    water_mm: float


def side_view(port: FlatPort, camera_glass_mm: float = 40.0, water_mm: float = 120.0, angles_deg=(-40, -25, -10, 0, 15, 30, 45)) -> SideView:
    """Rays leaving the camera at ``angles_deg`` to the normal, bent by Snell's law at both glass surfaces, ``water_mm`` into the water."""
    t = float(port.thickness)
    normal = jnp.array([0.0, 0.0, 1.0])
    along, offset, crossing = [], [], []
    for angle in np.deg2rad(angles_deg):
        d_air = jnp.array([np.sin(angle), 0.0, np.cos(angle)])
        d_glass, _ = refract(d_air, normal, port.n_air / port.n_glass)
        d_water, _ = refract(d_glass, normal, port.n_glass / port.n_water)
        p1 = np.asarray(d_air) * camera_glass_mm / float(d_air[2])
        p2 = p1 + np.asarray(d_glass) * t / float(d_glass[2])
        p3 = p2 + np.asarray(d_water) * water_mm / float(d_water[2])
        along.append([0, p1[2], p2[2], p3[2]])
        offset.append([0, p1[0], p2[0], p3[0]])
        on_axis = abs(angle) <= 1e-9
        crossing.append(np.nan if on_axis else (p2 - np.asarray(d_water) * (p2[0] / float(d_water[0])))[2])
    return SideView(np.array(along), np.array(offset), np.array(crossing), camera_glass_mm, water_mm)


class AxialCrossings(NamedTuple):
    """Where pixels' water rays cross the camera's normal line (mm from the centre along the normal), by the rays' angle in water."""

    angle_deg: np.ndarray  # (n,) the water ray's angle from the normal
    crossing_mm: np.ndarray  # (n,) 0 for a pinhole
    glass_mm: float  # the air-side glass surface


def axial_crossings(camera: Camera, port: FlatPort, n_pixels: int = 60) -> AxialCrossings:
    """:class:`AxialCrossings` of ``n_pixels`` pixels along the image diagonal, from the principal point to a corner."""
    width, height = camera.size
    centre = np.asarray(camera.centre_world)
    normal = np.asarray(port.normal)
    cx, cy = float(camera.K[0, 2]), float(camera.K[1, 2])
    s = np.linspace(0.02, 1.0, n_pixels)[:, None]
    uv = np.array([cx, cy]) + s * (np.array([width - 1.0, height - 1.0]) - np.array([cx, cy]))
    ray = backproject(camera, port, jnp.asarray(uv))
    origin, direction = np.asarray(ray.origin) - centre, np.asarray(ray.direction)
    along_o = origin @ normal
    radial_o = np.linalg.norm(origin - along_o[:, None] * normal, axis=1)
    along_d = direction @ normal
    radial_d = np.linalg.norm(direction - along_d[:, None] * normal, axis=1)
    crossing = along_o - radial_o * along_d / radial_d
    return AxialCrossings(np.degrees(np.arctan2(radial_d, along_d)), crossing, float(camera_glass_distance(camera, port)))
