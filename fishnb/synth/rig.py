"""Stereo rigs like the paper's: two 2448x2048 cameras with 6 mm lenses behind a tank pane."""

import numpy as np

from fishnb.geometry.camera import Camera
from fishnb.geometry.port import FlatPort
from fishnb.geometry.rotation import rotvec_to_matrix
from fishnb.rig import StereoRig

SENSOR_SIZE = (2448, 2048)  # Basler a2A2448-75ucPRO
PIXEL_MM = 0.00345
FOCAL_MM = 6.0


def _camera(rng, size, R, t, distortion: bool) -> Camera:
    f = FOCAL_MM / PIXEL_MM * (1 + rng.uniform(-0.02, 0.02) if rng else 1.0)
    cx = (size[0] - 1) / 2 + (rng.uniform(-15, 15) if rng else 0.0)
    cy = (size[1] - 1) / 2 + (rng.uniform(-15, 15) if rng else 0.0)
    K = [[f, 0.0, cx], [0.0, f * (1 + (rng.uniform(-1e-3, 1e-3) if rng else 0.0)), cy], [0.0, 0.0, 1.0]]
    if not distortion:
        dist = [0.0] * 5
    elif rng is None:
        dist = [-0.11, 0.09, 0.0, 0.0, -0.02]
    else:
        dist = _random_distortion(rng, corner_radius=np.hypot(size[0], size[1]) / (2 * f))
    return Camera.create(K, dist, R, t, size)


def _random_distortion(rng, corner_radius: float) -> list[float]:
    """Barrel distortion of a 6 mm machine-vision lens, monotone well beyond the image corners.

    Draws are repeated until the radial polynomial is still increasing at 1.5x the
    corner radius, so that every pixel has exactly one ray.
    """
    while True:
        k1, k2, k3 = rng.uniform(-0.2, -0.05), rng.uniform(0.0, 0.15), rng.uniform(-0.03, 0.0)
        r = np.linspace(0.0, 1.5 * corner_radius * 1.3, 400)
        g = r * (1 + k1 * r**2 + k2 * r**4 + k3 * r**6)
        if np.all(np.diff(g) > 0):
            return [k1, k2, rng.normal(0, 5e-4), rng.normal(0, 5e-4), k3]


def paper_rig(baseline_mm: float = 100.0, distance_mm: float = 40.0, thickness_mm: float = 10.0, size=SENSOR_SIZE) -> StereoRig:
    """The paper's set-up, idealised: parallel cameras 40 mm from a 10 mm pane, mild distortion."""
    left = _camera(None, size, np.eye(3), np.zeros(3), True)
    right = _camera(None, size, np.eye(3), [-baseline_mm, 0.0, 0.0], True)
    port = FlatPort.create((0.0, 0.0, 1.0), distance_mm, thickness_mm)
    return StereoRig(left, right, port, port)


def random_rig(
    rng: np.random.Generator,
    baseline_mm=(60.0, 140.0),
    distance_mm=(20.0, 60.0),
    thickness_mm=(4.0, 12.0),
    max_glass_tilt_deg: float = 5.0,
    max_camera_tilt_deg: float = 2.0,
    distortion: bool = True,
    size=SENSOR_SIZE,
) -> StereoRig:
    """A random rig in the paper's family.

    The right camera sits ``baseline`` to the right (plus a few mm of jitter),
    turned inwards to look at the tank 300 mm away and tilted by up to
    ``max_camera_tilt_deg``; the glass normal is tilted by up to
    ``max_glass_tilt_deg`` from the left optical axis; the left camera is
    ``distance_mm`` from the glass and the right one stays at least 10 mm away.
    """
    baseline = rng.uniform(*baseline_mm)
    centre_right = np.array([baseline, rng.uniform(-3, 3), rng.uniform(-3, 3)])
    toe_in = np.arctan2(baseline / 2, 300.0) * rng.uniform(0.0, 1.0)
    jitter = np.deg2rad(max_camera_tilt_deg) * rng.uniform(-1, 1, 3) / np.sqrt(3)
    R_right = np.asarray(rotvec_to_matrix(np.array([0.0, -toe_in, 0.0]) + jitter))
    t_right = -R_right @ centre_right
    tilt = np.deg2rad(max_glass_tilt_deg) * np.sqrt(rng.uniform(0, 1))
    azimuth = rng.uniform(0, 2 * np.pi)
    normal = np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)])
    distance = rng.uniform(*distance_mm)
    # Keep the right camera on the air side with a margin.
    distance = max(distance, normal @ centre_right + 10.0)
    port = FlatPort.create(normal, distance, rng.uniform(*thickness_mm))
    left = _camera(rng, size, np.eye(3), np.zeros(3), distortion)
    right = _camera(rng, size, R_right, t_right, distortion)
    return StereoRig(left, right, port, port)


def scaled_rig(rig: StereoRig, size) -> StereoRig:
    """The same rig with both sensors resampled to ``size = (width, height)``, or by a factor (same field of view).

    Pixel edges scale, so a principal point ``c`` becomes ``(c + 0.5) s - 0.5``;
    distortion acts on normalised coordinates and stays.  A number ``size``
    scales each sensor by that factor (``1 / 3`` for fast tests).
    """
    def scaled(camera: Camera) -> Camera:
        if np.ndim(size):
            target = tuple(size)
            sx, sy = target[0] / camera.size[0], target[1] / camera.size[1]
        else:
            target = (round(camera.size[0] * size), round(camera.size[1] * size))
            sx = sy = float(size)
        K = np.asarray(camera.K, float).copy()
        K[0, :2] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return Camera.create(K, camera.dist_coefficients(), camera.R_cam_world, camera.t_cam_world, target)

    return StereoRig(scaled(rig.left), scaled(rig.right), rig.port_left, rig.port_right, rig.extra)
