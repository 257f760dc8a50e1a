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


def _text(values) -> np.ndarray:
    return np.asarray(values, dtype=object)


def _formatted(template: str, values) -> np.ndarray:
    """``template % v`` for every value (``"%.2f"``: the digits of ``f"{v:.2f}"``), as Python strings."""
    return _text(np.char.mod(template, np.asarray(values, float)))


def _where(condition, text, n: int) -> np.ndarray:
    """``text`` where ``condition`` holds, ``""`` elsewhere: ``(n,)`` Python strings."""
    return np.where(np.broadcast_to(condition, (n,)), _text(text), "").astype(object)


def _joined(parts: list[np.ndarray]) -> np.ndarray:
    """Element-wise ``"; ".join`` of the non-empty strings of each column."""
    out = parts[0]
    for part in parts[1:]:
        out = np.where((out != "") & (part != ""), out + "; " + part, out + part)
    return out


def quality_reasons(quality_left, quality_right, config: PipelineConfig) -> np.ndarray:
    left, right = _text(quality_left), _text(quality_right)
    kept = np.isin(left, config.keep_quality) & np.isin(right, config.keep_quality)
    return _where(~kept, "Qu: quality " + left + "/" + right + f" (left/right), keeping {'/'.join(config.keep_quality)}", len(left))


def direction_reasons(aspect_left, aspect_right, angle_deg, config: PipelineConfig) -> np.ndarray:
    aspect_left, aspect_right, angle_deg = (np.asarray(a, float) for a in (aspect_left, aspect_right, angle_deg))
    aspect = np.where(aspect_right < aspect_left, aspect_right, aspect_left)  # Python's min(a, b): a unless b < a (NaN too)
    n = len(aspect)
    boxy = _where(~(aspect >= config.min_aspect), "Di: box aspect " + _formatted("%.2f", aspect) + f" < {config.min_aspect:g}", n)
    head_on = _where(~(angle_deg >= config.min_axis_angle_deg), "Di: body " + _formatted("%.0f", angle_deg) + f" deg from the optical axis < {config.min_axis_angle_deg:g}", n)
    return _joined([boxy, head_on])


def reprojection_reasons(reprojection_px, config: PipelineConfig) -> np.ndarray:
    errors, limit = np.asarray(reprojection_px, float), config.max_reprojection_px
    if limit is None:
        return _where(False, "", len(errors))
    return _where(errors > limit, "reprojection " + _formatted("%.1f", errors) + f" px > {limit:g} px: the keypoints do not meet in 3D", len(errors))


def drop_reasons(quality_left, quality_right, aspect_left, aspect_right, angle_deg, measurable, config: PipelineConfig, reprojection_px=None) -> list[str]:
    """Why each match is dropped under ``config`` (``""`` for kept fish); array operations, no loop over fish."""
    n = len(measurable)
    parts = [_where(~np.asarray(measurable, bool), "no length: the mouth or caudal-fin rays do not meet in the water", n)]
    if config.quality_filter:
        parts.append(quality_reasons(quality_left, quality_right, config))
    if config.direction_filter:
        parts.append(direction_reasons(aspect_left, aspect_right, angle_deg, config))
    if reprojection_px is not None:
        parts.append(reprojection_reasons(reprojection_px, config))
    return _joined(parts).tolist()
