"""The shipped models on freshly rendered pairs: the head-tail order that every length rests on.

A detector that puts the mouth at a fixed side of the image (the first shipped
model did) measures the right length for the wrong reason and fails the
keypoint checks downstream; this runs the shipped detector and keypoint stage
on one new full-size pair per scene and asks for the mouth at the mouth.
"""

import pandas as pd
import pytest

from fishnb.detect import SHIPPED_MODEL, detect, load_detector
from fishnb.detect.compare import HEAD_TAIL_MIN, head_tail_summary, match_dataset
from fishnb.detect.topdown import SHIPPED_KEYPOINT_MODEL, load_keypoint_model
from fishnb.synth.dataset import SynthOptions, synthesize


@pytest.fixture(scope="module")
def fresh_pairs(tmp_path_factory):
    """One full-size pair per scene, of seeds no training set used."""
    root = tmp_path_factory.mktemp("fresh")
    folders = []
    for scene, seed in (("noBG", 90101), ("wBG", 90102)):
        synthesize(root / scene, SynthOptions(scene=scene, pairs=1, seed=seed, image_format="png"), overwrite=True, progress=False)
        folders.append(root / scene)
    return folders


def test_the_shipped_models_put_the_mouth_at_the_mouth(fresh_pairs):
    detector, keypoints = load_detector(SHIPPED_MODEL), load_keypoint_model(SHIPPED_KEYPOINT_MODEL)
    matched = []
    for folder in fresh_pairs:
        images = sorted((folder / "images").glob("*/*.png"))
        matched.append(match_dataset(detect(detector, images, keypoint_model=keypoints), folder, images))
    result = head_tail_summary(pd.concat(matched, ignore_index=True))
    assert result["head_tail_fish"] >= 20, result
    assert result["head_tail_right"] >= HEAD_TAIL_MIN, result
    for facing in ("left", "right"):
        assert result[f"head_tail_right_facing_{facing}"] >= HEAD_TAIL_MIN, result
