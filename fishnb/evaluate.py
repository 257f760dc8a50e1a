"""Evaluation against ground truth, as in the paper's Section 5.

* Detections map to ground-truth fish greedily by box-centre distance, at
  most 30 px, independently in each image.
* A matched pair is **bad** when it does not map to one ground-truth fish:
  either detection maps to none, or they map to different fish.
* Length RMSE over the measured fish whose pair maps to one fish.
* Predictions that map to no ground truth are counted.
* The quality confusion matrix of detections that map to a labelled fish,
  normalised per predicted class like the paper's Table 1
  (:func:`fishnb.detect.compare.quality_confusion`, the one definition).
"""

from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from fishnb.detect.compare import QualityConfusion, map_to_truth, quality_confusion, quality_pairs
from fishnb.detect.topdown import refine_detections
from fishnb.errors import FishnbInputError
from fishnb.formats.rig_file import load_rig
from fishnb.keypoints import QUALITY_CLASSES, quality_names
from fishnb.lanes import in_order
from fishnb.stereo.config import PipelineConfig
from fishnb.stereo.pipeline import measure_pair
from fishnb.stereo.refine import to_gray
from fishnb.stereo.run import find_pairs, read_dataset_meta, read_pair_images
from fishnb.timing import StageTimer

__all__ = [
    "ABLATION_COLUMNS", "DatasetCache", "PairCache", "ablate", "ablation_text", "annotate", "annotate_pair",
    "detect_dataset", "keypoint_noise_rmse", "read_truth", "run_config", "scene_confusion", "summary",
    "true_session_medians", "truth_boxes",
]


def truth_boxes(truth: pd.DataFrame, side: str) -> pd.DataFrame:
    """One row per fish labelled in ``side`` of one pair: ``fish``, box, quality, true length."""
    labelled = truth[truth[f"quality_{side}"].fillna("").astype(str) != ""]
    first = labelled.groupby("fish", sort=False).first().reset_index()
    return first[["fish", f"x1_{side}", f"y1_{side}", f"x2_{side}", f"y2_{side}", f"quality_{side}", "length_mm"]]


def _box_array(table: pd.DataFrame, side: str) -> np.ndarray:
    return table[[f"x1_{side}", f"y1_{side}", f"x2_{side}", f"y2_{side}"]].to_numpy(float)


def annotate_pair(measurements: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """Measurement rows of one pair with ``truth_left``/``truth_right`` (fish ids or ""), ``good_match`` and ``true_length_mm``."""
    rows = measurements.copy()
    ids = {}
    for side in ("left", "right"):
        gt = truth_boxes(truth, side)
        mapped = map_to_truth(_box_array(rows, side), _box_array(gt, side))
        ids[side] = np.where(mapped >= 0, gt["fish"].to_numpy(object)[np.maximum(mapped, 0)], "")
    rows["truth_left"], rows["truth_right"] = ids["left"], ids["right"]
    rows["good_match"] = (rows["truth_left"] != "") & (rows["truth_left"] == rows["truth_right"])
    lengths = truth.groupby("fish")["length_mm"].first()
    rows["true_length_mm"] = np.where(rows["good_match"], rows["truth_left"].map(lengths), np.nan)
    return rows


def annotate(measurements: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """:func:`annotate_pair` over all pairs of a measurement table."""
    by_pair = dict(tuple(truth.groupby("pair", sort=False)))
    parts = [annotate_pair(rows, by_pair.get(pair, truth.iloc[:0])) for pair, rows in measurements.groupby("pair", sort=False)]
    return pd.concat(parts, ignore_index=True) if parts else measurements.assign(truth_left="", truth_right="", good_match=False, true_length_mm=np.nan)


def summary(annotated: pd.DataFrame) -> dict:
    """Bad-match percentage, length RMSE and counts over the measured rows of an annotated table (NaN when there are none)."""
    if len(annotated) == 0:
        annotated = pd.DataFrame(columns=["status", "good_match", "length_mm", "true_length_mm", "truth_left", "truth_right"])
    measured = annotated[annotated["status"] == "measured"]
    good = measured[measured["good_match"].astype(bool)]
    error = good["length_mm"] - good["true_length_mm"]
    unmapped = int((measured["truth_left"] == "").sum() + (measured["truth_right"] == "").sum())
    return {
        "n_matched": int(len(annotated)),
        "n_measured": int(len(measured)),
        "bad_match_pct": float(100.0 * (~measured["good_match"]).mean()) if len(measured) else np.nan,
        "rmse_mm": float(np.sqrt(np.mean(error**2))) if len(error) else np.nan,
        "mean_error_mm": float(error.mean()) if len(error) else np.nan,
        "median_abs_error_mm": float(error.abs().median()) if len(error) else np.nan,
        "n_unmapped_predictions": unmapped,
    }


def scene_summaries(annotated: pd.DataFrame) -> dict[str, dict]:
    """:func:`summary` of each scene of an annotated table, in the order the scenes first come."""
    return {scene: summary(rows) for scene, rows in annotated.groupby("scene", sort=False)}


ABLATION_COLUMNS = ("scene", "Kp", "Qu", "Te", "Di", "bad_match_pct", "rmse_mm", "n_measured", "n_matched", "n_unmapped_predictions", "mean_error_mm", "median_abs_error_mm", "n_pairs")


def _configs(base, keypoint_stage=(False,)):
    """The 8 on/off combinations of Qu, Te, Di in the paper's table order, for each setting of [Kp]."""
    order = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0), (0, 0, 1), (1, 0, 1), (0, 1, 1), (1, 1, 1)]
    return [replace(base, keypoint_stage=kp, quality_filter=bool(q), template_refinement=bool(t), direction_filter=bool(d))
            for kp in keypoint_stage for q, t, d in order]


class PairCache(NamedTuple):
    """What the ablation reuses for one pair: its detections (without and with [Kp]) and grey images."""

    name: str
    left: object
    right: object
    gray_left: np.ndarray
    gray_right: np.ndarray
    left_kp: object = None
    right_kp: object = None

    def detections(self, keypoint_stage: bool):
        """``(left, right)`` detections with the keypoint stage's keypoints where asked and available."""
        return (self.left_kp, self.right_kp) if keypoint_stage and self.left_kp is not None else (self.left, self.right)


class DatasetCache(NamedTuple):
    """A detected dataset: rig, ground truth, scene name, per-pair caches and the keypoint model's reprojection limit."""

    scene: str
    rig: object
    truth: pd.DataFrame
    pairs: list
    keypoint_max_reprojection_px: float | None = None  # the limit the keypoint model carries (for the [Kp] rows: PipelineConfig)


def detect_dataset(folder, detector, timer: StageTimer | None = None, progress: bool = True, lanes: int | None = None) -> DatasetCache:
    """Read and detect every pair of a dataset folder (synthetic layout) once, ``lanes`` pairs at a time (default the detector's, :mod:`fishnb.lanes`)."""
    folder = Path(folder)
    timer = timer or StageTimer()
    rig = load_rig(folder / "rig.json")
    truth = read_truth(folder / "truth.csv")
    meta = folder / "meta.json"
    scene = read_dataset_meta(meta).get("scene", folder.name)
    pairs = find_pairs(folder)
    cached = in_order(partial(_detect_pair, rig, detector, timer), pairs, lanes or getattr(detector, "lanes", 1))
    if progress:
        from tqdm.auto import tqdm

        cached = tqdm(cached, desc=f"detect {scene}", unit="pair", total=len(pairs))
    return DatasetCache(scene, rig, truth, list(cached), getattr(detector.keypoint_model, "max_reprojection_px", None))


def _detect_pair(rig, detector, timer: StageTimer, pair) -> PairCache:
    """One pair's images read and detected, without and (where the detector has it) with the keypoint stage."""
    with timer.stage("read"):
        image_left, image_right = read_pair_images(pair, rig)
        gray = to_gray(image_left), to_gray(image_right)
    refined = (None, None)
    if detector.keypoint_model is None:
        with timer.stage("detect"):
            left, right = detector(pair.name, image_left, image_right, timer, keypoints=False)
    else:
        # One network run for the rows without and with [Kp], each at its own score threshold.
        alone, with_kp = detector.score_thresholds
        with timer.stage("detect"):
            found = detector(pair.name, image_left, image_right, timer, keypoints=False, conf=min(alone, with_kp))
        left, right = (d.take(d.scores > alone) for d in found)
        with timer.stage("keypoints"):
            refined = refine_detections(detector.keypoint_model, [image_left, image_right], [d.take(d.scores > with_kp) for d in found], timer)
    return PairCache(pair.name, left, right, *gray, *refined)


def run_config(cache: DatasetCache, config: PipelineConfig, timer: StageTimer | None = None) -> pd.DataFrame:
    """Measure every cached pair with ``config`` (and the reprojection limit of its keypoint model) and annotate the rows against the ground truth."""
    timer = timer or StageTimer()
    config = replace(config, keypoint_max_reprojection_px=cache.keypoint_max_reprojection_px)
    tables = [
        measure_pair(cache.rig, *p.detections(config.keypoint_stage), p.gray_left, p.gray_right, config=config, timer=timer, pair=p.name)
        for p in cache.pairs
    ]
    table = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame()
    return annotate(table, cache.truth).assign(scene=cache.scene) if len(table) else table


def ablate(caches: list[DatasetCache], base_config: PipelineConfig | None = None, timer: StageTimer | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """All 8 Qu/Te/Di combinations per dataset, without and with [Kp] where the detector has it:
    ``(one summary row each, all annotated measurement rows)``."""
    base_config = base_config or PipelineConfig()
    summaries, tables = [], []
    for cache in caches:
        with_kp = any(p.left_kp is not None for p in cache.pairs)
        for config in _configs(base_config, (False, True) if with_kp else (False,)):
            annotated = run_config(cache, config, timer)
            numbers = summary(annotated)
            summaries.append({"scene": cache.scene, "Kp": config.keypoint_stage, "Qu": config.quality_filter, "Te": config.template_refinement, "Di": config.direction_filter, **numbers, "n_pairs": len(cache.pairs)})
            tables.append(annotated)
    return pd.DataFrame(summaries), pd.concat(tables, ignore_index=True)


def scene_confusion(cache: DatasetCache) -> QualityConfusion:
    """The quality confusion of a cached dataset's detections (:func:`fishnb.detect.compare.quality_confusion`)."""
    by_pair = dict(tuple(cache.truth.groupby("pair", sort=False)))
    pairs = []
    for p in cache.pairs:
        for side in ("left", "right"):
            gt, found = truth_boxes(by_pair.get(p.name, cache.truth.iloc[:0]), side), getattr(p, side)
            pairs.append(quality_pairs(found.boxes_px, quality_names(found.quality_prob), _box_array(gt, side), gt[f"quality_{side}"].to_numpy(object)))
    return quality_confusion(pd.concat(pairs, ignore_index=True))


def ablation_text(ablation: pd.DataFrame) -> str:
    """The headline columns of an ablation table, for printing."""
    with pd.option_context("display.width", 140):
        return ablation[[c for c in ("scene", "Kp", "Qu", "Te", "Di", "bad_match_pct", "rmse_mm", "n_measured") if c in ablation]].round(2).to_string(index=False)


def read_truth(path) -> pd.DataFrame:
    """A ``truth.csv`` with empty quality cells kept as empty strings."""
    path = Path(path)
    if not path.is_file():
        raise FishnbInputError(f"{path}: no ground truth (truth.csv); evaluation needs a dataset in the synthetic layout")
    try:
        truth = pd.read_csv(path, keep_default_na=False, na_values={"x": [""], "y": [""], "z": [""]})
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError, ValueError) as err:
        raise FishnbInputError(f"{path}: not a readable truth table ({err}); it is written by fishnb synth") from None
    for column in ("quality_left", "quality_right"):
        if column in truth:
            truth[column] = truth[column].astype(str)
            bad = ~truth[column].isin(("", *QUALITY_CLASSES))
            for i in np.flatnonzero(bad.to_numpy())[:1]:
                raise FishnbInputError(f"{path}, line {i + 2}, column {column}: {truth[column].iloc[i]!r} is not one of {', '.join(QUALITY_CLASSES)} or empty")
    return truth


def true_session_medians(truth: pd.DataFrame) -> pd.DataFrame:
    """Per session: the median true length of the fish labelled ``high`` in both images (each fish once, its median over frames).

    What a perfect pipeline with the default filters would report for the
    session, up to the fish that [Di] drops: ``session, true_median_mm, n_fish``.
    """
    both = truth[(truth["keypoint"] == "mouth") & (truth["quality_left"] == "high") & (truth["quality_right"] == "high")]
    per_fish = both.groupby(["session", "fish"])["length_mm"].median()
    table = per_fish.groupby("session").agg(true_median_mm="median", n_fish="count").reset_index()
    return table.astype({"session": str})


def keypoint_noise_rmse(rig, truth: pd.DataFrame, noise_px: float, draws: int = 100, seed: int = 0, fish=None) -> float:
    """Length RMSE that keypoint noise alone causes: a Monte-Carlo of the triangulation.

    The true mouth and caudal-fin pixels of the fish labelled in both images
    (or of ``fish``, ``(pair, fish)`` pairs) get Gaussian noise of
    ``noise_px`` in both images, ``draws`` times, and are triangulated
    exactly; the RMSE against the true lengths is what a perfect matcher
    with that detector noise would reach.
    """
    both = truth[(truth["quality_left"] != "") & (truth["quality_right"] != "")]
    if fish is not None:
        keep = pd.MultiIndex.from_tuples(list(fish), names=["pair", "fish"])
        both = both.set_index(["pair", "fish"]).loc[lambda t: t.index.isin(keep)].reset_index()
    ends = both[both["keypoint"].isin(["mouth", "caudal_fin"])].sort_values(["pair", "fish", "keypoint"])
    uv = ends[["u_left", "v_left", "u_right", "v_right"]].to_numpy(float).reshape(-1, 2, 4)  # caudal_fin, mouth
    lengths = ends.groupby(["pair", "fish"], sort=True)["length_mm"].first().to_numpy()
    if len(uv) == 0:
        return np.nan
    rng = np.random.default_rng(seed)
    noisy = uv[None] + rng.normal(0.0, noise_px, (draws, *uv.shape))
    result = rig.triangulate(noisy[..., :2], noisy[..., 2:])
    points = np.asarray(result.p_world)
    error = np.linalg.norm(points[:, :, 0] - points[:, :, 1], axis=-1) - lengths[None]
    return float(np.sqrt(np.nanmean(error**2)))
