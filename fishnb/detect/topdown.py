"""The top-down keypoint stage [Kp]: each detected fish cut out at full resolution, keypoints found again.

The detector sees a 2448 x 2048 image at 0.42x; its keypoints are as coarse
as that.  This stage cuts, for every detection, a crop aligned with the fish
(its axis along the crop's width) from the full-resolution image, runs a
small network on all crops of a pair in one onnxruntime call, and maps the
keypoints back: sub-pixel positions, a standard deviation per keypoint, and
the head-tail decision, which the network makes from the fish's appearance
(training flips the crops both ways, so the crop's layout says nothing).  It
also judges each fish's quality class again, at full resolution.

Crop geometry (shared by training and inference).  The axis angle ``theta``
(direction-free) is the principal direction of the detector's keypoints, or
the box's long side when they are bunched.  The crop's pixel ``(x, y)`` is
the image point ``c + s (x - (W - 1) / 2) a + s (y - (H - 1) / 2) n`` with
``c`` the box centre, ``a = (cos theta, sin theta)``, ``n = (-sin theta,
cos theta)`` and ``s`` image pixels per crop pixel, chosen so that the box's
extent along the axis, ``|w cos theta| + |h sin theta|``, times ``margin``
fills the width.  Where ``s >= 2`` the crop is sampled from a level of the
image's Gaussian pyramid (``cv2.pyrDown``; level ``k`` has ``u_k = u / 2^k``)
so that bilinear sampling does not alias.  Outside the image: grey 114.
"""

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np
import onnxruntime as ort

from fishnb.detect.decode import Detections
from fishnb.detect.letterbox import PAD_VALUE
from fishnb.errors import FishnbInputError
from fishnb.keypoints import KEYPOINTS, LENGTH_FROM, LENGTH_TO, QUALITY_CLASSES
from fishnb.resources import MODELS
from fishnb.timing import StageTimer

METADATA_TOPDOWN = "fishnb_topdown"
SHIPPED_KEYPOINT_MODEL = MODELS / "fishnb-keypoints.onnx"
CROP_SIZE = (192, 80)  # (width, height) of the crop, crop pixels
MARGIN = 1.25  # the crop's width over the box's extent along the fish axis
MIN_SPREAD = 0.3  # keypoints spread over less than this share of the box diagonal: use the box's long side
MAX_END_SHIFT = 0.15  # two detections whose mouth and caudal fin lie this close (share of the length) are one fish
MOUTH, CAUDAL = KEYPOINTS.index(LENGTH_FROM), KEYPOINTS.index(LENGTH_TO)


@dataclass(frozen=True)
class KeypointModel:
    """An opened top-down keypoint network and its crop geometry."""

    session: ort.InferenceSession
    path: Path
    input_name: str
    crop_size: tuple[int, int]
    margin: float


def load_keypoint_model(path: str | Path | None = None, providers: list[str] | None = None, threads: int | None = None) -> KeypointModel:
    """Open a keypoint-stage ONNX model (default: the shipped one) and check its metadata."""
    from fishnb.detect.model import open_session

    path = Path(path) if path is not None else SHIPPED_KEYPOINT_MODEL
    if not path.is_file():
        raise FishnbInputError(f"{path}: no such keypoint model file (train one with `python -m fishnb.train`, or pass --keypoint-model none)")
    session = open_session(path, providers, threads)
    meta = session.get_modelmeta().custom_metadata_map
    if METADATA_TOPDOWN not in meta:
        raise FishnbInputError(f"{path}: not a fishnb keypoint-stage model (no '{METADATA_TOPDOWN}' metadata); is it the detector?")
    try:
        settings = json.loads(meta[METADATA_TOPDOWN])
        keypoints, crop_size, margin = tuple(settings.get("keypoints", ())), tuple(settings["crop_size"]), float(settings["margin"])
    except (json.JSONDecodeError, AttributeError, KeyError, TypeError, ValueError) as err:
        raise FishnbInputError(f"{path}: its '{METADATA_TOPDOWN}' metadata cannot be read ({type(err).__name__}: {err}); export the keypoint stage again") from None
    if keypoints != KEYPOINTS:
        raise FishnbInputError(f"{path}: the model predicts keypoints {settings.get('keypoints')}; fishnb needs {', '.join(KEYPOINTS)}")
    return KeypointModel(session, path, session.get_inputs()[0].name, crop_size, margin)


def axis_angles(boxes_px: np.ndarray, keypoints_px: np.ndarray, min_spread: float = MIN_SPREAD) -> np.ndarray:
    """``(n,)`` direction-free fish axis angles (rad, in ``[-pi/2, pi/2)``) from keypoints ``(n, k, 2)`` and boxes.

    The principal direction of the finite keypoints; the box's long side where
    fewer than two are finite or they spread over less than ``min_spread`` of
    the box diagonal.
    """
    size = boxes_px[:, 2:] - boxes_px[:, :2]
    fallback = np.where(size[:, 0] >= size[:, 1], 0.0, -np.pi / 2)
    finite = np.isfinite(keypoints_px).all(axis=-1)
    count = finite.sum(axis=1)
    points = np.where(finite[..., None], keypoints_px, 0.0)
    mean = points.sum(axis=1) / np.maximum(count, 1)[:, None]
    centred = np.where(finite[..., None], points - mean[:, None], 0.0)
    sxx, syy = (centred[..., 0] ** 2).sum(1), (centred[..., 1] ** 2).sum(1)
    sxy = (centred[..., 0] * centred[..., 1]).sum(1)
    angle = 0.5 * np.arctan2(2 * sxy, sxx - syy)
    spread = 2 * np.sqrt(np.maximum(0.5 * (sxx + syy) + np.sqrt(0.25 * (sxx - syy) ** 2 + sxy**2), 0) / np.maximum(count, 1))
    usable = (count >= 2) & (spread >= min_spread * np.hypot(size[:, 0], size[:, 1]))
    angle = np.where(usable, angle, fallback)
    return (angle + np.pi / 2) % np.pi - np.pi / 2


def crop_transforms(boxes_px: np.ndarray, angles: np.ndarray, crop_size=CROP_SIZE, margin: float = MARGIN) -> np.ndarray:
    """``(n, 2, 3)`` affine maps from crop pixels to image pixels (module docstring)."""
    width, height = crop_size
    cos, sin = np.cos(angles), np.sin(angles)
    size = boxes_px[:, 2:] - boxes_px[:, :2]
    along = np.abs(size[:, 0] * cos) + np.abs(size[:, 1] * sin)
    scale = np.maximum(margin * along / width, 1e-3)
    centre = 0.5 * (boxes_px[:, :2] + boxes_px[:, 2:])
    half_w, half_h = (width - 1) / 2, (height - 1) / 2
    transforms = np.empty((len(boxes_px), 2, 3))
    transforms[:, 0, 0], transforms[:, 0, 1] = scale * cos, -scale * sin
    transforms[:, 1, 0], transforms[:, 1, 1] = scale * sin, scale * cos
    transforms[:, 0, 2] = centre[:, 0] - scale * (cos * half_w - sin * half_h)
    transforms[:, 1, 2] = centre[:, 1] - scale * (sin * half_w + cos * half_h)
    return transforms


def pyramid_level(transforms: np.ndarray) -> np.ndarray:
    """``(n,)`` pyramid level to sample each crop from: ``floor(log2(s))`` for ``s >= 2`` image px per crop px, else 0."""
    scale = np.hypot(transforms[:, 0, 0], transforms[:, 1, 0])
    return np.floor(np.log2(np.maximum(scale, 1.0))).astype(int)


def cut_crops(image: np.ndarray, transforms: np.ndarray, crop_size=CROP_SIZE) -> np.ndarray:
    """``(n, H, W, C)`` crops of ``image`` (any number of channels, uint8) under ``transforms`` (crop -> image)."""
    width, height = crop_size
    levels = pyramid_level(transforms)
    pyramid = [image]
    for _ in range(int(levels.max(initial=0))):
        pyramid.append(cv2.pyrDown(pyramid[-1]))
    crops = np.empty((len(transforms), height, width, *image.shape[2:]), dtype=image.dtype)
    for i, (transform, level) in enumerate(zip(transforms, levels)):
        crops[i] = cv2.warpAffine(pyramid[level], transform / 2**level, (width, height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=(PAD_VALUE,) * 4)
    return crops


def to_image_px(points_crop: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """Crop pixels ``(n, k, 2)`` to image pixels under ``transforms`` ``(n, 2, 3)``."""
    return np.einsum("nij,nkj->nki", transforms[:, :, :2], points_crop) + transforms[:, None, :, 2]


def crops_blob(crops_bgr: np.ndarray) -> np.ndarray:
    """``(n, 3, H, W)`` float32 RGB in [0, 1] of BGR uint8 crops ``(n, H, W, 3)``, as the network was trained."""
    return np.ascontiguousarray(crops_bgr[..., ::-1].transpose(0, 3, 1, 2), dtype=np.float32) / 255.0


class KeypointOutput(NamedTuple):
    """The keypoint network's outputs for ``n`` crops, as float64."""

    keypoints: np.ndarray  # (n, 5, 2) crop pixels
    log_scale: np.ndarray  # (n, 5, 2) log Laplace scale, crop pixels
    visible: np.ndarray  # (n, 5) logits
    quality: np.ndarray  # (n, 3) logits


def run_keypoint_model(model: KeypointModel, blob: np.ndarray) -> KeypointOutput:
    """The network's outputs for a ``(n, 3, H, W)`` blob of crops."""
    if not len(blob):
        k = len(KEYPOINTS)
        return KeypointOutput(np.zeros((0, k, 2)), np.zeros((0, k, 2)), np.zeros((0, k)), np.zeros((0, len(QUALITY_CLASSES))))
    return KeypointOutput(*(a.astype(np.float64) for a in model.session.run(None, {model.input_name: blob})))


def refine_detections(model: KeypointModel, images_bgr: list[np.ndarray], detections: list[Detections], timer: StageTimer | None = None) -> list[Detections]:
    """The detections of several images with keypoints and quality found again by the keypoint stage (one network call).

    Each detection's keypoints become the network's, its ``keypoint_conf`` the
    visibility probability, ``keypoint_sd_px`` the standard deviation
    ``s sqrt(b_x^2 + b_y^2)`` per keypoint (Laplace scales ``b`` in crop
    pixels, ``s`` image pixels per crop pixel: the per-axis standard
    deviation of an isotropic error of the same mean square), and its
    ``quality_prob`` the network's, judged at full resolution; a second box
    on a fish another box already holds is dropped (:func:`one_per_fish`).
    Time goes to ``timer``'s stages ``keypoints crop`` and ``keypoints network``.
    """
    timer = timer or StageTimer()
    with timer.stage("keypoints crop"):
        transforms = [crop_transforms(d.boxes_px, axis_angles(d.boxes_px, d.keypoints_px), model.crop_size, model.margin) for d in detections]
        crops = [cut_crops(image, t, model.crop_size) for image, t in zip(images_bgr, transforms)]
        blob = crops_blob(np.concatenate(crops)) if any(len(c) for c in crops) else np.zeros((0, 3, *model.crop_size[::-1]), np.float32)
    with timer.stage("keypoints network"):
        output = run_keypoint_model(model, blob)
    timer.add("keypoints fish", 0.0, len(blob))  # a count, for the time per fish
    out, start = [], 0
    for d, t in zip(detections, transforms):
        part = slice(start, start + len(d))
        scale = np.hypot(t[:, 0, 0], t[:, 1, 0])[:, None]
        quality = np.exp(output.quality[part] - output.quality[part].max(axis=1, keepdims=True))
        out.append(replace(
            d,
            keypoints_px=to_image_px(output.keypoints[part], t),
            keypoint_conf=1 / (1 + np.exp(-output.visible[part])),
            keypoint_sd_px=scale * np.sqrt(np.exp(2 * output.log_scale[part]).sum(axis=-1)),
            quality_prob=quality / quality.sum(axis=1, keepdims=True),
        ))
        start = part.stop
    return [one_per_fish(d) for d in out]


def one_per_fish(detections: Detections, max_share: float = MAX_END_SHIFT) -> Detections:
    """The detections without those whose two ends (mouth and caudal fin, either way round) lie within
    ``max_share`` of the fish's length of a higher-scoring detection's: two boxes on one fish.

    The detector's non-maximum suppression keeps two boxes on one fish when
    they overlap by less than its IoU threshold (common for thin, diagonal
    fish); the keypoint stage finds the same ends in both, which no two fish
    share.
    """
    ends = detections.keypoints_px[:, [MOUTH, CAUDAL]]
    if len(ends) < 2:
        return detections
    length = np.linalg.norm(ends[:, 0] - ends[:, 1], axis=-1)
    same = np.linalg.norm(ends[:, None] - ends[None], axis=-1).max(axis=-1)
    swapped = np.linalg.norm(ends[:, None] - ends[None, :, ::-1], axis=-1).max(axis=-1)
    close = np.fmin(same, swapped) < max_share * np.minimum(length[:, None], length[None])
    earlier = np.tril(close, k=-1)  # detections come best first: one is dropped for a better one on its fish
    return detections.take(~earlier.any(axis=1))
