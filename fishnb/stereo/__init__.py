"""The stereo stage: match detections along refractive epipolar curves, refine keypoints [Te], filter [Qu, Di], measure.

:func:`measure_pairs` runs a folder of pairs (:func:`find_pairs`) through a
detector (:class:`OnnxDetector`); :func:`measure_pair` is one pair, made of
:func:`match`, :func:`refine_keypoints` and the filters of
:mod:`fishnb.stereo.filters`, all set by :class:`PipelineConfig`.
"""

from fishnb.stereo.config import PipelineConfig
from fishnb.stereo.filters import MeasurementFilters, drop_reasons, filter_masks
from fishnb.stereo.matching import Matches, centre_curves, match, matching_costs
from fishnb.stereo.pipeline import keypoint_curves, measure_pair, triangulate_keypoints
from fishnb.stereo.refine import band_mask, band_mask_naive, refine_keypoints, to_gray
from fishnb.stereo.run import OnnxDetector, StereoPair, find_pairs, measure_pairs, read_pair_images

__all__ = [
    "Matches", "MeasurementFilters", "OnnxDetector", "PipelineConfig", "StereoPair", "band_mask", "band_mask_naive", "centre_curves", "drop_reasons",
    "filter_masks", "find_pairs", "keypoint_curves", "match", "matching_costs", "measure_pair", "measure_pairs", "read_pair_images",
    "refine_keypoints", "to_gray", "triangulate_keypoints",
]
