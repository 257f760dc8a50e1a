"""Rendering through the glass: background planes, props and fish, z-ordered and anti-aliased.

Everything is projected by the exact refractive model
(:meth:`fishnb.rig.StereoRig.project` on 3D vertices, :func:`backproject`
for the planes):

- **Planes** (back wall, gravel floor, water surface) are ray-cast: the
  exact ray of every node of an 8-px grid is intersected with each plane and
  the plane coordinates are interpolated bilinearly to a half-resolution
  image (the mapping is smooth; the interpolation error is far below a texel,
  see the tests), then textured, lit, hazed, blurred to the wall's defocus and
  upsampled.
- **Props** (leaves, rocks, wood) are flat polygons painted far to near with
  anti-aliased fills; their depths go to a depth buffer.
- **Fish** are meshes rasterised in a per-fish patch at 1-4x supersampling
  (painter's order inside the fish, back faces culled, fins blended with
  their opacity), box-filtered down, blurred by their defocus and by their
  motion during the exposure, cut where a prop is nearer, and composited far
  to near.  A fish-id buffer records which fish is on top of each pixel.
- **Camera**: vignetting, lens blur and signal-dependent sensor noise.

All colours are computed per polygon in display space (0-255, gamma 2.2),
so the per-pixel work is OpenCV fills, resizes and a few array operations.
"""

from typing import NamedTuple

import cv2
import numpy as np

from fishnb.geometry.port import camera_glass_distance
from fishnb.synth.batch import backproject_rays
from fishnb.synth.fish import N_STATIONS as N_STATIONS_FOR_SMOOTHING
from fishnb.synth.fish import FishLook, FishMesh, FishPose, fish_mesh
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
    half_size: tuple[int, int]
    vignette_radius: np.ndarray  # (H, W) float32 squared normalised radius from the principal point


def make_view(rig, side: str) -> View:
    """Back-project the ray grid of one camera (nodes placed so that ``cv2.resize`` interpolates them exactly)."""
    camera, port = rig.view(side)
    w, h = camera.size
    half = ((w + 1) // 2, (h + 1) // 2)
    gw, gh = int(np.ceil(half[0] * 2 / GRID_PX)), int(np.ceil(half[1] * 2 / GRID_PX))
    # Node j of a gw-wide grid resized to the half image sits at half-res x = (j + 0.5) half_w / gw - 0.5;
    # half-res pixel x covers full-res pixels 2x, 2x + 1, centred at u = 2x + 0.5.
    xs = 2 * ((np.arange(gw) + 0.5) * half[0] / gw - 0.5) + 0.5
    ys = 2 * ((np.arange(gh) + 0.5) * half[1] / gh - 0.5) + 0.5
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
        half_size=half,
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


# ---------------------------------------------------------------- static scene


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
        texel = (p[..., list(axes)] - tank.texture_offset_mm[index]) / tank.texel_mm
        shade = light.ambient + (1 - light.ambient) * max(0.0, float(normal @ light.direction))
        shade = shade * (1.0 + light.top_gain * np.clip(-p[..., 1], -300, 300) / 100.0)
        hits.append((t, texel, shade))
    return hits


def render_planes(tank: Tank, view: View, rng: np.random.Generator) -> np.ndarray:
    """The back wall, floor and water surface at half resolution (display, uint8 RGB).

    Each half-resolution pixel takes the nearest plane along its ray; the
    lighting and the haze are smooth and are interpolated from the grid.
    """
    light = tank.lighting
    half = view.half_size
    hits = _plane_hits(tank, view)
    t_grid = np.stack([t for t, _, _ in hits])
    owner_grid = np.argmin(t_grid, axis=0)
    t_near = np.take_along_axis(t_grid, owner_grid[None], 0)[0]
    shade = np.choose(owner_grid, [s for _, _, s in hits])
    factor = (shade[..., None] * light.exposure * light.colour) ** (1 / GAMMA)
    transmission = np.exp(-light.haze_per_mm * t_near)[..., None]
    depth_grid = tank.frame.from_world(view.grid_origin + np.minimum(t_near, 1e4)[..., None] * view.grid_direction)[..., 2]
    sigma_grid = defocus_sigma_px(view, depth_grid, tank.optics) / 2
    # One resize for everything smooth on the grid: 3 ray lengths, gain (3), haze (3), defocus.
    grid = np.concatenate([np.moveaxis(t_grid, 0, -1), factor * transmission, light.haze_rgb * (1 - transmission), sigma_grid[..., None]], axis=-1)
    smooth = cv2.resize(grid.astype(np.float32), half, interpolation=cv2.INTER_LINEAR)
    owner = np.argmin(smooth[..., :3], axis=-1).astype(np.uint8)
    gain, offset, sigma = smooth[..., 3:6], smooth[..., 6:9], smooth[..., 9]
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
        cells = (half[0] // 96 + 2, half[1] // 96 + 2)
        noise = cv2.resize(rng.uniform(-1, 1, cells[::-1]).astype(np.float32), (cells[0] * 24, cells[1] * 24), interpolation=cv2.INTER_CUBIC)
        web = np.clip(1 - np.abs(noise[: half[1] // 4 + 1, : half[0] // 4 + 1]) * 6, 0, 1) ** 2
        web = cv2.resize(web, half, interpolation=cv2.INTER_LINEAR)
        gain *= ((1 + light.caustics * web) ** (1 / GAMMA))[..., None]
    lit = cv2.multiply(image, np.ascontiguousarray(gain), dtype=cv2.CV_32F)
    lit += offset
    result = np.clip(lit, 0, 255).astype(np.uint8)
    # Depth of field: blend two blur levels by each pixel's defocus (half-resolution px).
    low, high = float(np.clip(sigma.min(), 0, 6)), float(np.clip(sigma.max(), 0, 6))
    sharp = cv2.GaussianBlur(result, (0, 0), low) if low > 0.3 else result
    if high - low < 0.3:
        return sharp
    soft = cv2.GaussianBlur(result, (0, 0), high)
    weight = ((np.clip(sigma, low, high) - low) / (high - low))[..., None]
    blended = sharp.astype(np.float32)
    blended += (soft.astype(np.float32) - blended) * weight
    return (blended + 0.5).astype(np.uint8)


def _polygon_colours(tank: Tank, props, centroid_world, normal_world, view: View) -> np.ndarray:
    light = tank.lighting
    lambert = normal_world @ light.direction
    lambert = np.where(props.two_sided, np.abs(lambert), np.maximum(lambert, 0.0))
    radiance = props.albedo * (light.ambient + (1 - light.ambient) * lambert)[:, None] * light.colour
    path = np.linalg.norm(centroid_world - view.centre_world, axis=1) - view.h_air_mm - view.thickness_mm
    return haze(to_display(radiance, light.exposure), np.maximum(path, 0.0), light)


def render_static(tank: Tank, view: View, uv_props: np.ndarray, ok_props: np.ndarray, rng: np.random.Generator) -> Static:
    """Planes plus props (projected vertices ``uv_props (V, 2)``, ``ok_props (V,)``) for one camera.

    Props are painted far to near with anti-aliased fills, each in two
    halves of slightly different shade (a leaf's two sides of the midrib, a
    facet's two triangles).
    """
    w, h = view.size
    image = cv2.resize(render_planes(tank, view, rng), (w, h), interpolation=cv2.INTER_LINEAR)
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
    normal = _newell_normals(vertices_world, start)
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
        halves = _halves(points)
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


def _newell_normals(vertices: np.ndarray, start: np.ndarray) -> np.ndarray:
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


# ---------------------------------------------------------------- fish


class FishLayer(NamedTuple):
    """One fish as composited into one image (what the ground truth needs)."""

    order: int  # position in the far-to-near drawing order
    x0: int  # patch origin (full-resolution px)
    y0: int
    silhouette: np.ndarray  # (h, w) float32 own opacity before blur and occlusion
    inside_fraction: float  # share of the fish's projected area inside the image
    blur_px: float  # motion blur length during the exposure
    blur_dir: np.ndarray  # (2,) unit direction of the motion blur in the image
    defocus_px: float  # defocus sigma
    view_dir: np.ndarray  # (3,) unit direction from the fish towards the camera, in water
    depth_mm: float  # tank depth of the fish's centre, used for the z-order


def _quad_normals(vertices: np.ndarray, quads: np.ndarray) -> np.ndarray:
    v = vertices[quads]
    n = np.cross(v[:, 2] - v[:, 0], v[:, 3] - v[:, 1])
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def _body_albedo(look: FishLook, i: int, mesh: FishMesh) -> np.ndarray:
    cos_a = np.cos(mesh.body_angle)
    w_dorsal = np.clip(cos_a, 0, 1) ** 1.5
    w_belly = np.clip(-cos_a, 0, 1) ** 1.2
    w_flank = 1 - w_dorsal - w_belly
    albedo = w_dorsal[:, None] * look.dorsal[i] + w_flank[:, None] * look.flank[i] + w_belly[:, None] * look.belly[i]
    stripe = (np.abs(cos_a) < 0.3) & (mesh.body_s > 0.22)
    albedo = albedo * np.where(stripe, 1 - look.stripe[i], 1.0)[:, None]
    # Scales and mottling: a fixed pattern per fish.
    pattern = np.random.default_rng(int(look.pattern_seed[i])).lognormal(0.0, 0.09, len(albedo))
    return albedo * pattern[:, None]


def _fixed(uv_px: np.ndarray, x0: int, y0: int, ss: int) -> np.ndarray:
    """Image pixels -> 1/16-px fixed-point coordinates of a patch at ``ss``x supersampling."""
    patch = (uv_px - np.array([x0, y0]) + 0.5) * ss - 0.5
    return np.round(patch * 16).astype(np.int32)


def _line_kernel(length_px: float, direction: np.ndarray) -> np.ndarray:
    size = 2 * int(np.ceil(length_px / 2)) + 1
    kernel = np.zeros((size, size), np.float32)
    c = size // 2
    half = 0.5 * length_px * direction
    p0 = np.round((c - half) * 16).astype(int)
    p1 = np.round((c + half) * 16).astype(int)
    cv2.line(kernel, tuple(int(v) for v in p0), tuple(int(v) for v in p1), 1.0, 1, cv2.LINE_AA, 4)
    return kernel / kernel.sum()


class FishFrame(NamedTuple):
    """The fish of one frame: pose, look and velocity (mm/s, world)."""

    pose: FishPose
    look: FishLook
    velocity: np.ndarray  # (n, 3)


def fish_points(frame: FishFrame, viewer, exposure_s: float) -> tuple[FishMesh, np.ndarray, np.ndarray]:
    """Mesh, keypoints ``(n, 5, 3)`` and keypoints at the end of the exposure ``(n, 5, 3)``."""
    from fishnb.synth.fish import keypoints

    mesh = fish_mesh(frame.pose)
    kp = keypoints(frame.pose, viewer)
    return mesh, kp, kp + frame.velocity[:, None, :] * exposure_s


def render_fish(
    image: np.ndarray,
    static: Static,
    fish_id_buffer: np.ndarray,
    view: View,
    tank: Tank,
    frame: FishFrame,
    mesh: FishMesh,
    uv_mesh: np.ndarray,
    ok_mesh: np.ndarray,
    uv_kp: np.ndarray,
    uv_kp_end: np.ndarray,
    water_dir: np.ndarray,
) -> list:
    """Composite every fish into ``image`` (in place), far to near; returns a :class:`FishLayer` or None per fish.

    ``uv_mesh (n, V, 2)`` are the exact pixels of the mesh vertices,
    ``uv_kp``/``uv_kp_end (n, 5, 2)`` those of the keypoints at the start and
    end of the exposure, ``water_dir (n, 3)`` the in-water direction of the
    ray that reaches each fish (from the camera).  The static scene's near
    layer is laid over when the drawing reaches fish nearer than it.
    """
    w, h = view.size
    n = len(frame.pose.length_mm)
    centre = mesh.vertices.mean(axis=1)
    depth = tank.frame.from_world(centre)[:, 2]
    defocus = defocus_sigma_px(view, depth, tank.optics)
    layers = [None] * n
    overlay_pending = static.near_rgb is not None
    for order, i in enumerate(np.argsort(-depth)):
        if overlay_pending and depth[i] < static.near_depth_mm:
            _overlay(image, static)
            overlay_pending = False
        if not ok_mesh[i].all():
            continue
        uv = uv_mesh[i]
        motion = np.nanmean(uv_kp_end[i] - uv_kp[i], axis=0)
        blur = float(np.linalg.norm(motion))
        margin = int(np.ceil(3 * defocus[i] + blur + 3))
        lo = np.floor(uv.min(axis=0)).astype(int) - margin
        hi = np.ceil(uv.max(axis=0)).astype(int) + margin + 1
        x0, y0 = max(lo[0], 0), max(lo[1], 0)
        x1, y1 = min(hi[0], w), min(hi[1], h)
        if x1 <= x0 or y1 <= y0:
            continue
        extent = float(np.linalg.norm(hi - lo))
        view_dir = -water_dir[i]
        patch, front = _rasterise(mesh, i, uv, (x0, y0, x1, y1), extent, view_dir, frame.look, tank, view)
        silhouette = patch[..., 3].copy()
        if defocus[i] > 2.0:
            # A stack blur (triangular, sd = radius / 2.45) costs the same for any radius.
            patch = cv2.stackBlur(patch, (2 * int(round(2.45 * defocus[i])) + 1,) * 2)
        elif defocus[i] > 0.3:
            patch = cv2.GaussianBlur(patch, (0, 0), float(defocus[i]))
        direction = motion / blur if blur > 1e-6 else np.array([1.0, 0.0])
        if blur > 1.0:
            patch = cv2.filter2D(patch, -1, _line_kernel(blur, direction), borderType=cv2.BORDER_CONSTANT)
        patch[static.depth_far[y0:y1, x0:x1] < depth[i]] = 0.0
        alpha = patch[..., 3:4]
        region = image[y0:y1, x0:x1].astype(np.float32)
        region *= 1.0 - alpha
        if static.vignette is not None:
            patch[..., :3] *= static.vignette[y0:y1, x0:x1, None]
        region += patch[..., :3] + 0.5
        image[y0:y1, x0:x1] = np.clip(region, 0, 255).astype(np.uint8)
        fish_id_buffer[y0:y1, x0:x1][alpha[..., 0] > 0.5] = order
        layers[i] = FishLayer(
            order=order,
            x0=x0,
            y0=y0,
            silhouette=silhouette,
            inside_fraction=_inside_fraction(uv, mesh, front, w, h),
            blur_px=blur,
            blur_dir=direction,
            defocus_px=float(defocus[i]),
            view_dir=view_dir,
            depth_mm=float(depth[i]),
        )
    if overlay_pending:
        _overlay(image, static)
    return layers


def _overlay(image: np.ndarray, static: Static) -> None:
    """Lay the blurred near props over the image: ``image (1 - alpha) + rgb`` (within their bounding box)."""
    x, y, w, h = static.near_box
    alpha, rgb = static.near_alpha[y : y + h, x : x + w], static.near_rgb[y : y + h, x : x + w]
    out = image[y : y + h, x : x + w].astype(np.float32)
    out *= 1.0 - alpha
    out += rgb + 0.5
    np.clip(out, 0, 255, out=out)
    image[y : y + h, x : x + w] = out.astype(np.uint8)


def _fish_colours(mesh: FishMesh, i: int, look: FishLook, tank: Tank, view: View, view_dir: np.ndarray):
    """Display colours of the body quads and the fin quads, and the fins' opacities."""
    light = tank.lighting
    vertices = mesh.vertices[i]
    n_body = _quad_normals(vertices, mesh.body_quads)
    lambert = np.maximum(n_body @ light.direction, 0.0)
    half_vec = light.direction + view_dir
    half_vec /= np.linalg.norm(half_vec)
    spec = look.silver[i] * np.maximum(n_body @ half_vec, 0.0) ** 16
    radiance = _body_albedo(look, i, mesh) * (light.ambient + (1 - light.ambient) * lambert)[:, None] * light.colour + spec[:, None]
    path = max(float(np.linalg.norm(vertices.mean(axis=0) - view.centre_world)) - view.h_air_mm - view.thickness_mm, 0.0)
    body_rgb = haze(to_display(radiance, light.exposure), path, light)
    n_fin = _quad_normals(vertices, mesh.fin_quads)
    # Margins of the median fins carry the morph's colour, softly.
    fin_albedo = np.where(mesh.fin_edge[:, None] > 0, 0.6 * look.fin_margin[i] + 0.4 * look.fin[i], look.fin[i])
    fin_rad = fin_albedo * (light.ambient + (1 - light.ambient) * np.abs(n_fin @ light.direction))[:, None] * light.colour
    fin_rgb = haze(to_display(fin_rad, light.exposure), path, light)
    fin_alpha = np.where(mesh.fin_kind == 0, look.caudal_alpha[i], look.fin_alpha[i])
    rays = 0.85 + 0.3 * (np.arange(len(fin_alpha)) % 2)
    fin_alpha = np.clip(fin_alpha * np.where(mesh.fin_edge > 0, 1.3, 1.0) * rays, 0, 1)
    return n_body, body_rgb, fin_rgb, fin_alpha, path


def _rasterise(mesh: FishMesh, i: int, uv: np.ndarray, box, extent: float, view_dir: np.ndarray, look: FishLook, tank: Tank, view: View):
    """Premultiplied RGBA patch of fish ``i`` over ``box = (x0, y0, x1, y1)`` and its front-facing body quads.

    Supersampled 1-4x by the fish's size in the image, then box-filtered down;
    body quads facing the camera are painted far to near, fin quads blended
    with their opacity in the same order, the eye facing the camera on top.
    Large fish get their flat facets smoothed (the colour, not the outline).
    """
    x0, y0, x1, y1 = box
    ss = 4 if extent < 60 else 3 if extent < 160 else 2 if extent < 500 else 1
    while ss > 1 and (x1 - x0) * (y1 - y0) * ss * ss > 6e6:
        ss -= 1
    patch = np.zeros(((y1 - y0) * ss, (x1 - x0) * ss, 4), np.float32)
    vertices = mesh.vertices[i]
    fixed = _fixed(uv, x0, y0, ss)
    n_body, body_rgb, fin_rgb, fin_alpha, path = _fish_colours(mesh, i, look, tank, view, view_dir)
    front = n_body @ view_dir > 0
    a_body = float(look.body_alpha[i])
    depth_body = vertices[mesh.body_quads].mean(axis=1) @ view_dir
    depth_fin = vertices[mesh.fin_quads].mean(axis=1) @ view_dir
    kinds = np.unique(mesh.fin_kind)
    depth_kind = np.array([depth_fin[mesh.fin_kind == k].mean() for k in kinds])
    body_items = np.flatnonzero(front)
    # Painter's order over front-facing body quads and whole fins (each fin blended at once).
    order = np.argsort(np.concatenate([depth_body[body_items], depth_kind]))
    n_front = len(body_items)
    for k in order:
        if k < n_front:
            q = body_items[k]
            colour = body_rgb[q] * a_body
            cv2.fillConvexPoly(patch, fixed[mesh.body_quads[q]], (*colour.tolist(), a_body), cv2.LINE_8, 4)
        else:
            quads = np.flatnonzero(mesh.fin_kind == kinds[k - n_front])
            _blend_fin(patch, [fixed[mesh.fin_quads[q]] for q in quads], fin_rgb[quads], fin_alpha[quads])
    light = tank.lighting
    for eye in mesh.eyes:
        # Each disc's vertex order makes its Newell normal point out of the head.
        eye_normal = _newell_normals(vertices[eye], np.array([0, len(eye)]))[0]
        if eye_normal @ view_dir < 0.15:
            continue
        shade = light.ambient + (1 - light.ambient) * max(0.0, float(eye_normal @ light.direction))
        iris = haze(to_display(np.array([0.55, 0.52, 0.42]) * shade * light.colour, light.exposure), path, light)
        pupil = haze(to_display(np.array([0.01, 0.01, 0.012]), light.exposure), path, light)
        centre_uv = uv[eye].mean(axis=0)
        cv2.fillConvexPoly(patch, fixed[eye], (*iris.tolist(), 1.0), cv2.LINE_8, 4)
        inner = centre_uv + 0.55 * (uv[eye] - centre_uv)
        cv2.fillConvexPoly(patch, _fixed(inner, x0, y0, ss), (*pupil.tolist(), 1.0), cv2.LINE_8, 4)
    if ss > 1:
        patch = cv2.resize(patch, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    if extent > 200:
        # Normalised convolution: smooth colour over ~ a third of a ring spacing, keep the outline.
        radius = 2 * int(round(2.45 * 0.3 * extent / N_STATIONS_FOR_SMOOTHING)) + 1
        colour = cv2.stackBlur(patch, (radius, radius))
        patch[..., :3] = colour[..., :3] / np.maximum(colour[..., 3:4], 1e-3) * patch[..., 3:4]
    return patch, front


def _blend_fin(patch: np.ndarray, polygons: list, rgb: np.ndarray, alpha: np.ndarray) -> None:
    """Blend a fin's quads (premultiplied RGBA ``patch``): ``patch (1 - m) + [c, m]``, ``m`` the quads' opacities."""
    points = np.concatenate(polygons)
    lo = np.maximum(points.min(axis=0) // 16, 0)
    hi = np.minimum(points.max(axis=0) // 16 + 2, [patch.shape[1], patch.shape[0]])
    if np.any(hi <= lo):
        return
    layer = np.zeros((hi[1] - lo[1], hi[0] - lo[0], 4), np.float32)
    for polygon, colour, a in zip(polygons, rgb, alpha):
        cv2.fillConvexPoly(layer, polygon - lo * 16, (*(colour * a).tolist(), float(a)), cv2.LINE_8, 4)
    roi = patch[lo[1] : hi[1], lo[0] : hi[0]]
    roi *= 1.0 - layer[..., 3:4]
    roi += layer


def _inside_fraction(uv, mesh: FishMesh, front, w, h) -> float:
    """Share of the projected area of the fish's front faces that lies inside the image."""
    quads = uv[mesh.body_quads[front]]
    if len(quads) == 0:
        return 0.0
    d1, d2 = quads[:, 2] - quads[:, 0], quads[:, 3] - quads[:, 1]
    area = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    c = quads.mean(axis=1)
    inside = (c[:, 0] >= -0.5) & (c[:, 0] < w - 0.5) & (c[:, 1] >= -0.5) & (c[:, 1] < h - 0.5)
    total = area.sum()
    return float(area[inside].sum() / total) if total > 0 else 0.0


# ---------------------------------------------------------------- camera


class NoiseBank:
    """A reusable field of standard-normal noise (int8, scaled by 20) cut at random offsets per image."""

    SCALE = 20.0

    def __init__(self, seed: int, size: tuple[int, int], pad: int = 97):
        rng = np.random.default_rng([seed, 7])
        w, h = size
        # One channel (cv2.randn's scalar sd would fill only the first of three), viewed as RGB.
        noise = np.empty((h + pad, (w + pad) * 3), np.float32)
        cv2.setRNGSeed(int(rng.integers(2**31)))
        cv2.randn(noise, 0.0, self.SCALE)
        self.field = np.clip(noise, -127, 127).astype(np.int8).reshape(h + pad, w + pad, 3)
        self.pad = pad

    def cut(self, rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
        dx, dy = rng.integers(0, self.pad, 2)
        return self.field[dy : dy + size[1], dx : dx + size[0]]


def finish(image: np.ndarray, view: View, optics, rng: np.random.Generator, noise: NoiseBank) -> np.ndarray:
    """Lens blur and signal-dependent sensor noise (variance ``g I + r``) on a uint8 RGB image.

    Saturating OpenCV integer arithmetic: the noise is ``N(0, 1) x sigma(I)``
    with ``sigma`` from a look-up table (1/25 grey-level steps).  (Vignetting
    is applied with the static scene, see :func:`render_static`.)
    """
    w, h = view.size
    sigma = optics.psf_sigma_px * w / 2448
    signal = cv2.GaussianBlur(image, (0, 0), sigma) if sigma > 0.25 else image
    table = np.clip(np.round(25 * np.sqrt(optics.noise_gain * np.arange(256) + optics.noise_floor)), 0, 255).astype(np.uint8)
    std = cv2.LUT(signal, table)
    grain = cv2.multiply(noise.cut(rng, view.size), std, scale=1 / (25.0 * NoiseBank.SCALE), dtype=cv2.CV_16S)
    return cv2.add(signal, grain, dtype=cv2.CV_8U)
