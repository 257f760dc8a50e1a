"""Keypoint refinement [Te]: template matching along the refractive epipolar curve.

For each keypoint of a matched fish, a ``21 x 21`` template around the left
keypoint is compared with the right image by the normalised correlation
coefficient (OpenCV's ``TM_CCOEFF_NORMED``) at every shift within +-30 px of
the predicted right keypoint; only positions within 5 px of the left
keypoint's epipolar curve are allowed, and the best one (with a parabolic
sub-pixel peak) becomes the right keypoint (Seibold et al., Section 4.2).

In the paper the distance of every candidate to every curve segment costs 75 %
of the run time.  :func:`band_mask` measures only the few segments whose
bounding box, grown by the band, meets the search window - the same mask as
the exhaustive :func:`band_mask_naive`, which is kept as the reference.
"""

from typing import NamedTuple

import cv2
import numpy as np

from fishnb.stereo.config import PipelineConfig


class Refinement(NamedTuple):
    """Refined right keypoints ``(m, 5, 2)``; ``refined`` says where a candidate was accepted."""

    uv_right: np.ndarray
    refined: np.ndarray
    score: np.ndarray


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


def band_mask(candidates: np.ndarray, curve_px: np.ndarray, curve_valid: np.ndarray, band_px: float) -> np.ndarray:
    """Same mask as :func:`band_mask_naive`, from the segments that can come within ``band_px`` of the window only.

    A segment whose bounding box, grown by the band, misses the candidates'
    bounding box is farther than the band from every candidate.
    """
    start, end = _segments(curve_px, curve_valid)
    low, high = candidates.min(axis=0) - band_px, candidates.max(axis=0) + band_px
    seg_low, seg_high = np.minimum(start, end), np.maximum(start, end)
    near = np.all((seg_high >= low) & (seg_low <= high), axis=1)
    if not near.any():
        return np.zeros(len(candidates), bool)
    return _squared_distances(candidates, start[near], end[near]).min(axis=1) <= band_px**2


def _subpixel(scores: np.ndarray, row: int, col: int) -> tuple[float, float]:
    """Vertex offsets of parabolas through the peak and its neighbours (0 at the border or for a flat peak)."""

    def offset(a, b, c):
        denom = a - 2 * b + c
        return 0.0 if denom >= 0 else float(np.clip(0.5 * (a - c) / denom, -0.5, 0.5))

    dy = offset(scores[row - 1, col], scores[row, col], scores[row + 1, col]) if 0 < row < scores.shape[0] - 1 else 0.0
    dx = offset(scores[row, col - 1], scores[row, col], scores[row, col + 1]) if 0 < col < scores.shape[1] - 1 else 0.0
    return dx, dy


def refine_keypoint(gray_left, gray_right, uv_left, uv_right, curve_px, curve_valid, config: PipelineConfig, mask_fn=band_mask):
    """Refine one right keypoint; returns ``(uv, accepted, score)`` (``uv_right`` unchanged when not accepted)."""
    half, search = config.template_px // 2, config.search_px
    height_l, width_l = gray_left.shape
    height_r, width_r = gray_right.shape
    if not (np.all(np.isfinite(uv_left)) and np.all(np.isfinite(uv_right))):
        return uv_right, False, np.nan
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


def refine_keypoints(gray_left, gray_right, uv_left, uv_right, curves_px, curves_valid, config: PipelineConfig = PipelineConfig(), mask_fn=band_mask) -> Refinement:
    """Refine the right keypoints ``(m, k, 2)`` of matched fish; curves ``(m, k, n, 2)`` are those of the left keypoints."""
    out = np.array(uv_right, float, copy=True)
    refined = np.zeros(out.shape[:2], bool)
    score = np.full(out.shape[:2], np.nan)
    for m in range(out.shape[0]):
        for k in range(out.shape[1]):
            out[m, k], refined[m, k], score[m, k] = refine_keypoint(
                gray_left, gray_right, uv_left[m, k], uv_right[m, k], curves_px[m, k], curves_valid[m, k], config, mask_fn
            )
    return Refinement(out, refined, score)


def to_gray(image_bgr: np.ndarray) -> np.ndarray:
    """Float32 grey image for template matching."""
    if image_bgr.ndim == 2:
        return image_bgr.astype(np.float32)
    return cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
