"""How good an exported detector is on a labelled dataset (the shipped model's training summary).

Everything is measured on the ONNX model through :mod:`fishnb.detect`, at full
image resolution, per dataset (one per scene):

- pose mAP50 and mAP50-95: average precision over OKS thresholds 0.50:0.95,
  with ultralytics' OKS (keypoint sigmas ``1 / nk``, area ``0.53 w h`` of the
  labelled box) and AP integration, at ``conf = 0.001`` as ultralytics' val;
  box mAP likewise with box IoU;
- at the operating point (``conf`` 0.25, 0.15 with the keypoint stage:
  :func:`fishnb.detect.topdown.score_threshold`): detections matched greedily to
  labelled fish by box IoU >= 0.5 (best score first); box recall per labelled
  quality; the share of detections that sit on a fish another detection took;
  keypoint error in px of matched fish (keypoints labelled visible); the
  head-tail order (:func:`fishnb.detect.compare.head_tail_summary`), which
  every training run checks (:func:`head_tail_failures`);
  the quality confusion matrix (:func:`fishnb.detect.compare.quality_confusion`:
  detections mapped to labelled fish by box centre as in the paper),
  normalised per *predicted* class as in the paper's Table 1 (columns sum to
  1) and per labelled class.
"""

import numpy as np
import pandas as pd

from fishnb.detect import detect
from fishnb.detect.compare import (
    HEAD_TAIL_MIN, QualityConfusion, box_iou, head_tail_summary, keypoint_array, match_labelled, quality_confusion, quality_labels, quality_pairs,
)
from fishnb.detect.topdown import score_threshold
from fishnb.keypoints import KEYPOINTS, QUALITY_CLASSES
from fishnb.train.dataset import LabelledImage

__all__ = ["evaluate_detector", "greedy_correct", "head_tail_failures", "keypoint_similarity"]


OKS_THRESHOLDS = np.linspace(0.5, 0.95, 10)
OKS_AREA_FACTOR = 0.53  # ultralytics: labelled box area times 0.53 approximates the object's area


def keypoint_similarity(truth: LabelledImage, keypoints_px: np.ndarray) -> np.ndarray:
    """``(n_true, n_pred)`` OKS between labelled fish and predicted keypoints ``(n_pred, 5, 2)``."""
    labelled = truth.visibility > 0
    sigma = 1.0 / len(KEYPOINTS)
    area = OKS_AREA_FACTOR * np.prod(truth.boxes_px[:, 2:] - truth.boxes_px[:, :2], axis=1)
    d2 = np.sum((np.nan_to_num(truth.keypoints_px)[:, None] - keypoints_px[None]) ** 2, axis=-1)
    e = d2 / ((2 * sigma) ** 2 * (area[:, None, None] + 1e-7) * 2)
    return np.sum(np.where(labelled[:, None], np.exp(-e), 0.0), axis=-1) / (labelled.sum(-1)[:, None] + 1e-7)


def greedy_correct(similarity: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """``(n_pred, T)`` whether each prediction (best score first) claims an unclaimed truth at each threshold."""
    n_true, n_pred = similarity.shape
    correct = np.zeros((n_pred, len(thresholds)), dtype=bool)
    claimed = np.zeros((n_true, len(thresholds)), dtype=bool)
    for j in range(n_pred if n_true else 0):
        available = np.where(claimed, -1.0, similarity[:, j, None])
        best = available.argmax(axis=0)
        hit = available[best, np.arange(len(thresholds))] >= thresholds
        correct[j] = hit
        claimed[best[hit], np.flatnonzero(hit)] = True
    return correct


def evaluate_detector(model, items: list[LabelledImage], conf: float | None = None, batch_size: int = 2, keypoint_model=None,
                      average_precision: bool = True, progress: bool = False) -> dict:
    """The metrics of the module docstring for ``model`` on ``items`` (a flat dict, JSON-ready).

    With ``keypoint_model`` the operating-point metrics (keypoint errors,
    head-tail order) are those of the keypoint stage's keypoints; the mAPs
    stay the detector's own.  ``average_precision=False`` leaves out the
    mAPs (and the detector run at ``conf = 0.001`` they need).  Besides the
    metrics per labelled quality, ``_all`` metrics count every labelled
    fish (the only ones for annotations without quality classes).
    """
    names = [str(i) for i in range(len(items))]
    paths = [item.image for item in items]
    table = detect(model, paths, names=names, conf=0.001, batch_size=batch_size, progress=progress) if average_precision else None
    if keypoint_model is not None or table is None:
        operating = detect(model, paths, names=names, conf=conf, batch_size=batch_size, keypoint_model=keypoint_model, progress=progress)
        by_image_operating = dict(tuple(operating.groupby("image", sort=False)))
    else:
        threshold = score_threshold(conf, None)
        by_image_operating = {name: rows[rows["score"] > threshold] for name, rows in table.groupby("image", sort=False)}
    by_image = dict(tuple(table.groupby("image", sort=False))) if table is not None else {}
    pose_tp, box_tp, scores, matched, qualities, duplicates, detections = [], [], [], [], [], 0, 0
    empty = (table if table is not None else operating).iloc[:0]
    for i, truth in enumerate(items):
        if table is not None:
            predicted = by_image.get(str(i), empty)  # sorted by score within the image
            boxes = predicted[["x1", "y1", "x2", "y2"]].to_numpy(float)
            pose_tp.append(greedy_correct(keypoint_similarity(truth, keypoint_array(predicted)), OKS_THRESHOLDS))
            box_tp.append(greedy_correct(box_iou(truth.boxes_px, boxes), OKS_THRESHOLDS))
            scores.append(predicted["score"].to_numpy(float))
        kept = by_image_operating.get(str(i), empty)
        labelled = np.where((truth.visibility > 0)[..., None], truth.keypoints_px, np.nan)
        rows = match_labelled(kept, truth.boxes_px, truth.quality, labelled, visible=truth.visibility == 2)
        matched.append(rows)
        qualities.append(quality_pairs(kept[["x1", "y1", "x2", "y2"]].to_numpy(float), kept["quality"].to_numpy(object), truth.boxes_px, quality_labels(truth.quality)))
        duplicates += _duplicates(kept, truth, rows)
        detections += len(kept)
    matched = [rows for rows in matched if len(rows)]
    matched = pd.concat(matched, ignore_index=True) if matched else pd.DataFrame(columns=["quality_true", "matched", "head_tail_right", "facing"])
    n_true = len(matched)
    summary = {"images": len(items), "fish": n_true, "keypoint_stage": keypoint_model is not None}
    summary.update({f"fish_{q}": int((matched["quality_true"] == q).sum()) for q in QUALITY_CLASSES})
    if table is not None:
        for name, tp in (("pose", pose_tp), ("box", box_tp)):
            ap = _average_precision(np.concatenate(tp), np.concatenate(scores), n_true)
            summary[f"{name}_map50"], summary[f"{name}_map50_95"] = float(ap[0]), float(ap.mean())
    for q in QUALITY_CLASSES:
        rows = matched[matched["quality_true"] == q]
        summary[f"recall50_{q}"] = float(rows["matched"].mean()) if len(rows) else None
    high_medium = matched[matched["quality_true"].isin(("high", "medium"))]
    summary["recall50_high_medium"] = float(high_medium["matched"].mean()) if len(high_medium) else None
    summary["recall50_all"] = float(matched["matched"].mean()) if n_true else None
    summary["duplicate_detection_share"] = duplicates / detections if detections else None
    summary.update(_keypoint_summary(matched))
    summary.update(head_tail_summary(matched))
    summary.update({f"{key}_all": value for key, value in head_tail_summary(matched, quality=None).items()})
    if model.has_quality and (matched["quality_true"] != "").any():
        summary.update(_confusion_summary(quality_confusion(pd.concat(qualities, ignore_index=True))))
    return summary


def _duplicates(kept: pd.DataFrame, truth: LabelledImage, matched: pd.DataFrame) -> int:
    """Detections left unmatched that overlap a fish another detection took (IoU >= 0.5): two detections on one fish."""
    if not len(kept) or not len(truth):
        return 0
    iou = box_iou(truth.boxes_px, kept[["x1", "y1", "x2", "y2"]].to_numpy(float))
    taken = set(matched.loc[matched["matched"], "detection"])
    unmatched = ~kept["detection"].isin(taken).to_numpy()
    claimed = matched["matched"].to_numpy()
    return int(np.sum(unmatched & (np.where(claimed[:, None], iou, 0.0) >= 0.5).any(axis=0)))


def head_tail_failures(evaluation: dict, minimum: float = HEAD_TAIL_MIN) -> list[str]:
    """The held-out sets on which fewer than ``minimum`` of the matched ``high`` fish have mouth and caudal fin in order."""
    failures = []
    for name, metrics in evaluation.items():
        share = metrics.get("head_tail_right")
        if share is None or share < minimum:
            failures.append(f"{name}: head-tail order right for {share if share is None else f'{100 * share:.1f} %'} of {metrics.get('head_tail_fish', 0)} "
                            f"high fish (facing left {metrics.get('head_tail_right_facing_left')}, right {metrics.get('head_tail_right_facing_right')}); "
                            f"needs >= {100 * minimum:.0f} %")
    return failures


def _average_precision(tp: np.ndarray, scores: np.ndarray, n_true: int) -> np.ndarray:
    """AP per threshold ``(T,)`` with ultralytics' interpolation (one class)."""
    from ultralytics.utils.metrics import ap_per_class  # the training extra; the operating-point metrics need none

    if not len(tp) or not n_true:
        return np.zeros(len(OKS_THRESHOLDS))
    result = ap_per_class(tp, scores, np.zeros(len(scores)), np.zeros(n_true))
    return result[5][0]


def _keypoint_summary(matched: pd.DataFrame) -> dict:
    """Median keypoint error (px, full resolution, visible keypoints of matched fish) per labelled quality and keypoint,
    of ``high`` fish and of all."""
    columns = [f"{name}_error_px" for name in KEYPOINTS]
    summary = {}
    groups = {q: matched[matched["quality_true"] == q] for q in QUALITY_CLASSES} | {"all": matched}
    for group, rows in groups.items():
        values = rows[columns].to_numpy(float).ravel() if len(rows) and columns[0] in rows else np.zeros(0)
        values = values[np.isfinite(values)]
        summary[f"keypoint_error_median_px_{group}"] = float(np.median(values)) if len(values) else None
    for group in ("high", "all"):
        rows = groups[group]
        for name, column in zip(KEYPOINTS, columns):
            values = rows[column].dropna() if column in rows else pd.Series(dtype=float)
            summary[f"keypoint_error_median_px_{group}_{name}"] = float(values.median()) if len(values) else None
    return summary


def _confusion_summary(confusion: QualityConfusion) -> dict:
    """JSON-ready matrices (rows labelled, columns predicted; ``None`` for a class never predicted or labelled)."""
    matrix = lambda table: table.round(3).astype(object).where(table.notna(), None).to_numpy().tolist()
    value = lambda table, row, column: None if pd.isna(table.loc[row, column]) else float(table.loc[row, column])
    per_predicted, per_labelled = confusion.per_predicted, confusion.per_labelled
    return {
        "quality_confusion_counts": confusion.counts.to_numpy().tolist(),
        "quality_confusion_per_predicted": matrix(per_predicted),
        "quality_confusion_per_labelled": matrix(per_labelled),
        "quality_low_predicted_low": value(per_labelled, "low", "low"),
        "quality_predicted_low_is_low": value(per_predicted, "low", "low"),
        "quality_predicted_high_is_low": value(per_predicted, "low", "high"),
    }
