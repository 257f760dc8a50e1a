"""Random rigs and pixel grids shared by the geometry tests."""

import numpy as np
from hypothesis import strategies as st

from fishnb.geometry.port import FlatPort
from fishnb.rig import StereoRig
from fishnb.synth.rig import random_rig

SEEDS = st.integers(min_value=0, max_value=2**32 - 1)
# The paper's family and the corners of the port model: no glass (air-water), a right camera with its own port,
# glass as dense as water (the glass surface bends nothing).
RIG_FAMILIES = ("paper", "no_glass", "own_right_port", "glass_like_water")
RIG_CASES = st.tuples(st.sampled_from(RIG_FAMILIES), SEEDS)


def rig_from_seed(seed: int, **options):
    """A random paper-family rig: distortion, glass tilt <= 5 deg, 20-60 mm to the glass, 4-12 mm thick."""
    return random_rig(np.random.default_rng(seed), **options)


def rig_of_family(family: str, seed: int) -> StereoRig:
    """:func:`rig_from_seed` changed to one of :data:`RIG_FAMILIES`."""
    rig = rig_from_seed(seed)
    port = rig.port_left
    fields = dict(normal=port.normal, distance=port.distance, thickness=port.thickness, n_air=port.n_air, n_glass=port.n_glass, n_water=port.n_water)
    if family == "paper":
        return rig
    if family == "no_glass":
        return StereoRig(rig.left, rig.right, *(FlatPort.create(**{**fields, "thickness": 0.0}),) * 2)
    if family == "glass_like_water":
        return StereoRig(rig.left, rig.right, *(FlatPort.create(**{**fields, "n_glass": port.n_water}),) * 2)
    rng = np.random.default_rng(seed + 1)
    # The right camera's own glass: another distance (still >= 10 mm in front of it) and thickness.
    nearest = float(np.asarray(port.normal) @ np.asarray(rig.right.centre_world)) + 10.0
    right = FlatPort.create(**{**fields, "distance": max(float(port.distance) + rng.uniform(-5.0, 5.0), nearest), "thickness": rng.uniform(2.0, 12.0)})
    return StereoRig(rig.left, rig.right, port, right)


def pixel_grid(camera, n=(25, 21)) -> np.ndarray:
    """Pixels covering the whole image, corners included."""
    width, height = camera.size
    u, v = np.meshgrid(np.linspace(0, width - 1, n[0]), np.linspace(0, height - 1, n[1]))
    return np.stack([u.ravel(), v.ravel()], -1)
