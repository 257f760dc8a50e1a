"""Detections against labelled fish: one-to-one matching by box IoU, keypoint errors, quality confusion.

Matching is greedy: detections in descending score each take the unclaimed
labelled fish they overlap most, if IoU >= 0.5 (the usual detection-recall
criterion).  The quality confusion matrix has labelled quality in rows and
predicted quality in columns; the paper's Table 1 normalises each *column*
(what the fish predicted as X really are), :func:`quality_confusion` gives
that and the row normalisation (what becomes of fish labelled X).
"""

from pathlib import Path

import numpy as np
import pandas as pd

from fishnb.keypoints import KEYPOINTS, LENGTH_FROM, LENGTH_TO, QUALITY_CLASSES


def box_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """``(n, m)`` IoU of two sets of x1, y1, x2, y2 boxes."""
    top_left = np.maximum(boxes_a[:, None, :2], boxes_b[None, :, :2])
    bottom_right = np.minimum(boxes_a[:, None, 2:], boxes_b[None, :, 2:])
    inter = np.prod(np.clip(bottom_right - top_left, 0, None), axis=2)
    area_a = np.prod(boxes_a[:, 2:] - boxes_a[:, :2], axis=1)
    area_b = np.prod(boxes_b[:, 2:] - boxes_b[:, :2], axis=1)
    return inter / (area_a[:, None] + area_b[None, :] - inter + 1e-12)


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
    mouth, caudal = KEYPOINTS.index(LENGTH_FROM), KEYPOINTS.index(LENGTH_TO)
    for i in range(len(boxes_px)):
        j = pairs.get(i)
        row = {"truth": i, "quality_true": QUALITY_CLASSES[quality[i]] if quality[i] >= 0 else "", "matched": j is not None}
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
            ends = np.isfinite(truth[[mouth, caudal]]).all()
            row["facing"] = ("left" if truth[mouth, 0] < truth[caudal, 0] else "right") if ends else ""
            right = np.nan
            if ends and j is not None and np.isfinite(predicted_keypoints[j, mouth]).all():
                right = float(np.linalg.norm(predicted_keypoints[j, mouth] - truth[mouth]) < np.linalg.norm(predicted_keypoints[j, mouth] - truth[caudal]))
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


def match_dataset(detections: pd.DataFrame, root: str | Path, images=None, sides=("left", "right"), threshold: float = 0.5) -> pd.DataFrame:
    """:func:`match_labelled` for the images of a fishnb dataset folder that were run through the detector.

    ``images``: the image paths given to :func:`fishnb.detect.detect` (default:
    those in ``detections["image"]``, which misses images without any
    detection).  Keypoint errors count only keypoints labelled visible; the
    head-tail order uses the labelled ends, visible or hidden.
    """
    from fishnb.synth.labels import read_labels

    root, tables = Path(root), []
    by_image = {Path(name).resolve(): group for name, group in detections.groupby("image")}
    ran = {Path(p).resolve() for p in images} if images is not None else set(by_image)
    for side in sides:
        paths = [p for p in sorted((root / "images" / side).glob("*")) if p.resolve() in ran]
        size = _image_size(paths[0]) if paths else None  # one camera per side
        for image in paths:
            labels = read_labels(root / "labels" / side / f"{image.stem}.txt", size)
            found = by_image.get(image.resolve(), detections.iloc[:0])
            table = match_labelled(found, labels["box"], labels["quality"], labels["uv"], threshold, visible=labels["state"] == 2)
            tables.append(table.assign(image=str(image), side=side))
    return pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=["truth", "quality_true", "matched"])


def _image_size(path: Path) -> tuple[int, int]:
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    return image.shape[1], image.shape[0]


def quality_confusion(matched: pd.DataFrame) -> dict:
    """Counts and both normalisations of the quality confusion of matched, labelled fish (3 x 3, rows labelled)."""
    n = len(QUALITY_CLASSES)
    counts = np.zeros((n, n), dtype=np.int64)
    usable = matched[matched["matched"] & matched["quality_true"].isin(QUALITY_CLASSES) & matched["quality_predicted"].isin(QUALITY_CLASSES)]
    for truth, predicted in zip(usable["quality_true"], usable["quality_predicted"]):
        counts[QUALITY_CLASSES.index(truth), QUALITY_CLASSES.index(predicted)] += 1
    return {
        "counts": counts,
        "per_predicted": counts / np.maximum(counts.sum(axis=0, keepdims=True), 1),
        "per_labelled": counts / np.maximum(counts.sum(axis=1, keepdims=True), 1),
    }
