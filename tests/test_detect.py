"""fishnb.detect: letterbox, decoding, NMS, metadata checks and the detection table, against known truth."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fishnb.detect import Letterbox, detect, detection_columns, load_detector
from fishnb.detect.decode import decode_batch, non_max_suppression
from fishnb.detect.letterbox import PAD_VALUE, letterbox_blob, to_blob
from fishnb.detect.model import SHIPPED_MODEL
from fishnb.errors import FishnbInputError
from fishnb.keypoints import KEYPOINTS, QUALITY_CLASSES
from tests.detect_cases import anchor_rows, constant_model, fish_truth

SAMPLE = Path(__file__).parents[1] / "data" / "sample"
# Bounds for the shipped model on the sample pairs, below its held-out numbers (data/models/*.md).
SAMPLE_MIN_RECALL = 0.35
SAMPLE_MAX_MEDIAN_ERROR_PX = 80.0


def test_letterbox_of_the_paper_camera():
    box = Letterbox.fit((2448, 2048), (1024, 1024))
    assert box.resized_size == (1024, 857)  # 2048 * 1024 / 2448 = 856.7
    assert (box.pad_x, box.pad_y) == (0, 83)  # 167 rows of padding: 83 above, 84 below
    assert box.gain_x == pytest.approx(1024 / 2448) and box.gain_y == pytest.approx(857 / 2048)


@pytest.mark.parametrize("size", [(2448, 2048), (640, 480), (333, 777), (1024, 1024), (100, 3000)])
def test_letterbox_round_trip_and_centres(size, rng):
    box = Letterbox.fit(size, (1024, 1024))
    uv = rng.uniform(-0.5, np.array(size) - 0.5, (50, 2))
    np.testing.assert_allclose(box.to_image_px(box.to_input(uv)), uv, atol=1e-9)
    # The image corners (pixel edges) land on the edges of the resized area.
    corners = box.to_input(np.array([[-0.5, -0.5], [size[0] - 0.5, size[1] - 0.5]]))
    np.testing.assert_allclose(corners, [[box.pad_x, box.pad_y], np.array([box.pad_x, box.pad_y]) + box.resized_size], atol=1e-9)


def test_blob_is_rgb_nchw_in_unit_range():
    image = np.zeros((4, 6, 3), np.uint8)
    image[..., 0], image[..., 2] = 255, 51  # blue 255, red 51 in OpenCV's BGR order
    blob = to_blob([image, image])
    assert blob.shape == (2, 3, 4, 6) and blob.dtype == np.float32 and blob.flags["C_CONTIGUOUS"]
    np.testing.assert_allclose(blob[:, 0], 0.2)  # red first
    np.testing.assert_allclose(blob[:, 2], 1.0)
    padded = Letterbox.fit((6, 4), (8, 8)).apply(image)
    assert (padded[0] == PAD_VALUE).all() and (padded[-1] == PAD_VALUE).all()


@pytest.mark.parametrize("size, stride", [((2448, 2048), 32), ((2448, 2048), None), ((1224, 1024), 32), ((333, 777), 32), ((1024, 864), 32)])
def test_letterbox_into_a_reused_buffer_is_the_resize_pasted_on_grey(size, stride, rng):
    """One resize straight into the canvas, only the border painted: the same pixels as resizing, then pasting."""
    import cv2

    image = rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
    box = Letterbox.fit(size, (1024, 1024), stride)
    expected = np.full((box.input_size[1], box.input_size[0], 3), PAD_VALUE, np.uint8)
    resized = image if box.resized_size == size else cv2.resize(image, box.resized_size, interpolation=cv2.INTER_LINEAR)
    expected[box.pad_y : box.pad_y + resized.shape[0], box.pad_x : box.pad_x + resized.shape[1]] = resized
    buffer = np.zeros_like(expected)  # stale content must not survive
    np.testing.assert_array_equal(box.apply(image, buffer), expected)
    np.testing.assert_array_equal(box.apply(image), expected)
    blob = letterbox_blob([image, image[::-1].copy()], [box, box])
    np.testing.assert_array_equal(blob, to_blob([expected, box.apply(image[::-1].copy())]))
    # to_blob is RGB / 255 in float32, channels first, exactly
    np.testing.assert_array_equal(blob[0], expected[..., ::-1].transpose(2, 0, 1).astype(np.float32) / np.float32(255))


def test_tables_of_one_call_are_those_of_image_by_image_calls(onnx_model):
    path, _ = onnx_model
    model = load_detector(path)
    images = [np.full((2048, 2448, 3), value, np.uint8) for value in (0, 60, 120)]
    names = ["a", "b", "c"]
    together = detect(model, images, names=names, batch_size=2)
    apart = pd.concat([detect(model, [image], names=[name]) for image, name in zip(images, names)], ignore_index=True)
    pd.testing.assert_frame_equal(together, apart, check_exact=True)


def test_nms_keeps_the_best_of_overlapping_boxes():
    boxes = np.array([[0, 0, 100, 50], [2, 1, 101, 52], [300, 300, 350, 330], [0, 0, 100, 50]], float)
    scores = np.array([0.6, 0.9, 0.5, 0.8])
    keep = non_max_suppression(boxes, scores, np.zeros(4, int), iou=0.7, max_det=300)
    assert keep.tolist() == [1, 2]
    # Different classes never suppress each other.
    assert sorted(non_max_suppression(boxes, scores, np.array([0, 1, 0, 2]), 0.7, 300).tolist()) == [0, 1, 2, 3]
    assert non_max_suppression(boxes, scores, np.zeros(4, int), 0.7, max_det=1).tolist() == [1]


def test_decode_recovers_fish_at_original_pixels(rng):
    sizes = [(2448, 2048), (1224, 1024)]
    truths = [fish_truth(rng, 12, size) for size in sizes]
    boxes = [Letterbox.fit(size, (1024, 1024)) for size in sizes]
    rows = [anchor_rows(truth, box) for truth, box in zip(truths, boxes)]
    # A weaker duplicate of every fish (suppressed by NMS) and candidates below the score threshold.
    duplicate = rows[0].copy()
    duplicate[:, :2] += 1.0
    duplicate[:, 4] -= 0.3
    faint = rows[0].copy()
    faint[:, 4] = 0.1
    output = np.stack([np.concatenate([rows[0], duplicate, faint]).T, np.concatenate([rows[1], faint, faint]).T]).astype(np.float32)
    found = decode_batch(output, boxes, n_classes=1, n_keypoints=5, conf=0.25, iou=0.7)
    for detections, truth in zip(found, truths):
        order = np.argsort(-truth["scores"])
        assert len(detections) == 12
        np.testing.assert_allclose(detections.boxes_px, truth["boxes"][order], atol=2e-3)
        np.testing.assert_allclose(detections.keypoints_px, truth["keypoints"][order], atol=2e-3)
        np.testing.assert_allclose(detections.keypoint_conf, truth["keypoint_conf"][order], atol=1e-6)
        np.testing.assert_allclose(detections.quality_prob, truth["quality"][order], atol=1e-6)
        assert np.all(np.diff(detections.scores) <= 0)


def test_decode_clips_to_the_image(rng):
    truth = fish_truth(rng, 1, (640, 480))
    truth["boxes"][0] = [-40, 100, 200, 530]
    truth["keypoints"][0, 0] = [-20, 500]
    box = Letterbox.fit((640, 480), (320, 320))
    found = decode_batch(anchor_rows(truth, box).T[None].astype(np.float32), [box], 1, 5)[0]
    np.testing.assert_allclose(found.boxes_px[0], [-0.5, 100, 200, 479.5], atol=1e-3)
    np.testing.assert_allclose(found.keypoints_px[0, 0], [-0.5, 479.5], atol=1e-3)


@pytest.fixture
def onnx_model(tmp_path, rng):
    """A constant model with 8 fish and the (2448, 2048) image it describes."""
    pytest.importorskip("onnx")
    truth = fish_truth(rng, 8)
    path = tmp_path / "constant.onnx"
    constant_model(path, anchor_rows(truth, Letterbox.fit((2448, 2048), (1024, 1024))))
    return path, truth


def test_detection_table_has_the_documented_columns(onnx_model):
    path, truth = onnx_model
    model = load_detector(path)
    assert model.keypoints == KEYPOINTS and model.quality_classes == QUALITY_CLASSES and model.n_channels == 23
    image = np.zeros((2048, 2448, 3), np.uint8)
    table = detect(model, [image, image, image], names=["a_left", "a_right", "b_left"])
    assert list(table.columns) == detection_columns(KEYPOINTS)
    for name in ("mouth_u", "caudal_fin_v", "eye_conf", "p_low", "p_medium", "p_high", "quality", "score"):
        assert name in table.columns
    assert table.groupby("image").size().to_dict() == {"a_left": 8, "a_right": 8, "b_left": 8}
    first = table[table["image"] == "b_left"]
    order = np.argsort(-truth["scores"])
    np.testing.assert_allclose(first[["x1", "y1", "x2", "y2"]].to_numpy(), truth["boxes"][order], atol=2e-3)
    np.testing.assert_allclose(first["mouth_u"], truth["keypoints"][order, 0, 0], atol=2e-3)
    expected = np.asarray(QUALITY_CLASSES)[truth["quality"][order].argmax(axis=1)]
    assert first["quality"].tolist() == expected.tolist()
    np.testing.assert_allclose(first[["p_low", "p_medium", "p_high"]].sum(axis=1), 1.0, atol=1e-6)


def test_detect_reads_files_and_times_its_stages(onnx_model, tmp_path):
    import cv2

    from fishnb.timing import StageTimer

    path, _ = onnx_model
    image_path = tmp_path / "left.png"
    cv2.imwrite(str(image_path), np.full((2048, 2448, 3), 90, np.uint8))
    timer = StageTimer()
    table = detect(load_detector(path), [image_path], timer=timer)
    assert set(table["image"]) == {str(image_path)}
    assert {"read", "preprocess", "network", "postprocess"} <= set(timer.seconds)
    with pytest.raises(FishnbInputError, match="no such image"):
        detect(load_detector(path), [tmp_path / "missing.png"])


def test_fixed_batch_models_are_fed_their_batch(tmp_path, rng):
    pytest.importorskip("onnx")
    truth = fish_truth(rng, 3, (800, 600))
    path = tmp_path / "batch1.onnx"
    constant_model(path, anchor_rows(truth, Letterbox.fit((800, 600), (640, 640))), input_size=640, batch=1)
    model = load_detector(path)
    assert model.fixed_batch == 1 and model.input_size == (640, 640)
    grey, bgra = np.zeros((600, 800), np.uint8), np.zeros((600, 800, 4), np.uint8)
    table = detect(model, [np.zeros((600, 800, 3), np.uint8), grey, bgra], batch_size=2)
    assert len(table) == 9
    with pytest.raises(FishnbInputError, match="uint8 image"):
        detect(model, [np.zeros((600, 800, 3), np.float32)])


def test_models_without_quality_head_are_refused_unless_asked(tmp_path, rng):
    pytest.importorskip("onnx")
    truth = fish_truth(rng, 2)
    path = tmp_path / "plain.onnx"
    constant_model(path, anchor_rows(truth, Letterbox.fit((2448, 2048), (1024, 1024)), with_quality=False), metadata={"fishnb_quality_classes": None})
    with pytest.raises(FishnbInputError, match="no quality head"):
        load_detector(path)
    model = load_detector(path, allow_without_quality=True)
    table = detect(model, [np.zeros((2048, 2448, 3), np.uint8)])
    assert len(table) == 2 and set(table["quality"]) == {"unknown"} and table["p_high"].isna().all()


@pytest.mark.parametrize(
    "metadata, message",
    [
        ({"fishnb_keypoints": json.dumps(["nose", "eye", "fin", "belly", "tail"])}, "predicts keypoints nose"),
        ({"fishnb_keypoints": None}, "names no keypoints"),
        ({"fishnb_keypoints": None, "kpt_names": "{0: ['mouth', 'eye', 'dorsal_fin', 'ventral_fin', 'caudal_fin']}"}, None),
        ({"kpt_shape": "[17, 3]"}, "kpt_shape"),
        ({"names": None}, "no class names"),
    ],
)
def test_metadata_is_checked(tmp_path, rng, metadata, message):
    pytest.importorskip("onnx")
    path = tmp_path / "m.onnx"
    constant_model(path, anchor_rows(fish_truth(rng, 2), Letterbox.fit((2448, 2048), (1024, 1024))), metadata=metadata)
    if message is None:
        assert load_detector(path).keypoints == KEYPOINTS
    else:
        with pytest.raises(FishnbInputError, match=message):
            load_detector(path)


def test_wrong_channel_count_and_missing_files_are_refused(tmp_path, rng):
    pytest.importorskip("onnx")
    rows = anchor_rows(fish_truth(rng, 2), Letterbox.fit((2448, 2048), (1024, 1024)))
    path = tmp_path / "odd.onnx"
    constant_model(path, np.concatenate([rows, rows[:, :2]], axis=1))
    with pytest.raises(FishnbInputError, match="output channels"):
        load_detector(path)
    with pytest.raises(FishnbInputError, match="no such model"):
        load_detector(tmp_path / "none.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(FishnbInputError, match="cannot open"):
        load_detector(tmp_path / "junk.onnx")


def test_cli_writes_the_table(onnx_model, tmp_path, capsys):
    import cv2

    from fishnb.cli import main

    path, _ = onnx_model
    images = [tmp_path / f"{side}.png" for side in ("left", "right")]
    for image in images:
        cv2.imwrite(str(image), np.zeros((2048, 2448, 3), np.uint8))
    out = tmp_path / "det.csv"
    assert main(["detect", "--model", str(path), *map(str, images), "--out", str(out)]) == 0
    table = pd.read_csv(out)
    assert len(table) == 16 and list(table.columns) == detection_columns(KEYPOINTS)
    assert "16 detections in 2 images" in capsys.readouterr().out
    assert main(["detect", "--model", str(tmp_path / "none.onnx"), str(images[0]), "--out", str(tmp_path / "other.csv")]) == 2
    assert "no such model" in capsys.readouterr().err


def test_overlay_figure(onnx_model):
    from fishnb.detect.compare import quality_counts
    from fishnb.plotting import plot_detections, plot_quality_confusion, plot_quality_distribution

    path, _ = onnx_model
    image = np.zeros((2048, 2448, 3), np.uint8)
    table = detect(load_detector(path), [image])
    fig = plot_detections(image, table)
    assert len(fig.axes[0].patches) == len(table)
    counts = quality_counts(table)
    assert counts.to_numpy().sum() == len(table) and set(counts.columns) <= {"low", "medium", "high"}
    assert plot_quality_distribution(counts).axes and plot_quality_confusion(np.eye(3)).axes


def test_matching_and_quality_confusion():
    from fishnb.detect.compare import box_iou, match_boxes, match_labelled, quality_confusion, quality_labels, quality_pairs

    a = np.array([[0, 0, 10, 10], [20, 20, 30, 30]], float)
    b = np.array([[0, 0, 10, 5], [100, 100, 110, 110]], float)
    np.testing.assert_allclose(box_iou(a, b), [[0.5, 0], [0, 0]], atol=1e-9)
    # Detections in score order take the best unclaimed fish: the second detection gets the second fish.
    assert match_boxes(np.array([[0.9, 0.8], [0.2, 0.6]])) == [(0, 0), (1, 1)]
    assert match_boxes(np.array([[0.9, 0.8], [0.2, 0.4]])) == [(0, 0)]
    truth_boxes = np.array([[0, 0, 100, 40], [200, 0, 300, 40], [0, 200, 100, 240]], float)
    rows = []
    for k, (box, quality) in enumerate(zip(truth_boxes[:2], ["low", "high"])):
        row = {"image": "a", "detection": k, "x1": box[0] + 2, "y1": box[1], "x2": box[2] + 2, "y2": box[3], "score": 0.9 - k / 10, "quality": quality}
        row.update({f"{name}_{f}": 5.0 * (f == "u") for name in KEYPOINTS for f in ("u", "v")})
        rows.append(row)
    keypoints = np.zeros((3, 5, 2))
    matched = match_labelled(pd.DataFrame(rows), truth_boxes, np.array([0, 0, 2]), keypoints)
    assert matched["matched"].tolist() == [True, True, False]
    np.testing.assert_allclose(matched.loc[:1, "mouth_error_px"], 5.0)
    table = pd.DataFrame(rows)
    pairs = quality_pairs(table[["x1", "y1", "x2", "y2"]].to_numpy(), table["quality"].to_numpy(), truth_boxes, quality_labels(np.array([0, 0, 2])))
    confusion = quality_confusion(pairs)
    assert confusion.counts.to_numpy().tolist() == [[1, 0, 1], [0, 0, 0], [0, 0, 0]]  # the undetected high fish does not count
    assert confusion.counts.index.name == "ground truth" and confusion.counts.columns.name == "predicted"
    np.testing.assert_allclose(confusion.per_predicted["high"], [1, 0, 0])
    np.testing.assert_allclose(confusion.per_labelled.loc["low"], [0.5, 0, 0.5])
    assert confusion.per_predicted["medium"].isna().all()  # never predicted: no rate, not 0


def test_quality_confusion_maps_by_box_centre_as_the_paper():
    """A loose box around a small fish (IoU 0.08) counts when its centre is within 30 px; a box 31 px off does not."""
    from fishnb.detect.compare import box_iou, quality_confusion, quality_pairs

    truth = np.array([[0, 0, 20, 10], [500, 0, 520, 10]], float)
    detected = np.array([[-20, -15, 40, 25], [531, 0, 551, 10]], float)
    assert box_iou(truth[:1], detected[:1])[0, 0] < 0.1
    pairs = quality_pairs(detected, np.array(["high", "high"]), truth, np.array(["low", "medium"], dtype=object))
    assert pairs.to_dict("list") == {"quality_true": ["low"], "quality_predicted": ["high"]}
    assert quality_confusion(pairs).counts.loc["low", "high"] == 1


@pytest.mark.skipif(not SHIPPED_MODEL.is_file(), reason="no shipped model")
def test_shipped_model_layout():
    model = load_detector()
    assert model.input_size == (1024, 1024) and model.fixed_batch is None
    assert model.keypoints == KEYPOINTS and model.quality_classes == QUALITY_CLASSES
    assert model.session.get_outputs()[0].shape[1] == 23


# The full-size scenes, as the model was trained on (the sample's "sessions" set is rendered at half size).
SAMPLE_SETS = [SAMPLE / scene for scene in ("noBG", "wBG") if (SAMPLE / scene / "images" / "left").is_dir()]


@pytest.mark.skipif(not (SHIPPED_MODEL.is_file() and SAMPLE_SETS), reason="no shipped model or no sample data")
def test_shipped_model_finds_the_sample_fish():
    """Known truth: the sample's labels.  Loose bounds (a few images); the held-out numbers are in the model's summary."""
    from fishnb.detect.compare import match_dataset

    images = [sorted((d / "images" / side).glob("*"))[0] for d in SAMPLE_SETS for side in ("left", "right")]
    table = detect(load_detector(), images)
    matched = pd.concat([match_dataset(table, d, images) for d in SAMPLE_SETS], ignore_index=True)
    clear = matched[matched["quality_true"].isin(["high", "medium"])]
    assert clear["matched"].mean() >= SAMPLE_MIN_RECALL
    high = matched[matched["quality_true"] == "high"]
    errors = high[[f"{name}_error_px" for name in KEYPOINTS]].to_numpy().ravel()
    assert np.nanmedian(errors) <= SAMPLE_MAX_MEDIAN_ERROR_PX
