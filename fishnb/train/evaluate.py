"""How good an exported detector is on a labelled dataset (the shipped model's training summary).

Everything is measured on the ONNX model through :mod:`fishnb.detect`, at full
image resolution, per dataset (one per scene):

- pose mAP50 and mAP50-95: average precision over OKS thresholds 0.50:0.95,
  with ultralytics' OKS (keypoint sigmas ``1 / nk``, area ``0.53 w h`` of the
  labelled box) and AP integration, at ``conf = 0.001`` as ultralytics' val;
  box mAP likewise with box IoU;
- at the operating point (``conf = 0.25``): detections matched greedily to
  labelled fish by box IoU >= 0.5 (best score first); box recall per labelled
  quality; keypoint error in px of matched fish (keypoints labelled visible);
  the quality confusion matrix of matched fish, normalised per *predicted*
  class as in the paper's Table 1 (columns sum to 1) and per labelled class.
"""

import numpy as np
import pandas as pd
from ultralytics.utils.metrics import ap_per_class

from fishnb.detect import detect
from fishnb.detect.detect import QUALITY_COLUMNS
from fishnb.keypoints import KEYPOINTS, QUALITY_CLASSES
from fishnb.train.dataset import LabelledImage

OKS_THRESHOLDS = np.linspace(0.5, 0.95, 10)
OKS_AREA_FACTOR = 0.53  # ultralytics: labelled box area times 0.53 approximates the object's area


def box_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """``(n, m)`` IoU of x1, y1, x2, y2 boxes."""
    top_left = np.maximum(boxes_a[:, None, :2], boxes_b[None, :, :2])
    bottom_right = np.minimum(boxes_a[:, None, 2:], boxes_b[None, :, 2:])
    inter = np.prod(np.clip(bottom_right - top_left, 0, None), axis=2)
    area = lambda b: np.prod(b[:, 2:] - b[:, :2], axis=1)  # noqa: E731
    return inter / (area(boxes_a)[:, None] + area(boxes_b)[None, :] - inter + 1e-12)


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


def _predictions(table: pd.DataFrame):
    boxes = table[["x1", "y1", "x2", "y2"]].to_numpy(float)
    keypoints = np.stack([table[[f"{k}_u", f"{k}_v"]].to_numpy(float) for k in KEYPOINTS], axis=1)
    return boxes, keypoints.reshape(len(table), len(KEYPOINTS), 2)


def evaluate_detector(model, items: list[LabelledImage], conf: float = 0.25, batch_size: int = 2) -> dict:
    """The metrics of the module docstring for ``model`` on ``items`` (a flat dict, JSON-ready)."""
    table = detect(model, [item.image for item in items], names=[str(i) for i in range(len(items))], conf=0.001, batch_size=batch_size)
    by_image = {name: group for name, group in table.groupby("image", sort=False)}
    pose_tp, box_tp, scores, keypoint_errors, pairs = [], [], [], [], []
    found, totals = np.zeros(len(QUALITY_CLASSES)), np.zeros(len(QUALITY_CLASSES))
    for i, truth in enumerate(items):
        predicted = by_image.get(str(i), table.iloc[:0])
        boxes, keypoints = _predictions(predicted)
        pose_tp.append(greedy_correct(keypoint_similarity(truth, keypoints), OKS_THRESHOLDS))
        iou = box_iou(truth.boxes_px, boxes)
        box_tp.append(greedy_correct(iou, OKS_THRESHOLDS))
        scores.append(predicted["score"].to_numpy(float))
        operating = predicted["score"].to_numpy() >= conf
        matched = _match(iou[:, operating])
        np.add.at(totals, truth.quality[truth.quality >= 0], 1)
        for t, p in matched:
            p_row = predicted.iloc[np.flatnonzero(operating)[p]]
            if truth.quality[t] >= 0:
                found[truth.quality[t]] += 1
                pairs.append((truth.quality[t], int(np.argmax(p_row[list(QUALITY_COLUMNS)].to_numpy(float))) if model.has_quality else -1))
            visible = truth.visibility[t] == 2
            error = np.linalg.norm(keypoints[np.flatnonzero(operating)[p]] - truth.keypoints_px[t], axis=1)
            keypoint_errors += [(truth.quality[t], k, e) for k, e in zip(np.flatnonzero(visible), error[visible])]
    n_true = sum(len(item) for item in items)
    summary = {"images": len(items), "fish": n_true, **{f"fish_{q}": int(totals[k]) for k, q in enumerate(QUALITY_CLASSES)}}
    for name, tp in (("pose", pose_tp), ("box", box_tp)):
        ap = _average_precision(np.concatenate(tp), np.concatenate(scores), n_true)
        summary[f"{name}_map50"], summary[f"{name}_map50_95"] = float(ap[0]), float(ap.mean())
    for k, q in enumerate(QUALITY_CLASSES):
        summary[f"recall50_{q}"] = float(found[k] / totals[k]) if totals[k] else None
    summary["recall50_high_medium"] = float(found[1:].sum() / totals[1:].sum()) if totals[1:].sum() else None
    summary.update(_keypoint_summary(keypoint_errors))
    if model.has_quality:
        summary.update(_confusion_summary(pairs))
    return summary


def _match(iou: np.ndarray, threshold: float = 0.5) -> list[tuple[int, int]]:
    """Greedy one-to-one (truth, prediction) pairs by IoU >= ``threshold``, predictions best score first."""
    pairs, claimed = [], np.zeros(iou.shape[0], dtype=bool)
    for p in range(iou.shape[1]):
        candidates = np.where(claimed, -1.0, iou[:, p]) if iou.shape[0] else np.zeros(0)
        if len(candidates) and candidates.max() >= threshold:
            t = int(candidates.argmax())
            claimed[t] = True
            pairs.append((t, p))
    return pairs


def _average_precision(tp: np.ndarray, scores: np.ndarray, n_true: int) -> np.ndarray:
    """AP per threshold ``(T,)`` with ultralytics' interpolation (one class)."""
    if not len(tp) or not n_true:
        return np.zeros(len(OKS_THRESHOLDS))
    result = ap_per_class(tp, scores, np.zeros(len(scores)), np.zeros(n_true))
    return result[5][0]


def _keypoint_summary(errors: list) -> dict:
    """Median keypoint error (px, full resolution) per labelled quality and per keypoint for ``high`` fish."""
    table = pd.DataFrame(errors, columns=["quality", "keypoint", "error_px"])
    summary = {}
    for k, q in enumerate(QUALITY_CLASSES):
        values = table.loc[table["quality"] == k, "error_px"]
        summary[f"keypoint_error_median_px_{q}"] = float(values.median()) if len(values) else None
    high = table[table["quality"] == QUALITY_CLASSES.index("high")]
    for k, name in enumerate(KEYPOINTS):
        values = high.loc[high["keypoint"] == k, "error_px"]
        summary[f"keypoint_error_median_px_high_{name}"] = float(values.median()) if len(values) else None
    return summary


def _confusion_summary(pairs: list) -> dict:
    """Counts (rows labelled, columns predicted) and both normalisations of the quality confusion matrix."""
    n = len(QUALITY_CLASSES)
    counts = np.zeros((n, n), dtype=np.int64)
    for truth, predicted in pairs:
        counts[truth, predicted] += 1
    per_predicted = counts / np.maximum(counts.sum(axis=0, keepdims=True), 1)
    per_labelled = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1)
    low, high = QUALITY_CLASSES.index("low"), QUALITY_CLASSES.index("high")
    return {
        "quality_confusion_counts": counts.tolist(),
        "quality_confusion_per_predicted": per_predicted.round(3).tolist(),
        "quality_confusion_per_labelled": per_labelled.round(3).tolist(),
        "quality_low_predicted_low": float(per_labelled[low, low]),
        "quality_predicted_low_is_low": float(per_predicted[low, low]),
        "quality_predicted_high_is_low": float(per_predicted[low, high]),
    }

