"""Refractive epipolar curves and pixel-to-curve distances.

Through a flat port the epipolar "line" of a pixel bends into a curve: the
points of its ray in water, projected exactly into the other camera.  As in
Gedge, Gong and Yang (2011) the curve is kept as a polyline through projected
samples of the ray; samples are spaced uniformly in inverse depth, which
spaces them nearly uniformly in pixels on the curve.  With the default 512
samples over 10-1500 mm the chords stay within about 0.1 px of the exact
curve for rigs like the paper's - far below the 5 px band of the keypoint
refinement.  :func:`epipolar_bends` measures how far each curve bends from
its chord, for :func:`fishnb.plotting.plot_epipolar_curves` to draw.
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Array, Bool, Float

from fishnb.geometry.camera import Camera
from fishnb.geometry.port import FlatPort, backproject, project

# The depths an epipolar curve is searched over when matching and refining: all a tank could hold.
DEPTH_RANGE_MM = (10.0, 1500.0)
# The depths the figures and widgets draw an epipolar curve over: the part a reader can see bend.
DISPLAY_DEPTH_RANGE_MM = (20.0, 1000.0)
N_SAMPLES = 512


class EpipolarCurve(NamedTuple):
    """Polylines in the other image, one per source pixel.

    Attributes:
        points_px: polyline vertices, nearest depth first.
        valid: vertex exists (ray valid and point projects).
        depth_mm: depth behind the water-side glass surface of each vertex
            (behind the camera centre when the source camera looks through air).
    """

    points_px: Float[ArrayLike, "*batch n 2"]
    valid: Bool[ArrayLike, "*batch n"]
    depth_mm: Float[ArrayLike, "n"]


def sample_depths(depth_range_mm=DEPTH_RANGE_MM, n_samples: int = N_SAMPLES) -> Float[Array, "n"]:
    """``n_samples`` depths, uniform in inverse depth over ``depth_range_mm``."""
    near, far = depth_range_mm
    return 1.0 / jnp.linspace(1.0 / near, 1.0 / far, n_samples)


def epipolar_curve(
    source: Camera,
    source_port: FlatPort | None,
    target: Camera,
    target_port: FlatPort | None,
    uv_px: Float[ArrayLike, "*batch 2"],
    depth_range_mm=DEPTH_RANGE_MM,
    n_samples: int = N_SAMPLES,
) -> EpipolarCurve:
    """The epipolar curve in ``target`` of each pixel of ``source``.

    Depth is measured along the port normal behind the water-side glass
    surface of the source port, over ``depth_range_mm`` (default 10-1500 mm).
    """
    depth = sample_depths(depth_range_mm, n_samples)
    ray = backproject(source, source_port, jnp.asarray(uv_px, float))
    normal = source.optical_axis_world if source_port is None else source_port.normal
    cos = jnp.sum(ray.direction * normal, -1)
    along = depth / cos[..., None]  # (*batch, n): ray parameter of each depth
    p_world = ray.origin[..., None, :] + along[..., None] * ray.direction[..., None, :]
    points, valid = project(target, target_port, p_world)
    return EpipolarCurve(points, valid & ray.valid[..., None], depth)


def distance_to_curve(
    curve: EpipolarCurve, uv_px: Float[ArrayLike, "*pixels 2"]
) -> tuple[Float[Array, "*table"], Float[Array, "*table 2"]]:  # table = broadcast(curves, pixels)
    """Distance from pixels to polylines, and the closest point on each.

    Batch shapes broadcast: ``curve.points_px`` of shape ``(*A, n, 2)`` and
    pixels of shape ``(*B, 2)`` give results of shape ``broadcast(A, B)``; e.g.
    curves ``(L, 1, n, 2)`` against pixels ``(R, 2)`` give an ``L x R`` table.
    Segments with an invalid end are ignored; a curve with no valid segment
    gives an infinite distance.
    """
    start, end = curve.points_px[..., :-1, :], curve.points_px[..., 1:, :]
    seg_valid = curve.valid[..., :-1] & curve.valid[..., 1:]
    start = jnp.where(seg_valid[..., None], start, 0.0)
    end = jnp.where(seg_valid[..., None], end, 0.0)
    q = jnp.asarray(uv_px, float)[..., None, :]
    seg = end - start
    length2 = jnp.sum(seg * seg, -1)
    t = jnp.sum((q - start) * seg, -1) / jnp.where(length2 > 0, length2, 1.0)
    t = jnp.clip(t, 0.0, 1.0)
    closest = start + t[..., None] * seg
    d2 = jnp.where(seg_valid, jnp.sum((q - closest) ** 2, -1), jnp.inf)
    best = jnp.argmin(d2, axis=-1)
    distance = jnp.sqrt(jnp.take_along_axis(d2, best[..., None], -1)[..., 0])
    point = jnp.take_along_axis(closest, best[..., None, None], -2)[..., 0, :]
    return distance, jnp.where(jnp.isfinite(distance)[..., None], point, jnp.nan)


class EpipolarBends(NamedTuple):
    """Epipolar curves in the right image as a figure draws them, with how far each bends from a straight line."""

    points_px: list  # per left pixel, the (m, 2) valid vertices within one image width of the image; m < 2: nothing to draw
    sagitta_px: np.ndarray  # (n,) the largest distance of each curve from its chord (the line through its ends); NaN for m < 2
    size_px: tuple  # (width, height) of the right image
    depth_range_mm: tuple


def epipolar_bends(rig, uv_left, depth_range_mm=DISPLAY_DEPTH_RANGE_MM) -> EpipolarBends:
    """The epipolar curves of left pixels ``(n, 2)`` in the right image of ``rig``, and their sagittas.

    Vertices further than one image width left or right of the image are
    dropped: a curve running off to infinity would flatten the figure.  The
    sagitta is ``max_i |(p_i - p_0) . u|``, ``u`` the unit normal of the
    chord ``p_m - p_0``; a straight epipolar line has none.
    """
    curve = rig.epipolar_curve(np.asarray(uv_left, float), depth_range_mm=depth_range_mm)
    width, _ = rig.right.size
    points, sagittas = [], []
    for curve_px, ok in zip(np.asarray(curve.points_px), np.asarray(curve.valid)):
        curve_px = curve_px[ok]
        curve_px = curve_px[(curve_px[:, 0] > -width) & (curve_px[:, 0] < 2 * width)]
        sagitta = np.nan
        if len(curve_px) >= 2:
            chord = curve_px[-1] - curve_px[0]
            unit = np.array([-chord[1], chord[0]]) / np.linalg.norm(chord)
            sagitta = np.abs((curve_px - curve_px[0]) @ unit).max()
        points.append(curve_px)
        sagittas.append(sagitta)
    return EpipolarBends(points, np.array(sagittas), tuple(rig.right.size), tuple(depth_range_mm))
