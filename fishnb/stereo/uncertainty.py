"""The standard error of every measured length: keypoint pixel noise and the rig's covariance.

Both are propagated through the exact refractive triangulation by
:mod:`fishnb.geometry.uncertainty` (``σ_L² = eᵀ (Σ_a^u + Σ_b^u) e + g Σ_θ gᵀ``).

* **Pixel noise** ``σ`` per keypoint and image (px, the same along both
  axes), from :func:`keypoint_sd_px`: the keypoint stage's own estimate
  (``Detections.keypoint_sd_px``; the oracle detector reports its noise
  there too), else the detector-only model :func:`detector_keypoint_sd_px`.
  A right keypoint moved by template refinement [Te] keeps its detection's ``σ``.
* **The rig**: the covariance of its calibration report
  (:func:`fishnb.calibration.covariance.rig_covariance`: glass, stereo pose,
  intrinsics); a rig without one (a synthetic truth, another tool's
  calibration) counts as exact.

Fish go through one compiled function in chunks of :data:`CHUNK_FISH` (the
last one padded), so that one compilation (about 12 s) serves every pair and
a pair's ~10 fish cost a chunk of 16, not a padded 128 (2.4 ms instead of
12 ms); Jacobians, covariances and length variances come from that call.
"""

from functools import partial
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from fishnb.calibration.covariance import point_at, rig_covariance, rig_model, rig_parameters
from fishnb.geometry import uncertainty as propagation
from fishnb.keypoints import CAUDAL, KEYPOINTS, MOUTH
from fishnb.padding import pad_rows, padded_multiple

# The detector without the keypoint stage sees the image at 0.42x (2.4 image px
# per network px), and its keypoints miss by a share of the fish's size that
# falls with the keypoint's confidence.  Fitted to the median errors on the
# held-out sets (both scenes, 2545 keypoints of fish mapped to the truth):
# the median radial error is 1.177 times the per-axis sd of a Gaussian, and
# median error / box diagonal goes from 0.18 at conf 0.5-0.8 to 0.08 above
# 0.98.  Its tail (head-tail swaps, errors of a whole fish) is far heavier
# than a Gaussian's: these are the errors of a typical keypoint, not a bound.
DETECTOR_SD_SHARE = 0.32  # per-axis sd / box diagonal / sqrt(1 - conf)
DETECTOR_MIN_SHARE = 0.055  # per-axis sd / box diagonal of the most confident keypoints
CHUNK_FISH = 16  # fish per compiled call (module docstring)


def detector_keypoint_sd_px(boxes_px: np.ndarray, keypoint_conf: np.ndarray) -> np.ndarray:
    """``(n, k)`` per-axis standard deviation (px) of the detector's own keypoints:
    ``diagonal · max(DETECTOR_MIN_SHARE, DETECTOR_SD_SHARE sqrt(1 - conf))``."""
    diagonal = np.hypot(*(boxes_px[:, 2:] - boxes_px[:, :2]).T)[:, None]
    return diagonal * np.maximum(DETECTOR_MIN_SHARE, DETECTOR_SD_SHARE * np.sqrt(np.clip(1.0 - keypoint_conf, 0.0, 1.0)))


def keypoint_sd_px(detections) -> np.ndarray:
    """``(n, k)`` per-axis pixel standard deviation of each detection's keypoints (module docstring)."""
    if detections.keypoint_sd_px is not None:
        return np.asarray(detections.keypoint_sd_px, float)
    return detector_keypoint_sd_px(detections.boxes_px, detections.keypoint_conf)


class FishUncertainty(NamedTuple):
    """Uncertainty of ``m`` fish of ``k`` keypoints: the length variance ``(m,)`` and each 3D keypoint's covariance ``(m, k, 3, 3)``.

    ``jacobians`` are those of the ``m k`` points, fish by fish.
    """

    length: propagation.LengthVariance
    keypoint_cov_mm2: np.ndarray
    jacobians: propagation.PointJacobians


def _propagate(point_fn, theta, cov_theta, uv_left, uv_right, variances_px2) -> FishUncertainty:
    """Jacobians of the ``(F, k)`` keypoints, their covariances and the mouth -> caudal-fin length variances, in one traced function."""
    f, k = uv_left.shape[:2]
    jacobians = propagation.point_jacobians(point_fn, theta, uv_left.reshape(f * k, 2), uv_right.reshape(f * k, 2))
    variances = variances_px2.reshape(f * k, 4)
    covariance = propagation.pixel_covariance(jacobians.jac_px, variances) + propagation.rig_covariance(jacobians.jac_theta, cov_theta)
    end = lambda index: propagation.PointJacobians(*(field.reshape(f, k, *field.shape[1:])[:, index] for field in jacobians))
    ends = variances_px2[:, MOUTH], variances_px2[:, CAUDAL]
    return FishUncertainty(propagation.length_variance(end(MOUTH), end(CAUDAL), *ends, cov_theta), covariance.reshape(f, k, 3, 3), jacobians)


@eqx.filter_jit
def _exact_rig(rig, uv_left, uv_right, variances_px2):
    """A rig without covariance (any rig with ``triangulate``, DLT too): pixel noise only."""

    def point(theta, uv_left, uv_right):
        result = rig.triangulate(uv_left, uv_right)
        return result.p_world, result.valid

    return _propagate(point, jnp.zeros(0), jnp.zeros((0, 0)), uv_left, uv_right, variances_px2)


@eqx.filter_jit
def _uncertain_rig(model, theta, cov_theta, uv_left, uv_right, variances_px2):
    """A calibrated rig: pixel noise and the 27 parameters' covariance."""
    return _propagate(partial(point_at, model), theta, cov_theta, uv_left, uv_right, variances_px2)


_LAST_RIG: list = []  # [(rig, its calibration inputs)]: a run measures every pair through one rig


def _calibration_of(rig):
    """``(model, θ, Σ_θ)`` of a rig with a calibration covariance, None without one; kept for the last rig seen
    (rigs are immutable), as ``θ`` takes eager JAX calls (rotation vectors) that cost more than a pair's propagation."""
    last = _LAST_RIG[:1]  # one read: lanes (fishnb.lanes) call this from several threads
    if last and last[0][0] is rig:
        return last[0][1]
    cov_theta = rig_covariance(rig)
    calibration = None if cov_theta is None else (rig_model(rig), jnp.asarray(rig_parameters(rig)), jnp.asarray(cov_theta))
    _LAST_RIG[:] = [(rig, calibration)]
    return calibration


def fish_uncertainty(rig, uv_left: np.ndarray, uv_right: np.ndarray, sd_left_px: np.ndarray, sd_right_px: np.ndarray) -> FishUncertainty:
    """:class:`FishUncertainty` of keypoint grids ``(m, k, 2)`` (NaN: missing) with per-axis pixel sds ``(m, k)``.

    Fish go through one compiled function in chunks of :data:`CHUNK_FISH`
    (the last padded), so that one compilation serves every pair.
    """
    m = len(uv_left)
    size = padded_multiple(m, CHUNK_FISH)
    left, right = (pad_rows(np.nan_to_num(np.asarray(uv, float)), size) for uv in (uv_left, uv_right))
    sd_left, sd_right = (pad_rows(np.asarray(sd, float), size, fill=1.0) for sd in (sd_left_px, sd_right_px))
    calibration = _calibration_of(rig)
    geometry = rig.geometry()
    chunks = []
    for start in range(0, size, CHUNK_FISH):
        part = slice(start, start + CHUNK_FISH)
        # every array operation on chunks of one shape: an eager jnp call on a new shape compiles (~0.1 s a shape)
        variances = propagation.pixel_variances(sd_left[part], sd_right[part])
        if calibration is None:
            chunks.append(_exact_rig(geometry, left[part], right[part], variances))
        else:
            chunks.append(_uncertain_rig(*calibration, left[part], right[part], variances))
    joined = lambda parts: np.concatenate([np.asarray(p) for p in parts])
    found = np.isfinite(uv_left).all(axis=-1) & np.isfinite(uv_right).all(axis=-1)
    covariance = np.where(found[..., None, None], joined([c.keypoint_cov_mm2 for c in chunks])[:m], np.nan)
    length = propagation.LengthVariance(*(joined(parts)[:m] for parts in zip(*(c.length for c in chunks))))
    jacobians = propagation.PointJacobians(*(joined(fields)[: m * uv_left.shape[1]] for fields in zip(*(c.jacobians for c in chunks))))
    return FishUncertainty(length, covariance, jacobians)


def uncertainty_columns(fish: FishUncertainty, sd_left_px: np.ndarray, sd_right_px: np.ndarray) -> dict:
    """The measurement-table columns: ``length_sd_mm`` and its two parts, and per keypoint the pixel sds used and the 3D sds.

    ``length_sd_keypoints_mm`` and ``length_sd_rig_mm`` add in quadrature to
    ``length_sd_mm``; ``{name}_sd_x/_y/_z`` (mm, world frame) are the square
    roots of the diagonal of the keypoint's covariance.
    """
    columns = {
        "length_sd_mm": fish.length.sd_mm,
        "length_sd_keypoints_mm": np.sqrt(fish.length.keypoints_mm2),
        "length_sd_rig_mm": np.sqrt(fish.length.rig_mm2),
    }
    sd_xyz = np.sqrt(np.diagonal(fish.keypoint_cov_mm2, axis1=-2, axis2=-1))
    for index, name in enumerate(KEYPOINTS):
        columns[f"{name}_sd_px_left"], columns[f"{name}_sd_px_right"] = sd_left_px[:, index], sd_right_px[:, index]
        for axis, values in zip("xyz", sd_xyz[:, index].T):
            columns[f"{name}_sd_{axis}"] = values
    return columns
