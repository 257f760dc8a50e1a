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
    """The rendered static scene of one camera: display image and the props' depth buffer."""

    image: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32 tank depth of the nearest prop, inf where none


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
    gain = cv2.resize((factor * transmission).astype(np.float32), half, interpolation=cv2.INTER_LINEAR)
    offset = cv2.resize((light.haze_rgb * (1 - transmission)).astype(np.float32), half, interpolation=cv2.INTER_LINEAR)
    t_half = [cv2.resize(t.astype(np.float32), half, interpolation=cv2.INTER_LINEAR) for t, _, _ in hits]
    owner = np.argmin(np.stack(t_half), axis=0).astype(np.uint8)
    image = np.zeros((half[1], half[0], 3), np.uint8)
    for index, ((_, texel, _), texture) in enumerate(zip(hits, (tank.wall, tank.floor, tank.surface))):
        mask = owner == index
        rows = np.flatnonzero(mask.any(axis=1))
        if len(rows) == 0:
            continue
        r0, r1 = rows[0], rows[-1] + 1
        maps = cv2.resize(texel.astype(np.float32), half, interpolation=cv2.INTER_LINEAR)[r0:r1]
        sampled = cv2.remap(texture, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        cv2.copyTo(sampled, mask[r0:r1].astype(np.uint8), image[r0:r1])
    if light.caustics > 0:
        cells = (half[0] // 96 + 2, half[1] // 96 + 2)
        noise = cv2.resize(rng.uniform(-1, 1, cells[::-1]).astype(np.float32), (cells[0] * 24, cells[1] * 24), interpolation=cv2.INTER_CUBIC)
        web = np.clip(1 - np.abs(noise[: half[1] // 4 + 1, : half[0] // 4 + 1]) * 6, 0, 1) ** 2
        web = cv2.resize(web, half, interpolation=cv2.INTER_LINEAR)
        gain *= ((1 + light.caustics * web) ** (1 / GAMMA))[..., None]
    lit = cv2.multiply(image, gain, dtype=cv2.CV_32F)
    lit += offset
    result = np.clip(lit, 0, 255).astype(np.uint8)
    sigma = float(defocus_sigma_px(view, tank.back_mm, tank.optics)) / 2
    return cv2.GaussianBlur(result, (0, 0), sigma) if sigma > 0.3 else result


def _polygon_colours(tank: Tank, props, centroid_world, normal_world, view: View) -> np.ndarray:
    light = tank.lighting
    lambert = normal_world @ light.direction
    lambert = np.where(props.two_sided, np.abs(lambert), np.maximum(lambert, 0.0))
    radiance = props.albedo * (light.ambient + (1 - light.ambient) * lambert)[:, None] * light.colour
    path = np.linalg.norm(centroid_world - view.centre_world, axis=1) - view.h_air_mm - view.thickness_mm
    return haze(to_display(radiance, light.exposure), np.maximum(path, 0.0), light)


def render_static(tank: Tank, view: View, uv_props: np.ndarray, ok_props: np.ndarray, rng: np.random.Generator) -> Static:
    """Planes plus props (projected vertices ``uv_props (V, 2)``, ``ok_props (V,)``) for one camera."""
    w, h = view.size
    image = cv2.resize(render_planes(tank, view, rng), (w, h), interpolation=cv2.INTER_LINEAR)
    depth = np.full((h, w), np.inf, np.float32)
    props = tank.props
    if props.count == 0:
        return Static(image, depth)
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
    for p in np.argsort(-centroid_depth):
        if not valid[p]:
            continue
        points = fixed[start[p] : start[p + 1]]
        cv2.fillPoly(image, [points], tuple(float(c) for c in colours[p]), cv2.LINE_AA, 4)
        cv2.fillPoly(depth, [points], float(centroid_depth[p]), cv2.LINE_8, 4)
    return Static(image, depth)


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
    depth_buffer: np.ndarray,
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
    ray that reaches each fish (from the camera).
    """
    w, h = view.size
    light, optics = tank.lighting, tank.optics
    pose, look = frame.pose, frame.look
    n = len(pose.length_mm)
    centre = mesh.vertices.mean(axis=1)
    depth = tank.frame.from_world(centre)[:, 2]
    layers = [None] * n
    defocus = defocus_sigma_px(view, depth, optics)
    normals_body = [_quad_normals(mesh.vertices[i], mesh.body_quads) for i in range(n)]
    for order, i in enumerate(np.argsort(-depth)):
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
        ss = 4 if extent < 60 else 3 if extent < 160 else 2 if extent < 500 else 1
        while ss > 1 and (x1 - x0) * (y1 - y0) * ss * ss > 6e6:
            ss -= 1
        patch = np.zeros(((y1 - y0) * ss, (x1 - x0) * ss, 4), np.float32)
        view_dir = -water_dir[i]
        vertices = mesh.vertices[i]
        fixed = _fixed(uv, x0, y0, ss)
        # Body: front faces only, far to near; fins: both faces, blended.
        n_body = normals_body[i]
        body_centres = vertices[mesh.body_quads].mean(axis=1)
        front = n_body @ view_dir > 0
        albedo = _body_albedo(look, i, mesh)
        lambert = np.maximum(n_body @ light.direction, 0.0)
        half_vec = light.direction + view_dir
        half_vec /= np.linalg.norm(half_vec)
        spec = look.silver[i] * np.maximum(n_body @ half_vec, 0.0) ** 16
        radiance = albedo * (light.ambient + (1 - light.ambient) * lambert)[:, None] * light.colour + spec[:, None]
        path = max(float(np.linalg.norm(centre[i] - view.centre_world)) - view.h_air_mm - view.thickness_mm, 0.0)
        body_rgb = haze(to_display(radiance, light.exposure), path, light)
        fin_centres = vertices[mesh.fin_quads].mean(axis=1)
        n_fin = _quad_normals(vertices, mesh.fin_quads)
        fin_albedo = np.where(mesh.fin_edge[:, None] > 0, look.fin_margin[i], look.fin[i])
        fin_rad = fin_albedo * (light.ambient + (1 - light.ambient) * np.abs(n_fin @ light.direction))[:, None] * light.colour
        fin_rgb = haze(to_display(fin_rad, light.exposure), path, light)
        fin_alpha = np.where(mesh.fin_kind == 0, look.caudal_alpha[i], look.fin_alpha[i])
        fin_alpha = np.clip(fin_alpha * np.where(mesh.fin_edge > 0, 1.5, 1.0) * (0.85 + 0.3 * (np.arange(len(fin_alpha)) % 2)), 0, 1)
        a_body = float(look.body_alpha[i])
        items = [(float(c @ view_dir), 0, q) for q, c in zip(np.flatnonzero(front), body_centres[front])]
        items += [(float(c @ view_dir), 1, q) for q, c in enumerate(fin_centres)]
        items.sort(key=lambda item: item[0])
        for _, kind, q in items:
            if kind == 0:
                colour = body_rgb[q] * a_body
                cv2.fillConvexPoly(patch, fixed[mesh.body_quads[q]], (*colour.tolist(), a_body), cv2.LINE_8, 4)
            else:
                _blend_polygon(patch, fixed[mesh.fin_quads[q]], fin_rgb[q], float(fin_alpha[q]))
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
        silhouette = patch[..., 3].copy()
        if defocus[i] > 2.0:
            # A stack blur (triangular, sd = radius / 2.45) costs the same for any radius.
            patch = cv2.stackBlur(patch, (2 * int(round(2.45 * defocus[i])) + 1,) * 2)
        elif defocus[i] > 0.3:
            patch = cv2.GaussianBlur(patch, (0, 0), float(defocus[i]))
        direction = motion / blur if blur > 1e-6 else np.array([1.0, 0.0])
        if blur > 1.0:
            patch = cv2.filter2D(patch, -1, _line_kernel(blur, direction), borderType=cv2.BORDER_CONSTANT)
        in_front = depth_buffer[y0:y1, x0:x1] < depth[i]
        patch[in_front] = 0.0
        alpha = patch[..., 3:4]
        region = image[y0:y1, x0:x1].astype(np.float32)
        region = region * (1.0 - alpha) + patch[..., :3]
        image[y0:y1, x0:x1] = np.clip(region + 0.5, 0, 255).astype(np.uint8)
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
    return layers


def _blend_polygon(patch: np.ndarray, points: np.ndarray, rgb: np.ndarray, alpha: float) -> None:
    """``patch = patch (1 - a m) + [rgb a, a] m`` for the polygon's mask ``m`` (premultiplied RGBA)."""
    lo = np.maximum(points.min(axis=0) // 16, 0)
    hi = np.minimum(points.max(axis=0) // 16 + 2, [patch.shape[1], patch.shape[0]])
    if np.any(hi <= lo):
        return
    mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.float32)
    cv2.fillConvexPoly(mask, points - lo * 16, alpha, cv2.LINE_8, 4)
    roi = patch[lo[1] : hi[1], lo[0] : hi[0]]
    roi *= 1.0 - mask[..., None]
    roi += mask[..., None] * np.array([*rgb, 1.0], np.float32)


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
        noise = np.empty((h + pad, w + pad, 3), np.float32)
        cv2.setRNGSeed(int(rng.integers(2**31)))
        cv2.randn(noise, 0.0, self.SCALE)
        self.field = np.clip(noise, -127, 127).astype(np.int8)
        self.pad = pad

    def cut(self, rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
        dx, dy = rng.integers(0, self.pad, 2)
        return self.field[dy : dy + size[1], dx : dx + size[0]]


def finish(image: np.ndarray, view: View, optics, rng: np.random.Generator, noise: NoiseBank, flicker: float = 1.0) -> np.ndarray:
    """Lens blur, vignetting and signal-dependent sensor noise (variance ``g I + r``) on a uint8 RGB image.

    Saturating OpenCV integer arithmetic throughout: the noise is
    ``N(0, 1) x sigma(I)`` with ``sigma`` from a look-up table (1/25 grey-level steps).
    """
    w, h = view.size
    sigma = optics.psf_sigma_px * w / 2448
    blurred = cv2.GaussianBlur(image, (0, 0), sigma) if sigma > 0.25 else image
    radius = np.minimum(view.vignette_radius, 1.6) / 1.6
    gain = np.clip(255 * (1.0 - optics.vignetting * radius), 0, 255).astype(np.uint8)
    signal = cv2.multiply(blurred, cv2.merge([gain, gain, gain]), scale=flicker / 255.0, dtype=cv2.CV_8U)
    table = np.clip(np.round(25 * np.sqrt(optics.noise_gain * np.arange(256) + optics.noise_floor)), 0, 255).astype(np.uint8)
    std = cv2.LUT(signal, table)
    grain = cv2.multiply(noise.cut(rng, view.size), std, scale=1 / (25.0 * NoiseBank.SCALE), dtype=cv2.CV_16S)
    return cv2.add(signal, grain, dtype=cv2.CV_8U)
