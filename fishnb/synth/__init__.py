"""Synthetic aquarium: stereo pairs of ricefish rendered through the glass, with ground truth.

``synthesize(out, SynthOptions(...))`` writes a dataset (layout in
``data/README.md``); ``write_keypoint_sample`` the ``fishnb lengths`` demo.
"""

from fishnb.synth.checkerboard import write_calibration_folder
from fishnb.synth.dataset import SynthOptions, statistics, synthesize
from fishnb.synth.keypoints import write_keypoint_sample
from fishnb.synth.labels import read_labels
from fishnb.synth.population import GrowthModel
from fishnb.synth.rig import paper_rig, random_rig, scaled_rig

__all__ = [
    "GrowthModel", "SynthOptions", "paper_rig", "random_rig", "read_labels", "scaled_rig", "statistics", "synthesize",
    "write_calibration_folder", "write_keypoint_sample",
]
