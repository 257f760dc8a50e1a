"""Fish as anti-aliased sprites: rasterised through the exact projection, blurred, z-ordered and composited.

Each fish is a mesh (:mod:`fishnb.synth.fish`) whose vertices are projected
exactly through the glass.  In a per-fish patch at 1-4x supersampling its
front-facing body quads are painted far to near and its fins blended with
their opacity; the patch is box-filtered down (anti-aliasing), the facets of
large fish are softened, the eye facing the camera is laid on top, then the
patch is blurred by the fish's defocus and its motion during the exposure,
cut where a prop is nearer, and composited far to near into the image.  A
fish-id buffer records which fish is on top of each pixel (the truth of
occlusion).  Colours are computed per quad in display space.
"""

from typing import NamedTuple

import cv2
import numpy as np

from fishnb.synth.fish import N_STATIONS, PUPIL, FishLook, FishMesh, FishPose, fish_mesh, keypoints
from fishnb.synth.render import Static, View, defocus_sigma_px, haze, newell_normals, to_display
from fishnb.synth.tank import Tank
from fishnb.synth.vectors import cross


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
    n = cross(v[:, 2] - v[:, 0], v[:, 3] - v[:, 1])
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def _body_albedo(look: FishLook, i: int, mesh: FishMesh) -> np.ndarray:
    cos_a = np.cos(mesh.body_angle)
    w_dorsal = np.clip(cos_a, 0, 1) ** 1.5
    w_belly = np.clip(-cos_a, 0, 1) ** 1.2
    w_flank = 1 - w_dorsal - w_belly
    albedo = w_dorsal[:, None] * look.dorsal[i] + w_flank[:, None] * look.flank[i] + w_belly[:, None] * look.belly[i]
    # The dark line of Oryzias along the lower flank, from behind the head to the peduncle.
    from_back = np.minimum(mesh.body_angle, 2 * np.pi - mesh.body_angle)
    stripe = (np.abs(from_back - 0.58 * np.pi) < 0.1 * np.pi) & (mesh.body_s > 0.22)
    albedo = albedo * np.where(stripe, 1 - look.stripe[i], 1.0)[:, None]
    # Scales and mottling: a fixed pattern per fish.
    pattern = np.random.default_rng(int(look.pattern_seed[i])).lognormal(0.0, 0.12, len(albedo))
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
        direction = motion / blur if blur > 1e-6 else np.array([1.0, 0.0])
        if _beyond(uv, w, h):
            # Refraction at grazing angles throws fish outside the view thousands of px out, with as long a motion
            # blur, whose margin alone reaches into the image: nothing of the fish lands in that patch, so it is
            # not rasterised, blurred (a kernel as long as the blur) and added as zeros; its record stays.
            silhouette, front = np.zeros((0, 0), np.float32), _quad_normals(mesh.vertices[i], mesh.body_quads) @ view_dir > 0
        else:
            patch, front = _rasterise(mesh, i, uv, (x0, y0, x1, y1), extent, view_dir, frame.look, tank, view)
            silhouette = patch[..., 3].copy()
            _blur_and_composite(image, fish_id_buffer, static, patch, (x0, y0, x1, y1), float(defocus[i]), blur, direction, depth[i], order)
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


def _beyond(uv: np.ndarray, w: int, h: int) -> bool:
    """Whether projected vertices ``(V, 2)`` lie wholly beyond the image, so that no pixel of it is covered (2 px to spare)."""
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    return bool(hi[0] < -2 or hi[1] < -2 or lo[0] > w + 1 or lo[1] > h + 1)


def _blur_and_composite(image, fish_id_buffer, static: Static, patch, box, defocus: float, blur: float, direction, depth_mm: float, order: int) -> None:
    """Blur a fish's patch by its defocus and motion, cut it where a prop is nearer, and lay it over ``image`` (in place)."""
    x0, y0, x1, y1 = box
    if defocus > 2.0:
        # A stack blur (triangular, sd = radius / 2.45) costs the same for any radius.
        patch = cv2.stackBlur(patch, (2 * int(round(2.45 * defocus)) + 1,) * 2)
    elif defocus > 0.3:
        patch = cv2.GaussianBlur(patch, (0, 0), defocus)
    if blur > 1.0:
        patch = cv2.filter2D(patch, -1, _line_kernel(blur, direction), borderType=cv2.BORDER_CONSTANT)
    patch[static.depth_far[y0:y1, x0:x1] < depth_mm] = 0.0
    alpha = patch[..., 3:4]
    region = image[y0:y1, x0:x1].astype(np.float32)
    region *= 1.0 - alpha
    if static.vignette is not None:
        patch[..., :3] *= static.vignette[y0:y1, x0:x1, None]
    region += patch[..., :3] + 0.5
    image[y0:y1, x0:x1] = np.clip(region, 0, 255, out=region)  # the assignment truncates to uint8
    fish_id_buffer[y0:y1, x0:x1][alpha[..., 0] > 0.5] = order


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
    quad_points = fixed[mesh.body_quads]
    colours = np.concatenate([body_rgb * a_body, np.full((len(body_rgb), 1), a_body)], axis=1).tolist()
    for k in order:
        if k < n_front:
            q = body_items[k]
            cv2.fillConvexPoly(patch, quad_points[q], colours[q], cv2.LINE_8, 4)
        else:
            quads = np.flatnonzero(mesh.fin_kind == kinds[k - n_front])
            _blend_fin(patch, [fixed[mesh.fin_quads[q]] for q in quads], fin_rgb[quads], fin_alpha[quads])
    if ss > 1:
        patch = cv2.resize(patch, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    if extent > 200:
        # Normalised convolution over ~ a sixth of a ring spacing softens the flat facets, keeps outline and stripes.
        radius = 2 * int(round(2.45 * 0.16 * extent / N_STATIONS)) + 1
        colour = cv2.stackBlur(patch, (radius, radius))
        patch[..., :3] = colour[..., :3] / np.maximum(colour[..., 3:4], 1e-3) * patch[..., 3:4]
    _draw_eyes(patch, mesh, i, uv, (x0, y0), view_dir, tank, path)
    return patch, front


def _draw_eyes(patch: np.ndarray, mesh: FishMesh, i: int, uv: np.ndarray, origin, view_dir: np.ndarray, tank: Tank, path_mm: float) -> None:
    """Lay the eye that faces the camera (silvery iris, black pupil), supersampled, over the display-resolution patch."""
    light = tank.lighting
    vertices = mesh.vertices[i]
    for eye in mesh.eyes:
        # Each disc's vertex order makes its Newell normal point out of the head.
        eye_normal = newell_normals(vertices[eye], np.array([0, len(eye)]))[0]
        facing = float(eye_normal @ view_dir)
        if facing < 0.1:
            continue
        points = uv[eye]
        lo = np.floor(points.min(axis=0)).astype(int) - 1 - np.array(origin)
        hi = np.ceil(points.max(axis=0)).astype(int) + 2 - np.array(origin)
        lo, hi = np.maximum(lo, 0), np.minimum(hi, [patch.shape[1], patch.shape[0]])
        if np.any(hi <= lo):
            continue
        layer = np.zeros(((hi[1] - lo[1]) * 4, (hi[0] - lo[0]) * 4, 4), np.float32)
        corner = np.array(origin) + lo
        shade = light.ambient + (1 - light.ambient) * max(0.0, float(eye_normal @ light.direction))
        iris = haze(to_display(np.array([0.3, 0.32, 0.3]) * shade * light.colour, light.exposure), path_mm, light)
        pupil = haze(to_display(np.array([0.01, 0.01, 0.012]), light.exposure), path_mm, light)
        centre = points.mean(axis=0)
        cv2.fillConvexPoly(layer, _fixed(points, *corner, 4), (*iris.tolist(), 1.0), cv2.LINE_8, 4)
        cv2.fillConvexPoly(layer, _fixed(centre + PUPIL * (points - centre), *corner, 4), (*pupil.tolist(), 1.0), cv2.LINE_8, 4)
        layer = cv2.resize(layer, (hi[0] - lo[0], hi[1] - lo[1]), interpolation=cv2.INTER_AREA)
        roi = patch[lo[1] : hi[1], lo[0] : hi[0]]
        roi *= 1.0 - layer[..., 3:4]
        roi += layer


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
