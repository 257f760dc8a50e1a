"""The oracle detector: ground-truth boxes and keypoints with added pixel noise.

It stands in for the network where the detector's own errors should not
count - to measure what the geometry alone achieves, or to develop the
stereo pipeline before a model exists.  Quality is the true label, so [Qu]
keeps exactly the fish labelled ``high``.
"""

import zlib

import numpy as np
import pandas as pd

from fishnb.detect.decode import Detections
from fishnb.errors import FishnbInputError
from fishnb.keypoints import KEYPOINTS, QUALITY_CLASSES

REQUIRED = ("pair", "fish", "keypoint", "u_left", "v_left", "u_right", "v_right", "quality_left", "quality_right",
            "x1_left", "y1_left", "x2_left", "y2_left", "x1_right", "y1_right", "x2_right", "y2_right")
NOISE_SEED = 0  # the default seed of the keypoint noise


class OracleDetector:
    """Detections from ``truth.csv`` with Gaussian keypoint noise of ``noise_px`` (deterministic per seed and pair)."""

    def __init__(self, truth: pd.DataFrame, noise_px: float = 1.0, seed: int = NOISE_SEED, where: str = "truth.csv"):
        missing = [c for c in REQUIRED if c not in truth.columns]
        if missing:
            raise FishnbInputError(f"{where}: the oracle detector needs column(s) {', '.join(missing)}")
        self.noise_px, self.seed = float(noise_px), int(seed)
        self._pairs = {name: table for name, table in truth.groupby("pair", sort=False)}

    def detections(self, pair: str, side: str) -> Detections:
        """The noisy ground truth of one image (fish labelled in that image only)."""
        table = self._pairs.get(pair)
        empty = Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, int), np.zeros((0, len(KEYPOINTS), 2)), np.zeros((0, len(KEYPOINTS))), np.zeros((0, 3)))
        if table is None:
            return empty
        labelled = table[table[f"quality_{side}"].fillna("").astype(str) != ""]
        fish = list(dict.fromkeys(labelled["fish"]))
        if not fish:
            return empty
        by_fish = labelled.set_index(["fish", "keypoint"])
        index = pd.MultiIndex.from_product([fish, KEYPOINTS])
        uv = by_fish.reindex(index)[[f"u_{side}", f"v_{side}"]].to_numpy(float).reshape(len(fish), len(KEYPOINTS), 2)
        first = labelled.groupby("fish", sort=False).first().loc[fish]
        boxes = first[[f"x1_{side}", f"y1_{side}", f"x2_{side}", f"y2_{side}"]].to_numpy(float)
        rng = np.random.default_rng([self.seed, zlib.crc32(f"{pair}/{side}".encode())])
        uv = uv + rng.normal(0.0, self.noise_px, uv.shape)
        quality = np.array([QUALITY_CLASSES.index(q) for q in first[f"quality_{side}"]])
        visible = by_fish.reindex(index)[f"visible_{side}"].to_numpy(float).reshape(len(fish), -1) if f"visible_{side}" in by_fish else np.ones(uv.shape[:2])
        return Detections(boxes, np.ones(len(fish)), np.zeros(len(fish), int), uv, np.where(visible > 0, 0.9, 0.3), np.eye(3)[quality],
                          np.full(uv.shape[:2], self.noise_px))  # its keypoints' standard deviation is the noise it adds

    keypoint_model = None  # the oracle's keypoints are the truth: there is no keypoint stage to switch on

    def __call__(self, pair: str, image_left=None, image_right=None, timer=None, keypoints: bool = True) -> tuple[Detections, Detections]:
        return self.detections(pair, "left"), self.detections(pair, "right")
