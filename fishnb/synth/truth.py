"""Ground truth of one fish in one rendered image: visibility, box, occlusion, contrast, blur, quality.

Keypoint visibility has three causes, each recorded:

- **outside**: the exact pixel is not inside the image;
- **self**: the fish's own body hides it; the view ray ``v`` (fish -> camera,
  in water) against the fish's ``forward`` and ``up``: the mouth is hidden
  when the camera is within ``SELF_HIDDEN_DEG["mouth"]`` of straight behind
  the fish, the eye within 50 deg of behind, the caudal fin within 25 deg of
  head-on, the dorsal fin within 30 deg of straight below, the ventral fin
  within 30 deg of straight above;
- **occluded**: a nearer fish covers the pixel with opacity > 0.5 (fish-id
  buffer) or a nearer prop does (depth buffer).
"""

from typing import NamedTuple

import cv2
import numpy as np

from fishnb.keypoints import KEYPOINTS
from fishnb.synth.quality import quality_class
from fishnb.synth.sprites import FishLayer

# Half-angle (deg) of the cone of view directions from which the body hides a keypoint:
# (fish axis the cone is around, in terms of forward f and up u; half-angle).
SELF_HIDDEN_DEG = {
    "mouth": ("-f", 35.0),
    "eye": ("-f", 50.0),
    "dorsal_fin": ("-u", 30.0),
    "ventral_fin": ("u", 30.0),
    "caudal_fin": ("f", 25.0),
}
MIN_VISIBLE_AREA_PX = 30.0  # a fish with less visible area (2448-px image) gets no label


class FishTruth(NamedTuple):
    """One fish in one image."""

    uv_px: np.ndarray  # (5, 2)
    inside: np.ndarray  # (5,) bool
    self_hidden: np.ndarray  # (5,) bool
    occluded: np.ndarray  # (5,) bool
    visible: np.ndarray  # (5,) bool
    labelled: bool
    box: np.ndarray  # (4,) x1, y1, x2, y2 in px (NaN when not labelled)
    occluded_fraction: float
    outside_fraction: float
    contrast: float
    clutter: float  # sd of the background ring's luminance / 255
    blur_px: float
    defocus_px: float
    length_px: float
    quality: int  # 0 low, 1 medium, 2 high; -1 when not labelled


def self_hidden(view_dir: np.ndarray, forward: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``(5,)`` keypoints hidden by the fish's own body for the unit view direction (fish -> camera)."""
    axes = {"f": forward, "-f": -forward, "u": up, "-u": -up}
    return np.array([view_dir @ axes[SELF_HIDDEN_DEG[k][0]] > np.cos(np.deg2rad(SELF_HIDDEN_DEG[k][1])) for k in KEYPOINTS])


def _pixel(uv, w, h):
    return np.clip(np.round(uv).astype(int), [0, 0], [w - 1, h - 1])


def measure(
    layer: FishLayer | None,
    uv_px: np.ndarray,
    kp_depth_mm: np.ndarray,
    forward: np.ndarray,
    up: np.ndarray,
    image: np.ndarray,
    fish_ids: np.ndarray,
    prop_depth: np.ndarray,
) -> FishTruth:
    """Measure one fish after all fish are composited into ``image`` (before camera noise)."""
    h, w = fish_ids.shape
    inside = np.isfinite(uv_px).all(axis=1) & (uv_px[:, 0] >= -0.5) & (uv_px[:, 0] < w - 0.5) & (uv_px[:, 1] >= -0.5) & (uv_px[:, 1] < h - 0.5)
    if layer is None:
        nothing = np.zeros(5, bool)
        return FishTruth(uv_px, inside, nothing, nothing, nothing, False, np.full(4, np.nan), 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1)
    hidden_self = self_hidden(layer.view_dir, forward, up)
    px = _pixel(np.nan_to_num(uv_px), w, h)
    by_fish = fish_ids[px[:, 1], px[:, 0]] > layer.order
    by_prop = prop_depth[px[:, 1], px[:, 0]] < kp_depth_mm - 2.0
    occluded = inside & (by_fish | by_prop)
    visible = inside & ~hidden_self & ~occluded
    sil = layer.silhouette
    sh, sw = sil.shape
    ids = fish_ids[layer.y0 : layer.y0 + sh, layer.x0 : layer.x0 + sw]
    props = prop_depth[layer.y0 : layer.y0 + sh, layer.x0 : layer.x0 + sw]
    own = sil > 0.5
    covered = own & ((ids > layer.order) | (props < layer.depth_mm))
    own_area = float(own.sum())
    seen = own & ~covered
    occluded_fraction = float(covered.sum() / own_area) if own_area else 1.0
    scale = (w / 2448) ** 2
    labelled = bool(seen.sum() >= MIN_VISIBLE_AREA_PX * scale)
    length_px = float(np.linalg.norm(uv_px[0] - uv_px[-1])) if np.isfinite(uv_px).all() else 0.0
    contrast, clutter = _contrast(layer, seen, image, fish_ids, length_px)
    box = np.full(4, np.nan)
    if labelled:
        ys, xs = np.nonzero(sil > 0.1)
        x1, y1 = xs.min() + layer.x0 - 0.5, ys.min() + layer.y0 - 0.5
        x2, y2 = xs.max() + layer.x0 + 0.5, ys.max() + layer.y0 + 0.5
        inner = uv_px[inside]
        if len(inner):
            x1, y1 = min(x1, inner[:, 0].min()), min(y1, inner[:, 1].min())
            x2, y2 = max(x2, inner[:, 0].max()), max(y2, inner[:, 1].max())
        box = np.clip([x1, y1, x2, y2], [-0.5, -0.5, -0.5, -0.5], [w - 0.5, h - 0.5, w - 0.5, h - 0.5])
    outside_fraction = 1.0 - layer.inside_fraction
    hidden = 1.0 - layer.inside_fraction * (1.0 - occluded_fraction)
    quality = int(quality_class(visible.sum(), contrast, layer.blur_px, layer.defocus_px, length_px, hidden, w)) if labelled else -1
    return FishTruth(
        uv_px, inside, hidden_self, occluded, visible, labelled, box, occluded_fraction, outside_fraction,
        contrast, clutter, layer.blur_px, layer.defocus_px, length_px, quality,
    )


def _contrast(layer: FishLayer, seen: np.ndarray, image: np.ndarray, fish_ids: np.ndarray, length_px: float) -> tuple[float, float]:
    """RMS luminance contrast of the visible fish against the mean of a background ring, and the ring's sd."""
    if not seen.any():
        return 0.0, 0.0
    h, w = fish_ids.shape
    spread = layer.blur_px + 2.0 * layer.defocus_px + 1.0
    width = max(3.0, 0.1 * length_px)
    pad = int(np.ceil(spread + width))
    sh, sw = layer.silhouette.shape
    x0, y0 = max(layer.x0 - pad, 0), max(layer.y0 - pad, 0)
    x1, y1 = min(layer.x0 + sw + pad, w), min(layer.y0 + sh + pad, h)
    background = np.full((y1 - y0, x1 - x0), 255, np.uint8)
    background[layer.y0 - y0 : layer.y0 - y0 + sh, layer.x0 - x0 : layer.x0 - x0 + sw][layer.silhouette > 0.05] = 0
    distance = cv2.distanceTransform(background, cv2.DIST_L2, 3)
    ring = (distance > spread) & (distance <= pad) & (fish_ids[y0:y1, x0:x1] < 0)
    luminance = image[y0:y1, x0:x1].astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    fish = luminance[layer.y0 - y0 : layer.y0 - y0 + sh, layer.x0 - x0 : layer.x0 - x0 + sw][seen]
    if not ring.any():
        return float(np.std(fish) / 255), 0.0
    around = luminance[ring]
    return float(np.sqrt(np.mean((fish - around.mean()) ** 2)) / 255), float(around.std() / 255)
