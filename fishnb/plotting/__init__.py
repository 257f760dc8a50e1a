"""Matplotlib figures for the notebooks and reports, one module per pipeline stage in data-flow order.

Every function is ``plot_*``, draws what it is given into ``ax=`` (one Axes,
or as many as the figure has panels; a new figure when ``None``) and returns
the Figure; the stages compute (``fishnb.geometry``, ``fishnb.calibration``,
``fishnb.detect``, ``fishnb.stereo``, ``fishnb.evaluate``, ``fishnb.growth``).
"""

from fishnb.plotting.calibration import (
    plot_bias_vs_depth, plot_calibration_residuals, plot_calibration_shots, plot_calibration_uncertainty, plot_calibration_view_rms,
    plot_distance_search, plot_length_error_budget, plot_length_map,
)
from fishnb.plotting.detection import (
    plot_detections, plot_keypoint_errors, plot_keypoints_zoom, plot_learning_curves, plot_quality_confusion, plot_quality_distribution,
)
from fishnb.plotting.geometry import (
    plot_axial_crossings, plot_epipolar_curves, plot_length_error_by_depth, plot_projection_solvers, plot_refraction,
)
from fishnb.plotting.growth import plot_group_growth, plot_growth, plot_growth_parameters, plot_session_distributions, plot_tracks
from fishnb.plotting.stereo import (
    plot_ablation_bars, plot_ablation_table, plot_epipolar_over_detections, plot_matching_costs, plot_measured_vs_true, plot_refinement,
)

__all__ = [
    "plot_ablation_bars", "plot_ablation_table", "plot_axial_crossings", "plot_bias_vs_depth", "plot_calibration_residuals",
    "plot_calibration_shots", "plot_calibration_uncertainty", "plot_calibration_view_rms", "plot_detections", "plot_distance_search",
    "plot_epipolar_curves", "plot_epipolar_over_detections", "plot_group_growth", "plot_growth", "plot_growth_parameters",
    "plot_keypoint_errors", "plot_keypoints_zoom", "plot_learning_curves", "plot_length_error_budget", "plot_length_error_by_depth",
    "plot_length_map", "plot_matching_costs", "plot_measured_vs_true", "plot_projection_solvers", "plot_quality_confusion",
    "plot_quality_distribution", "plot_refinement", "plot_refraction", "plot_session_distributions", "plot_tracks",
]
