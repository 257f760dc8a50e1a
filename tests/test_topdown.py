"""The keypoint stage's crop geometry [Kp]: axis angles, crop transforms, pyramid sampling, mapping back."""

from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from fishnb.detect.decode import Detections
from fishnb.detect.letterbox import PAD_VALUE
from fishnb.detect.topdown import (CROP_SIZE, KeypointModel, axis_angles, crop_transforms, cut_crops, fit_box_margins, keypoint_boxes, pyramid_level,
                                   refine_detections, to_image_px)
from fishnb.keypoints import KEYPOINTS


def _along(angle_deg: float, length: float = 200.0, centre=(500.0, 400.0)) -> np.ndarray:
    """Five keypoints evenly along a line at ``angle_deg`` through ``centre``."""
    t = np.linspace(-0.5, 0.5, len(KEYPOINTS))[:, None] * length
    direction = np.array([np.cos(np.deg2rad(angle_deg)), np.sin(np.deg2rad(angle_deg))])
    return np.asarray(centre) + t * direction


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, -60.0, 89.0, 135.0])
def test_the_axis_is_the_keypoints_principal_direction_without_a_sense(angle_deg):
    keypoints = _along(angle_deg)[None]
    box = np.concatenate([keypoints[0].min(0) - 10, keypoints[0].max(0) + 10])[None]
    angle = np.rad2deg(axis_angles(box, keypoints)[0])
    assert -90.0 <= angle < 90.0
    assert np.isclose((angle - angle_deg + 90.0) % 180.0 - 90.0, 0.0, atol=1e-6)


def test_bunched_or_missing_keypoints_fall_back_to_the_box_long_side():
    bunched = np.full((2, len(KEYPOINTS), 2), 100.0) + np.random.default_rng(0).normal(0, 1, (2, len(KEYPOINTS), 2))
    boxes = np.array([[0.0, 0.0, 300.0, 80.0], [0.0, 0.0, 60.0, 250.0]])
    np.testing.assert_allclose(axis_angles(boxes, bunched), [0.0, -np.pi / 2])
    missing = np.full((1, len(KEYPOINTS), 2), np.nan)
    assert axis_angles(boxes[:1], missing)[0] == 0.0


@pytest.mark.parametrize("angle_deg", [0.0, 25.0, -70.0])
def test_crop_transforms_put_the_box_centre_in_the_middle_and_the_axis_along_the_width(angle_deg):
    box = np.array([[100.0, 200.0, 420.0, 330.0]])
    angle = np.deg2rad([angle_deg])
    transform = crop_transforms(box, angle)[0]
    width, height = CROP_SIZE
    middle = to_image_px(np.array([[[(width - 1) / 2, (height - 1) / 2]]]), transform[None])[0, 0]
    np.testing.assert_allclose(middle, [260.0, 265.0], atol=1e-9)
    step = to_image_px(np.array([[[(width - 1) / 2 + 1, (height - 1) / 2]]]), transform[None])[0, 0] - middle
    scale = np.hypot(*step)
    np.testing.assert_allclose(step / scale, [np.cos(angle[0]), np.sin(angle[0])], atol=1e-12)
    extent = abs(320 * np.cos(angle[0])) + abs(130 * np.sin(angle[0]))
    np.testing.assert_allclose(scale * width, 1.25 * extent, rtol=1e-12)


def test_crops_sample_the_image_where_the_transform_says():
    height, width = 600, 800
    ys, xs = np.mgrid[0:height, 0:width]
    image = np.stack([(xs * 0.3) % 256, (ys * 0.4) % 256, np.full_like(xs, 50)], -1).astype(np.uint8)
    box = np.array([[300.0, 250.0, 460.0, 330.0]])  # 1.25 x 160 / 192 px: about 1 px per crop px, level 0
    transform = crop_transforms(box, np.deg2rad([20.0]))
    assert pyramid_level(transform)[0] == 0
    crop = cut_crops(image, transform)[0]
    for x, y in [(5, 5), (100, 40), (180, 70)]:
        u, v = to_image_px(np.array([[[x, y]]], float), transform)[0, 0]
        assert abs(float(crop[y, x, 0]) - 0.3 * u) < 1.0 and abs(float(crop[y, x, 1]) - 0.4 * v) < 1.0


def test_large_fish_are_cut_from_a_pyramid_level_without_moving():
    height, width = 1600, 2000
    ys, xs = np.mgrid[0:height, 0:width]
    image = np.stack([xs * 0.1, ys * 0.1, np.zeros_like(xs)], -1).astype(np.uint8)  # smooth ramps survive pyrDown
    box = np.array([[200.0, 300.0, 1400.0, 700.0]])
    transform = crop_transforms(box, np.zeros(1))
    assert pyramid_level(transform)[0] == 2
    crop = cut_crops(image, transform)[0].astype(float)
    centre = to_image_px(np.array([[[96.0, 40.0]]]), transform)[0, 0]
    assert abs(crop[40, 96, 0] - 0.1 * centre[0]) < 1.5 and abs(crop[40, 96, 1] - 0.1 * centre[1]) < 1.5


def _crops_from_whole_pyramid(image, transforms):
    """What :func:`cut_crops` must give: each crop sampled from its level of the whole image's Gaussian pyramid."""
    width, height = CROP_SIZE
    levels = pyramid_level(transforms)
    pyramid = [image]
    for _ in range(int(levels.max())):
        pyramid.append(cv2.pyrDown(pyramid[-1]))
    return np.stack([cv2.warpAffine(pyramid[level], transform / 2**level, (width, height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=(PAD_VALUE,) * 3) for transform, level in zip(transforms, levels)])


@pytest.mark.parametrize("fish", [3, 40])  # a few fish: each from its window's pyramid; many: the whole image's, once
def test_crops_from_windows_are_those_of_the_whole_pyramid(fish):
    rng = np.random.default_rng(fish)
    height, width = 1024, 1224
    image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)  # noise: any misplaced window shows
    centres = rng.uniform([-60, -60], [width + 60, height + 60], (fish, 2))  # some fish cut by the image's edges
    length = np.r_[150.0, 450.0, 900.0, rng.uniform(60, 700, fish - 3)]  # levels 0, 1, 2, then any
    size = length[:, None] * [1.0, 0.4]
    transforms = crop_transforms(np.concatenate([centres - size / 2, centres + size / 2], axis=1), rng.uniform(-np.pi / 2, np.pi / 2, fish))
    assert set(pyramid_level(transforms)[:3]) == {0, 1, 2}
    crops, expected = cut_crops(image, transforms).astype(int), _crops_from_whole_pyramid(image, transforms).astype(int)
    # OpenCV's warp rounds its float32 source coordinates: a window's smaller coordinates move a rare pixel by one level
    assert np.abs(crops - expected).max() <= 1
    assert (crops != expected).mean() < 1e-3


def test_crops_outside_the_image_are_grey():
    image = np.zeros((100, 100, 3), np.uint8)
    crop = cut_crops(image, crop_transforms(np.array([[500.0, 500.0, 600.0, 540.0]]), np.zeros(1)))[0]
    assert (crop == 114).all()


@dataclass
class _Session:
    """Stands in for onnxruntime: every crop's keypoints at fixed crop pixels."""

    points: np.ndarray

    def get_providers(self):
        return ["CPUExecutionProvider"]

    def get_session_options(self):
        return type("Options", (), {"intra_op_num_threads": 1})()  # one thread: the crops go in chunks

    def run(self, _, feeds):
        n = len(next(iter(feeds.values())))
        return [np.repeat(self.points[None], n, 0).astype(np.float32), np.zeros((n, len(KEYPOINTS), 2), np.float32),
                np.full((n, len(KEYPOINTS)), 3.0, np.float32), np.tile(np.float32([0.0, 0.0, np.log(8.0)]), (n, 1))]


def test_refined_detections_map_the_network_output_back_to_image_pixels():
    width, height = CROP_SIZE
    points = np.array([[10.0, (height - 1) / 2], [30.0, 35.0], [90.0, 20.0], [95.0, 60.0], [width - 11.0, (height - 1) / 2]])
    model = KeypointModel(_Session(points), None, "crops", CROP_SIZE, 1.25)
    keypoints = _along(30.0)[None]
    boxes = np.concatenate([keypoints[0].min(0) - 5, keypoints[0].max(0) + 5])[None]
    detections = Detections(boxes, np.ones(1), np.zeros(1, int), keypoints, np.ones((1, 5)), np.tile([0.0, 0.0, 1.0], (1, 1)))
    image = np.zeros((800, 1000, 3), np.uint8)
    nothing = Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, int), np.zeros((0, 5, 2)), np.zeros((0, 5)), np.zeros((0, 3)))
    refined, empty = refine_detections(model, [image, image], [detections, nothing])
    transform = crop_transforms(boxes, axis_angles(boxes, keypoints))
    np.testing.assert_allclose(refined.keypoints_px, to_image_px(points[None], transform))
    scale = np.hypot(transform[0, 0, 0], transform[0, 1, 0])
    np.testing.assert_allclose(refined.keypoint_sd_px, scale * np.sqrt(2.0))  # Laplace scales of 1 crop px per axis
    assert np.all(refined.keypoint_conf > 0.95) and len(empty) == 0
    np.testing.assert_allclose(refined.quality_prob, [[0.1, 0.1, 0.8]], rtol=1e-6)
    # the crop's left end, along the 30 degree axis, is the lower-left end of the fish
    assert refined.keypoints_px[0, 0, 0] < refined.keypoints_px[0, 4, 0]
    np.testing.assert_array_equal(refined.boxes_px, boxes)  # a model without box margins keeps the detector's box
    margins = {"dorsal": [0.0] * 5, "ventral": [0.0] * 5, "snout": 0.1, "tail": 0.0, "px": 3.0}
    drawn, = refine_detections(KeypointModel(_Session(points), None, "crops", CROP_SIZE, 1.25, margins, sd_scale=1.5), [image], [detections])
    np.testing.assert_allclose(drawn.keypoint_sd_px, 1.5 * refined.keypoint_sd_px)  # standard deviations calibrated on held-out errors
    fish = drawn.keypoints_px[0]
    snout = fish[0] - 0.1 * (fish[4] - fish[0])  # the mouth is the lower-left end: the snout reaches further down-left
    hull = np.vstack([fish, snout])
    np.testing.assert_allclose(drawn.boxes_px[0], np.r_[hull.min(0) - 3.0, hull.max(0) + 3.0])
    wide = dict(margins, px=2000.0)
    clipped, = refine_detections(KeypointModel(_Session(points), None, "crops", CROP_SIZE, 1.25, wide), [image], [detections])
    np.testing.assert_allclose(clipped.boxes_px[0], [0.0, 0.0, 1000.0, 800.0])  # clipped to the image
    # the operating point's class weights: (0.1, 0.1, 0.8) times (2, 1, 0.5), normalised again
    weighted, = refine_detections(KeypointModel(_Session(points), None, "crops", CROP_SIZE, 1.25, quality_weights=(2.0, 1.0, 0.5)), [image], [detections])
    np.testing.assert_allclose(weighted.quality_prob, np.array([[0.2, 0.1, 0.4]]) / 0.7, rtol=1e-6)


def _fish(angle_deg, length, centre, rng):
    """Keypoints of a fish: mouth to caudal fin along ``angle_deg``, the dorsal fin on one side, the ventral on the other."""
    keypoints = _along(angle_deg, length, centre)
    direction = (keypoints[4] - keypoints[0]) / length
    normal = np.array([-direction[1], direction[0]]) * rng.choice([-1.0, 1.0])
    keypoints[2] += 0.12 * length * normal
    keypoints[3] -= 0.08 * length * normal
    return keypoints + rng.normal(0, 1.0, keypoints.shape)


TRUE_MARGINS = {"dorsal": [0.01, 0.03, 0.03, 0.1, 0.12], "ventral": [0.01, 0.05, 0.16, 0.05, 0.12], "snout": 0.01, "tail": 0.02, "px": 1.5}


def test_box_margins_fitted_to_fish_draw_their_boxes_again():
    rng = np.random.default_rng(3)
    keypoints = np.stack([_fish(rng.uniform(-180, 180), rng.uniform(80, 900), rng.uniform(200, 1800, 2), rng) for _ in range(80)])
    boxes = keypoint_boxes(keypoints, TRUE_MARGINS)
    fitted = fit_box_margins(keypoints, boxes)
    assert set(fitted) == set(TRUE_MARGINS) and np.ndim(fitted["dorsal"]) == 1
    np.testing.assert_allclose(keypoint_boxes(keypoints, fitted), boxes, atol=0.5)


def test_a_box_follows_the_fish_whichever_way_it_faces():
    rng = np.random.default_rng(4)
    fish = _fish(0.0, 400.0, (1000.0, 500.0), rng)
    turned = 2 * np.array([1000.0, 500.0]) - fish  # the same fish turned by 180 degrees: dorsal fin on the other side
    box, box_turned = keypoint_boxes(np.stack([fish, turned]), TRUE_MARGINS)
    np.testing.assert_allclose(box_turned, np.r_[2000.0 - box[2], 1000.0 - box[3], 2000.0 - box[0], 1000.0 - box[1]])
    # along x, the tail lobes reach 0.12 L to both sides of the caudal fin
    caudal = fish[4]
    assert box[1] <= caudal[1] - 0.12 * 400 - 1.5 + 1e-6 and box[3] >= caudal[1] + 0.12 * 400 + 1.5 - 1e-6


def test_two_boxes_on_one_fish_keep_the_better_one():
    from fishnb.detect.topdown import one_per_fish

    fish = _along(30.0)
    other = _along(-50.0, centre=(520.0, 420.0))  # crosses the first fish, ends elsewhere
    keypoints = np.stack([fish, fish[::-1] + 3.0, other, fish + [0.0, 60.0]])  # 2nd: the 1st with its ends swapped, 3 px off
    boxes = np.concatenate([keypoints.min(1) - 5, keypoints.max(1) + 5], axis=1)
    high = np.tile([0.1, 0.2, 0.7], (4, 1))  # fish judged high: the crossing one stays, however much the boxes overlap
    detections = Detections(boxes, np.array([0.9, 0.8, 0.7, 0.6]), np.zeros(4, int), keypoints, np.ones((4, 5)), high)
    kept = one_per_fish(detections)
    np.testing.assert_array_equal(kept.scores, [0.9, 0.7, 0.6])
    assert kept.keypoint_sd_px is None and len(one_per_fish(detections.take([1]))) == 1


def test_a_weaker_detection_judged_low_whose_box_overlaps_a_fish_is_dropped():
    from fishnb.detect.topdown import one_per_fish

    fish = _along(0.0)
    scattered = fish[[0, 2, 1, 4, 3]] + [[0.0, 20.0], [0.0, -25.0], [0.0, 15.0], [0.0, -10.0], [0.0, 50.0]]  # keypoints found anywhere on it
    beside = _along(0.0, centre=(500.0, 470.0))  # a fish 70 px below, its box overlapping a third of the first's
    keypoints = np.stack([fish, scattered, beside])
    boxes = np.array([[390.0, 370.0, 610.0, 430.0], [395.0, 372.0, 605.0, 432.0], [390.0, 440.0, 610.0, 500.0]])
    low, high = [0.8, 0.1, 0.1], [0.1, 0.2, 0.7]
    detections = Detections(boxes, np.array([0.9, 0.5, 0.4]), np.zeros(3, int), keypoints, np.ones((3, 5)), np.array([high, low, low]))
    np.testing.assert_array_equal(one_per_fish(detections).scores, [0.9, 0.4])
    np.testing.assert_array_equal(one_per_fish(detections, max_iou=1.0).scores, [0.9, 0.5, 0.4])  # the axis rule alone keeps it
    judged_high = Detections(boxes, np.array([0.9, 0.5, 0.4]), np.zeros(3, int), keypoints, np.ones((3, 5)), np.array([high, high, low]))
    np.testing.assert_array_equal(one_per_fish(judged_high).scores, [0.9, 0.5, 0.4])


def test_the_score_threshold_is_lower_where_the_keypoint_stage_judges_each_detection():
    from fishnb.detect.decode import CONF
    from fishnb.detect.topdown import MIN_SCORE, score_threshold

    model = KeypointModel(None, None, "crops", CROP_SIZE, 1.25)
    assert score_threshold(None, None) == CONF > score_threshold(None, model) == MIN_SCORE
    assert score_threshold(0.5, model) == score_threshold(0.5, None) == 0.5


def test_a_box_cut_short_gives_way_to_the_whole_fish_whatever_its_score():
    from fishnb.detect.topdown import one_per_fish

    fish = _along(30.0)
    part = _along(30.0, length=110.0, centre=fish[1] + [2.0, -3.0])  # the front half, as a short box makes the keypoint stage see it
    neighbour = _along(30.0, centre=(560.0, 330.0))  # parallel, 91 px across the axis: another fish
    keypoints = np.stack([part, fish, neighbour])
    boxes = np.concatenate([keypoints.min(1) - 5, keypoints.max(1) + 5], axis=1)
    detections = Detections(boxes, np.array([0.9, 0.8, 0.7]), np.zeros(3, int), keypoints, np.ones((3, 5)), np.ones((3, 3)) / 3)
    np.testing.assert_array_equal(one_per_fish(detections).scores, [0.8, 0.7])


def test_a_model_with_margins_of_another_form_is_refused_with_the_fix(tmp_path):
    import json

    import onnx

    from fishnb.detect.topdown import METADATA_TOPDOWN, SHIPPED_KEYPOINT_MODEL, load_keypoint_model
    from fishnb.errors import FishnbInputError

    model = onnx.load(str(SHIPPED_KEYPOINT_MODEL))
    entry = next(e for e in model.metadata_props if e.key == METADATA_TOPDOWN)
    settings = json.loads(entry.value)
    for margins in ({"x1": [0.0, 0.03, 0.7], "y1": [0.0, 0.04, 1.6], "x2": [0.0, 0.03, 1.1], "y2": [0.0, 0.05, 4.4]},  # an older form
                    dict(TRUE_MARGINS, px=float("nan")), dict(TRUE_MARGINS, dorsal=[0.1] * 4)):
        entry.value = json.dumps({**settings, "box_margins": margins})
        path = tmp_path / "old.onnx"
        onnx.save(model, str(path))
        with pytest.raises(FishnbInputError, match="old.onnx.*python -m fishnb.train.boxes"):
            load_keypoint_model(path)


@pytest.mark.parametrize("field, value", [("quality_weights", [2.0, 1.0]), ("quality_weights", [2.0, 0.0, 1.0]), ("quality_weights", "2,1,1"),
                                          ("max_reprojection_px", -1.0), ("max_reprojection_px", float("nan")), ("max_reprojection_px", True),
                                          ("sd_scale", 0.0)])
def test_a_model_with_an_invalid_operating_point_is_refused(tmp_path, field, value):
    import json

    import onnx

    from fishnb.detect.topdown import METADATA_TOPDOWN, SHIPPED_KEYPOINT_MODEL, load_keypoint_model
    from fishnb.errors import FishnbInputError

    model = onnx.load(str(SHIPPED_KEYPOINT_MODEL))
    entry = next(e for e in model.metadata_props if e.key == METADATA_TOPDOWN)
    entry.value = json.dumps({**json.loads(entry.value), field: value})
    path = tmp_path / "odd.onnx"
    onnx.save(model, str(path))
    with pytest.raises(FishnbInputError, match=f"odd.onnx.*{field}"):
        load_keypoint_model(path)


def test_the_shipped_model_carries_its_operating_point():
    from fishnb.detect.topdown import load_keypoint_model

    model = load_keypoint_model()
    assert model.quality_weights is not None and len(model.quality_weights) == 3 and model.quality_weights[1] == 1.0
    assert 1.0 < model.max_reprojection_px < 20.0
