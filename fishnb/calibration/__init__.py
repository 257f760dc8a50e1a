"""Calibration of a stereo rig and its glass port from checkerboard shots.

``board`` (the checkerboard), ``corners`` (OpenCV detection), ``pinhole``
(in-air calibration, OpenCV), ``initial`` (a start without a guess),
``refractive`` (the joint Levenberg-Marquardt fit), ``covariance`` (of
everything estimated, in air and through the glass), ``report`` (its
summaries and warnings), ``session`` (a whole folder), ``sensitivity``
(what calibration errors do to fish lengths).
"""

from fishnb.calibration import covariance, sensitivity
from fishnb.calibration.board import Board
from fishnb.calibration.corners import read_grey
from fishnb.calibration.pinhole import InAirCalibration, calibrate_in_air
from fishnb.calibration.refractive import Options
from fishnb.calibration.session import FolderCalibration, WaterCalibration, calibrate_folder, calibrate_water, detect_folder, stack_corners

__all__ = [
    "Board", "FolderCalibration", "InAirCalibration", "Options", "WaterCalibration", "calibrate_folder", "calibrate_in_air", "calibrate_water", "covariance", "detect_folder", "read_grey", "sensitivity",
    "stack_corners",
]
