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

from fishnb.detect.decode import CONF, Detections, box_iou
from fishnb.detect.letterbox import PAD_VALUE, to_blob
from fishnb.detect.model import on_gpu, open_session, run_in_chunks, single_threaded
from fishnb.errors import FishnbInputError
from fishnb.keypoints import CAUDAL, KEYPOINTS, MOUTH, QUALITY_CLASSES
from fishnb.resources import MODELS
from fishnb.timing import StageTimer

METADATA_TOPDOWN = "fishnb_topdown"
SHIPPED_KEYPOINT_MODEL = MODELS / "fishnb-keypoints.onnx"
FOLDER_KEYPOINTS = "keypoints.onnx"  # the keypoint stage of a model folder (``fishnb train``)
CROP_SIZE = (192, 80)  # (width, height) of the crop, crop pixels
MARGIN = 1.25  # the crop's width over the box's extent along the fish axis
MIN_SPREAD = 0.3  # keypoints spread over less than this share of the box diagonal: use the box's long side
MAX_END_SHIFT = 0.15  # a detection whose ends lie this close (share of the length) to another's axis is on that fish
BOX_IOU = 0.5  # a detection judged low whose drawn box overlaps a better one's more than this is on that fish
# The detector's score threshold where the keypoint stage runs: it judges every detection again at full resolution
# and drops the second ones on a fish (one_per_fish), so weaker detections are worth keeping (README, The keypoint stage).
MIN_SCORE = 0.15
DORSAL = KEYPOINTS.index("dorsal_fin")
MIN_VISIBLE = 0.5  # the box is drawn from the keypoints only where all of them are this likely visible


@dataclass(frozen=True)
class KeypointModel:
    """An opened top-down keypoint network and its crop geometry."""

    session: ort.InferenceSession
    path: Path
    input_name: str
    crop_size: tuple[int, int]
    margin: float
    box_margins: dict | None = None  # see :func:`keypoint_boxes`; None: the detector's boxes stay
    sd_scale: float = 1.0  # the network's standard deviations times this match its held-out errors
    # The operating point fitted on calibration sets (python -m fishnb.train.operating); None: the network's own.
    quality_weights: tuple[float, float, float] | None = None  # the quality probabilities times these, normalised again
    max_reprojection_px: float | None = None  # the reprojection limit matches of these keypoints pass (PipelineConfig)


def load_keypoint_model(path: str | Path | None = None, providers: list[str] | None = None, threads: int | None = None) -> KeypointModel:
    """Open a keypoint-stage ONNX model (default: the shipped one; a model folder: its ``keypoints.onnx``) and check its metadata."""
    path = Path(path) if path is not None else SHIPPED_KEYPOINT_MODEL
    if path.is_dir():  # a model folder, as fishnb train writes it
        path = path / FOLDER_KEYPOINTS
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
    box_margins = settings.get("box_margins")
    if box_margins is not None and not _valid_box_margins(box_margins):
        raise FishnbInputError(f"{path}: its '{METADATA_TOPDOWN}' metadata has no valid 'box_margins' ({len(KEYPOINTS)} numbers each for "
                               f"'dorsal' and 'ventral', one each for 'snout', 'tail' and 'px'; fit them again with "
                               f"`python -m fishnb.train.boxes {path.name} --data TRAINING_SETS --out NEW.onnx`)")
    sd_scale = settings.get("sd_scale", 1.0)
    if not _positive_numbers([sd_scale], 1):
        raise FishnbInputError(f"{path}: its '{METADATA_TOPDOWN}' metadata has an invalid 'sd_scale' ({sd_scale!r}; a positive number)")
    weights, limit = settings.get("quality_weights"), settings.get("max_reprojection_px")
    if weights is not None and not _positive_numbers(weights, len(QUALITY_CLASSES)):
        raise FishnbInputError(f"{path}: its '{METADATA_TOPDOWN}' metadata has invalid 'quality_weights' ({weights!r}; "
                               f"{len(QUALITY_CLASSES)} positive numbers, for {', '.join(QUALITY_CLASSES)})")
    if limit is not None and not _positive_numbers([limit], 1):
        raise FishnbInputError(f"{path}: its '{METADATA_TOPDOWN}' metadata has an invalid 'max_reprojection_px' ({limit!r}; a positive number)")
    return KeypointModel(session, path, session.get_inputs()[0].name, crop_size, margin, box_margins, float(sd_scale),
                         None if weights is None else tuple(map(float, weights)), None if limit is None else float(limit))


def weigh_quality(quality: np.ndarray, weights) -> np.ndarray:
    """Class probabilities (or any positive scores, ``(n, 3)``) times ``weights`` (None: the same), normalised to sum to 1."""
    quality = quality * (1.0 if weights is None else np.asarray(weights, float))
    return quality / quality.sum(axis=1, keepdims=True)


def score_threshold(conf: float | None, keypoint_model: "KeypointModel | None") -> float:
    """The detector's score threshold: ``conf`` where given, else the detector's own (0.25) or, with the keypoint stage, :data:`MIN_SCORE`."""
    return conf if conf is not None else MIN_SCORE if keypoint_model is not None else CONF


def _positive_numbers(values, count: int) -> bool:
    """Whether ``values`` is a list of ``count`` finite positive numbers (not bools)."""
    return (isinstance(values, list) and len(values) == count
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and v > 0 for v in values))


def _valid_box_margins(box_margins) -> bool:
    """Whether model metadata holds the ``box_margins`` of :func:`keypoint_boxes`: finite numbers of the right shapes."""
    shapes = {"dorsal": (len(KEYPOINTS),), "ventral": (len(KEYPOINTS),), "snout": (), "tail": (), "px": ()}
    try:
        return isinstance(box_margins, dict) and set(box_margins) == set(shapes) and all(
            np.shape(box_margins[name]) == shape and np.isfinite(np.asarray(box_margins[name], float)).all() for name, shape in shapes.items())
    except (TypeError, ValueError):
        return False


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


WINDOW_PAD = 2  # pixels of a pyramid level kept around a crop's footprint, beyond the reach of pyrDown's border rows


def cut_crops(image: np.ndarray, transforms: np.ndarray, crop_size=CROP_SIZE) -> np.ndarray:
    """``(n, H, W, C)`` crops of ``image`` (any number of channels, uint8) under ``transforms`` (crop -> image).

    A crop of a pyramid level is cut from that level of the window it
    samples (:func:`pyramid_windows`), not of the whole image: a few fish cost
    a few small pyrDowns instead of the image's (the same pixels; where the
    windows together outgrow the image, its whole pyramid is built once).
    """
    width, height = crop_size
    levels = pyramid_level(transforms)
    windows = pyramid_windows(image.shape[:2], transforms, crop_size, levels)
    area = np.prod(np.maximum(windows[:, 1::2] - windows[:, ::2], 0), axis=1)
    whole = area[levels > 0].sum() > image.shape[0] * image.shape[1]
    pyramid = [image]
    for _ in range(int(levels.max(initial=0)) if whole else 0):
        pyramid.append(cv2.pyrDown(pyramid[-1]))
    crops = np.empty((len(transforms), height, width, *image.shape[2:]), dtype=image.dtype)
    for i, (transform, level, (x0, x1, y0, y1)) in enumerate(zip(transforms, levels, windows.tolist())):
        if whole or not level:
            source, origin = pyramid[level], (0, 0)
        elif not area[i]:  # the crop lies outside the image
            crops[i] = PAD_VALUE
            continue
        else:
            source, origin = image[y0:y1, x0:x1], (x0 >> level, y0 >> level)
            for _ in range(level):
                source = cv2.pyrDown(source)
        shifted = transform / 2**level
        shifted[:, 2] -= origin
        cv2.warpAffine(source, shifted, (width, height), dst=crops[i], flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=(PAD_VALUE,) * 4)
    return crops


def pyramid_windows(image_shape: tuple[int, int], transforms: np.ndarray, crop_size, levels: np.ndarray) -> np.ndarray:
    """``(n, 4)`` windows ``x0, x1, y0, y1`` of the image whose pyramid level ``levels[i]`` holds all that crop ``i`` samples.

    The crop's footprint (its corners one pixel out, for bilinear sampling) at
    that level, grown by :data:`WINDOW_PAD`, with its origin on the level's
    grid (a multiple of ``2^level``) so that the window's pyramid is the
    image's, cut; clipped to the image (empty when the crop misses it).
    """
    width, height = crop_size
    corners = np.array([[-1.0, -1.0], [width, -1.0], [-1.0, height], [width, height]])
    scale = 2.0 ** levels[:, None, None]
    footprint = (np.einsum("kj,nij->nki", corners, transforms[:, :, :2]) + transforms[:, None, :, 2]) / scale  # (n, 4 corners, 2)
    low = (np.floor(footprint.min(axis=1)) - WINDOW_PAD).clip(min=0) * scale[:, 0]
    high = (np.ceil(footprint.max(axis=1)) + WINDOW_PAD + 1) * scale[:, 0]
    high = np.minimum(high, [image_shape[1], image_shape[0]])
    return np.stack([low[:, 0], high[:, 0], low[:, 1], high[:, 1]], axis=1).astype(int)


def to_image_px(points_crop: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """Crop pixels ``(n, k, 2)`` to image pixels under ``transforms`` ``(n, 2, 3)``."""
    return np.einsum("nij,nkj->nki", transforms[:, :, :2], points_crop) + transforms[:, None, :, 2]


def crops_blob(crops_bgr: np.ndarray) -> np.ndarray:
    """``(n, 3, H, W)`` float32 RGB in [0, 1] of BGR uint8 crops ``(n, H, W, 3)``, as the network was trained
    (the detector's conversion, :func:`fishnb.detect.letterbox.to_blob`)."""
    return to_blob(crops_bgr)


class KeypointOutput(NamedTuple):
    """The keypoint network's outputs for ``n`` crops, as float64."""

    keypoints: np.ndarray  # (n, 5, 2) crop pixels
    log_scale: np.ndarray  # (n, 5, 2) log Laplace scale, crop pixels
    visible: np.ndarray  # (n, 5) logits
    quality: np.ndarray  # (n, 3) logits


GPU_BATCH_STEP = 16  # on a GPU the crops are padded to a multiple of this: few input shapes, few cuDNN algorithm searches
ONE_THREAD_CHUNK = 16  # crops per call on one CPU thread (fishnb.detect.model.run_in_chunks)


def run_keypoint_model(model: KeypointModel, blob: np.ndarray) -> KeypointOutput:
    """The network's outputs for a ``(n, 3, H, W)`` blob of crops: one call (on a GPU padded to :data:`GPU_BATCH_STEP`),
    or on one CPU thread :data:`ONE_THREAD_CHUNK` crops a call."""
    n = len(blob)
    if not n:
        k = len(KEYPOINTS)
        return KeypointOutput(np.zeros((0, k, 2)), np.zeros((0, k, 2)), np.zeros((0, k)), np.zeros((0, len(QUALITY_CLASSES))))
    if on_gpu(model.session) and n % GPU_BATCH_STEP:
        blob = np.concatenate([blob, np.zeros((GPU_BATCH_STEP - n % GPU_BATCH_STEP, *blob.shape[1:]), blob.dtype)])
    chunk = ONE_THREAD_CHUNK if single_threaded(model.session) else len(blob)
    return KeypointOutput(*(a[:n].astype(np.float64) for a in run_in_chunks(model.session, model.input_name, blob, chunk)))


def _outline_points(keypoints_px: np.ndarray, box_margins: dict) -> np.ndarray:
    """``(n, 17, 2)``: the keypoints and the points of :func:`keypoint_boxes` the outline reaches."""
    axis = keypoints_px[:, CAUDAL] - keypoints_px[:, MOUTH]
    length = np.linalg.norm(axis, axis=-1)
    unit = np.where(length[:, None] > 0, axis / np.where(length > 0, length, 1.0)[:, None], [1.0, 0.0])
    normal = np.stack([-unit[:, 1], unit[:, 0]], axis=-1)
    dorsal_side = np.einsum("ij,ij->i", keypoints_px[:, DORSAL] - keypoints_px[:, MOUTH], normal)
    normal *= np.where(dorsal_side < 0, -1.0, 1.0)[:, None]  # towards the dorsal fin, whichever way the fish faces
    reach = length[:, None, None] * normal[:, None, :]
    return np.concatenate([
        keypoints_px,
        keypoints_px + np.asarray(box_margins["dorsal"], float)[None, :, None] * reach,
        keypoints_px - np.asarray(box_margins["ventral"], float)[None, :, None] * reach,
        (keypoints_px[:, MOUTH] - box_margins["snout"] * length[:, None] * unit)[:, None],
        (keypoints_px[:, CAUDAL] + box_margins["tail"] * length[:, None] * unit)[:, None],
    ], axis=1)


def keypoint_boxes(keypoints_px: np.ndarray, box_margins: dict) -> np.ndarray:
    """``(n, 4)`` boxes of fish drawn around their keypoints ``(n, 5, 2)``.

    The fish's outline reaches past its keypoints (fin lobes, belly, back,
    snout) by amounts that grow with its length ``L`` and turn with it: in
    the fish's frame (``e`` the unit mouth -> caudal-fin vector, ``n`` its
    normal on the dorsal fin's side) keypoint ``k`` reaches to ``p_k + d_k L
    n`` and ``p_k - v_k L n``, the snout to ``p_mouth - s L e`` and the tail
    to ``p_caudal + t L e``.  The box is the hull of these points grown by
    ``m`` pixels (blur), with ``box_margins = {"dorsal": d (5), "ventral":
    v (5), "snout": s, "tail": t, "px": m}``.  A hull that follows the fish
    fits the drawn boxes of tilted fish (tail lobes below the caudal
    keypoint) that margins around the keypoints' own box miss by 30 px and
    more.  The numbers are least squares on labelled fish
    (:func:`fit_box_margins`) and ship in the keypoint model's metadata.
    """
    points = _outline_points(keypoints_px, box_margins)
    px = float(box_margins["px"])
    return np.concatenate([points.min(axis=1) - px, points.max(axis=1) + px], axis=-1)


def fit_box_margins(keypoints_px: np.ndarray, boxes_px: np.ndarray) -> dict:
    """The ``box_margins`` of :func:`keypoint_boxes` that fit labelled fish (``(n, 5, 2)`` keypoints, ``(n, 4)`` boxes)
    best: robust least squares (soft L1 beyond 5 px, so that a few fish cut by the image edge or hidden in part do not
    pull the rest), reaches between 0 and half the length."""
    from scipy.optimize import least_squares

    k = len(KEYPOINTS)

    def unpack(x):
        return {"dorsal": x[:k], "ventral": x[k : 2 * k], "snout": x[2 * k], "tail": x[2 * k + 1], "px": x[2 * k + 2]}

    start = np.r_[np.full(2 * k + 2, 0.05), 2.0]
    bounds = (np.r_[np.zeros(2 * k + 2), -10.0], np.r_[np.full(2 * k + 2, 0.5), 50.0])
    fit = least_squares(lambda x: (keypoint_boxes(keypoints_px, unpack(x)) - boxes_px).ravel(), start, bounds=bounds, loss="soft_l1", f_scale=5.0)
    return {name: (np.round(value, 4).tolist() if np.ndim(value) else round(float(value), 4)) for name, value in unpack(fit.x).items()}


def refine_detections(model: KeypointModel, images_bgr: list[np.ndarray], detections: list[Detections], timer: StageTimer | None = None) -> list[Detections]:
    """The detections of several images with keypoints and quality found again by the keypoint stage (one network call).

    Each detection's keypoints become the network's, its ``keypoint_conf`` the
    visibility probability, ``keypoint_sd_px`` the standard deviation
    ``k s sqrt(b_x^2 + b_y^2)`` per keypoint (Laplace scales ``b`` in crop
    pixels, ``s`` image pixels per crop pixel: the per-axis standard
    deviation of an isotropic error of the same mean square; ``k`` the
    model's ``sd_scale``, the RMS of error over predicted standard deviation
    on the held-out fish of its best epoch), and its
    ``quality_prob`` the network's, judged at full resolution (times the
    model's ``quality_weights`` and normalised again, where it carries them:
    the class priors of its operating point); where all five
    keypoints are likely visible and the model carries ``box_margins``, the
    box is drawn around the keypoints (:func:`keypoint_boxes`: the detector's
    box centres are off by 30 px and more on a tenth of the large fish, at its
    0.42x scale); a second box on a fish another box already holds is dropped
    (:func:`one_per_fish`).
    Time goes to ``timer``'s stages ``keypoints crop`` and ``keypoints network``.
    """
    timer = timer or StageTimer()
    with timer.stage("keypoints crop"):
        transforms = [crop_transforms(d.boxes_px, axis_angles(d.boxes_px, d.keypoints_px), model.crop_size, model.margin) for d in detections]
        crops = [cut_crops(image, t, model.crop_size) for image, t in zip(images_bgr, transforms)]
        blob = crops_blob(np.concatenate(crops))
    with timer.stage("keypoints network"):
        output = run_keypoint_model(model, blob)
    timer.add("keypoints fish", 0.0, len(blob))  # a count, for the time per fish
    out, start = [], 0
    for image, d, t in zip(images_bgr, detections, transforms):
        part = slice(start, start + len(d))
        scale = np.hypot(t[:, 0, 0], t[:, 1, 0])[:, None]
        quality = weigh_quality(np.exp(output.quality[part] - output.quality[part].max(axis=1, keepdims=True)), model.quality_weights)
        keypoints, visible = to_image_px(output.keypoints[part], t), 1 / (1 + np.exp(-output.visible[part]))
        boxes = d.boxes_px
        if model.box_margins is not None:
            height, width = image.shape[:2]
            drawn = np.clip(keypoint_boxes(keypoints, model.box_margins), 0.0, [width, height, width, height])
            boxes = np.where((visible >= MIN_VISIBLE).all(axis=1)[:, None], drawn, boxes)
        out.append(replace(
            d,
            boxes_px=boxes,
            keypoints_px=keypoints,
            keypoint_conf=visible,
            keypoint_sd_px=model.sd_scale * scale * np.sqrt(np.exp(2 * output.log_scale[part]).sum(axis=-1)),
            quality_prob=quality,
        ))
        start = part.stop
    return [one_per_fish(d) for d in out]


def one_per_fish(detections: Detections, max_share: float = MAX_END_SHIFT, max_iou: float = BOX_IOU) -> Detections:
    """The detections without those that lie on another's fish: two boxes on one fish.

    Detection ``j`` lies on detection ``i``'s fish when both of its ends
    (mouth and caudal fin) are within ``max_share`` of ``i``'s length of
    ``i``'s mouth → caudal-fin segment.  Of two such detections the one
    inside the other is dropped (a box cut short makes the keypoint stage find
    a part of the fish); of two on each other (the same ends, either way
    round) the lower-scoring one.

    The detector's non-maximum suppression keeps two boxes on one fish when
    they overlap by less than its IoU threshold (common for thin, diagonal
    fish); the keypoint stage finds ends on one axis in both, which no two
    fish share.  Then a detection that the keypoint stage judged ``low``
    goes where its box overlaps a better-scoring detection's by an IoU above
    ``max_iou`` (boxes as the keypoint stage drew them): a second, weak
    detection on a fish, often of a part of it, whose keypoints land
    anywhere on it.  A crossing fish judged ``medium`` or ``high`` stays
    whatever the overlap.
    """
    ends = detections.keypoints_px[:, [MOUTH, CAUDAL]]
    if len(ends) < 2:
        return detections
    axis = ends[:, 1] - ends[:, 0]
    length = np.linalg.norm(axis, axis=-1)
    # ends of j (axis 1) in the frame of i's segment (axis 0): along in units of i's length, across in the same unit
    offset = ends[None, :, :, :] - ends[:, None, None, 0, :]  # (i, j, end, 2)
    along = np.einsum("ijek,ik->ije", offset, axis) / length[:, None, None] ** 2
    across = np.abs(offset[..., 0] * axis[:, None, None, 1] - offset[..., 1] * axis[:, None, None, 0]) / length[:, None, None] ** 2
    on = ((along >= -max_share) & (along <= 1 + max_share) & (across <= max_share)).all(axis=-1)  # on[i, j]: j lies on i's fish
    np.fill_diagonal(on, False)
    mutual = on & on.T
    earlier = np.tril(np.ones_like(on), k=-1).astype(bool)  # detections come best first
    dropped = (on.T & ~mutual).any(axis=1) | (mutual & earlier).any(axis=1)
    kept = detections.take(~dropped)
    if not kept.quality_prob.shape[1]:
        return kept
    # A detection judged low whose box overlaps a better-scoring one's by more than max_iou (boxes as drawn) is on that fish.
    low = kept.quality_prob.argmax(axis=1) == QUALITY_CLASSES.index("low")
    overlap = box_iou(kept.boxes_px, kept.boxes_px) > max_iou
    gone = np.zeros(len(kept), bool)
    for j in np.flatnonzero(low):
        gone[j] = bool(np.any(overlap[:j, j] & ~gone[:j]))
    return kept.take(~gone)
