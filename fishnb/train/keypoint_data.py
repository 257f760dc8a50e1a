"""Training data of the keypoint stage [Kp]: one patch per labelled fish, crops cut anew in every epoch.

Cutting a crop needs the full-resolution image (or its pyramid level), but
decoding a 2448 x 2048 image per sample would dominate a CPU epoch.  So
:func:`extract_patches` reads every image once and keeps, per labelled fish,
an axis-aligned patch of the pyramid level its crop is sampled from at
inference (:mod:`fishnb.detect.topdown`), large enough for the jittered,
rotated crops of training; patches are stored as JPEG bytes in one file
(``patches.bin``) with an index (``index.npz``).  :class:`CropSampler` then
cuts training crops from the patches with the inference geometry plus the
noise of a real detector: jittered boxes, an axis off by a few degrees, the
crop turned by 180 degrees or mirrored at random, so that only the fish's
appearance says where its head is; and photometric noise.
"""

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from fishnb.detect.letterbox import PAD_VALUE
from fishnb.detect.topdown import CROP_SIZE, MARGIN, axis_angles, crop_transforms, pyramid_level
from fishnb.keypoints import CAUDAL, MOUTH
from fishnb.train.dataset import labelled_images, read_colour

PATCH_MAX_PX = 512
PATCH_GROWTH = 1.6  # patch side over the nominal crop's diagonal (room for jitter and rotation)


def true_axis_angles(boxes_px: np.ndarray, keypoints_px: np.ndarray) -> np.ndarray:
    """The labelled mouth -> caudal-fin direction where both are labelled, else the keypoints' principal direction."""
    angles = axis_angles(boxes_px, keypoints_px)
    chord = keypoints_px[:, CAUDAL] - keypoints_px[:, MOUTH]
    ok = np.isfinite(chord).all(axis=1) & (np.hypot(*chord.T) > 0)
    return np.where(ok, np.arctan2(chord[:, 1], chord[:, 0]), angles)


def extract_patches(datasets: list, out: Path, crop_size=CROP_SIZE, margin: float = MARGIN, min_keypoints: int = 3, jpeg_quality: int = 95, log=print) -> Path:
    """Write ``out/patches.bin`` and ``out/index.npz`` for every labelled fish of ``datasets``; returns ``out``.

    ``datasets``: fishnb dataset folders or labelled images
    (:func:`fishnb.train.dataset.labelled_images`).  Fish with fewer than
    ``min_keypoints`` keypoints inside the image are left out.
    """
    out.mkdir(parents=True, exist_ok=True)
    records = {key: [] for key in ("offset", "length", "level", "origin", "keypoints", "state", "box", "quality", "image")}
    images = labelled_images(datasets)
    with open(out / "patches.bin", "wb") as blob:
        for n, item in enumerate(images):
            inside = (item.visibility > 0) & np.isfinite(item.keypoints_px).all(axis=-1)
            chosen = np.flatnonzero(inside.sum(axis=1) >= min_keypoints)
            if not len(chosen):
                continue
            keypoints = np.where(inside[..., None], item.keypoints_px, np.nan)[chosen]
            boxes = item.boxes_px[chosen]
            transforms = crop_transforms(boxes, true_axis_angles(boxes, keypoints), crop_size, margin)
            levels = pyramid_level(transforms)
            pyramid = [read_colour(item)]
            for _ in range(int(levels.max())):
                pyramid.append(cv2.pyrDown(pyramid[-1]))
            diagonal = np.hypot(*crop_size) * np.hypot(transforms[:, 0, 0], transforms[:, 1, 0]) / 2.0**levels
            for k, fish in enumerate(chosen):
                level, side = int(levels[k]), int(min(PATCH_MAX_PX, np.ceil(PATCH_GROWTH * diagonal[k])))
                centre = 0.5 * (boxes[k, :2] + boxes[k, 2:]) / 2**level
                origin = np.rint(centre - side / 2).astype(int)
                patch = _window(pyramid[level], origin, side)
                data = cv2.imencode(".jpg", patch, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])[1].tobytes()
                records["offset"].append(blob.tell())
                records["length"].append(len(data))
                blob.write(data)
                records["level"].append(level)
                records["origin"].append(origin)
                records["keypoints"].append(keypoints[k])
                records["state"].append(np.where(inside[fish], item.visibility[fish], 0))
                records["box"].append(boxes[k])
                records["quality"].append(item.quality[fish])
                records["image"].append(str(item.image))
            if (n + 1) % 50 == 0:
                log(f"keypoint patches: {n + 1}/{len(images)} images, {len(records['offset'])} fish")
    np.savez(out / "index.npz", **{key: np.asarray(value) for key, value in records.items()})
    (out / "patches.json").write_text(json.dumps({"datasets": [str(d.image if hasattr(d, "image") else d) for d in datasets], "fish": len(records["offset"]), "crop_size": list(crop_size), "margin": margin}) + "\n")
    return out


def _window(image: np.ndarray, origin: np.ndarray, side: int) -> np.ndarray:
    """The ``side x side`` window of ``image`` at ``origin`` (x, y), grey where it leaves the image."""
    height, width = image.shape[:2]
    window = np.full((side, side, 3), PAD_VALUE, np.uint8)
    x0, y0 = max(origin[0], 0), max(origin[1], 0)
    x1, y1 = min(origin[0] + side, width), min(origin[1] + side, height)
    if x1 > x0 and y1 > y0:
        window[y0 - origin[1] : y1 - origin[1], x0 - origin[0] : x1 - origin[0]] = image[y0:y1, x0:x1]
    return window


@dataclass(frozen=True)
class Jitter:
    """How far training crops stray from the labelled fish (a detector's boxes and axes are not exact)."""

    box_sd: float = 0.06  # per box edge, as a share of the box's size
    angle_sd_deg: float = 5.0
    angle_outlier_sd_deg: float = 20.0
    angle_outlier_share: float = 0.15


class CropSampler:
    """Training crops from the patches of :func:`extract_patches` (module docstring)."""

    def __init__(self, folder: Path, crop_size=CROP_SIZE, margin: float = MARGIN, jitter: Jitter = Jitter()):
        index = np.load(folder / "index.npz")
        self.index = {key: index[key] for key in index.files}
        self.blob = np.fromfile(folder / "patches.bin", dtype=np.uint8)
        self.crop_size, self.margin, self.jitter = tuple(crop_size), margin, jitter

    def __len__(self) -> int:
        return len(self.index["offset"])

    def patch(self, i: int) -> np.ndarray:
        start = self.index["offset"][i]
        return cv2.imdecode(self.blob[start : start + self.index["length"][i]], cv2.IMREAD_COLOR)

    def sample(self, i: int, rng: np.random.Generator | None = None):
        """Crop ``(H, W, 3)`` uint8, keypoints ``(5, 2)`` in crop px (NaN outside the image), states ``(5,)``.

        Without ``rng``: the exact labelled box and axis, no flip (for validation).
        """
        box = self.index["box"][i].astype(np.float64).copy()
        keypoints = self.index["keypoints"][i].astype(np.float64)
        angle = true_axis_angles(box[None], keypoints[None])[0]
        if rng is not None:
            size = box[2:] - box[:2]
            box += rng.normal(0.0, self.jitter.box_sd, 4) * np.tile(size, 2)
            box[2:] = np.maximum(box[2:], box[:2] + 2.0)
            outlier = rng.random() < self.jitter.angle_outlier_share
            angle += np.deg2rad(rng.normal(0.0, self.jitter.angle_outlier_sd_deg if outlier else self.jitter.angle_sd_deg))
            angle += np.pi * rng.integers(2)
        transform = crop_transforms(box[None], np.array([angle]), self.crop_size, self.margin)[0]
        if rng is not None and rng.integers(2):  # mirror across the crop's long axis: the fish seen from its other side
            height = self.crop_size[1]
            transform[:, 2] += transform[:, 1] * (height - 1)
            transform[:, 1] *= -1
        level = int(self.index["level"][i])
        to_patch = transform / 2**level
        to_patch[:, 2] -= self.index["origin"][i]
        crop = cv2.warpAffine(self.patch(i), to_patch, self.crop_size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=(PAD_VALUE,) * 3)
        inverse = cv2.invertAffineTransform(transform)
        target = keypoints @ inverse[:, :2].T + inverse[:, 2]
        return crop, target, self.index["state"][i]


def photometric(crop: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Brightness, contrast, colour, blur and noise changes of a uint8 crop (what a new tank or camera does)."""
    image = crop.astype(np.float32)
    if rng.random() < 0.3:
        sigma = rng.uniform(0.5, 1.5)
        image = cv2.GaussianBlur(image, (0, 0), sigma)
    gain = rng.uniform(0.7, 1.3) * rng.uniform(0.9, 1.1, 3)
    image = (image - image.mean()) * rng.uniform(0.7, 1.3) + image.mean()
    image = image * gain + rng.uniform(-20, 20)
    if rng.random() < 0.1:
        image = np.repeat(image.mean(axis=2, keepdims=True), 3, axis=2)
    if rng.random() < 0.5:
        image += rng.normal(0.0, rng.uniform(1.0, 6.0), image.shape)
    return np.clip(image, 0, 255).astype(np.uint8)
