"""Match filters [Qu] and [Di], each with the reason it drops a fish.

[Qu] keeps fish whose predicted quality is in ``keep_quality`` (``high``) in
both images.  [Di] drops fish seen head-on or tail-on: a box aspect ``w / h``
below ``min_aspect`` (1.5) in either image, or a mouth -> caudal-fin line less
than ``min_axis_angle_deg`` (45 deg) from the left camera's optical axis
(Seibold et al., Section 4.2, "Match filtering").  Optionally, beyond the
paper, matches whose keypoints do not meet in 3D (a large reprojection
error: usually a wrong match) are dropped too.
"""

import numpy as np

from fishnb.stereo.config import PipelineConfig


def box_aspect(boxes_px: np.ndarray) -> np.ndarray:
    """Width over height of ``(n, 4)`` boxes."""
    height = boxes_px[:, 3] - boxes_px[:, 1]
    return (boxes_px[:, 2] - boxes_px[:, 0]) / np.where(height > 0, height, np.nan)


def axis_angle_deg(mouth_world: np.ndarray, caudal_world: np.ndarray, optical_axis: np.ndarray) -> np.ndarray:
    """Angle (0-90 deg) between the mouth -> caudal-fin line and the optical axis."""
    body = caudal_world - mouth_world
    cos = np.abs(body @ optical_axis) / np.linalg.norm(body, axis=-1)
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def quality_reasons(quality_left, quality_right, config: PipelineConfig) -> list[str]:
    keep = set(config.keep_quality)
    return [
        "" if a in keep and b in keep else f"Qu: quality {a}/{b} (left/right), keeping {'/'.join(config.keep_quality)}"
        for a, b in zip(quality_left, quality_right)
    ]


def direction_reasons(aspect_left, aspect_right, angle_deg, config: PipelineConfig) -> list[str]:
    reasons = []
    for a, b, angle in zip(aspect_left, aspect_right, angle_deg):
        parts = []
        if not min(a, b) >= config.min_aspect:
            parts.append(f"Di: box aspect {min(a, b):.2f} < {config.min_aspect:g}")
        if not angle >= config.min_axis_angle_deg:
            parts.append(f"Di: body {angle:.0f} deg from the optical axis < {config.min_axis_angle_deg:g}")
        reasons.append("; ".join(parts))
    return reasons


def reprojection_reasons(reprojection_px, config: PipelineConfig) -> list[str]:
    limit = config.max_reprojection_px
    return ["" if limit is None or not e > limit else f"reprojection {e:.1f} px > {limit:g} px: the keypoints do not meet in 3D" for e in reprojection_px]


def drop_reasons(quality_left, quality_right, aspect_left, aspect_right, angle_deg, measurable, config: PipelineConfig, reprojection_px=None) -> list[str]:
    """Why each match is dropped under ``config`` (``""`` for kept fish)."""
    n = len(measurable)
    qu = quality_reasons(quality_left, quality_right, config) if config.quality_filter else [""] * n
    di = direction_reasons(aspect_left, aspect_right, angle_deg, config) if config.direction_filter else [""] * n
    geometry = ["" if ok else "no length: the mouth or caudal-fin rays do not meet in the water" for ok in measurable]
    re = reprojection_reasons(reprojection_px, config) if reprojection_px is not None else [""] * n
    return ["; ".join(part for part in parts if part) for parts in zip(geometry, qu, di, re)]
