"""From the raw network output to detections: score threshold, NMS, original pixels.

Per image the output is ``(channels, anchors)`` (see :mod:`fishnb.detect.model`).
Anchors whose best class score exceeds ``conf`` are candidates; non-maximum
suppression keeps, per class, the highest-scoring box among those that overlap
by IoU > ``iou`` (ultralytics' defaults: conf 0.25, iou 0.7, at most 300), then
boxes and keypoints are mapped back to original-image pixels and clipped to the
image, as ultralytics' predictor does.  Everything but OpenCV's NMS is
vectorised over the anchors.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from fishnb.detect.letterbox import CORNER_OFFSET_PX, Letterbox

CONF, IOU, MAX_DET = 0.25, 0.7, 300  # ultralytics' predictor defaults: score threshold, NMS IoU, detections per image


@dataclass(frozen=True)
class Detections:
    """The detections of one image, in original-image pixels (fishnb's centre convention).

    ``boxes_px`` ``(n, 4)`` x1, y1, x2, y2; ``scores`` ``(n,)``; ``classes`` ``(n,)``
    int; ``keypoints_px`` ``(n, nk, 2)``; ``keypoint_conf`` ``(n, nk)``;
    ``quality_prob`` ``(n, 3)`` or ``(n, 0)`` without a quality head;
    ``keypoint_sd_px`` ``(n, nk)`` the standard deviation of each keypoint where
    the keypoint stage [Kp] estimated it (None before).  Sorted by descending
    score.
    """

    boxes_px: np.ndarray
    scores: np.ndarray
    classes: np.ndarray
    keypoints_px: np.ndarray
    keypoint_conf: np.ndarray
    quality_prob: np.ndarray
    keypoint_sd_px: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.scores)

    def take(self, index) -> "Detections":
        """The detections at ``index`` (integer indices or a boolean mask), in that order."""
        fields = {name: getattr(self, name) for name in self.__dataclass_fields__}
        return Detections(**{name: value[index] if value is not None else None for name, value in fields.items()})


def select_candidates(output: np.ndarray, n_classes: int, conf: float) -> tuple[np.ndarray, np.ndarray]:
    """``(image index, anchor index)`` of every anchor of a ``(B, C, A)`` output whose best class score > ``conf``."""
    best = output[:, 4 : 4 + n_classes, :].max(axis=1)
    return np.nonzero(best > conf)


def box_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """``(n, m)`` IoU of two sets of x1, y1, x2, y2 boxes."""
    top_left = np.maximum(boxes_a[:, None, :2], boxes_b[None, :, :2])
    bottom_right = np.minimum(boxes_a[:, None, 2:], boxes_b[None, :, 2:])
    inter = np.prod(np.clip(bottom_right - top_left, 0, None), axis=2)
    area_a = np.prod(boxes_a[:, 2:] - boxes_a[:, :2], axis=1)
    area_b = np.prod(boxes_b[:, 2:] - boxes_b[:, :2], axis=1)
    return inter / (area_a[:, None] + area_b[None, :] - inter + 1e-12)


def non_max_suppression(boxes_xyxy: np.ndarray, scores: np.ndarray, classes: np.ndarray, iou: float, max_det: int) -> np.ndarray:
    """Indices kept by per-class NMS, best first (OpenCV's ``NMSBoxesBatched``; IoU > ``iou`` suppresses)."""
    if len(scores) == 0:
        return np.zeros(0, dtype=np.int64)
    xywh = np.concatenate([boxes_xyxy[:, :2], boxes_xyxy[:, 2:] - boxes_xyxy[:, :2]], axis=1)
    keep = cv2.dnn.NMSBoxesBatched(xywh.astype(np.float64), scores.astype(np.float32), classes.astype(np.int32), 0.0, iou)
    keep = np.asarray(keep, dtype=np.int64).reshape(-1)
    return keep[np.argsort(-scores[keep], kind="stable")][:max_det]


def decode_image(
    candidates: np.ndarray, letterbox: Letterbox, n_classes: int, n_keypoints: int, iou: float = IOU, max_det: int = MAX_DET
) -> Detections:
    """NMS and mapping back of one image's candidate anchors ``(n, C)`` (rows of the transposed output)."""
    class_scores = candidates[:, 4 : 4 + n_classes]
    classes = class_scores.argmax(axis=1)
    scores = class_scores[np.arange(len(candidates)), classes]
    centre, size = candidates[:, 0:2], candidates[:, 2:4]
    boxes = np.concatenate([centre - size / 2, centre + size / 2], axis=1)
    keep = non_max_suppression(boxes, scores, classes, iou, max_det)
    kept = candidates[keep]
    width, height = letterbox.image_size
    low, high = -CORNER_OFFSET_PX, np.array([width, height]) - CORNER_OFFSET_PX
    corners = letterbox.to_image_px(boxes[keep].reshape(-1, 2, 2))
    keypoints = kept[:, 4 + n_classes : 4 + n_classes + 3 * n_keypoints].reshape(-1, n_keypoints, 3)
    return Detections(
        boxes_px=np.clip(corners, low, high).reshape(-1, 4),
        scores=scores[keep].astype(np.float64),
        classes=classes[keep],
        keypoints_px=np.clip(letterbox.to_image_px(keypoints[..., :2]), low, high),
        keypoint_conf=keypoints[..., 2].astype(np.float64),
        quality_prob=kept[:, 4 + n_classes + 3 * n_keypoints :].astype(np.float64),
    )


def decode_batch(
    output: np.ndarray,
    letterboxes: list[Letterbox],
    n_classes: int,
    n_keypoints: int,
    conf: float = CONF,
    iou: float = IOU,
    max_det: int = MAX_DET,
) -> list[Detections]:
    """:func:`decode_image` for every image of a ``(B, C, A)`` output."""
    image_index, anchor_index = select_candidates(output, n_classes, conf)
    candidates = output[image_index, :, anchor_index]  # (n, C): advanced indices first
    return [
        decode_image(candidates[image_index == b], box, n_classes, n_keypoints, iou, max_det)
        for b, box in enumerate(letterboxes)
    ]
