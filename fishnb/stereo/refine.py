"""Keypoint refinement [Te]: template matching along the refractive epipolar curve.

A template around the left keypoint is compared with the right image by the
normalised correlation coefficient near the predicted right keypoint, and
the best match becomes the right keypoint.  Two searches:

- **along the curve** (``curve_search``, the default): the right pixel that
  shows what the left keypoint shows lies *on* the left keypoint's epipolar
  curve, whatever the detector's error.  The curve is sampled every
  ``CURVE_STEP_PX`` within +-``search_px`` of the prediction, the template
  is correlated at every sample (bilinear resampling, so both views are
  sampled alike) and a parabola through the best three gives the sub-sample
  peak.  Only then may the point leave the curve, across it by at most
  ``band_px`` (calibration error), where that raises the correlation by
  ``across_min_gain``.  The template is weighted by a Gaussian of
  ``template_sigma_px`` around the keypoint and, with ``template_warp``,
  stretched and turned as the fish's mouth -> caudal-fin axis is in the two
  views (:func:`axis_warp`).  A peak below ``min_curve_score`` is refused:
  the keypoint is kept (the fish looks too different in the two views, or
  the background through and beside it does).
- **the paper's band** (``curve_search=False``; Seibold et al., Section
  4.2): a ``21 x 21`` template at every integer shift within +-30 px,
  positions within 5 px of the curve allowed, a parabolic sub-pixel peak in
  each image axis.

Why the band fails on fish: mouth, fins and tail lie on the silhouette, where
the correlation is a ridge along the edge.  An edge at an angle ``theta`` to
the curve crosses a band of half-width ``b`` over ``2 b / sin(theta)`` px, and
the band's peak can sit anywhere on that length (background seen with
another parallax, the fish's change of shape between the views and noise
decide where); on the curve itself the ridge is crossed once, at the
correspondence.

In the paper the distance of every candidate to every curve segment costs 75 %
of the run time.  :func:`band_mask` measures only the few segments whose
bounding box, grown by the band, meets the search window - the same mask as
the exhaustive :func:`band_mask_naive`, which is kept as the reference.
"""

from typing import NamedTuple

import cv2
import numpy as np

from fishnb.stereo.config import PipelineConfig

CURVE_STEP_PX = 0.25  # sampling of the curve search: a parabola through 3 samples then errs by < 0.001 px (peaks >= 1 px wide)
MIN_AXIS_PX = 8.0  # fish axes shorter than this (either view) give no template warp
MAX_AXIS_STRETCH = 2.0  # axis length ratios beyond [1/2, 2] or turns beyond 45 deg are detector errors: no warp
MAX_AXIS_TURN_DEG = 45.0


class Refinement(NamedTuple):
    """Refined right keypoints ``(m, 5, 2)``; ``refined`` says where a candidate was accepted."""

    uv_right: np.ndarray
    refined: np.ndarray
    score: np.ndarray


# ---------------------------------------------------------------- the paper's band search


def _squared_distances(points: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """``(p, s)`` squared distances of points ``(p, 2)`` to segments ``start (s, 2) -> end (s, 2)``."""
    px, py = points[:, :1], points[:, 1:]
    sx, sy = start[:, 0], start[:, 1]
    ex, ey = end[:, 0] - sx, end[:, 1] - sy
    length2 = ex * ex + ey * ey
    rx, ry = px - sx, py - sy
    t = np.clip((rx * ex + ry * ey) / np.where(length2 > 0, length2, 1.0), 0.0, 1.0)
    dx, dy = rx - t * ex, ry - t * ey
    return dx * dx + dy * dy


def _segments(curve_px: np.ndarray, curve_valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ok = curve_valid[:-1] & curve_valid[1:]
    return curve_px[:-1][ok], curve_px[1:][ok]


def band_mask_naive(candidates: np.ndarray, curve_px: np.ndarray, curve_valid: np.ndarray, band_px: float) -> np.ndarray:
    """Reference: distance of every candidate to every segment of the curve, then ``<= band_px``."""
    start, end = _segments(curve_px, curve_valid)
    if len(start) == 0:
        return np.zeros(len(candidates), bool)
    return _squared_distances(candidates, start, end).min(axis=1) <= band_px**2


def _near(start: np.ndarray, end: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """``(s,)`` segments whose bounding box meets the box ``low .. high``: the only ones that can enter it."""
    return np.all((np.maximum(start, end) >= low) & (np.minimum(start, end) <= high), axis=1)


def band_mask(candidates: np.ndarray, curve_px: np.ndarray, curve_valid: np.ndarray, band_px: float) -> np.ndarray:
    """Same mask as :func:`band_mask_naive`, from the segments that can come within ``band_px`` of the window only.

    A segment whose bounding box, grown by the band, misses the candidates'
    bounding box is farther than the band from every candidate.
    """
    start, end = _segments(curve_px, curve_valid)
    near = _near(start, end, candidates.min(axis=0) - band_px, candidates.max(axis=0) + band_px)
    if not near.any():
        return np.zeros(len(candidates), bool)
    return _squared_distances(candidates, start[near], end[near]).min(axis=1) <= band_px**2


def _parabola_offset(before: float, peak: float, after: float) -> float:
    """Vertex of the parabola through three equally spaced samples, in samples from the middle one.

    ``(before - after) / (2 (before - 2 peak + after))``, clipped to +-0.5; 0
    where the samples do not curve down (a flat or non-finite peak).
    """
    denom = before - 2 * peak + after
    return float(np.clip(0.5 * (before - after) / denom, -0.5, 0.5)) if denom < 0 else 0.0


def _subpixel(scores: np.ndarray, row: int, col: int) -> tuple[float, float]:
    """Vertex offsets of parabolas through the peak and its neighbours (0 at the border or for a flat peak)."""
    dy = _parabola_offset(scores[row - 1, col], scores[row, col], scores[row + 1, col]) if 0 < row < scores.shape[0] - 1 else 0.0
    dx = _parabola_offset(scores[row, col - 1], scores[row, col], scores[row, col + 1]) if 0 < col < scores.shape[1] - 1 else 0.0
    return dx, dy


def _band_search(gray_left, gray_right, uv_left, uv_right, curve_px, curve_valid, config, mask_fn):
    """The paper's search: the best integer shift within the band, then a parabolic sub-pixel peak."""
    half, search = config.template_px // 2, config.search_px
    height_l, width_l = gray_left.shape
    height_r, width_r = gray_right.shape
    cl = np.rint(uv_left).astype(int)
    fraction = uv_left - cl
    if cl[0] - half < 0 or cl[1] - half < 0 or cl[0] + half >= width_l or cl[1] + half >= height_l:
        return uv_right, False, np.nan
    template = gray_left[cl[1] - half : cl[1] + half + 1, cl[0] - half : cl[0] + half + 1]
    if template.std() < 1e-3:
        return uv_right, False, np.nan
    cr = np.rint(uv_right - fraction).astype(int)
    # Candidate template centres, clipped so that every template lies inside the right image.
    x0, x1 = max(cr[0] - search, half), min(cr[0] + search, width_r - 1 - half)
    y0, y1 = max(cr[1] - search, half), min(cr[1] + search, height_r - 1 - half)
    if x0 > x1 or y0 > y1:
        return uv_right, False, np.nan
    region = gray_right[y0 - half : y1 + half + 1, x0 - half : x1 + half + 1]
    scores = cv2.matchTemplate(region, template, cv2.TM_CCOEFF_NORMED)
    xs, ys = np.meshgrid(np.arange(x0, x1 + 1), np.arange(y0, y1 + 1))
    candidates = np.stack([xs.ravel(), ys.ravel()], axis=1) + fraction
    allowed = mask_fn(candidates, curve_px, curve_valid, config.band_px).reshape(scores.shape)
    allowed &= np.isfinite(scores)
    if not allowed.any():
        return uv_right, False, np.nan
    best = np.argmax(np.where(allowed, scores, -np.inf))
    row, col = np.unravel_index(best, scores.shape)
    if scores[row, col] < config.min_template_score:
        return uv_right, False, float(scores[row, col])
    dx, dy = _subpixel(scores, row, col) if config.subpixel else (0.0, 0.0)
    uv = np.array([x0 + col + dx, y0 + row + dy]) + fraction
    return uv, True, float(scores[row, col])


# ---------------------------------------------------------------- the search along the curve


def axis_warp(uv_left: np.ndarray, uv_right: np.ndarray) -> np.ndarray:
    """``(2, 2)`` map from left to right image offsets near a fish, from its mouth -> caudal-fin axis.

    ``A = R(theta) (I + (lambda - 1) a a^T)``: the views see the fish's
    length foreshortened differently (``lambda = |axis_right| / |axis_left|``
    along the left axis direction ``a``) and turned by ``theta``; its height
    keeps its scale.  The identity where an axis is shorter than
    ``MIN_AXIS_PX`` or not finite, or the views disagree beyond a factor
    ``MAX_AXIS_STRETCH`` or ``MAX_AXIS_TURN_DEG`` (wrong keypoints, not
    perspective).  ``uv_left``, ``uv_right``: the fish's ``(k, 2)`` keypoints,
    mouth first and caudal fin last.
    """
    axis_left, axis_right = uv_left[0] - uv_left[-1], uv_right[0] - uv_right[-1]
    length_left, length_right = np.linalg.norm(axis_left), np.linalg.norm(axis_right)
    if not (np.isfinite(length_left) and np.isfinite(length_right) and min(length_left, length_right) >= MIN_AXIS_PX):
        return np.eye(2)
    stretch = length_right / length_left
    turn = np.arctan2(axis_left[0] * axis_right[1] - axis_left[1] * axis_right[0], axis_left @ axis_right)
    if not (1 / MAX_AXIS_STRETCH <= stretch <= MAX_AXIS_STRETCH and abs(np.degrees(turn)) <= MAX_AXIS_TURN_DEG):
        return np.eye(2)
    direction = axis_left / length_left
    rotation = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    return rotation @ (np.eye(2) + (stretch - 1.0) * np.outer(direction, direction))


def curve_samples(curve_px: np.ndarray, curve_valid: np.ndarray, centre_px: np.ndarray, search_px: float, step_px: float = CURVE_STEP_PX) -> np.ndarray:
    """``(n, 2)`` points every ``step_px`` of arc length along the polyline, inside the box ``centre +- search_px``."""
    start, end = _segments(curve_px, curve_valid)
    near = _near(start, end, centre_px - search_px, centre_px + search_px)
    if not near.any():
        return np.zeros((0, 2))
    start, end = start[near], end[near]
    length = np.linalg.norm(end - start, axis=1)
    arc_start = np.concatenate([[0.0], np.cumsum(length)[:-1]])
    arc = np.arange(0.0, arc_start[-1] + length[-1], step_px)
    segment = np.clip(np.searchsorted(arc_start, arc, side="right") - 1, 0, len(start) - 1)
    t = (arc - arc_start[segment]) / np.where(length[segment] > 0, length[segment], 1.0)
    points = start[segment] + t[:, None] * (end[segment] - start[segment])
    return points[np.all(np.abs(points - centre_px) <= search_px, axis=1)]


def _patches(gray: np.ndarray, centres_px: np.ndarray, offsets_px: np.ndarray) -> np.ndarray:
    """``(n, h, w)`` bilinear samples of ``gray`` at ``centres (n, 2) + offsets (h, w, 2)``; NaN where one leaves the image."""
    n, (h, w) = len(centres_px), offsets_px.shape[:2]
    maps = [(centres_px[:, axis, None, None] + offsets_px[None, ..., axis]).astype(np.float32).reshape(n * h, w) for axis in (0, 1)]
    samples = cv2.remap(gray, *maps, cv2.INTER_LINEAR).reshape(n, h, w)
    height, width = gray.shape
    reach_low, reach_high = offsets_px.reshape(-1, 2).min(axis=0), offsets_px.reshape(-1, 2).max(axis=0)
    inside = np.all((centres_px + reach_low >= 0) & (centres_px + reach_high <= [width - 1, height - 1]), axis=1)
    samples[~inside] = np.nan
    return samples


def weighted_ncc(template: np.ndarray, patches: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted normalised correlation coefficient of a template ``(h, w)`` with patches ``(n, h, w)``.

    ``rho = sum w (T - mean_w T)(I - mean_w I) / sqrt(sum w (T - mean_w T)^2 sum w (I - mean_w I)^2)``
    with ``mean_w X = sum w X / sum w``; uniform weights give OpenCV's
    ``TM_CCOEFF_NORMED``.  NaN for a flat patch or one with NaN samples.
    """
    weights = weights / weights.sum()
    t = template - np.sum(weights * template)
    centred = patches - np.sum(weights * patches, axis=(1, 2), keepdims=True)
    numerator = np.einsum("ij,nij->n", weights * t, centred)
    variance = np.sum(weights * t * t) * np.einsum("ij,nij->n", weights, centred * centred)
    with np.errstate(invalid="ignore", divide="ignore"):
        return numerator / np.sqrt(np.where(variance > 0, variance, np.nan))


def _profile_peak(scores: np.ndarray) -> tuple[int, float]:
    """Index of the best sample of a 1D profile and the parabola's offset from it (0 at the ends)."""
    best = int(np.nanargmax(scores))
    if not 0 < best < len(scores) - 1:
        return best, 0.0
    return best, _parabola_offset(scores[best - 1], scores[best], scores[best + 1])


def _at(points: np.ndarray, index: float) -> np.ndarray:
    """The polyline ``points`` at a fractional sample index."""
    low = int(np.clip(np.floor(index), 0, len(points) - 2))
    return points[low] + (index - low) * (points[low + 1] - points[low])


def _across(gray_right, template, weights, offsets, uv, normal, score, config) -> tuple[np.ndarray, float]:
    """Move ``uv`` along the curve's ``normal`` by at most ``band_px`` where that gains ``across_min_gain`` in correlation."""
    shifts = np.arange(-config.band_px, config.band_px + 1e-9, CURVE_STEP_PX)
    scores = weighted_ncc(template, _patches(gray_right, uv + shifts[:, None] * normal, offsets), weights)
    if not np.isfinite(scores).any():
        return uv, score
    best, offset = _profile_peak(scores)
    if not 0 < best < len(shifts) - 1 or scores[best] - score < config.across_min_gain:
        return uv, score
    return uv + (shifts[best] + offset * CURVE_STEP_PX) * normal, float(scores[best])


def _template(gray_left, uv_left, config, warp) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right-image offsets ``(t, t, 2)`` of a ``template_px`` square, the left image seen at them, and their Gaussian weights.

    Offset ``d`` in the right image shows what the left one shows at
    ``uv_left + warp^-1 d``; weights ``exp(-|d|^2 / (2 sigma^2))``, uniform
    for ``template_sigma_px = 0``.
    """
    half = config.template_px // 2
    grid = np.stack(np.meshgrid(np.arange(-half, half + 1.0), np.arange(-half, half + 1.0)), axis=-1)
    sigma = config.template_sigma_px
    weights = np.exp(-np.sum(grid**2, axis=-1) / (2 * sigma**2)) if sigma > 0 else np.ones(grid.shape[:2])
    return grid, _patches(gray_left, uv_left[None], grid @ np.linalg.inv(warp).T)[0], weights


def _curve_search(gray_left, gray_right, uv_left, uv_right, curve_px, curve_valid, config, warp):
    """The search along the curve (module docstring); ``warp`` maps left to right offsets (:func:`axis_warp`)."""
    grid, template, weights = _template(gray_left, uv_left, config, warp)
    if not np.isfinite(template).all() or template.std() < 1e-3:
        return uv_right, False, np.nan
    points = curve_samples(curve_px, curve_valid, uv_right, config.search_px)
    if len(points) < 3:
        return uv_right, False, np.nan
    scores = weighted_ncc(template, _patches(gray_right, points, grid), weights)
    if not np.isfinite(scores).any():
        return uv_right, False, np.nan
    best, offset = _profile_peak(scores)
    score = float(scores[best])
    if score < config.min_curve_score:
        return uv_right, False, score
    uv = _at(points, best + offset)
    if config.band_px > 0:
        tangent = points[min(best + 1, len(points) - 1)] - points[max(best - 1, 0)]
        normal = np.array([-tangent[1], tangent[0]]) / np.linalg.norm(tangent)
        uv, score = _across(gray_right, template, weights, grid, uv, normal, score, config)
    return uv, True, score


def refine_keypoint(gray_left, gray_right, uv_left, uv_right, curve_px, curve_valid, config: PipelineConfig, mask_fn=band_mask, warp=None):
    """Refine one right keypoint; returns ``(uv, accepted, score)`` (``uv_right`` unchanged when not accepted).

    ``mask_fn`` serves the paper's band search, ``warp`` (default identity)
    the curve search.
    """
    if not (np.all(np.isfinite(uv_left)) and np.all(np.isfinite(uv_right))):
        return uv_right, False, np.nan
    if not config.curve_search:
        return _band_search(gray_left, gray_right, uv_left, uv_right, curve_px, curve_valid, config, mask_fn)
    return _curve_search(gray_left, gray_right, uv_left, uv_right, curve_px, curve_valid, config, np.eye(2) if warp is None else warp)


def refine_keypoints(gray_left, gray_right, uv_left, uv_right, curves_px, curves_valid, config: PipelineConfig = PipelineConfig(), mask_fn=band_mask) -> Refinement:
    """Refine the right keypoints ``(m, k, 2)`` of matched fish; curves ``(m, k, n, 2)`` are those of the left keypoints."""
    out = np.array(uv_right, float, copy=True)
    refined = np.zeros(out.shape[:2], bool)
    score = np.full(out.shape[:2], np.nan)
    warp_on = config.template_warp
    for m in range(out.shape[0]):
        warp = axis_warp(uv_left[m], uv_right[m]) if warp_on else np.eye(2)
        for k in range(out.shape[1]):
            out[m, k], refined[m, k], score[m, k] = refine_keypoint(
                gray_left, gray_right, uv_left[m, k], uv_right[m, k], curves_px[m, k], curves_valid[m, k], config, mask_fn, warp
            )
    return Refinement(out, refined, score)


def to_gray(image_bgr: np.ndarray) -> np.ndarray:
    """Float32 grey image for template matching."""
    if image_bgr.ndim == 2:
        return image_bgr.astype(np.float32)
    return cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
