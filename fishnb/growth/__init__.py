"""Growth statistics: from measurement tables to growth curves with honest uncertainty.

``read_measurements`` -> ``analyse_growth`` (filters, track linking, session
distributions, von Bertalanffy and linear fits, anomalies, group comparison)
-> ``fishnb.results.write_growth_outputs``.  Each step is also usable alone.
"""

from fishnb.growth.analysis import GroupGrowth, GrowthAnalysis, GrowthOptions, analyse_growth, fit_group
from fishnb.growth.anomalies import Anomaly, find_anomalies
from fishnb.growth.compare import compare_groups
from fishnb.growth.curves import (
    GroupCurves, LengthDistributions, ParameterCloud, SessionLengths, group_curves, growth_curves, length_distributions, parameter_cloud,
)
from fishnb.growth.fit import (
    PARAMETERS, GrowthFit, IdentifiabilityLimits, LinearFit, fit_linear, fit_von_bertalanffy, von_bertalanffy_mm,
)
from fishnb.growth.report import fit_lines, growth_fit_dict, summary_lines
from fishnb.growth.sessions import SessionOptions, Sessions, length_kde, summarise_lengths, summarise_sessions
from fishnb.growth.simulate import (
    MeasurementSimulation, measurements_from_truth, median_fish_curve, simulate_measurements, simulate_sessions,
)
from fishnb.growth.table import apply_filters, check_measurements, place_in_time, read_measurements
from fishnb.growth.tracks import TrackOptions, clip_centres, link_tracks, track_lengths
from fishnb.stereo.filters import MeasurementFilters

__all__ = [
    "PARAMETERS", "Anomaly", "GroupCurves", "GroupGrowth", "GrowthAnalysis", "GrowthFit", "GrowthOptions", "IdentifiabilityLimits", "LengthDistributions",
    "LinearFit", "MeasurementFilters", "MeasurementSimulation", "ParameterCloud", "SessionLengths", "SessionOptions", "Sessions", "TrackOptions",
    "analyse_growth", "apply_filters", "check_measurements", "clip_centres", "compare_groups", "find_anomalies", "fit_group", "fit_lines",
    "fit_linear", "fit_von_bertalanffy", "group_curves", "growth_curves", "growth_fit_dict", "length_distributions", "length_kde", "link_tracks", "measurements_from_truth",
    "median_fish_curve", "parameter_cloud", "place_in_time", "read_measurements", "simulate_measurements", "simulate_sessions",
    "summarise_lengths", "summarise_sessions", "summary_lines", "track_lengths", "von_bertalanffy_mm",
]
