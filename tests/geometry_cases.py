"""Random rigs and pixel grids shared by the geometry tests."""

import numpy as np
from hypothesis import strategies as st

from fishnb.synth.rig import random_rig

SEEDS = st.integers(min_value=0, max_value=2**32 - 1)


def rig_from_seed(seed: int, **options):
    """A random paper-family rig: distortion, glass tilt <= 5 deg, 20-60 mm to the glass, 4-12 mm thick."""
    return random_rig(np.random.default_rng(seed), **options)


def pixel_grid(camera, n=(25, 21)) -> np.ndarray:
    """Pixels covering the whole image, corners included."""
    width, height = camera.size
    u, v = np.meshgrid(np.linspace(0, width - 1, n[0]), np.linspace(0, height - 1, n[1]))
    return np.stack([u.ravel(), v.ravel()], -1)
