"""How good a refractive calibration is: residuals, uncertainty summaries, warnings.

The covariance itself (of the glass, the stereo pose and both cameras'
intrinsics, from the in-air and water problems together) comes from
:mod:`fishnb.calibration.covariance`; :func:`summarise_covariance` turns it
into the standard deviations, correlations and their sources that the
report (``rig.json``'s ``calibration.uncertainty``) holds.
"""

from dataclasses import asdict, dataclass

import numpy as np

from fishnb.calibration.covariance import BLOCKS, PARAMETER_NAMES, CalibrationCovariance

# Below this spread of board depths (as a fraction of their mean) the glass
# distance is poorly observed: every board sees the same refraction.
MIN_DEPTH_SPREAD = 0.25
MAX_DISTANCE_STD_MM = 0.5
OUTLIER_VIEW_FACTOR = 5.0  # a view whose RMS exceeds this many times the median (and 1 px)


def view_rms(errors_px: np.ndarray, views) -> np.ndarray:
    """Plain (not robustified) RMS pixel error ``(v, 2)`` of every real view and camera (NaN where unseen).

    ``errors_px (v, 2, k, 2)`` from :func:`fishnb.calibration.refractive.all_corner_errors`.
    """
    rms = np.sqrt(np.mean(np.sum(np.asarray(errors_px) ** 2, axis=-1), axis=-1))
    rms = np.where(np.asarray(views.seen), rms, np.nan)
    return rms[np.asarray(views.real)]


@dataclass(frozen=True)
class ParameterStd:
    """Standard deviations of the glass and the stereo pose: the normal as an RMS angle ``sqrt(tr Σ_nn)``."""

    normal_std_deg: float
    distance_std_mm: float
    right_rotation_std_deg: float
    right_translation_std_mm: tuple[float, float, float]

    def as_dict(self) -> dict:
        return {**asdict(self), "right_translation_std_mm": list(self.right_translation_std_mm)}


def glass_and_pose_std(covariance: np.ndarray) -> ParameterStd:
    """:class:`ParameterStd` of a covariance over :data:`fishnb.calibration.covariance.PARAMETER_NAMES`."""
    std = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    deg = np.degrees(1.0)
    b = BLOCKS
    return ParameterStd(
        float(np.sqrt(max(np.trace(covariance[b.normal, b.normal]), 0.0)) * deg),
        float(std[b.distance][0]),
        float(np.sqrt(max(np.trace(covariance[b.right_rotation, b.right_rotation]), 0.0)) * deg),
        tuple(std[b.right_translation].tolist()),
    )


@dataclass(frozen=True, eq=False)
class Uncertainty:
    """A calibration's covariance ``(27, 27)`` over ``names``, its correlations, and what each source contributes."""

    names: tuple[str, ...]
    covariance: np.ndarray
    correlation: np.ndarray  # 0 for parameters held exact
    total: ParameterStd  # of ``covariance``
    intrinsics_counted: bool  # whether the in-air intrinsics' errors are in ``covariance``
    water_corners: ParameterStd  # corner noise under water alone (intrinsics exact)
    in_air_intrinsics: ParameterStd  # what the in-air intrinsics' errors add

    @property
    def std(self) -> dict[str, float]:
        return dict(zip(self.names, np.sqrt(np.clip(np.diag(self.covariance), 0.0, None)).tolist()))

    def as_dict(self) -> dict:
        """The report's ``uncertainty`` (``rig.json``'s ``calibration.uncertainty``)."""
        return {
            "names": list(self.names),
            "covariance": self.covariance.tolist(),
            "correlation": self.correlation.tolist(),
            "std": self.std,
            **self.total.as_dict(),
            "intrinsics_counted": self.intrinsics_counted,
            "sources": {"water_corners": self.water_corners.as_dict(), "in_air_intrinsics": self.in_air_intrinsics.as_dict()},
        }


def summarise_covariance(covariance: CalibrationCovariance, intrinsics_counted: bool) -> Uncertainty:
    """Covariance, standard deviations, correlations, and what corner noise under water and the in-air intrinsics each contribute."""
    total = np.asarray(covariance.covariance)
    std = np.sqrt(np.clip(np.diag(total), 0.0, None))
    scale = np.outer(std, std)
    correlation = np.divide(total, scale, out=np.zeros_like(total), where=scale > 0)
    return Uncertainty(
        tuple(PARAMETER_NAMES), total, correlation, glass_and_pose_std(total), intrinsics_counted,
        glass_and_pose_std(covariance.water_corners), glass_and_pose_std(covariance.in_air_intrinsics),
    )


def warnings_for(depths_mm: np.ndarray, rms: np.ndarray, distance_std_mm: float, names: list[tuple[str, str]]) -> list[str]:
    """Plain-language warnings: poorly constrained distance, outlier views (``names``: files per view)."""
    warnings = []
    spread = float(np.ptp(depths_mm) / np.mean(depths_mm))
    if spread < MIN_DEPTH_SPREAD:
        warnings.append(
            f"the boards are all at about the same depth behind the glass ({depths_mm.min():.0f}-{depths_mm.max():.0f} mm): "
            "the glass distance is poorly constrained; add views nearer to and farther from the glass"
        )
    if distance_std_mm > MAX_DISTANCE_STD_MM:
        warnings.append(
            f"the glass distance is uncertain (std {distance_std_mm:.2f} mm): add tilted views at several depths, "
            "near the image borders where refraction bends the rows most"
        )
    median = np.nanmedian(rms)
    if median > 1.0:
        warnings.append(
            f"the water views fit badly overall (median {median:.2f} px RMS): are water/left and water/right swapped, "
            "or the glass thickness or refractive indices wrong?"
        )
    for (left, right), view in zip(names, rms):
        worst = np.nanmax(view)
        if worst > max(OUTLIER_VIEW_FACTOR * median, 1.0):
            warnings.append(
                f"water view {left} / {right} fits badly ({worst:.2f} px RMS against a median of {median:.2f} px): "
                "a stray detection, a moved board, or files that are not a pair"
            )
    return warnings
