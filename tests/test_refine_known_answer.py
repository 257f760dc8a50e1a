"""Template refinement [Te] against known answers: exact left keypoints, right ones with 1 px of noise.

The synthetic scene ``plain`` (flat walls, no props, haze, blur or sensor
noise) leaves only what [Te] itself gets right or wrong: the fish's change of
appearance between the views and the search.
"""

import cv2
import numpy as np
import pytest

from fishnb.evaluate import read_truth
from fishnb.formats.rig_file import load_rig
from fishnb.keypoints import KEYPOINTS
from fishnb.stereo.config import PipelineConfig
from fishnb.stereo.pipeline import keypoint_curves
from fishnb.stereo.refine import axis_warp, refine_keypoint, refine_keypoints, to_gray
from fishnb.stereo.run import find_pairs, read_pair_images
from fishnb.synth.dataset import SynthOptions, synthesize
from tests.stereo_cases import SMALL_SIZE

NOISE_PX = 1.0


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    folder = tmp_path_factory.mktemp("plain")
    synthesize(folder, SynthOptions(scene="plain", pairs=3, seed=3, fish=(30, 40), image_format="png"), size=SMALL_SIZE, progress=False)
    return folder


def _high_fish(truth, pair):
    """True keypoints ``(m, 5, 2)`` in both images of the fish labelled ``high`` in both, and their visibility ``(m, 5)``."""
    rows = truth[(truth["pair"] == pair) & (truth["quality_left"] == "high") & (truth["quality_right"] == "high")]
    rows = rows.set_index(["fish", "keypoint"]).loc[[(fish, name) for fish in dict.fromkeys(rows["fish"]) for name in KEYPOINTS]]
    uv_left = rows[["u_left", "v_left"]].to_numpy(float).reshape(-1, 5, 2)
    uv_right = rows[["u_right", "v_right"]].to_numpy(float).reshape(-1, 5, 2)
    visible = (rows["visible_left"].to_numpy(int) & rows["visible_right"].to_numpy(int)).reshape(-1, 5) > 0
    return uv_left, uv_right, visible


def test_refined_right_keypoints_land_within_half_a_pixel_of_the_truth(plain):
    rig, truth = load_rig(plain / "rig.json"), read_truth(plain / "truth.csv")
    config = PipelineConfig(template_refinement=True)
    rng = np.random.default_rng(0)
    before, after, refined = [], [], []
    for pair in find_pairs(plain):
        uv_left, uv_right, visible = _high_fish(truth, pair.name)
        noisy = uv_right + rng.normal(0.0, NOISE_PX, uv_right.shape)
        curves, valid = keypoint_curves(rig, uv_left, config)
        result = refine_keypoints(*(to_gray(image) for image in read_pair_images(pair, rig)), uv_left, noisy, curves, valid, config)
        before.append(np.linalg.norm(noisy - uv_right, axis=-1)[visible])
        after.append(np.linalg.norm(result.uv_right - uv_right, axis=-1)[visible])
        refined.append(result.refined[visible])
    before, after, refined = (np.concatenate(a) for a in (before, after, refined))
    assert len(after) >= 50
    assert np.median(before) > 0.9  # the noise is there to remove
    assert refined.mean() > 0.75  # the rest look too different in the two views and keep the noisy point
    assert np.median(after) <= 0.5


def _edge_pair(angle_deg: float, shift_px: np.ndarray):
    """A blurred straight edge through (200, 150) at ``angle_deg`` to the image rows, and the same image shifted by ``shift_px``."""
    ys, xs = np.mgrid[0:300, 0:400].astype(np.float32)
    a = np.radians(angle_deg)
    side = (ys - 150.0) * np.cos(a) - (xs - 200.0) * np.sin(a)
    left = cv2.GaussianBlur(np.where(side > 0, 200.0, 60.0).astype(np.float32), (0, 0), 1.0)
    right = cv2.warpAffine(left, np.float32([[1, 0, shift_px[0]], [0, 1, shift_px[1]]]), (400, 300), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    return left, right


def test_an_edge_at_a_small_angle_to_the_curve_is_found_where_it_crosses_the_curve():
    """The band lets the peak slide along the edge (every shift along it fits); the curve crosses it once.

    Where on the ridge the band's peak lands depends on rounding (the CPU's
    vector instructions decide among near-equal scores), so the band is judged
    over several shifts: off by more than 5 px on some, by more than 1 px in
    the median, while the curve search is within 0.25 px on every one.
    """
    on_curve, in_band = [], []
    for shift in np.array([[-40.37, 2.21], [-33.1, -1.7], [-47.9, 3.4], [-25.2, 0.6], [-38.8, -2.9], [-44.6, 1.3]]):
        left, right = _edge_pair(10.0, shift)
        uv_left = np.array([200.0, 150.0])
        truth = uv_left + shift
        curve = np.stack([np.linspace(truth[0] - 150, truth[0] + 150, 40), np.full(40, truth[1])], 1)
        start = truth + [1.0, -0.8]
        for errors, curve_search in ((on_curve, True), (in_band, False)):
            found, _, _ = refine_keypoint(left, right, uv_left, start, curve, np.ones(40, bool), PipelineConfig(curve_search=curve_search))
            errors.append(np.linalg.norm(found - truth))
    # An error e along the curve is e sin(10 deg) across the edge: 0.25 px along is 0.04 px, the resampling's limit.
    assert max(on_curve) < 0.25, on_curve
    assert max(in_band) > 5.0 and np.median(in_band) > 1.0, in_band


def test_axis_warp_stretches_and_turns_the_fish_axis_onto_the_right_view():
    uv_left = np.array([[100.0, 50.0], [80, 48], [60, 44], [60, 56], [20, 50]])
    turn = np.radians(10.0)
    rotation = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    # The right view sees the fish 20 % shorter and turned by 10 deg; its height is unchanged.
    along = np.array([1.0, 0.0])
    expected = rotation @ (np.eye(2) + (0.8 - 1.0) * np.outer(along, along))
    uv_right = (uv_left - uv_left[-1]) @ expected.T + [300.0, 60.0]
    np.testing.assert_allclose(axis_warp(uv_left, uv_right), expected, atol=1e-12)
    np.testing.assert_allclose(axis_warp(uv_left, uv_right) @ (uv_left[0] - uv_left[-1]), uv_right[0] - uv_right[-1], atol=1e-9)
    # Swapped mouth and tail, a tiny fish or a missing keypoint: no warp.
    assert np.array_equal(axis_warp(uv_left, uv_right[::-1]), np.eye(2))
    assert np.array_equal(axis_warp(uv_left * 0.05, uv_right * 0.05), np.eye(2))
    assert np.array_equal(axis_warp(uv_left, np.where(np.arange(5)[:, None] == 0, np.nan, uv_right)), np.eye(2))
