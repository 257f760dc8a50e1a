"""Rendering through the glass: the cameras' views, depth of field, and the static scene of a clip.

Everything is projected by the exact refractive model
(:meth:`fishnb.rig.StereoRig.project` on 3D vertices, exact back-projection
for the planes):

- **Planes** (back wall, gravel floor, water surface) are ray-cast: the
  exact ray of every node of an 8-px grid is intersected with each plane and
  the plane coordinates are interpolated bilinearly to a half- or
  quarter-resolution image (the mapping is smooth; the interpolation error is
  far below a texel, see the tests), then textured, lit, hazed, blurred by
  each pixel's defocus and upsampled.
- **Props** (leaves, rocks, wood) are flat polygons painted far to near with
  anti-aliased fills; their depths go to a depth buffer; props far out of
  focus near the glass go to a separate blurred layer laid over the fish
  behind them.

Fish are drawn by :mod:`fishnb.synth.sprites`, the sensor by
:mod:`fishnb.synth.sensor`.  Colours are computed per polygon in display
space (0-255, gamma 2.2), so the per-pixel work is OpenCV fills, resizes and
a few array operations.
"""

from typing import NamedTuple

import cv2
import numpy as np

from fishnb.geometry.port import camera_glass_distance
from fishnb.synth.batch import backproject_rays
from fishnb.synth.tank import Tank

GAMMA = 2.2
FOCAL_MM = 6.0  # lens focal length, for the depth of field
GRID_PX = 8  # spacing (full-resolution px) of the exactly back-projected ray grid


def to_display(radiance: np.ndarray, exposure: float) -> np.ndarray:
    """Linear radiance -> display grey levels ``255 (exposure r)^(1/2.2)``, clipped."""
    return 255.0 * np.clip(exposure * np.asarray(radiance), 0.0, 1.0) ** (1.0 / GAMMA)


def haze(display: np.ndarray, path_mm, lighting) -> np.ndarray:
    """Veiling light of the water over a path of ``path_mm``: ``c T + haze (1 - T)``, ``T = e^{-beta l}``."""
    transmission = np.exp(-lighting.haze_per_mm * np.asarray(path_mm, float))[..., None]
    return display * transmission + lighting.haze_rgb * (1.0 - transmission)


class View(NamedTuple):
    """What rendering needs of one camera, computed once per rig."""

    side: str
    camera: object
    port: object
    size: tuple[int, int]
    centre_world: np.ndarray
    f_px: float
    h_air_mm: float
    thickness_mm: float
    grid_origin: np.ndarray  # (gh, gw, 3) world origins of the grid rays (on the water-side glass)
    grid_direction: np.ndarray  # (gh, gw, 3) unit directions in water
    vignette_radius: np.ndarray  # (H, W) float32 squared normalised radius from the principal point


def make_view(rig, side: str) -> View:
    """Back-project the ray grid of one camera (nodes placed so that ``cv2.resize`` interpolates them exactly)."""
    camera, port = rig.view(side)
    w, h = camera.size
    gw, gh = int(np.ceil(w / GRID_PX)), int(np.ceil(h / GRID_PX))
    # cv2.resize of a gw-wide grid to width w / f puts node j at x = (j + 0.5) (w / f) / gw - 0.5 in the
    # smaller image, whose pixel x is centred on full-resolution u = f x + (f - 1) / 2, so at
    # u = (j + 0.5) w / gw - 0.5 whatever the factor f: the nodes sit there.
    xs = (np.arange(gw) + 0.5) * w / gw - 0.5
    ys = (np.arange(gh) + 0.5) * h / gh - 0.5
    uv = np.stack(np.meshgrid(xs, ys), axis=-1)
    origin, direction, valid = (a.reshape(*uv.shape[:2], -1) for a in backproject_rays(camera, port, uv))
    valid = valid[..., 0]
    origin = np.where(valid[..., None], origin, 0.0)
    direction = np.where(valid[..., None], direction, np.asarray(camera.optical_axis_world))
    K = np.asarray(camera.K)
    u = (np.arange(w, dtype=np.float32) - K[0, 2]) / (0.5 * w)
    v = (np.arange(h, dtype=np.float32) - K[1, 2]) / (0.5 * w)
    radius = (u[None, :] ** 2 + v[:, None] ** 2).astype(np.float32)
    glass = float(camera_glass_distance(camera, port)) if port is not None else 0.0
    return View(
        side=side,
        camera=camera,
        port=port,
        size=(w, h),
        centre_world=np.asarray(camera.centre_world, float),
        f_px=float(K[0, 0]),
        h_air_mm=glass,
        thickness_mm=float(port.thickness) if port is not None else 0.0,
        grid_origin=origin,
        grid_direction=direction,
        vignette_radius=radius,
    )


def defocus_sigma_px(view: View, depth_mm, optics) -> np.ndarray:
    """Gaussian sigma (px) of the defocus blur of points ``depth_mm`` behind the glass.

    Thin lens on apparent distances (water and glass shorten distances by
    their indices): ``c = f^2 / N |s - s_f| / (s (s_f - f))`` on the sensor,
    ``sigma ~ c / 2.4`` for a disc of diameter ``c``.
    """
    def apparent(d):
        return view.h_air_mm + view.thickness_mm / 1.5 + np.asarray(d, float) / 1.333

    s, s_f = apparent(depth_mm), apparent(optics.focus_depth_mm)
    c_mm = FOCAL_MM**2 / optics.f_number * np.abs(s - s_f) / (s * (s_f - FOCAL_MM))
    return c_mm * view.f_px / FOCAL_MM / 2.4


class Static(NamedTuple):
    """The rendered static scene of one camera.

    ``image`` holds the planes and the props in focus range; props so near
    that their defocus exceeds ``NEAR_DEFOCUS_PX`` are in ``near_rgb`` /
    ``near_alpha`` (premultiplied, blurred by their defocus), to be laid over
    the fish farther than ``near_depth_mm``.  ``depth`` is the tank depth of the
    nearest prop per pixel (inf where none), ``depth_far`` the same without
    the near props (fish are cut sharply only by those).
    """

    image: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32
    depth_far: np.ndarray  # (H, W) float32
    near_rgb: np.ndarray | None  # (H, W, 3) float32 premultiplied
    near_alpha: np.ndarray | None  # (H, W, 1) float32
    near_depth_mm: float
    near_box: tuple = (0, 0, 0, 0)  # x, y, w, h of the near layer's footprint
    vignette: np.ndarray | None = None  # (H, W) float32 relative illumination, already applied to ``image``


NEAR_DEFOCUS_PX = 2.0


def _plane_hits(tank: Tank, view: View):
    """Per plane: ray parameter ``t``, texture coordinates (texels) and lighting on the ray grid."""
    frame, light = tank.frame, tank.lighting
    o = frame.from_world(view.grid_origin)
    d = view.grid_direction @ frame.R_world_tank
    with np.errstate(divide="ignore", invalid="ignore"):
        planes = [
            # back wall d = back: texture (a, b), facing the cameras
            ((tank.back_mm - o[..., 2]) / d[..., 2], (0, 1), -frame.depth),
            # floor b + slope d = floor_mm: texture (a, d), facing up
            ((tank.floor_mm - o[..., 1] - tank.floor_slope * o[..., 2]) / (d[..., 1] + tank.floor_slope * d[..., 2]), (0, 2), -frame.down),
            # water surface b = surface_mm seen from below: texture (a, d)
            ((tank.surface_mm - o[..., 1]) / d[..., 1], (0, 2), frame.down),
        ]
    hits = []
    for index, (t, axes, normal) in enumerate(planes):
        t = np.where(np.isfinite(t) & (t > 0), t, 1e7)
        p = o + np.minimum(t, 1e4)[..., None] * d
        texel = (p[..., list(axes)] - tank.texture_offset_mm[index]) @ tank.texture_axes[index].T / tank.texel_mm
        shade = light.ambient + (1 - light.ambient) * max(0.0, float(normal @ light.direction))
        shade = shade * (1.0 + light.top_gain * np.clip(-p[..., 1], -300, 300) / 100.0)
        hits.append((t, texel, shade))
    return hits


def render_planes(tank: Tank, view: View, rng: np.random.Generator, factor: int = 2) -> np.ndarray:
    """The back wall, floor and water surface at ``1 / factor`` resolution (display, uint8 RGB).

    Each pixel takes the nearest plane along its ray; the lighting, the haze
    and the defocus are smooth and are interpolated from the grid.
    """
    light = tank.lighting
    half = (int(round(view.size[0] / factor)), int(round(view.size[1] / factor)))
    hits = _plane_hits(tank, view)
    t_grid = np.stack([t for t, _, _ in hits])
    owner_grid = np.argmin(t_grid, axis=0)
    t_near = np.take_along_axis(t_grid, owner_grid[None], 0)[0]
    shade = np.choose(owner_grid, [s for _, _, s in hits])
    brightness = (shade[..., None] * light.exposure * light.colour) ** (1 / GAMMA) * tank.texture_gain[owner_grid]
    transmission = np.exp(-light.haze_per_mm * t_near)[..., None]
    depth_grid = tank.frame.from_world(view.grid_origin + np.minimum(t_near, 1e4)[..., None] * view.grid_direction)[..., 2]
    sigma_grid = defocus_sigma_px(view, depth_grid, tank.optics) / factor
    # One resize for everything smooth on the grid: 3 ray lengths, gain (3), haze (3), defocus.
    grid = np.concatenate([np.moveaxis(t_grid, 0, -1), brightness * transmission, light.haze_rgb * (1 - transmission), sigma_grid[..., None]], axis=-1)
    smooth = cv2.resize(grid.astype(np.float32), half, interpolation=cv2.INTER_LINEAR)
    owner = _nearest_of_three(smooth[..., 0], smooth[..., 1], smooth[..., 2])
    gain, offset, sigma = (np.ascontiguousarray(smooth[..., k]) for k in (slice(3, 6), slice(6, 9), 9))
    texels = cv2.resize(np.concatenate([texel for _, texel, _ in hits], axis=-1).astype(np.float32), half, interpolation=cv2.INTER_LINEAR)
    image = np.zeros((half[1], half[0], 3), np.uint8)
    for index, texture in enumerate((tank.wall, tank.floor, tank.surface)):
        mask = owner == index
        rows = np.flatnonzero(mask.any(axis=1))
        if len(rows) == 0:
            continue
        r0, r1 = rows[0], rows[-1] + 1
        maps = texels[r0:r1, :, 2 * index : 2 * index + 2]
        sampled = cv2.remap(texture, np.ascontiguousarray(maps[..., 0]), np.ascontiguousarray(maps[..., 1]), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        cv2.copyTo(sampled, mask[r0:r1].astype(np.uint8), image[r0:r1])
    if light.caustics > 0:
        # Caustics: a web of bright lines (level lines of smooth noise) about 190 full-resolution px apart.
        cells = (view.size[0] // 192 + 2, view.size[1] // 192 + 2)
        noise = cv2.resize(rng.uniform(-1, 1, cells[::-1]).astype(np.float32), (cells[0] * 48, cells[1] * 48), interpolation=cv2.INTER_CUBIC)
        web = np.clip(1 - np.abs(noise[: view.size[1] // 4, : view.size[0] // 4]) * 6, 0, 1) ** 2
        web = cv2.resize(web, half, interpolation=cv2.INTER_LINEAR)
        # (1 + c w)^(1/2.2) to first order: c <= 0.25 keeps the error below 2 %.
        gain *= (1 + light.caustics / GAMMA * web)[..., None]
    lit = image.astype(np.float32)
    lit *= gain
    lit += offset
    result = np.clip(lit, 0, 255).astype(np.uint8)
    # Depth of field: blend two blur levels by each pixel's defocus (in this image's px).
    low, high = float(np.clip(sigma.min(), 0, 6)), float(np.clip(sigma.max(), 0, 6))
    sharp = cv2.GaussianBlur(result, (0, 0), low) if low > 0.3 else result
    if high - low < 0.3:
        return sharp
    soft = cv2.GaussianBlur(result, (0, 0), high)
    weight = (np.clip(sigma, low, high) - low) / (high - low)
    return cv2.blendLinear(soft, sharp, weight, 1.0 - weight)


def _nearest_of_three(t0: np.ndarray, t1: np.ndarray, t2: np.ndarray) -> np.ndarray:
    """Index (uint8) of the smallest of three arrays, element-wise (an argmin over a short last axis is slow)."""
    owner = (t1 < t0).astype(np.uint8)
    owner[t2 < np.minimum(t0, t1)] = 2
    return owner


def _polygon_colours(tank: Tank, props, centroid_world, normal_world, view: View) -> np.ndarray:
    light = tank.lighting
    lambert = normal_world @ light.direction
    lambert = np.where(props.two_sided, np.abs(lambert), np.maximum(lambert, 0.0))
    radiance = props.albedo * (light.ambient + (1 - light.ambient) * lambert)[:, None] * light.colour
    path = np.linalg.norm(centroid_world - view.centre_world, axis=1) - view.h_air_mm - view.thickness_mm
    return haze(to_display(radiance, light.exposure), np.maximum(path, 0.0), light)


def render_static(tank: Tank, view: View, uv_props: np.ndarray, ok_props: np.ndarray, rng: np.random.Generator) -> Static:
    """Planes plus props (projected vertices ``uv_props (V, 2)``, ``ok_props (V,)``) for one camera.

    Props are painted far to near with anti-aliased fills; leaves in two
    halves of slightly different shade (the two sides of the midrib).
    """
    w, h = view.size
    # The planes are far and out of focus: a quarter of the resolution when they blur by 1.5 px or more.
    factor = 4 if defocus_sigma_px(view, tank.back_mm, tank.optics) >= 1.5 * w / 2448 else 2
    image = cv2.resize(render_planes(tank, view, rng, factor), (w, h), interpolation=cv2.INTER_LINEAR)
    depth = np.full((h, w), np.inf, np.float32)
    vignette = (1.0 - tank.optics.vignetting * np.minimum(view.vignette_radius, 1.6) / 1.6).astype(np.float32)
    props = tank.props
    if props.count == 0:
        return Static(_vignetted(image, vignette), depth, depth, None, None, 0.0, vignette=vignette)
    start = props.start
    vertices_world = tank.frame.to_world(props.vertices)
    counts = np.diff(start)[:, None]
    centroid = np.add.reduceat(vertices_world, start[:-1], axis=0) / counts
    centroid_depth = np.add.reduceat(props.vertices[:, 2], start[:-1]) / counts[:, 0]
    normal = newell_normals(vertices_world, start)
    facing = np.sum(normal * (view.centre_world - centroid), axis=1) > 0
    colours = _polygon_colours(tank, props, centroid, normal, view)
    valid = np.logical_and.reduceat(ok_props, start[:-1]) & (props.two_sided | facing)
    lo = np.minimum.reduceat(np.where(ok_props[:, None], uv_props, np.inf), start[:-1], axis=0)
    hi = np.maximum.reduceat(np.where(ok_props[:, None], uv_props, -np.inf), start[:-1], axis=0)
    valid &= (hi[:, 0] > -1) & (hi[:, 1] > -1) & (lo[:, 0] < w) & (lo[:, 1] < h)
    fixed = np.round(np.nan_to_num(uv_props) * 16).astype(np.int32)
    defocus = defocus_sigma_px(view, centroid_depth, tank.optics)
    near = valid & (defocus > NEAR_DEFOCUS_PX) & (centroid_depth < tank.optics.focus_depth_mm)
    near_rgb = near_alpha = None
    depth_far = depth
    if near.any():
        near_rgb = np.zeros((h, w, 3), np.uint8)
        near_alpha = np.zeros((h, w), np.uint8)
        depth_far = depth.copy()
    darker = np.random.default_rng(int(rng.integers(2**31))).uniform(0.7, 0.9, props.count)
    for p in np.argsort(-centroid_depth):
        if not valid[p]:
            continue
        points = fixed[start[p] : start[p + 1]]
        halves = _halves(points) if props.two_sided[p] else [points]
        target = near_rgb if near[p] else image
        for half, shade in zip(halves, (1.0, darker[p])):
            cv2.fillPoly(target, [half], tuple(float(c) * shade for c in colours[p]), cv2.LINE_AA, 4)
        if near[p]:
            cv2.fillPoly(near_alpha, [points], 255, cv2.LINE_AA, 4)
        elif depth_far is not depth:
            cv2.fillPoly(depth_far, [points], float(centroid_depth[p]), cv2.LINE_8, 4)
        cv2.fillPoly(depth, [points], float(centroid_depth[p]), cv2.LINE_8, 4)
    near_depth = 0.0
    if near_rgb is not None:
        # One blur for the whole near layer, by the near props' typical defocus.
        sigma = float(np.median(defocus[near]))
        radius = 2 * int(round(2.45 * sigma)) + 1
        near_rgb = cv2.stackBlur(near_rgb, (radius, radius)).astype(np.float32) * vignette[..., None]
        near_alpha = cv2.stackBlur(near_alpha, (radius, radius))
        box = cv2.boundingRect(near_alpha)
        near_alpha = near_alpha.astype(np.float32)[..., None] / 255.0
        near_depth = float(np.median(centroid_depth[near]))
        return Static(_vignetted(image, vignette), depth, depth_far, near_rgb, near_alpha, near_depth, box, vignette)
    return Static(_vignetted(image, vignette), depth, depth_far, None, None, 0.0, vignette=vignette)


def _vignetted(image: np.ndarray, vignette: np.ndarray) -> np.ndarray:
    """The lens's fall-off towards the corners, ``image x vignette`` (saturating uint8)."""
    gain = np.round(255 * vignette).astype(np.uint8)
    return cv2.multiply(image, cv2.merge([gain, gain, gain]), scale=1 / 255.0)


def _halves(points: np.ndarray) -> list[np.ndarray]:
    """Split a polygon of ``2n`` vertices (one edge out, the other back) along its midline; odd ones stay whole."""
    count = len(points)
    if count % 2 or count < 4:
        return [points]
    n = count // 2
    first, second = points[:n], points[n:]
    middle = (first + second[::-1]) // 2
    return [np.concatenate([first, middle[::-1]]), np.concatenate([second, middle])]


def newell_normals(vertices: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Unit normals of planar polygons by Newell's method (orientation from the vertex order)."""
    nxt = np.arange(len(vertices)) + 1
    ends = start[1:] - 1
    nxt[ends] = start[:-1]
    a, b = vertices, vertices[nxt]
    cross = np.stack(
        [(a[:, 1] - b[:, 1]) * (a[:, 2] + b[:, 2]), (a[:, 2] - b[:, 2]) * (a[:, 0] + b[:, 0]), (a[:, 0] - b[:, 0]) * (a[:, 1] + b[:, 1])], 1
    )
    normal = np.add.reduceat(cross, start[:-1], axis=0)
    return normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
