"""One stereo pair from detections to lengths: match, refine [Te], triangulate, filter [Qu, Di].

:func:`measure_pair` returns one row per matched fish - kept or dropped,
with the reason - carrying everything needed to audit it later: both
detections (boxes, scores, quality), the keypoints used in both images, the
3D keypoints, the reprojection error, the match cost, the length and its
standard error (:mod:`fishnb.stereo.uncertainty`).
"""

from dataclasses import replace

import numpy as np
import pandas as pd

from fishnb.keypoints import CAUDAL, KEYPOINTS, MOUTH, QUALITY_CLASSES, axis_angle_deg, fish_length, quality_names
from fishnb.padding import pad_rows, padded_size
from fishnb.stereo.config import PipelineConfig
from fishnb.stereo.filters import box_aspect, drop_reasons, filter_masks, passes_all
from fishnb.stereo.matching import Matches, match
from fishnb.stereo.refine import band_mask, refine_keypoints
from fishnb.stereo.uncertainty import fish_uncertainty, keypoint_sd_px, uncertainty_columns
from fishnb.timing import StageTimer


def keypoint_curves(rig, uv_left: np.ndarray, config: PipelineConfig):
    """Epipolar curves in the right image of left keypoints ``(m, k, 2)``: ``(m, k, n, 2)`` points and validity."""
    flat = uv_left.reshape(-1, 2)
    padded = pad_rows(np.nan_to_num(flat), padded_size(len(flat), 512))
    curve = rig.epipolar_curve(padded, depth_range_mm=config.depth_range_mm)
    shape = (*uv_left.shape[:2], -1)
    points = np.asarray(curve.points_px)[: len(flat)].reshape(*shape, 2)
    valid = np.asarray(curve.valid)[: len(flat)].reshape(shape) & np.isfinite(flat).all(axis=1).reshape(*uv_left.shape[:2], 1)
    return points, valid


def triangulate_keypoints(rig, uv_left: np.ndarray, uv_right: np.ndarray, refine_points: bool = False):
    """3D keypoints ``(m, k, 3)``, reprojection RMS ``(m,)`` and validity ``(m, k)`` of keypoint pairs."""
    m, k = uv_left.shape[:2]
    size = padded_size(m * k, 512)
    left = pad_rows(uv_left.reshape(-1, 2), size)
    right = pad_rows(uv_right.reshape(-1, 2), size)
    result = rig.triangulate(left, right, refine_points)
    points = np.asarray(result.p_world)[: m * k].reshape(m, k, 3)
    errors = np.asarray(result.reprojection_px)[: m * k].reshape(m, k, 2)
    valid = np.asarray(result.valid)[: m * k].reshape(m, k)
    squares = np.where(valid[..., None], errors, 0.0) ** 2
    count = 2 * valid.sum(axis=1)
    rms = np.sqrt(squares.sum(axis=(1, 2)) / np.maximum(count, 1))
    return points, np.where(count > 0, rms, np.nan), valid


def measure_pair(rig, left, right, gray_left=None, gray_right=None, config: PipelineConfig = PipelineConfig(), timer: StageTimer | None = None, pair: str = "", matches: Matches | None = None, mask_fn=band_mask) -> pd.DataFrame:
    """Measure the fish of one stereo pair.

    ``left``/``right`` are :class:`fishnb.detect.Detections`; the grey images
    (float32, see :func:`fishnb.stereo.refine.to_gray`) are needed only for
    [Te].  ``matches`` may be given to reuse a matching (ablations).
    """
    timer = timer or StageTimer()
    with timer.stage("match"):
        matches = matches if matches is not None else match(rig, left, right, config)
    i, j = matches.left, matches.right
    uv_left = left.keypoints_px[i]
    uv_right = right.keypoints_px[j].copy()
    quality_left, quality_right = quality_names(left.quality_prob)[i], quality_names(right.quality_prob)[j]
    aspect_left, aspect_right = box_aspect(left.boxes_px[i]), box_aspect(right.boxes_px[j])
    refined = np.zeros(uv_right.shape[:2], bool)
    # Fish that [Qu] or the box test of [Di] drop whatever their keypoints are not refined.
    before = replace(config.filters, min_direction_angle_deg=None, max_reprojection_px=None)
    survivors = passes_all(filter_masks(before, len(i), quality_left, quality_right, aspect_left, aspect_right), len(i))
    if config.template_refinement and survivors.any():
        with timer.stage("refine"):
            curves_px, curves_valid = keypoint_curves(rig, uv_left[survivors], config)
            refinement = refine_keypoints(gray_left, gray_right, uv_left[survivors], uv_right[survivors], curves_px, curves_valid, config, mask_fn)
            uv_right[survivors], refined[survivors] = refinement.uv_right, refinement.refined
    with timer.stage("triangulate"):
        points, rms, valid = triangulate_keypoints(rig, uv_left, uv_right, config.refine_points)
    with timer.stage("uncertainty"):
        sd_left, sd_right = keypoint_sd_px(left)[i], keypoint_sd_px(right)[j]
        spread = uncertainty_columns(fish_uncertainty(rig, uv_left, uv_right, sd_left, sd_right), sd_left, sd_right)
    with timer.stage("filter"):
        measurable = valid[:, MOUTH] & valid[:, CAUDAL]
        length = fish_length(points)
        angle = axis_angle_deg(points[:, CAUDAL] - points[:, MOUTH], np.asarray(rig.left.optical_axis_world))
        reasons = drop_reasons(quality_left, quality_right, aspect_left, aspect_right, angle, measurable, config.filters, rms)
        kept_fish = np.array([reason == "" for reason in reasons], bool)
    columns = {
        "pair": pair,
        "fish": [f"{pair}:{n}" for n in range(len(i))],
        "length_mm": np.where(kept_fish, length, np.nan),
        "length_sd_mm": np.where(measurable, spread.pop("length_sd_mm"), np.nan),
        "status": np.where(kept_fish, "measured", "dropped"),
        "reason": reasons,
        "components": config.components,
        "left_detection": i,
        "right_detection": j,
        "match_cost": matches.cost,
        "epipolar_px": matches.epipolar_px,
        "keypoint_epipolar_px": matches.keypoint_epipolar_px,
    }
    for side, det, index, quality, aspect in (("left", left, i, quality_left, aspect_left), ("right", right, j, quality_right, aspect_right)):
        columns[f"score_{side}"] = det.scores[index]
        columns[f"quality_{side}"] = quality
        for q, name in enumerate(QUALITY_CLASSES):
            columns[f"p_{name}_{side}"] = det.quality_prob[index, q] if det.quality_prob.shape[1] else np.nan
        for c, corner in enumerate(("x1", "y1", "x2", "y2")):
            columns[f"{corner}_{side}"] = det.boxes_px[index, c]
        columns[f"box_aspect_{side}"] = aspect
    columns.update(length_raw_mm=np.where(measurable, length, np.nan), direction_angle_deg=angle, reprojection_px=rms, n_refined=refined.sum(axis=1))
    for k, name in enumerate(KEYPOINTS):
        columns[f"{name}_u_left"], columns[f"{name}_v_left"] = uv_left[:, k, 0], uv_left[:, k, 1]
        columns[f"{name}_u_right"], columns[f"{name}_v_right"] = uv_right[:, k, 0], uv_right[:, k, 1]
        for a, axis in enumerate("xyz"):
            columns[f"{name}_{axis}"] = points[:, k, a]
    columns.update(spread)
    return pd.DataFrame(columns)
