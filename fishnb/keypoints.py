"""Keypoint names, the fish-length and body-axis definitions and the quality classes shared by every stage."""

import numpy as np

__all__ = [
    "CAUDAL", "FLIP_IDX", "KEYPOINTS", "KEYPOINT_OKS_SIGMAS", "LENGTH_FROM", "LENGTH_TO", "MOUTH", "QUALITY_CLASSES",
    "QUALITY_UNKNOWN", "axis_angle_deg", "fish_length", "quality_names",
]


KEYPOINTS = ("mouth", "eye", "dorsal_fin", "ventral_fin", "caudal_fin")
LENGTH_FROM, LENGTH_TO = "mouth", "caudal_fin"
MOUTH, CAUDAL = KEYPOINTS.index(LENGTH_FROM), KEYPOINTS.index(LENGTH_TO)
QUALITY_CLASSES = ("low", "medium", "high")
QUALITY_UNKNOWN = "unknown"  # a model without a quality head
# Left-right flip of a side view swaps nothing: the five points lie on the
# fish's midline or its one visible side.
FLIP_IDX = (0, 1, 2, 3, 4)
# OKS sigmas of the training loss (ultralytics' ``kpt_oks_sigmas``).  The loss of
# a keypoint is 1 - exp(-d^2 / (8 sigma^2 A)) with A the box area; ultralytics'
# default sigma 1/5 makes it flat (gradient ~0) beyond a third of the length of
# a horizontal fish (A ~ L^2 / 4), so a keypoint that settled on the wrong end
# of the fish is never pulled back: the mouth-caudal swap of the first shipped
# model.  With 0.5 the loss still rises at d = L (exponent 2 there).
KEYPOINT_OKS_SIGMAS = (0.5, 0.5, 0.5, 0.5, 0.5)


def fish_length(points: np.ndarray) -> np.ndarray:
    """Fish length ``|p_mouth - p_caudal_fin|`` of keypoints ``(..., 5, d)`` in :data:`KEYPOINTS` order: ``(...)``, in their unit."""
    points = np.asarray(points, float)
    return np.linalg.norm(points[..., MOUTH, :] - points[..., CAUDAL, :], axis=-1)


def axis_angle_deg(body: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Angle in degrees (0-90) between body lines ``(..., 3)`` (either sense) and a unit ``axis`` (3,), e.g. the optical axis.

    ``arccos(|body . axis| / |body|)``; NaN where the body line is zero or not finite.
    """
    body = np.asarray(body, float)
    with np.errstate(invalid="ignore", divide="ignore"):  # a zero body line gives NaN, as documented
        cos = np.abs(body @ np.asarray(axis, float)) / np.linalg.norm(body, axis=-1)
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def quality_names(quality_prob: np.ndarray) -> np.ndarray:
    """The most probable class of each row of ``(n, 3)`` quality probabilities; :data:`QUALITY_UNKNOWN` when there are no columns."""
    quality_prob = np.asarray(quality_prob, float)
    if quality_prob.ndim < 2 or quality_prob.shape[1] == 0:
        return np.full(len(quality_prob), QUALITY_UNKNOWN, dtype=object)
    return np.asarray(QUALITY_CLASSES, dtype=object)[quality_prob.argmax(axis=1)]
