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
        dist = [rng.uniform(-0.2, -0.05), rng.uniform(0.0, 0.15), rng.normal(0, 5e-4), rng.normal(0, 5e-4), rng.uniform(-0.05, 0.0)]
    return Camera.create(K, dist, R, t, size)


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
