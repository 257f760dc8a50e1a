"""fishnb.train.dataset: labels, crops at the inference scale (no torch needed)."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from fishnb.detect import Letterbox
from fishnb.errors import FishnbInputError
from fishnb.train.dataset import LabelledImage, crop_item, prepare_crops, read_dataset, read_label_file, yolo_pose_lines
from fishnb.synth.labels import write_labels
from tests.train_cases import toy_dataset

SAMPLE = Path(__file__).parents[1] / "data" / "sample" / "noBG"


def _item(boxes, keypoints, size=(1000, 800), visibility=None, quality=None) -> LabelledImage:
    boxes, keypoints = np.asarray(boxes, float), np.asarray(keypoints, float)
    n = len(boxes)
    visibility = np.full((n, 5), 2) if visibility is None else np.asarray(visibility)
    quality = np.full(n, 2) if quality is None else np.asarray(quality)
    return LabelledImage(Path("x.png"), size, boxes, keypoints, visibility, quality)


def test_label_lines_round_trip(tmp_path, rng):
    keypoints = rng.uniform(10, 700, (3, 5, 2))
    boxes = np.concatenate([keypoints.min(axis=1) - 3, keypoints.max(axis=1) + 3], axis=1)
    item = _item(boxes, keypoints, visibility=[[2, 2, 1, 2, 2]] * 3, quality=[0, 1, 2])
    path = tmp_path / "a.txt"
    write_labels(path, yolo_pose_lines(item), [(q, f"fish{i}") for i, q in enumerate(item.quality)])
    back = read_label_file(path, item.size)
    np.testing.assert_allclose(back.boxes_px, boxes, atol=1e-3)
    np.testing.assert_allclose(back.keypoints_px, keypoints, atol=1e-3)
    assert back.visibility.tolist() == item.visibility.tolist() and back.quality.tolist() == [0, 1, 2]


def test_labels_use_the_corner_convention(tmp_path):
    # A box over the whole image, mouth at the centre of the top-left pixel.
    item = _item([[-0.5, -0.5, 999.5, 799.5]], [[[0, 0], [10, 10], [20, 20], [30, 30], [40, 40]]])
    values = [float(v) for v in yolo_pose_lines(item)[0].split()]
    assert values[1:5] == [0.5, 0.5, 1.0, 1.0]
    assert values[5:7] == pytest.approx([0.5 / 1000, 0.5 / 800])


def test_bad_label_files_name_the_line(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text("0 0.5 0.5 0.1 0.1\n")
    with pytest.raises(FishnbInputError, match="line 1: 5 columns"):
        read_label_file(path, (100, 100))
    write_labels(path, ["0 " + " ".join(["0.5"] * 19)], [(7, "fish0")])
    with pytest.raises(FishnbInputError, match="quality index"):
        read_label_file(path, (100, 100))
    with pytest.raises(FishnbInputError, match="no images"):
        read_dataset(tmp_path)


def test_keypoints_outside_the_image_stay_unlabelled(tmp_path):
    item = _item([[0, 0, 50, 50]], [[[1, 1], [2, 2], [3, 3], [4, 4], [5, 5]]], size=(100, 100), visibility=[[2, 1, 0, 2, 2]])
    path = tmp_path / "a.txt"
    write_labels(path, yolo_pose_lines(item), [(2, "fish0")])
    back = read_label_file(path, (100, 100))
    assert back.visibility.tolist() == [[2, 1, 0, 2, 2]] and np.isnan(back.keypoints_px[0, 2]).all()


def test_crop_keeps_fish_at_the_inference_scale():
    box = Letterbox.fit((2448, 2048), (1024, 1024))
    keypoints = np.array([[[1000, 900], [1010, 905], [1050, 880], [1060, 920], [1100, 900]]], float)
    item = _item([[990, 870, 1110, 930]], keypoints, size=(2448, 2048))
    crop = crop_item(item, (box.gain_x, box.gain_y), (300, 200, 640, 640))
    expected = (keypoints + 0.5) * [box.gain_x, box.gain_y] - 0.5 - [300, 200]
    np.testing.assert_allclose(crop.keypoints_px, expected)
    assert crop.size == (640, 640) and len(crop) == 1


def test_crop_clips_cut_fish_and_drops_mostly_outside_ones():
    keypoints = np.array([[[5, 50], [20, 50], [40, 40], [40, 60], [95, 50]]] * 2, float)
    keypoints[1] += [0, 400]
    item = _item([[0, 30, 100, 70], [0, 430, 100, 470]], keypoints, size=(400, 600))
    crop = crop_item(item, (1.0, 1.0), (50, 0, 200, 300))  # cuts fish 0 in half, fish 1 lies outside
    assert len(crop) == 1
    np.testing.assert_allclose(crop.boxes_px[0], [-0.5, 30, 50, 70])
    flags = [int(v) for v in yolo_pose_lines(crop)[0].split()[7::3]]
    assert flags == [0, 0, 0, 0, 2]  # only the caudal fin (x = 95 -> 45) is inside the crop


def test_prepare_crops_writes_an_ultralytics_dataset(tmp_path, rng):
    toy = toy_dataset(tmp_path / "toy", rng, pairs=5, size=(640, 480))
    yaml = prepare_crops([toy], tmp_path / "crops", input_size=320, crop_size=160, crops_per_image=2, val_fraction=0.2)
    text = yaml.read_text()
    assert "kpt_shape: [5, 3]" in text and "mouth, eye, dorsal_fin, ventral_fin, caudal_fin" in text
    train = sorted((tmp_path / "crops" / "images" / "train").glob("*.jpg"))
    val = sorted((tmp_path / "crops" / "images" / "val").glob("*.jpg"))
    assert len(train) == 16 and len(val) == 4  # 10 images, 2 of them held out whole, 2 crops each
    assert cv2.imread(str(train[0])).shape == (160, 160, 3)
    for label in (tmp_path / "crops" / "labels" / "train").glob("*.txt"):
        for line in label.read_text().splitlines():
            values = [float(v) for v in line.split()]
            assert len(values) == 20 and all(0 <= v <= 1 for v in values[1:5])


def test_crops_around_fish_hold_a_fish_where_random_ones_may_not(tmp_path, rng):
    """One small fish in a large image: every window around it holds it; random windows mostly miss it."""
    fish = _item([[1500, 1000, 1560, 1030]], [[[1502, 1015], [1510, 1013], [1530, 1005], [1530, 1025], [1558, 1015]]], size=(2000, 1600))
    image = tmp_path / "big.png"
    cv2.imwrite(str(image), np.full((1600, 2000, 3), 80, np.uint8))
    fish = LabelledImage(image, fish.size, fish.boxes_px, fish.keypoints_px, fish.visibility, fish.quality)
    counts = {}
    for around in (True, False):
        prepare_crops([fish], tmp_path / f"crops{around}", input_size=1000, crop_size=100, crops_per_image=20, val=[fish], around_fish=around)
        labels = sorted((tmp_path / f"crops{around}" / "labels" / "train").glob("*.txt"))
        counts[around] = sum(bool(label.read_text().strip()) for label in labels)
        assert len(labels) == 20
    assert counts[True] == 20 and counts[False] < 10  # the fish (30 x 15 px at the scale) lies in 1 % of the scaled image


@pytest.mark.skipif(not (SAMPLE / "images").is_dir(), reason="no sample dataset")
def test_sample_dataset_is_readable():
    items = read_dataset(SAMPLE)
    assert items and all(len(item.quality) == len(item.boxes_px) for item in items)
    assert all(np.all(item.boxes_px[:, 2:] > item.boxes_px[:, :2]) for item in items)
