"""``python -m fishnb.train.operating``: fit a keypoint model's operating point on calibration sets.

    python -m fishnb.train.operating KP.onnx --data CAL [MORE ...] --out NEW.onnx [--model DETECTOR.onnx]

Two decisions follow the network rather than its weights, and both belong to
the detector and keypoint stage that make the measurements:

- **quality weights**: the keypoint stage's quality probabilities times
  ``(w_low, 1, 1)``, normalised again, before the class is taken (the
  class prior of ``low`` at the operating point).  ``w_low`` is the
  smallest of a log grid from 1 to 8 with which at least ``--low-recall``
  (0.88) of the ``low`` fish are predicted ``low`` on every calibration set
  (the detections that map to a labelled fish, box centres within 30 px,
  as :func:`fishnb.evaluate.scene_confusion`): a fish too poor to measure
  should be called so.  The synthetic tanks hold four times as many
  ``medium`` as ``low`` fish, and a network trained on them calls a quarter
  of the ``low`` ones ``medium``.  ``high``, what [Qu] keeps, stays the
  network's decision;
- **reprojection limit**: matches measured with the default pipeline ([Kp],
  [Qu], [Di], with these weights) whose keypoints miss each other in 3D by
  more than this (RMS reprojection error, px) are dropped.  The limit is the
  ``--keep`` quantile (0.99) of the good matches' errors on the calibration
  sets, rounded up to 0.1 px: it drops one good measurement in a hundred and
  the wrong pairings and misplaced keypoints beyond it.

Calibration sets are synthetic datasets (``fishnb synth``) of seeds neither
trained nor evaluated on.  The copy carries ``quality_weights`` and
``max_reprojection_px`` in its ``fishnb_topdown`` metadata, with the datasets
and numbers they came from (``training.operating_point``); the network is
untouched.  ``fishnb measure``, ``ablate`` and ``demo`` then apply them by
default (``--max-reprojection-px`` overrides the limit, ``off`` removes it).
"""

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from fishnb.errors import FishnbInputError
from fishnb.keypoints import QUALITY_CLASSES
from fishnb.train.metadata import check_paths, describe_dataset, rewrite_keypoint_metadata, run_script

WEIGHT_GRID = 2.0 ** np.linspace(0, 3, 25)  # w_low from 1 to 8; w_medium = w_high = 1
LOW_RECALL = 0.88  # the share of `low` fish the quality weights make `low` on every calibration set
KEEP = 0.99  # the share of good matches the reprojection limit keeps
MIN_GOOD = 50  # good measured matches the limit needs, over all datasets


def quality_labels(caches) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per dataset, ``(probabilities (n, 3), labelled class index (n,))`` of the keypoint stage's detections that map to a labelled fish."""
    from fishnb.detect.compare import map_to_truth
    from fishnb.evaluate import truth_boxes

    out = []
    for cache in caches:
        by_pair = dict(tuple(cache.truth.groupby("pair", sort=False)))
        probs, labels = [], []
        for p in cache.pairs:
            for side in ("left", "right"):
                gt = truth_boxes(by_pair.get(p.name, cache.truth.iloc[:0]), side)
                found = p.left_kp if side == "left" else p.right_kp
                mapped = map_to_truth(found.boxes_px, gt[[f"x1_{side}", f"y1_{side}", f"x2_{side}", f"y2_{side}"]].to_numpy(float))
                names = gt[f"quality_{side}"].to_numpy(object)[mapped[mapped >= 0]]
                probs.append(found.quality_prob[mapped >= 0])
                labels.append(np.array([QUALITY_CLASSES.index(n) for n in names], int))
        labels = np.concatenate(labels)
        missing = [name for c, name in enumerate(QUALITY_CLASSES) if not np.any(labels == c)]
        if missing:
            raise FishnbInputError(f"scene {cache.scene}: no detected fish labelled {' or '.join(missing)} to fit the quality weights on (render more pairs)")
        out.append((np.concatenate(probs), labels))
    return out


def class_recalls(probs: np.ndarray, labels: np.ndarray, weights) -> np.ndarray:
    """Per labelled class, the share predicted right with the probabilities times ``weights`` (NaN for a class without fish)."""
    predicted = (probs * np.asarray(weights)).argmax(axis=1)
    return np.array([np.mean(predicted[labels == c] == c) if np.any(labels == c) else np.nan for c in range(len(QUALITY_CLASSES))])


def fit_quality_weights(sets: list[tuple[np.ndarray, np.ndarray]], low_recall: float = LOW_RECALL,
                        grid: np.ndarray = WEIGHT_GRID) -> tuple[tuple[float, float, float], dict]:
    """``((w_low, 1, 1), record)``: the smallest ``w_low`` of ``grid`` (ascending) with which ``low`` fish are predicted ``low`` at
    least ``low_recall`` of the time in every set of ``sets`` (:func:`quality_labels`), else the largest; the record holds the
    per-class recalls it gives (the mean over the sets) and their mean, the balanced accuracy.

    Only ``low`` is weighted: which fish are ``high``, what [Qu] keeps and
    the growth tables measure, stays the network's decision.
    """
    for w_low in map(float, grid):
        recalls = np.array([class_recalls(p, y, (w_low, 1.0, 1.0)) for p, y in sets])
        if recalls[:, 0].min() >= low_recall:
            break
    mean = recalls.mean(axis=0)
    record = {"low_recall_target": low_recall, "recall": dict(zip(QUALITY_CLASSES, np.round(mean, 4).tolist())),
              "balanced_accuracy": round(float(mean.mean()), 4)}
    return (w_low, 1.0, 1.0), record


def reweighted(cache, weights):
    """A detected dataset with its keypoint-stage quality probabilities times ``weights``, normalised again."""
    from fishnb.detect.topdown import weigh_quality

    def scaled(d):
        return replace(d, quality_prob=weigh_quality(d.quality_prob, weights))

    return cache._replace(pairs=[p._replace(left_kp=scaled(p.left_kp), right_kp=scaled(p.right_kp)) for p in cache.pairs])


def reprojection_limit(caches, keep: float = KEEP, min_good: int = MIN_GOOD) -> tuple[float, dict]:
    """The ``keep`` quantile of the good measured matches' reprojection errors with the default pipeline, rounded up to 0.1 px; and its record."""
    import pandas as pd

    from fishnb.evaluate import run_config
    from fishnb.stereo.config import PipelineConfig

    rows = pd.concat([run_config(cache, PipelineConfig()) for cache in caches], ignore_index=True)
    measured = rows[rows["status"] == "measured"] if len(rows) else rows.assign(status=[], good_match=[], reprojection_px=[])
    good = measured.loc[measured["good_match"].astype(bool), "reprojection_px"].dropna().to_numpy(float)
    bad = measured.loc[~measured["good_match"].astype(bool), "reprojection_px"].to_numpy(float)
    if len(good) < min_good:
        raise FishnbInputError(f"{len(good)} good measured matches on the calibration sets; the reprojection limit needs {min_good} "
                               "(render more pairs: fishnb synth --pairs 40)")
    limit = float(np.ceil(np.quantile(good, keep) * 10) / 10)
    record = {"keep": keep, "n_good": int(len(good)), "n_bad": int(len(bad)), "good_max_px": round(float(good.max()), 2),
              "bad_px": sorted(round(float(b), 2) for b in bad), "bad_dropped": int(np.sum(bad > limit)), "good_dropped": int(np.sum(good > limit))}
    return limit, record


def fit_operating_point(keypoint_model: Path, datasets: list, out: Path, model: Path | None = None, keep: float = KEEP,
                        low_recall: float = LOW_RECALL, progress: bool = False, min_good: int = MIN_GOOD) -> dict:
    """Write ``out``: ``keypoint_model`` with the quality weights and reprojection limit fitted on ``datasets`` (module docstring); returns the record."""
    from fishnb.evaluate import detect_dataset
    from fishnb.stereo.run import OnnxDetector, model_files

    keypoint_model, out = Path(keypoint_model), Path(out)
    check_paths(keypoint_model, out, [model_files(model, False)["model"], *datasets])
    for folder in map(Path, datasets):
        if not ((folder / "truth.csv").is_file() and (folder / "rig.json").is_file()):
            raise FishnbInputError(f"{folder}: not a dataset folder in the synthetic layout (truth.csv, rig.json); render calibration sets with fishnb synth")
    detector = OnnxDetector(model, keypoint_model=keypoint_model)
    # Fitted from the network's own probabilities, whatever the model carried before.
    detector.keypoint_model = replace(detector.keypoint_model, quality_weights=None, max_reprojection_px=None)
    caches = [detect_dataset(d, detector, progress=progress) for d in datasets]
    weights, quality = fit_quality_weights(quality_labels(caches), low_recall)
    limit, record = reprojection_limit([reweighted(c, weights) for c in caches], keep, min_good)
    record = {"data": [describe_dataset(d) for d in datasets], "detector": detector.model.path.name, "score_threshold": detector.score_thresholds[1],
              "quality": quality, **record}

    def update(settings: dict) -> None:
        settings["quality_weights"] = [round(w, 4) for w in weights]
        settings["max_reprojection_px"] = limit
        settings.setdefault("training", {})["operating_point"] = record

    rewrite_keypoint_metadata(keypoint_model, out, update)
    return {"quality_weights": weights, "max_reprojection_px": limit, **record}


def main(argv=None) -> int:
    from fishnb.detect.topdown import SHIPPED_KEYPOINT_MODEL
    from fishnb.validate import number

    p = argparse.ArgumentParser(prog="python -m fishnb.train.operating", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("keypoint_model", nargs="?", default=str(SHIPPED_KEYPOINT_MODEL), help="keypoint-stage ONNX model (default: the shipped one)")
    p.add_argument("--data", nargs="+", required=True, help="calibration datasets in the synthetic layout (fishnb synth; truth.csv, rig.json)")
    p.add_argument("--out", required=True, help="the new keypoint model (.onnx; not the model read)")
    p.add_argument("--model", default=None, help="the detector whose boxes the keypoint stage refines (default: the shipped one)")
    p.add_argument("--keep", type=number(0.5, 1, high_open=True), default=KEEP, help="share of good matches the reprojection limit keeps (default %(default)s)")
    p.add_argument("--low-recall", type=number(0, 1, low_open=True), default=LOW_RECALL,
                   help="share of `low` fish the quality weights make `low` on every calibration set (default %(default)s)")
    args = p.parse_args(argv)
    model = args.model and Path(args.model)
    return run_script(p.prog, lambda: f"{args.out}: {json.dumps(fit_operating_point(Path(args.keypoint_model), args.data, Path(args.out), model, args.keep, args.low_recall, progress=True))}")


if __name__ == "__main__":
    raise SystemExit(main())
