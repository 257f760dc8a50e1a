import numpy as np
import pandas as pd
import pytest

from fishnb.detect.decode import Detections
from fishnb.detect.oracle import OracleDetector
from fishnb.errors import FishnbInputError
from fishnb.evaluate import annotate, read_truth, summary
from fishnb.formats.rig_file import load_rig
from fishnb.stereo.config import PipelineConfig
from fishnb.stereo.filters import MeasurementFilters, drop_reasons
from fishnb.stereo.matching import global_assignment, greedy_assignment, keypoint_cost, match, matching_costs, size_cost
from fishnb.stereo.pipeline import keypoint_curves
from fishnb.stereo.refine import band_mask, band_mask_naive, refine_keypoint, refine_keypoints, to_gray
from fishnb.stereo.run import find_pairs, measure_pairs, read_pair_images
from fishnb.synth.keypoints import random_fish_in_view
from tests.geometry_cases import rig_from_seed
from tests.stereo_cases import small_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return small_dataset(tmp_path_factory.mktemp("wbg"), "wBG", seed=3)


def _detections(rig, points, side):
    """Perfect detections of 3D keypoints: boxes around the keypoints (+10 %), all 'high'."""
    uv_left, uv_right, _, _ = (np.asarray(a) for a in rig.project(points))
    uv = uv_left if side == "left" else uv_right
    low, high = uv.min(axis=1), uv.max(axis=1)
    pad = 0.1 * (high - low) + 2
    boxes = np.concatenate([low - pad, high + pad], axis=1)
    n = len(points)
    return Detections(boxes, np.ones(n), np.zeros(n, int), uv, np.ones((n, 5)), np.tile([0.0, 0.0, 1.0], (n, 1)))


FIELDS = ("boxes_px", "scores", "classes", "keypoints_px", "keypoint_conf", "quality_prob")


def _subset(detections, index):
    """Some detections, in the given order (copies)."""
    return Detections(*(np.array(getattr(detections, f))[index] for f in FIELDS))


def _stacked(first, second):
    return Detections(*(np.concatenate([getattr(first, f), getattr(second, f)]) for f in FIELDS))


def test_cost_terms_follow_the_paper():
    boxes_l = np.array([[0.0, 0.0, 100.0, 40.0]])
    boxes_r = np.array([[10.0, 5.0, 90.0, 55.0]])  # w 80 vs 100, h 50 vs 40
    expected_size = 0.5 * (20 / 90 + 10 / 45)
    assert size_cost(boxes_l, boxes_r)[0, 0] == pytest.approx(expected_size)
    kp_l = np.array([[[0.0, 0.0], [10, 0], [20, 0], [30, 0], [40, 0]]])
    kp_r = kp_l + np.array([5.0, 7.0])  # same pattern, shifted: Lk = 0
    assert keypoint_cost(boxes_l, kp_l, boxes_r, kp_r)[0, 0] == pytest.approx(0.0)
    kp_r2 = kp_l.copy()
    kp_r2[0, 0] += [9.0, 0.0]  # mouth moved: centred differences 9*0.8 once and 9*0.2 four times
    assert keypoint_cost(boxes_l, kp_l, boxes_r, kp_r2)[0, 0] == pytest.approx((7.2 + 4 * 1.8) / (0.5 * (100 + 80 + 40 + 50)))


def test_greedy_assignment_takes_the_cheapest_pairs_first():
    cost = np.array([[0.1, 0.2, np.inf], [0.15, 0.9, 0.5], [np.inf, np.inf, np.inf]])
    left, right = greedy_assignment(cost)
    assert list(zip(left, right)) == [(0, 0), (1, 2)]
    assert len(greedy_assignment(cost, max_cost=0.12)[0]) == 1


def _cheapest_first(cost, max_cost):
    """The greedy assignment spelled out: walk the pairs cheapest first (stable), stop at the first cost not allowed."""
    order = np.argsort(cost, axis=None, kind="stable")
    used_rows, used_cols, pairs = set(), set(), []
    for i, j in zip(*np.unravel_index(order, cost.shape)):
        if not np.isfinite(cost[i, j]) or cost[i, j] > max_cost:
            break
        if i not in used_rows and j not in used_cols:
            used_rows.add(i)
            used_cols.add(j)
            pairs.append((i, j))
    return pairs


@pytest.mark.parametrize("seed", range(4))
def test_greedy_assignment_in_rounds_is_the_cheapest_first_walk(seed):
    """Ties (costs on a coarse grid), infinities, NaN and -inf, every shape and cap."""
    rng = np.random.default_rng(seed)
    for trial in range(150):
        rows, cols = rng.integers(0, 8, 2)
        cost = rng.integers(0, 5, (rows, cols)) / 4 if trial % 2 else rng.random((rows, cols))
        cost[rng.random(cost.shape) < 0.2] = np.inf
        cost[rng.random(cost.shape) < 0.05] = np.nan
        cost[rng.random(cost.shape) < 0.02] = -np.inf
        max_cost = (np.inf, 0.5, 0.9)[trial % 3]
        assert list(zip(*greedy_assignment(cost, max_cost))) == _cheapest_first(cost, max_cost)


def test_perfect_detections_match_correctly_and_the_cap_rejects_far_pairs():
    rig = rig_from_seed(5)
    points, _ = random_fish_in_view(rig, np.random.default_rng(1), 25)
    left, right = _detections(rig, points, "left"), _detections(rig, points, "right")
    order = np.random.default_rng(2).permutation(25)
    right = _subset(right, order)
    matches = match(rig, left, right)
    assert len(matches.left) == 25
    assert np.array_equal(order[matches.right], matches.left)
    # Box centres are not projections of one 3D point, so they sit a few px off the curves.
    assert matches.epipolar_px.max() < 10.0
    # A right detection moved 200 px off every epipolar curve cannot be matched.
    shifted = Detections(right.boxes_px + [0, 200, 0, 200], right.scores, right.classes, right.keypoints_px + [0, 200], right.keypoint_conf, right.quality_prob)
    costs = matching_costs(rig, left, shifted)
    far = costs.epipolar_px >= 150
    assert np.all(np.isinf(costs.total[far])) and far.any()


def test_global_assignment_finds_the_most_pairs_then_the_cheapest():
    cost = np.array([[0.1, 0.2], [0.15, np.inf]])
    assert list(zip(*greedy_assignment(cost))) == [(0, 0)]  # the cheapest pair first leaves row 1 without a partner
    assert list(zip(*global_assignment(cost))) == [(0, 1), (1, 0)]
    assert list(zip(*global_assignment(cost, max_cost=0.12))) == [(0, 0)]
    square = np.array([[0.1, 0.3], [0.2, 0.5]])  # both pairings have two pairs: 0.1 + 0.5 > 0.3 + 0.2
    assert list(zip(*global_assignment(square))) == [(0, 1), (1, 0)]
    assert len(global_assignment(np.full((3, 2), np.inf))[0]) == 0 and len(global_assignment(np.zeros((0, 4)))[0]) == 0


def test_keypoint_matching_rejects_a_stranger_that_the_paper_accepts():
    """A fish seen only in the left image, and in the right a stranger 60 px off its epipolar curves (within the 150 px cap)."""
    rig = rig_from_seed(5)
    points, _ = random_fish_in_view(rig, np.random.default_rng(1), 2)
    left, right = _detections(rig, points, "left"), _detections(rig, points, "right")
    shifted = Detections(right.boxes_px + [0, 60, 0, 60], right.scores, right.classes, right.keypoints_px + [0, 60], right.keypoint_conf, right.quality_prob)
    right = _subset(_stacked(right, shifted), [1, 2])  # fish 1, then fish 0 moved 60 px down
    paper = match(rig, left, right, PipelineConfig(matching="paper"))
    assert sorted(zip(paper.left, paper.right)) == [(0, 1), (1, 0)]  # fish 0 takes the stranger
    assert 20 < paper.epipolar_px[np.argmax(paper.left == 0)] < 150
    matches = match(rig, left, right, PipelineConfig())
    assert list(zip(matches.left, matches.right)) == [(1, 0)]
    costs = matching_costs(rig, left, right, PipelineConfig())
    assert costs.keypoint_epipolar_px[0, 1] == pytest.approx(60, abs=5) and np.isinf(costs.total[0, 1])


def test_keypoint_matching_handles_missing_keypoints():
    rig = rig_from_seed(5)
    points, _ = random_fish_in_view(rig, np.random.default_rng(1), 25)
    left, right = (_subset(_detections(rig, points, side), slice(None)) for side in ("left", "right"))  # writable copies
    rng = np.random.default_rng(3)
    for detections in (left, right):
        detections.keypoints_px[rng.random(detections.keypoints_px.shape[:2]) < 0.3] = np.nan
    left.keypoints_px[0] = np.nan  # no keypoint at all: the box centre stands in
    right.keypoints_px[1, 1:] = np.nan  # one keypoint: no pattern (Lk), still an epipolar distance
    order = rng.permutation(25)
    right = _subset(right, order)
    matches = match(rig, left, right, PipelineConfig())
    assert len(matches.left) == 25 and np.array_equal(order[matches.right], matches.left)
    assert np.all(np.isfinite(matches.cost))
    assert np.isnan(matches.keypoint_epipolar_px[matches.left == 0]).all() and np.nanmax(matches.keypoint_epipolar_px) < 1.0
    # Lk over the shared keypoints, scaled to all five: the paper's value on the pattern without the missing ones.
    boxes = np.array([[0.0, 0.0, 100.0, 40.0]])
    pattern = np.array([[[0.0, 0.0], [10, 0], [20, 0], [30, 0], [40, 0]]])
    moved = pattern.copy()
    moved[0, 0] += [8.0, 0.0]
    moved[0, 4] = np.nan
    expected = 5 / 4 * (6.0 + 3 * 2.0) / 140.0  # centred on the four shared keypoints: 8 * 3/4 once, 8/4 three times
    assert keypoint_cost(boxes, pattern, boxes, moved)[0, 0] == pytest.approx(expected)
    assert np.isnan(keypoint_cost(boxes, pattern, boxes, np.where(np.arange(5)[None, :, None] > 0, np.nan, pattern))[0, 0])


def test_unknown_matching_is_refused():
    rig = rig_from_seed(5)
    points, _ = random_fish_in_view(rig, np.random.default_rng(1), 2)
    with pytest.raises(ValueError, match="matching must be one of"):
        matching_costs(rig, _detections(rig, points, "left"), _detections(rig, points, "right"), PipelineConfig(matching="greedy"))


def test_refinement_recovers_a_known_shift_to_subpixel():
    rng = np.random.default_rng(0)
    import cv2

    base = cv2.GaussianBlur(rng.uniform(0, 255, (300, 400)).astype(np.float32), (0, 0), 2.0)
    shift = np.array([-40.3, 2.6])
    right = cv2.warpAffine(base, np.float32([[1, 0, shift[0]], [0, 1, shift[1]]]), (400, 300), flags=cv2.INTER_CUBIC)
    uv_left = np.array([200.2, 150.7])
    truth = uv_left + shift
    curve = np.stack([np.linspace(truth[0] - 150, truth[0] + 150, 40), np.full(40, truth[1] + 1.0)], 1)
    uv, ok, score = refine_keypoint(base, right, uv_left, truth + [6.0, -5.0], curve, np.ones(40, bool), PipelineConfig())
    assert ok and score > 0.95
    assert np.abs(uv - truth).max() < 0.15
    # The band excludes the true position when the curve runs 8 px away.
    far = curve + [0.0, 7.0]
    uv_far, ok_far, _ = refine_keypoint(base, right, uv_left, truth + [6.0, -5.0], far, np.ones(40, bool), PipelineConfig())
    assert ok_far and np.abs(uv_far - truth).max() > 1.0


def test_fast_band_mask_gives_identical_refinement_to_the_naive_reference(dataset):
    rig = load_rig(dataset / "rig.json")
    truth = read_truth(dataset / "truth.csv")
    pair = find_pairs(dataset)[0]
    image_left, image_right = read_pair_images(pair, rig)
    left, right = OracleDetector(truth, 2.0)(pair.name)
    config = PipelineConfig(template_refinement=True, curve_search=False)  # the band search, which the masks serve
    matches = match(rig, left, right, config)
    uv_left, uv_right = left.keypoints_px[matches.left], right.keypoints_px[matches.right]
    curves, valid = keypoint_curves(rig, uv_left, config)
    gray = to_gray(image_left), to_gray(image_right)
    fast = refine_keypoints(*gray, uv_left, uv_right, curves, valid, config, band_mask)
    naive = refine_keypoints(*gray, uv_left, uv_right, curves, valid, config, band_mask_naive)
    assert fast.refined.sum() > 10
    np.testing.assert_array_equal(fast.uv_right, naive.uv_right)
    np.testing.assert_array_equal(fast.refined, naive.refined)


def test_filters_give_reasons():
    config = PipelineConfig(quality_filter=True, direction_filter=True).filters
    reasons = drop_reasons(
        np.array(["high", "medium", "high", "high"]), np.array(["high", "high", "high", "high"]),
        np.array([2.0, 2.0, 1.2, 2.0]), np.array([2.0, 2.0, 2.0, 2.0]), np.array([80.0, 80.0, 80.0, 30.0]),
        np.array([True, True, True, True]), config,
    )
    assert reasons[0] == ""
    assert reasons[1].startswith("Qu: quality medium/high")
    assert reasons[2] == "Di: box aspect 1.20 < 1.5"
    assert reasons[3] == "Di: body 30 deg from the optical axis < 45"
    off = drop_reasons(np.array(["low"]), np.array(["low"]), np.array([1.0]), np.array([1.0]), np.array([10.0]), np.array([True]), PipelineConfig(quality_filter=False, direction_filter=False).filters)
    assert off == [""]
    strict = drop_reasons(np.array(["high"] * 2), np.array(["high"] * 2), np.full(2, 2.0), np.full(2, 2.0), np.full(2, 80.0), np.ones(2, bool), PipelineConfig(max_reprojection_px=10.0).filters, np.array([3.0, 25.0]))
    assert strict[0] == "" and strict[1].startswith("reprojection 25.0 px > 10 px")
    medium = drop_reasons(np.array(["medium", "low"]), np.array(["high", "high"]), np.full(2, 2.0), np.full(2, 2.0), np.full(2, 80.0), np.ones(2, bool), MeasurementFilters(min_quality="medium"))
    assert medium == ["", "Qu: quality low/high (left/right), keeping medium/high"]


def test_missing_values_pass_the_test_they_feed_whatever_the_side():
    """A NaN aspect, angle or reprojection error, or an unknown quality, is not judged; the order of left and right does not matter."""
    nan = np.nan
    reasons = drop_reasons(
        np.array(["high", "high", "low", "unknown"], dtype=object), np.array(["high", "high", "high", "high"], dtype=object),
        np.array([nan, 2.0, 1.0, 1.2]), np.array([2.0, nan, 2.0, nan]), np.array([80.0, 80.0, 10.0, nan]),
        np.array([True, True, False, True]), PipelineConfig(max_reprojection_px=5.0).filters, np.array([1.0, 1.0, 9.0, nan]),
    )
    assert reasons[0] == "" and reasons[1] == ""
    assert reasons[2] == ("no length: the mouth or caudal-fin rays do not meet in the water; Qu: quality low/high (left/right), keeping high; "
                          "Di: box aspect 1.00 < 1.5; Di: body 10 deg from the optical axis < 45; reprojection 9.0 px > 5 px: the keypoints do not meet in 3D")
    assert reasons[3] == "Di: box aspect 1.20 < 1.5"
    assert drop_reasons(np.array([]), np.array([]), np.array([]), np.array([]), np.array([]), np.array([], bool), PipelineConfig().filters) == []


def test_pipeline_and_growth_tables_filter_the_same_rows():
    """One filter definition: the pipeline's reasons and the growth table's filter keep exactly the same rows."""
    from fishnb.growth import apply_filters

    rng = np.random.default_rng(3)
    n = 200
    rows = pd.DataFrame({
        "quality_left": rng.choice(["low", "medium", "high", "unknown", ""], n), "quality_right": rng.choice(["low", "medium", "high"], n),
        "box_aspect_left": np.where(rng.random(n) < 0.2, np.nan, rng.uniform(0.5, 3.0, n)), "box_aspect_right": rng.uniform(0.5, 3.0, n),
        "direction_angle_deg": np.where(rng.random(n) < 0.2, np.nan, rng.uniform(0.0, 90.0, n)), "reprojection_px": rng.uniform(0.0, 20.0, n),
        "measured": True,
    })
    for filters in (MeasurementFilters(), MeasurementFilters(min_quality="medium", max_reprojection_px=8.0), MeasurementFilters(None, None, None)):
        reasons = drop_reasons(*(rows[c].to_numpy() for c in ("quality_left", "quality_right", "box_aspect_left", "box_aspect_right", "direction_angle_deg")),
                               np.ones(n, bool), filters, rows["reprojection_px"].to_numpy())
        kept, removed = apply_filters(rows, filters)
        assert list(kept.index) == [k for k in range(n) if reasons[k] == ""]
        assert sum(removed.values()) == n - len(kept) and set(removed) <= {"quality", "box_aspect", "direction", "reprojection"}


def test_oracle_pipeline_measures_lengths_close_to_the_truth(dataset):
    rig = load_rig(dataset / "rig.json")
    truth = read_truth(dataset / "truth.csv")
    rows = measure_pairs(rig, find_pairs(dataset), OracleDetector(truth, 0.0), config=PipelineConfig(quality_filter=False, direction_filter=False), progress=False)
    result = summary(annotate(rows, truth))
    assert result["n_measured"] >= 8 and result["bad_match_pct"] <= 10.0
    good = annotate(rows, truth).query("good_match")
    # Noise-free keypoints triangulate exactly.
    assert np.abs(good["length_mm"] - good["true_length_mm"]).max() < 1e-3
    for column in ("pair", "session", "frame", "fish", "length_mm", "status", "reason", "quality_left", "box_aspect_left", "direction_angle_deg", "reprojection_px", "mouth_x", "caudal_fin_z"):
        assert column in rows


def test_measure_writes_as_it_goes_and_resumes(dataset, tmp_path):
    rig = load_rig(dataset / "rig.json")
    detector = OracleDetector(read_truth(dataset / "truth.csv"), 1.0)
    pairs = find_pairs(dataset)
    out = tmp_path / "m.csv"
    first = measure_pairs(rig, pairs[:1], detector, out, progress=False)
    assert set(first["pair"]) == {pairs[0].name}
    calls = []
    counting = lambda name, *a, **options: calls.append(name) or detector(name, *a, **options)
    everything = measure_pairs(rig, pairs, counting, out, progress=False)
    assert calls == [p.name for p in pairs[1:]]
    assert sorted(set(everything["pair"])) == sorted(p.name for p in pairs)
    assert not everything.duplicated("fish").any()


def test_bad_pair_folders_are_reported(dataset, tmp_path):
    with pytest.raises(FishnbInputError, match="images/left and images/right"):
        find_pairs(tmp_path)
    (tmp_path / "left").mkdir()
    (tmp_path / "right").mkdir()
    (tmp_path / "left" / "a.png").write_bytes(b"not an image")
    with pytest.raises(FishnbInputError, match="without a partner"):
        find_pairs(tmp_path)
    (tmp_path / "right" / "a.png").write_bytes(b"not an image")
    with pytest.raises(FishnbInputError, match="not a readable image"):
        read_pair_images(find_pairs(tmp_path)[0], load_rig(dataset / "rig.json"))
    import shutil

    shutil.copy(find_pairs(dataset)[0].left, tmp_path / "left" / "a.png")
    shutil.copy(find_pairs(dataset)[0].left, tmp_path / "right" / "a.png")
    with pytest.raises(FishnbInputError, match="rig's left camera is 2448x2048"):
        from fishnb.synth.rig import paper_rig

        read_pair_images(find_pairs(tmp_path)[0], paper_rig())


def test_evaluation_flags_bad_matches():
    truth = pd.DataFrame({
        "pair": "p", "fish": ["a", "b"], "keypoint": "mouth", "length_mm": [40.0, 60.0],
        "quality_left": "high", "quality_right": "high",
        "x1_left": [0.0, 200.0], "y1_left": 0.0, "x2_left": [100.0, 300.0], "y2_left": 50.0,
        "x1_right": [10.0, 210.0], "y1_right": 0.0, "x2_right": [110.0, 310.0], "y2_right": 50.0,
    })
    rows = pd.DataFrame({
        "pair": "p", "status": "measured", "length_mm": [41.0, 59.0, 50.0],
        "x1_left": [0.0, 200.0, 0.0], "y1_left": 0.0, "x2_left": [100.0, 300.0, 100.0], "y2_left": 50.0,
        "x1_right": [10.0, 210.0, 210.0], "y1_right": 0.0, "x2_right": [110.0, 310.0, 310.0], "y2_right": 50.0,
    })
    annotated = annotate(rows, truth)
    # Each ground-truth fish takes one prediction: the third maps to nothing on the left.
    assert annotated["good_match"].tolist() == [True, True, False]
    result = summary(annotated)
    assert result["bad_match_pct"] == pytest.approx(100 / 3)
    assert result["rmse_mm"] == pytest.approx(1.0)
