"""Detect fish in images: letterbox, one network call per batch, decode, one table.

Both images of a stereo pair go through the network together (``batch_size=2``
by default), so a pair costs one call.  The table has one row per detection:
``image, detection, x1, y1, x2, y2, score, class_name, quality, p_low,
p_medium, p_high`` and ``{name}_u, {name}_v, {name}_conf, {name}_sd_px`` per
keypoint, in original-image pixels (fishnb's centre convention).
"""

from pathlib import Path

import numpy as np
import pandas as pd

from fishnb import validate
from fishnb.detect.decode import IOU, MAX_DET, Detections, decode_batch
from fishnb.detect.letterbox import fit_batch, letterbox_blob
from fishnb.detect.model import DetectorModel, run_network
from fishnb.detect.topdown import KeypointModel, refine_detections, score_threshold
from fishnb.errors import FishnbInputError
from fishnb.keypoints import QUALITY_CLASSES, QUALITY_UNKNOWN, quality_names
from fishnb.timing import StageTimer

BOX_COLUMNS = ("x1", "y1", "x2", "y2")
QUALITY_COLUMNS = tuple(f"p_{name}" for name in QUALITY_CLASSES)
BATCH_SIZE = 2  # images per network call: one stereo pair


def detection_columns(keypoints) -> list[str]:
    """The columns of a detection table, in order (``{name}_sd_px``: NaN without the keypoint stage)."""
    per_keypoint = [f"{name}_{field}" for name in keypoints for field in ("u", "v", "conf", "sd_px")]
    return ["image", "detection", *BOX_COLUMNS, "score", "class_name", "quality", *QUALITY_COLUMNS, *per_keypoint]


def read_image(path: str | Path) -> np.ndarray:
    """An image file as ``(h, w, 3)`` uint8 BGR (OpenCV order); grey images are expanded to three channels."""
    if not Path(path).is_file():
        raise FishnbInputError(f"{path}: no such image file")
    return validate.read_image(path)


def _as_bgr(image, name: str) -> np.ndarray:
    if isinstance(image, (str, Path)):
        return read_image(image)
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4) or image.dtype != np.uint8:
        raise FishnbInputError(f"{name}: expected an (h, w, 3) uint8 image, got shape {image.shape} dtype {image.dtype}")
    return np.ascontiguousarray(image[..., :3])


def detect_arrays(
    model: DetectorModel,
    images_bgr: list[np.ndarray],
    conf: float | None = None,
    iou: float = IOU,
    max_det: int = MAX_DET,
    rect: bool = True,
    timer: StageTimer | None = None,
    keypoint_model: KeypointModel | None = None,
) -> list[Detections]:
    """Detections of a batch of BGR images, run through the network together (in one call, except on one CPU thread:
    :func:`fishnb.detect.model.run_network`).

    ``rect``: when the model takes any input size and the images share one,
    letterbox to the smallest stride multiple instead of the full square
    (same scale, fewer pixels; ultralytics' predictor does the same).
    ``keypoint_model``: the keypoint stage [Kp] finds every detection's
    keypoints again in full-resolution crops (all crops of the batch together).
    ``conf``: the score threshold (default: :func:`fishnb.detect.topdown.score_threshold`,
    0.25 for the detector alone, 0.15 with the keypoint stage).
    """
    timer = timer or StageTimer()
    with timer.stage("preprocess"):
        letterboxes = fit_batch([(im.shape[1], im.shape[0]) for im in images_bgr], model.input_size, model.stride if rect else None)
        blob = letterbox_blob(images_bgr, letterboxes)
    with timer.stage("network"):
        output = run_network(model, blob)
    with timer.stage("postprocess"):
        found = decode_batch(output, letterboxes, len(model.class_names), len(model.keypoints), score_threshold(conf, keypoint_model), iou, max_det)
    if keypoint_model is None:
        return found
    with timer.stage("keypoints"):
        return refine_detections(keypoint_model, images_bgr, found, timer)


def detections_table(model: DetectorModel, detections: list[Detections], image_names: list[str]) -> pd.DataFrame:
    """One table of the detections of several images (see the module docstring for the columns), built once."""
    counts = [len(d) for d in detections]
    n = sum(counts)
    joined = {field: np.concatenate([getattr(d, field) for d in detections]) for field in ("boxes_px", "scores", "classes", "keypoints_px", "keypoint_conf", "quality_prob")}
    columns = {"image": np.repeat(np.asarray(image_names, dtype=object), counts), "detection": np.concatenate([np.arange(c) for c in counts])}
    columns.update(zip(BOX_COLUMNS, joined["boxes_px"].T))
    columns["score"] = joined["scores"]
    columns["class_name"] = np.asarray(model.class_names, dtype=object)[joined["classes"]]
    if model.has_quality:
        columns["quality"] = quality_names(joined["quality_prob"])
        columns.update(zip(QUALITY_COLUMNS, joined["quality_prob"].T))
    else:
        columns["quality"] = [QUALITY_UNKNOWN] * n
        columns.update({name: np.full(n, np.nan) for name in QUALITY_COLUMNS})
    with_sd = all(d.keypoint_sd_px is not None for d in detections)
    sd_px = np.concatenate([d.keypoint_sd_px for d in detections]) if with_sd else np.full(joined["keypoint_conf"].shape, np.nan)
    for k, name in enumerate(model.keypoints):
        columns[f"{name}_u"] = joined["keypoints_px"][:, k, 0]
        columns[f"{name}_v"] = joined["keypoints_px"][:, k, 1]
        columns[f"{name}_conf"] = joined["keypoint_conf"][:, k]
        columns[f"{name}_sd_px"] = sd_px[:, k]
    return pd.DataFrame(columns, columns=detection_columns(model.keypoints))


def detect(
    model: DetectorModel,
    images,
    names: list[str] | None = None,
    conf: float | None = None,
    iou: float = IOU,
    max_det: int = MAX_DET,
    batch_size: int = BATCH_SIZE,
    rect: bool = True,
    timer: StageTimer | None = None,
    progress: bool = False,
    keypoint_model: KeypointModel | None = None,
) -> pd.DataFrame:
    """Detect fish in images (paths, or ``(h, w, 3)`` uint8 BGR arrays) and return one table.

    ``names`` label the ``image`` column (default: the path, or ``image{i}``).
    Images are read and run ``batch_size`` at a time; give the left and right
    image of each pair next to each other to run a pair in one call.  ``rect``:
    see :func:`detect_arrays`.  Time per
    stage (``read``, ``preprocess``, ``network``, ``postprocess``) accumulates
    in ``timer``.  ``keypoint_model``: see :func:`detect_arrays`.
    """
    images = list(images)
    if names is None:
        names = [str(im) if isinstance(im, (str, Path)) else f"image{i}" for i, im in enumerate(images)]
    if len(names) != len(images):
        raise FishnbInputError(f"{len(names)} names given for {len(images)} images")
    missing = [str(im) for im in images if isinstance(im, (str, Path)) and not Path(im).is_file()]
    if missing:
        raise FishnbInputError(f"no such image file(s): {', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}")
    timer = timer or StageTimer()
    batch_size = model.fixed_batch or batch_size
    starts = range(0, len(images), batch_size)
    if progress:
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc="detect", unit="batch")
    found = []
    for start in starts:
        with timer.stage("read"):
            batch = [_as_bgr(im, name) for im, name in zip(images[start : start + batch_size], names[start : start + batch_size])]
        padding = batch_size - len(batch) if model.fixed_batch else 0
        found += detect_arrays(model, batch + [batch[-1]] * padding, conf, iou, max_det, rect, timer, keypoint_model)[: len(batch)]
    if not found:
        return pd.DataFrame(columns=detection_columns(model.keypoints))
    with timer.stage("table"):
        return detections_table(model, found, names)
