"""The camera's sensor: lens blur and signal-dependent noise, in saturating integer arithmetic."""

import cv2
import numpy as np

from fishnb.synth.render import View


class NoiseBank:
    """A reusable field of standard-normal noise (int8, scaled by 20), cut at a random row offset per image.

    Cuts along rows only stay contiguous in memory, which keeps the per-image
    noise a single fast pass; ``pad`` offsets give that many distinct fields.
    """

    SCALE = 20.0

    def __init__(self, seed: int, size: tuple[int, int], pad: int = 509):
        rng = np.random.default_rng([seed, 7])
        w, h = size
        # One channel (cv2.randn's scalar sd would fill only the first of three), viewed as RGB.
        noise = np.empty((h + pad, w * 3), np.float32)
        cv2.setRNGSeed(int(rng.integers(2**31)))
        cv2.randn(noise, 0.0, self.SCALE)
        self.field = np.clip(noise, -127, 127).astype(np.int8).reshape(h + pad, w, 3)
        self.pad = pad

    def cut(self, rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
        dy = int(rng.integers(0, self.pad))
        return self.field[dy : dy + size[1]]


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
