"""The tank behind the glass: its frame, walls, floor, water, light and the camera settings of a clip.

Tank coordinates ``(a, b, d)`` (mm): ``d`` is the depth behind the
water-side glass surface along the port normal, ``b`` points down (the
component of the left camera's ``y`` axis across the normal) and ``a`` to
the right; the origin lies on the water-side surface in front of the middle
of the two cameras.  The back wall is the plane ``d = back_mm``, the gravel
floor ``b = floor_mm - floor_slope d`` (it rises towards the back), the
water surface ``b = surface_mm``.  What a scene holds (textures, props, the
surface, fixed light and camera settings) is a :class:`Scene` of :data:`SCENES`.
"""

from typing import NamedTuple

import numpy as np

from fishnb.rig import StereoRig
from fishnb.synth.batch import backproject_rays
from fishnb.synth.plants import Props, random_props
from fishnb.synth.textures import TextureBank
from fishnb.synth.vectors import cross


class Scene(NamedTuple):
    """What a scene holds; the tank, its lighting and the camera settings are drawn from it.

    ``textures`` are the kinds (:mod:`fishnb.synth.textures`) of the back
    wall, the floor and the underside of the water surface; ``white_wall``
    selects the brighter exposure and haze of a white back wall and fewer
    plants; ``props`` whether plants, rocks and wood stand in the tank;
    ``surface_in_view`` the share of clips that see the water surface.
    ``lighting`` and ``optics`` fix fields of :class:`Lighting` and
    :class:`Optics` that are otherwise drawn per clip (the draws still
    happen, so fixing a field leaves every other draw as it was).
    """

    name: str
    textures: tuple[str, str, str]
    white_wall: bool
    props: bool
    surface_in_view: float
    lighting: dict
    optics: dict


# The known-answer scene: flat walls, no props, haze, caustics or surface; a pinhole
# (f-number infinite: no depth of field), an instantaneous shutter (no motion blur),
# no lens blur, sensor noise or vignetting.
PLAIN_LIGHTING = {"caustics": 0.0, "haze_per_mm": 0.0, "top_gain": 0.0}
PLAIN_OPTICS = {"exposure_ms": 0.0, "f_number": float("inf"), "noise_gain": 0.0, "noise_floor": 0.0, "vignetting": 0.0, "psf_sigma_px": 0.0}
# A tank none of the shipped models saw: green, turbid water (three times the haze of the
# other scenes), a soft lens and a noisy sensor: blurry, low-contrast fish as in real photographs.
MURKY_LIGHTING = {"haze_per_mm": 0.004, "haze_rgb": np.array([70.0, 110.0, 60.0])}
MURKY_OPTICS = {"psf_sigma_px": 1.8, "noise_gain": 0.35}
SCENES = {
    "noBG": Scene("noBG", ("busy", "gravel", "surface"), white_wall=False, props=True, surface_in_view=0.35, lighting={}, optics={}),
    "wBG": Scene("wBG", ("paper", "gravel", "surface"), white_wall=True, props=True, surface_in_view=0.35, lighting={}, optics={}),
    "plain": Scene("plain", ("flat", "flat", "flat"), white_wall=True, props=False, surface_in_view=0.0, lighting=PLAIN_LIGHTING, optics=PLAIN_OPTICS),
    "murky": Scene("murky", ("busy", "gravel", "surface"), white_wall=False, props=True, surface_in_view=0.35, lighting=MURKY_LIGHTING, optics=MURKY_OPTICS),
}


class TankFrame(NamedTuple):
    """Origin and unit axes (world frame) of tank coordinates."""

    origin: np.ndarray
    right: np.ndarray
    down: np.ndarray
    depth: np.ndarray

    @property
    def R_world_tank(self) -> np.ndarray:
        return np.stack([self.right, self.down, self.depth], axis=1)

    def to_world(self, abd) -> np.ndarray:
        return self.origin + np.asarray(abd, float) @ self.R_world_tank.T

    def from_world(self, p_world) -> np.ndarray:
        return (np.asarray(p_world, float) - self.origin) @ self.R_world_tank


def tank_frame(rig: StereoRig) -> TankFrame:
    """The tank frame of a rig: ``d`` along the port normal, ``b`` along the left camera's ``y`` made orthogonal."""
    port = rig.port_left
    normal = np.asarray(port.normal, float) if port is not None else np.array([0.0, 0.0, 1.0])
    surface = float(port.distance + port.thickness) if port is not None else 0.0
    y = np.asarray(rig.left.R_cam_world, float)[1]
    down = y - (y @ normal) * normal
    down /= np.linalg.norm(down)
    right = cross(down, normal)
    middle = 0.5 * (np.asarray(rig.left.centre_world, float) + np.asarray(rig.right.centre_world, float))
    origin = middle + (surface - middle @ normal) * normal
    return TankFrame(origin, right, down, normal)


class Lighting(NamedTuple):
    """Light and water of a clip.

    ``direction`` (world, unit) points towards the lamp; colours are linear
    RGB; ``exposure`` scales radiance to display (1 = white at 255);
    ``haze_per_mm`` is the scattering coefficient of the water and
    ``haze_rgb`` (0..255, display) the veiling light it adds: a colour seen
    through ``l`` mm of water becomes ``c e^{-beta l} + haze (1 - e^{-beta l})``.
    """

    direction: np.ndarray
    colour: np.ndarray
    ambient: float
    exposure: float
    top_gain: float  # extra brightness towards the water surface, per 100 mm
    caustics: float
    haze_per_mm: float
    haze_rgb: np.ndarray


class Optics(NamedTuple):
    """Camera settings of a clip (shared by both cameras)."""

    exposure_ms: float  # shutter time: motion blur = image velocity x exposure (0: none)
    f_number: float  # inf: a pinhole, no depth of field
    focus_depth_mm: float  # tank depth of the plane in focus
    noise_gain: float  # Poisson-like variance per grey level (display units)
    noise_floor: float  # read-noise variance (grey levels^2)
    vignetting: float  # relative darkening in the corners
    psf_sigma_px: float  # lens + demosaicing blur at full resolution


class Tank(NamedTuple):
    """Everything static in a clip: geometry, textures, props, light and optics."""

    scene: Scene
    frame: TankFrame
    back_mm: float
    floor_mm: float
    floor_slope: float
    surface_mm: float
    wall: np.ndarray  # texture of the back wall, uint8 RGB
    floor: np.ndarray  # gravel texture
    surface: np.ndarray  # underside of the water surface
    texel_mm: float
    texture_offset_mm: np.ndarray  # (3, 2) where texel (0, 0) of each texture sits in its plane
    texture_axes: np.ndarray  # (3, 2, 2) plane mm -> texel directions (a rotation, maybe mirrored)
    texture_gain: np.ndarray  # (3, 3) display-space colour gain of each texture
    props: Props
    lighting: Lighting
    optics: Optics

    def floor_b(self, depth_mm) -> np.ndarray:
        return self.floor_mm - self.floor_slope * np.asarray(depth_mm, float)


def edge_rays(rig: StereoRig, frame: TankFrame, n: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Rays in water (tank coordinates) through ``n`` points on each border of both images: origins, directions."""
    origins, directions = [], []
    for side in ("left", "right"):
        camera, port = rig.view(side)
        w, h = camera.size
        t = np.linspace(0, 1, n)
        border = np.concatenate(
            [np.stack([t * (w - 1), 0 * t], 1), np.stack([t * (w - 1), 0 * t + h - 1], 1), np.stack([0 * t, t * (h - 1)], 1), np.stack([0 * t + w - 1, t * (h - 1)], 1)]
        )
        origin, direction, ok = backproject_rays(camera, port, border)
        origins.append(frame.from_world(origin[ok]))
        directions.append(direction[ok] @ frame.R_world_tank)
    return np.concatenate(origins), np.concatenate(directions)


def view_bounds(rays, depth_mm: float) -> tuple[float, float, float, float]:
    """``(a_min, a_max, b_min, b_max)`` of what both cameras see at tank depth ``depth_mm``."""
    origins, directions = rays
    t = (depth_mm - origins[:, 2]) / directions[:, 2]
    hit = origins + t[:, None] * directions
    return float(hit[:, 0].min()), float(hit[:, 0].max()), float(hit[:, 1].min()), float(hit[:, 1].max())


def random_lighting(rng: np.random.Generator, frame: TankFrame, scene: Scene) -> Lighting:
    """Light from above with a random tilt and warmth; the fields ``scene.lighting`` fixes replace the drawn ones."""
    tilt = rng.normal(0, 0.35, 2)
    direction = -frame.down + tilt[0] * frame.right - (0.3 + tilt[1]) * frame.depth
    warm = rng.uniform(-1, 1)
    colour = np.array([1.0 + 0.08 * warm, 1.0, 1.0 - 0.1 * warm])
    white = scene.white_wall
    drawn = Lighting(
        direction=direction / np.linalg.norm(direction),
        colour=colour,
        ambient=float(rng.uniform(0.35, 0.6)),
        exposure=float(rng.uniform(1.0, 1.35) if white else rng.uniform(0.5, 1.5)),
        top_gain=float(rng.uniform(0.0, 0.12)),
        caustics=float(rng.uniform(0.0, 0.25) if rng.uniform() < 0.6 else 0.0),
        haze_per_mm=float(rng.uniform(0.0004, 0.0018)),
        haze_rgb=(np.array([150, 170, 160]) if white else np.array([60, 85, 75])) * rng.uniform(0.7, 1.2) * rng.uniform(0.9, 1.1, 3),
    )
    return drawn._replace(**scene.lighting)


def random_optics(rng: np.random.Generator, scene: Scene) -> Optics:
    """Exposure, aperture, focus, noise, vignetting and lens blur of a clip; ``scene.optics`` fixes some."""
    drawn = Optics(
        exposure_ms=float(np.exp(rng.uniform(np.log(4.0), np.log(30.0)))),
        f_number=float(np.exp(rng.uniform(np.log(4.0), np.log(11.0)))),
        focus_depth_mm=float(rng.uniform(120.0, 320.0)),
        noise_gain=float(rng.uniform(0.02, 0.25)),
        noise_floor=float(rng.uniform(0.5, 6.0)),
        vignetting=float(rng.uniform(0.1, 0.45)),
        psf_sigma_px=float(rng.uniform(0.45, 0.9)),
    )
    return drawn._replace(**scene.optics)


def random_tank(rng: np.random.Generator, rig: StereoRig, scene_name: str, bank: TextureBank) -> Tank:
    """A random tank for a scene of :data:`SCENES` (``noBG``: plants and a busy wall; ``wBG``: white paper on the back wall; ``plain``: flat and ideal;
    ``murky``: turbid green water, a soft lens)."""
    if scene_name not in SCENES:
        raise ValueError(f"scene must be one of {', '.join(SCENES)}, not {scene_name!r}")
    scene = SCENES[scene_name]
    frame = tank_frame(rig)
    rays = edge_rays(rig, frame)
    back = float(rng.uniform(410.0, 470.0))
    _, _, b_top, b_bottom = view_bounds(rays, back)
    # Gravel fills the lower 10-45 % of the view at the back and rises towards it.
    slope = float(rng.uniform(0.0, 0.12))
    floor_at_back = b_bottom - rng.uniform(0.1, 0.45) * (b_bottom - b_top)
    floor_mm = floor_at_back + slope * back
    # The water surface is in view in a share of the clips, otherwise 5-80 view heights above.
    surface = b_top + (rng.uniform(0.02, 0.12) if rng.uniform() < scene.surface_in_view else -rng.uniform(5, 80)) * (b_bottom - b_top)
    textures = [bank.get(kind, rng) for kind in scene.textures]
    angles = rng.uniform(0, 2 * np.pi, 3)
    mirror = np.where(rng.uniform(size=3) < 0.5, -1.0, 1.0)
    axes = np.stack([[[np.cos(a), -np.sin(a)], [m * np.sin(a), m * np.cos(a)]] for a, m in zip(angles, mirror)])
    tank = Tank(
        scene=scene,
        frame=frame,
        back_mm=back,
        floor_mm=float(floor_mm),
        floor_slope=slope,
        surface_mm=float(surface),
        wall=textures[0][0],
        floor=textures[1][0],
        surface=textures[2][0],
        texel_mm=bank.texel_mm,
        texture_offset_mm=rng.uniform(-0.5, -0.3, (3, 2)) * bank.size * bank.texel_mm,
        texture_axes=axes,
        texture_gain=np.stack([gain for _, gain in textures]),
        props=Props.empty(),
        lighting=random_lighting(rng, frame, scene),
        optics=random_optics(rng, scene),
    )
    if not scene.props:
        return tank
    return tank._replace(props=random_props(rng, tank, lambda depth: view_bounds(rays, depth)[:2]))
