"""Detections against labelled fish: recall and keypoint errors by box IoU, the quality confusion by box centre.

For recall and keypoint errors matching is greedy: detections in descending
score each take the unclaimed labelled fish they overlap most, if IoU >= 0.5
(the usual detection-recall criterion).  The quality confusion is the
paper's (Section 5, Table 1): detections map to labelled fish greedily by
box-centre distance, at most :data:`MAX_CENTRE_PX` (:func:`map_to_truth`,
the evaluation matching of :mod:`fishnb.evaluate` too); the matrix has
labelled quality in rows and predicted quality in columns.  The paper
normalises each *column* (what the fish predicted as X really are);
:class:`QualityConfusion` gives that and the row normalisation (what becomes
of fish labelled X).
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from fishnb.detect.decode import box_iou
from fishnb.keypoints import CAUDAL, KEYPOINTS, MOUTH, QUALITY_CLASSES
from fishnb.stereo.matching import greedy_assignment
from fishnb.validate import read_image

__all__ = [
    "HEAD_TAIL_MIN", "MAX_CENTRE_PX", "QualityConfusion", "box_iou", "dataset_quality_pairs", "head_tail_summary",
    "keypoint_array", "map_to_truth", "match_boxes", "match_dataset", "match_labelled", "quality_confusion",
    "quality_counts", "quality_labels", "quality_pairs",
]


MAX_CENTRE_PX = 30.0
TRUTH_AXIS, PREDICTED_AXIS = "ground truth", "predicted"


def match_boxes(iou: np.ndarray, threshold: float = 0.5) -> list[tuple[int, int]]:
    """Greedy one-to-one ``(truth, detection)`` pairs from an ``(n_truth, n_detection)`` IoU matrix.

    Detections are taken in column order (sort them by descending score first).
    """
    pairs, claimed = [], np.zeros(iou.shape[0], dtype=bool)
    for j in range(iou.shape[1] if iou.shape[0] else 0):
        available = np.where(claimed, -1.0, iou[:, j])
        i = int(available.argmax())
        if available[i] >= threshold:
            claimed[i] = True
            pairs.append((i, j))
    return pairs


def keypoint_array(table: pd.DataFrame) -> np.ndarray:
    """``(n, 5, 2)`` keypoint pixels of the rows of a detection table."""
    return np.stack([table[[f"{name}_u", f"{name}_v"]].to_numpy(float) for name in KEYPOINTS], axis=1).reshape(len(table), len(KEYPOINTS), 2)


def match_labelled(detections: pd.DataFrame, boxes_px: np.ndarray, quality: np.ndarray, keypoints_px=None, threshold: float = 0.5, visible=None) -> pd.DataFrame:
    """One row per labelled fish of one image: matched detection (or none), IoU, qualities, keypoint errors, head-tail order.

    ``boxes_px`` ``(n, 4)`` and ``quality`` ``(n,)`` (class index, -1 unknown)
    of the labelled fish; ``keypoints_px`` ``(n, 5, 2)`` (NaN where not
    labelled) adds ``{name}_error_px`` columns (only where ``visible``
    ``(n, 5)``, when given), ``facing`` (``left`` when the true mouth lies at
    smaller ``u`` than the true caudal fin) and ``head_tail_right`` (the
    predicted mouth is nearer the true mouth than the true caudal fin; NaN
    unless both ends are labelled).
    """
    detections = detections.sort_values("score", ascending=False)
    iou = box_iou(np.asarray(boxes_px, float).reshape(-1, 4), detections[["x1", "y1", "x2", "y2"]].to_numpy(float))
    pairs = dict(match_boxes(iou, threshold))
    rows = []
    predicted_keypoints = keypoint_array(detections)
    for i in range(len(boxes_px)):
        j = pairs.get(i)
        row = {"truth": i, "quality_true": quality_labels(quality)[i], "matched": j is not None}
        row["detection"] = int(detections["detection"].iloc[j]) if j is not None else -1
        row["iou"] = float(iou[i, j]) if j is not None else np.nan
        row["score"] = float(detections["score"].iloc[j]) if j is not None else np.nan
        row["quality_predicted"] = detections["quality"].iloc[j] if j is not None else ""
        if keypoints_px is not None:
            truth = keypoints_px[i]
            errors = np.linalg.norm(predicted_keypoints[j] - truth, axis=1) if j is not None else np.full(len(KEYPOINTS), np.nan)
            if visible is not None:
                errors = np.where(visible[i], errors, np.nan)
            row.update({f"{name}_error_px": float(e) for name, e in zip(KEYPOINTS, errors)})
            ends = np.isfinite(truth[[MOUTH, CAUDAL]]).all()
            row["facing"] = ("left" if truth[MOUTH, 0] < truth[CAUDAL, 0] else "right") if ends else ""
            right = np.nan
            if ends and j is not None and np.isfinite(predicted_keypoints[j, MOUTH]).all():
                right = float(np.linalg.norm(predicted_keypoints[j, MOUTH] - truth[MOUTH]) < np.linalg.norm(predicted_keypoints[j, MOUTH] - truth[CAUDAL]))
            row["head_tail_right"] = right
        rows.append(row)
    return pd.DataFrame(rows)


HEAD_TAIL_MIN = 0.99  # the share of matched high fish with mouth and caudal fin in order that a model must reach


def head_tail_summary(matched: pd.DataFrame, quality: str | None = "high") -> dict:
    """Share of matched ``quality`` fish (None: all) whose predicted mouth lies nearer the true mouth than the true caudal fin.

    Also per facing direction: a detector that puts the mouth at a fixed side
    of the image shows as 100 % for one and 0 % for the other.
    """
    rows = matched[((matched["quality_true"] == quality) if quality else True) & matched["head_tail_right"].notna()]
    result = {"head_tail_fish": int(len(rows)), "head_tail_right": float(rows["head_tail_right"].mean()) if len(rows) else None}
    for facing in ("left", "right"):
        part = rows[rows["facing"] == facing]
        result[f"head_tail_right_facing_{facing}"] = float(part["head_tail_right"].mean()) if len(part) else None
    return result


def quality_labels(quality) -> np.ndarray:
    """Class names of label class indices ``(n,)`` (``-1``: not labelled, ``""``)."""
    quality = np.asarray(quality, int).reshape(-1)
    return np.where(quality >= 0, np.asarray(QUALITY_CLASSES, dtype=object)[np.maximum(quality, 0)], "").astype(object)


def _labelled_images(detections: pd.DataFrame, root: str | Path, images=None, sides=("left", "right")):
    """``(image, side, labels, its detections)`` for the images of a fishnb dataset folder that were run through the detector."""
    from fishnb.synth.labels import read_labels

    root = Path(root)
    by_image = {Path(name).resolve(): group for name, group in detections.groupby("image")}
    ran = {Path(p).resolve() for p in images} if images is not None else set(by_image)
    for side in sides:
        paths = [p for p in sorted((root / "images" / side).glob("*")) if p.resolve() in ran]
        size = read_image(paths[0]).shape[1::-1] if paths else None  # one camera per side
        for image in paths:
            labels = read_labels(root / "labels" / side / f"{image.stem}.txt", size)
            yield image, side, labels, by_image.get(image.resolve(), detections.iloc[:0])


def match_dataset(detections: pd.DataFrame, root: str | Path, images=None, sides=("left", "right"), threshold: float = 0.5) -> pd.DataFrame:
    """:func:`match_labelled` for the images of a fishnb dataset folder that were run through the detector.

    ``images``: the image paths given to :func:`fishnb.detect.detect` (default:
    those in ``detections["image"]``, which misses images without any
    detection).  Keypoint errors count only keypoints labelled visible; the
    head-tail order uses the labelled ends, visible or hidden.
    """
    tables = [
        match_labelled(found, labels["box"], labels["quality"], labels["uv"], threshold, visible=labels["state"] == 2).assign(image=str(image), side=side)
        for image, side, labels, found in _labelled_images(detections, root, images, sides)
    ]
    return pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=["truth", "quality_true", "matched"])


def map_to_truth(boxes_px: np.ndarray, truth_boxes_px: np.ndarray, max_px: float = MAX_CENTRE_PX) -> np.ndarray:
    """Index of the ground-truth box each predicted box maps to (``-1`` for none), greedy by centre distance (the paper's)."""
    mapped = np.full(len(boxes_px), -1)
    if len(boxes_px) == 0 or len(truth_boxes_px) == 0:
        return mapped
    centre = lambda b: 0.5 * (b[:, :2] + b[:, 2:])
    distance = np.linalg.norm(centre(boxes_px)[:, None] - centre(truth_boxes_px)[None], axis=-1)
    rows, cols = greedy_assignment(np.where(distance <= max_px, distance, np.inf))
    mapped[rows] = cols
    return mapped


def quality_pairs(boxes_px, quality, truth_boxes_px, truth_quality) -> pd.DataFrame:
    """``quality_true, quality_predicted`` of the detections of one image that :func:`map_to_truth` maps to a labelled fish.

    ``quality`` ``(n,)`` and ``truth_quality`` ``(m,)`` are class names (others,
    e.g. ``unknown`` or ``""``, are left out by :func:`quality_confusion`).
    """
    mapped = map_to_truth(np.asarray(boxes_px, float).reshape(-1, 4), np.asarray(truth_boxes_px, float).reshape(-1, 4))
    found = mapped >= 0
    return pd.DataFrame({"quality_true": np.asarray(truth_quality, dtype=object)[mapped[found]], "quality_predicted": np.asarray(quality, dtype=object)[found]})


def dataset_quality_pairs(detections: pd.DataFrame, root: str | Path, images=None, sides=("left", "right")) -> pd.DataFrame:
    """:func:`quality_pairs` over the images of a fishnb dataset folder (as :func:`match_dataset`)."""
    tables = [
        quality_pairs(found[["x1", "y1", "x2", "y2"]].to_numpy(float), found["quality"].to_numpy(object), labels["box"], quality_labels(labels["quality"]))
        for _, _, labels, found in _labelled_images(detections, root, images, sides)
    ]
    return pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=["quality_true", "quality_predicted"])


@dataclass(frozen=True)
class QualityConfusion:
    """Counts of labelled fish by ground-truth quality (rows) and predicted quality (columns), with both normalisations."""

    counts: pd.DataFrame

    def _normalised(self, axis: int) -> pd.DataFrame:
        return self.counts.div(self.counts.sum(axis=axis).replace(0, np.nan), axis=1 - axis)

    @property
    def per_predicted(self) -> pd.DataFrame:
        """Each column sums to 1 (NaN for a class never predicted): what the fish predicted as X really are - the paper's Table 1."""
        return self._normalised(0)

    @property
    def per_labelled(self) -> pd.DataFrame:
        """Each row sums to 1 (NaN for a class never labelled): what becomes of the fish labelled X."""
        return self._normalised(1)


def quality_counts(detections: pd.DataFrame, by: str = "image") -> pd.DataFrame:
    """Detections per value of column ``by`` (rows) and predicted quality (columns, low to high, then any other)."""
    counts = detections.groupby([by, "quality"]).size().unstack(fill_value=0)
    order = [q for q in QUALITY_CLASSES if q in counts.columns]
    return counts[order + sorted(set(counts.columns) - set(order))]


def quality_confusion(pairs: pd.DataFrame) -> QualityConfusion:
    """The quality confusion of ``quality_true, quality_predicted`` pairs (:func:`quality_pairs`); other names are left out."""
    usable = pairs[pairs["quality_true"].isin(QUALITY_CLASSES) & pairs["quality_predicted"].isin(QUALITY_CLASSES)]
    counts = np.zeros((len(QUALITY_CLASSES),) * 2, np.int64)
    index = lambda names: [QUALITY_CLASSES.index(name) for name in names]
    np.add.at(counts, (index(usable["quality_true"]), index(usable["quality_predicted"])), 1)
    table = pd.DataFrame(counts, index=pd.Index(QUALITY_CLASSES, name=TRUTH_AXIS), columns=pd.Index(QUALITY_CLASSES, name=PREDICTED_AXIS))
    return QualityConfusion(table)
