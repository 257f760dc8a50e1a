"""Calibration and annotation formats of other tools: OpenCV, StereoMorph, VIAME/DIVE, EventMeasure, MATLAB.

Readers turn each into fishnb's own objects (a :class:`fishnb.rig.StereoRig`,
a :class:`fishnb.geometry.dlt.DLTRig`, or a stereo keypoint table with the
columns of :mod:`fishnb.lengths`); writers go back.  :mod:`fishnb.formats.detect`
recognises an input by its content.
"""

from fishnb.formats.detect import calibration_kind, keypoints_kind, load_calibration, read_stereo_keypoints
from fishnb.formats.eventmeasure import read_eventmeasure
from fishnb.formats.matlab import load_matlab
from fishnb.formats.opencv import load_opencv, save_opencv
from fishnb.formats.stereomorph import (
    load_stereomorph_calibration,
    load_stereomorph_shape,
    read_stereomorph_shapes,
    save_stereomorph_calibration,
    write_stereomorph_shapes,
)
from fishnb.formats.viame import read_viame, read_viame_stereo, viame_keypoints, write_viame

__all__ = [
    "calibration_kind",
    "keypoints_kind",
    "load_calibration",
    "load_matlab",
    "load_opencv",
    "load_stereomorph_calibration",
    "load_stereomorph_shape",
    "read_eventmeasure",
    "read_stereo_keypoints",
    "read_stereomorph_shapes",
    "read_viame",
    "read_viame_stereo",
    "save_opencv",
    "save_stereomorph_calibration",
    "viame_keypoints",
    "write_stereomorph_shapes",
    "write_viame",
]
