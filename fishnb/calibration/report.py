"""How good a refractive calibration is: residuals, Gauss-Newton covariance, warnings.

The covariance of the shared parameters (normal, distance, stereo pose,
and intrinsics when freed) is ``σ² (JᵀJ)⁻¹`` marginalised over the board
poses.  ``JᵀJ`` has an arrow shape, a dense shared block ``A``, one 6×6
block ``D_v`` per board and couplings ``B_v``; the Schur complement
``S = A − Σ_v B_v D_v⁻¹ B_vᵀ`` is the information about the shared
parameters alone, and ``σ² S⁻¹`` their covariance.  ``σ²`` is the residual
variance per scalar residual, ``Σ r² / (m − n)``.  The covariance says how
far the estimate can be from the truth for corner noise alone; errors of the
in-air intrinsics (held fixed) come on top.
"""

import equinox as eqx
import numpy as np

from fishnb.calibration import refractive

# Below this spread of board depths (as a fraction of their mean) the glass
# distance is poorly observed: every board sees the same refraction.
MIN_DEPTH_SPREAD = 0.25
MAX_DISTANCE_STD_MM = 0.5
OUTLIER_VIEW_FACTOR = 5.0  # a view whose RMS exceeds this many times the median (and 1 px)
_view_jacobians = eqx.filter_jit(refractive.view_jacobians)


def shared_covariance(options, model, shared, poses, views) -> tuple[np.ndarray, float, int]:
    """Marginal covariance ``(s, s)`` of the shared parameters, ``σ²`` (px²) and the degrees of freedom."""
    values, jac_shared, jac_pose = (np.asarray(a) for a in _view_jacobians(options, model, shared, poses, views))
    real = np.asarray(views.real)
    seen = np.asarray(views.seen)
    n_params = jac_shared.shape[2] + 6 * int(real.sum())
    n_residuals = int(seen[real].sum()) * model.board_points.shape[0] * 2
    dof = max(n_residuals - n_params, 1)
    sigma2 = float(np.sum(values[real] ** 2) / dof)
    information = np.zeros((jac_shared.shape[2],) * 2)
    for v in np.flatnonzero(real):
        A = jac_shared[v].T @ jac_shared[v]
        B = jac_shared[v].T @ jac_pose[v]
        D = jac_pose[v].T @ jac_pose[v]
        information += A - B @ np.linalg.solve(D, B.T)
    return sigma2 * np.linalg.pinv(information, rcond=1e-14, hermitian=True), sigma2, dof


def view_rms(errors_px: np.ndarray, views) -> np.ndarray:
    """Plain (not robustified) RMS pixel error ``(v, 2)`` of every real view and camera (NaN where unseen).

    ``errors_px (v, 2, k, 2)`` from :func:`fishnb.calibration.refractive.all_corner_errors`.
    """
    rms = np.sqrt(np.mean(np.sum(np.asarray(errors_px) ** 2, axis=-1), axis=-1))
    rms = np.where(np.asarray(views.seen), rms, np.nan)
    return rms[np.asarray(views.real)]


def summarise_covariance(names, covariance: np.ndarray) -> dict:
    """Standard deviations (normal and rotations in degrees) and the correlation matrix."""
    std = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    correlation = covariance / np.where(std > 0, np.outer(std, std), 1.0)
    deg = np.degrees(1.0)
    return {
        "names": list(names),
        "covariance": covariance.tolist(),
        "correlation": correlation.tolist(),
        "std": dict(zip(names, std.tolist())),
        "normal_std_deg": float(np.sqrt(np.trace(covariance[:2, :2])) * deg),
        "distance_std_mm": float(std[2]),
        "right_rotation_std_deg": float(np.sqrt(np.trace(covariance[3:6, 3:6])) * deg),
        "right_translation_std_mm": std[6:9].tolist(),
    }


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
