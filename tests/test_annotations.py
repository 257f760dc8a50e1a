"""Annotation import and export: COCO keypoints, YOLO-pose folders, DeepLabCut CSVs, fishnb datasets, VIAME pre-labels.

Each reader is checked on a hand-written file with known pixels (fishnb's
convention: 0 is the centre of the first pixel), each writer by reading its
file back, and every malformed entry must be refused naming the file, the
entry and the field.  No torch needed.
"""

import csv
import json
import re
import struct
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from fishnb.errors import FishnbInputError
from fishnb.formats import (
    LabelledImage,
    annotation_kind,
    detections_as_images,
    parse_keypoint_map,
    read_annotations,
    read_viame,
    write_coco,
    write_viame_detections,
    write_yolo,
)
from fishnb.keypoints import KEYPOINTS, QUALITY_CLASSES
from fishnb.validate import image_size, read_image
from tests.train_cases import toy_dataset

SAMPLE_IMAGE = Path(__file__).parents[1] / "data" / "sample" / "sessions" / "images" / "left" / "s00_c0000_f00.jpg"


def _image(path: Path, size=(64, 48), grey: bool = False) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    shape = (size[1], size[0]) if grey else (size[1], size[0], 3)
    cv2.imwrite(str(path), np.full(shape, 90, np.uint8))
    return path


def _assert_same(a: list[LabelledImage], b: list[LabelledImage], atol: float = 1e-9, scores: bool = True) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.size == y.size and len(x) == len(y)
        np.testing.assert_allclose(x.boxes_px, y.boxes_px, atol=atol)
        np.testing.assert_allclose(x.keypoints_px, y.keypoints_px, atol=atol)  # NaN where missing, in both
        assert x.visibility.tolist() == y.visibility.tolist() and x.quality.tolist() == y.quality.tolist()
        if scores:
            assert (x.score is None) == (y.score is None)
            if x.score is not None:
                np.testing.assert_allclose(x.score, y.score, atol=atol)


@pytest.fixture
def labelled(tmp_path) -> list[LabelledImage]:
    """Three images: a colour one with two fish (one with a missing and a hidden keypoint, one without quality),
    a greyscale one of another size with one fish, and one without fish."""
    keypoints = np.array([[[10, 20], [14, 18], [25, 12], [24, 28], [40, 21]], [[50, 30], [47, 29], [40, 25], [41, 35], [33, 31]]], float)
    keypoints[0, 2] = np.nan
    first = LabelledImage(_image(tmp_path / "pics" / "a.png"), (64, 48), np.array([[8.0, 10, 42, 30], [30.5, 22, 52, 37.25]]), keypoints,
                          np.array([[2, 2, 0, 1, 2], [2, 2, 2, 2, 2]]), np.array([2, -1]))
    second = LabelledImage(_image(tmp_path / "pics" / "grey.png", (80, 30), grey=True), (80, 30), np.array([[2.0, 3, 70, 25]]),
                           np.array([[[5.5, 12], [9, 11], [30, 5], [31, 20], [66, 13]]]), np.full((1, 5), 2), np.array([0]))
    empty = LabelledImage(_image(tmp_path / "pics" / "empty.jpg"), (64, 48), np.zeros((0, 4)), np.zeros((0, 5, 2)), np.zeros((0, 5), int), np.zeros(0, int))
    return [first, second, empty]


# ---------------------------------------------------------------- COCO


def test_coco_round_trip(tmp_path, labelled):
    (tmp_path / "out").mkdir()
    path = write_coco(labelled, tmp_path / "out" / "labels.json")
    back = read_annotations(path)
    assert back.kind == "coco" and back.has_quality and back.fish == 3 and back.notes == []
    assert [p.resolve() for p in (item.image for item in back.images)] == [item.image.resolve() for item in labelled]
    _assert_same(labelled, back.images)
    document = json.loads(path.read_text())
    first = document["annotations"][0]
    assert first["keypoints"][6:9] == [0.0, 0.0, 0] and first["attributes"] == {"quality": "high"}  # missing: v 0, not a zero position
    assert first["bbox"] == [8.5, 10.5, 34.0, 20.0]  # COCO's corner convention: x + 0.5


def test_cvat_export_layout_with_other_keypoint_names(tmp_path):
    """CVAT's COCO Keypoints export: annotations/*.json beside images/; its names mapped, an extra keypoint left out."""
    _image(tmp_path / "export" / "images" / "frame_000000.jpg", (100, 80))
    coco = {
        "images": [{"id": 5, "file_name": "frame_000000.jpg", "width": 100, "height": 80}],
        "categories": [{"id": 1, "name": "fish", "keypoints": ["Mouth", "eye", "backfin", "ventral fin", "tail", "gill"]}],
        "annotations": [{"id": 9, "image_id": 5, "category_id": 1, "bbox": [],
                         "keypoints": [10.5, 20.5, 2, 0, 0, 0, 30.5, 10.5, 1, 25.5, 30.5, 2, 60.5, 22.5, 2, 18.5, 20.5, 2],
                         "attributes": {"occluded": False, "quality": "Medium"}},
                        {"id": 10, "image_id": 5, "category_id": 2, "bbox": [0, 0, 5, 5]}],
    }
    path = tmp_path / "export" / "annotations" / "person_keypoints_default.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(coco))
    with pytest.raises(FishnbInputError, match="no keypoint for fishnb's caudal_fin"):
        read_annotations(path)
    back = read_annotations(path, parse_keypoint_map("dorsal_fin=backfin,caudal_fin=tail"))
    item = back.images[0]
    assert item.image == tmp_path / "export" / "images" / "frame_000000.jpg" and item.size == (100, 80)
    np.testing.assert_allclose(item.keypoints_px[0], [[10, 20], [np.nan, np.nan], [30, 10], [25, 30], [60, 22]])
    assert item.visibility.tolist() == [[2, 0, 1, 2, 2]] and item.quality.tolist() == [1]
    # no box: one drawn around the keypoints, 10 % of their extent's diagonal beyond them
    margin = 0.1 * np.hypot(50, 20)
    np.testing.assert_allclose(item.boxes_px[0], [10 - margin, 10 - margin, 60 + margin, 30 + margin])
    assert any("gill" in note for note in back.notes) and any("categories without keypoints" in note for note in back.notes)
    assert any("no box" in note for note in back.notes)


def test_cvat_subset_folders(tmp_path):
    """CVAT's current export, images/<subset>/: the subset the JSON's name ends with first, else the one folder that holds the image."""
    export = tmp_path / "export"
    _image(export / "images" / "default" / "frame_000000.jpg", (100, 80))
    _image(export / "images" / "train" / "a.jpg")
    _image(export / "images" / "val" / "a.jpg", (80, 30))
    (export / "annotations").mkdir()

    def coco(name: str, file_name: str) -> Path:
        path = export / "annotations" / name
        path.write_text(json.dumps({"images": [{"id": 1, "file_name": file_name}], "annotations": [],
                                    "categories": [{"id": 1, "keypoints": list(KEYPOINTS)}]}))
        return path

    item = read_annotations(coco("person_keypoints_default.json", "frame_000000.jpg")).images[0]
    assert item.image == export / "images" / "default" / "frame_000000.jpg" and item.size == (100, 80)
    assert read_annotations(coco("person_keypoints_val.json", "a.jpg")).images[0].size == (80, 30)
    with pytest.raises(FishnbInputError, match=r"labels\.json, image 1 \(id 1\), field 'file_name': image 'a.jpg' is in 2 folders .* --images DIR"):
        read_annotations(coco("labels.json", "a.jpg"))
    assert read_annotations(coco("labels.json", "a.jpg"), images=export / "images" / "train").images[0].size == (64, 48)


def test_coco_images_found_with_images_option(tmp_path):
    _image(tmp_path / "elsewhere" / "a.jpg")
    path = tmp_path / "labels.json"
    path.write_text(json.dumps({"images": [{"id": 1, "file_name": "/data/upload/a.jpg"}], "annotations": [],
                                "categories": [{"id": 1, "keypoints": list(KEYPOINTS)}]}))
    with pytest.raises(FishnbInputError, match=r"image 1 \(id 1\), field 'file_name': image '/data/upload/a.jpg' not found .* --images DIR"):
        read_annotations(path)
    item = read_annotations(path, images=tmp_path / "elsewhere").images[0]
    assert item.size == (64, 48) and len(item) == 0  # the size read from the file; no fish


GOOD_ANNOTATION = {"id": 7, "image_id": 1, "category_id": 1, "bbox": [1, 1, 10, 10], "keypoints": [5, 5, 2] * 5}


@pytest.mark.parametrize("change, message", [
    ({"keypoints": [5, 5, 2] * 4}, r"annotation 1 \(id 7\), field 'keypoints': 12 numbers; its category has 5 keypoints"),
    ({"keypoints": [5, 5, 3] * 5}, r"annotation 1 \(id 7\), field 'keypoints': visibility 3"),
    ({"keypoints": [5, "x", 2] * 5}, r"annotation 1 \(id 7\), field 'keypoints': \"x\" is not a finite number"),
    ({"bbox": [1, 1, 10]}, r"annotation 1 \(id 7\), field 'bbox': \[1, 1, 10\] is not \[x, y, width, height\]"),
    ({"bbox": [1, 1, -2, 5]}, r"annotation 1 \(id 7\), field 'bbox': width and height must not be negative"),
    ({"image_id": 3}, r"annotation 1 \(id 7\), field 'image_id': 3 is no image of the file"),
    ({"image_id": [1]}, r"annotation 1 \(id 7\), field 'image_id': \[1\] is not an id"),
    ({"category_id": {"id": 1}}, r"annotation 1 \(id 7\), field 'category_id': \{\"id\": 1\} is not an id"),
    ({"attributes": {"quality": "superb"}}, r"annotation 1 \(id 7\), field 'attributes.quality': quality 'superb' is not one of low, medium, high"),
    ({"attributes": ["quality"]}, r"annotation 1 \(id 7\), field 'attributes': an object"),
])
def test_malformed_coco_annotations_are_refused(tmp_path, change, message):
    _image(tmp_path / "a.png")
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"images": [{"id": 1, "file_name": "a.png", "width": 64, "height": 48}], "annotations": [{**GOOD_ANNOTATION, **change}],
                                "categories": [{"id": 1, "name": "fish", "keypoints": list(KEYPOINTS)}]}))
    with pytest.raises(FishnbInputError, match=message) as caught:
        read_annotations(path)
    assert str(path) in str(caught.value)


@pytest.mark.parametrize("text, message", [
    ('{"images": [], "annotations": []', "not valid JSON"),
    ('{"images": [], "annotations": []}', "no 'categories' list"),
    ('{"images": [], "annotations": [], "categories": [{"id": 1, "name": "fish"}]}', "no category with 'keypoints'"),
    ('{"images": [{"id": 1}], "annotations": [], "categories": [{"id": 1, "keypoints": ["mouth", "caudal_fin"]}]}',
     r"image 1 \(id 1\): an image needs an 'id' and a 'file_name'"),
    ('{"images": [{"id": 1, "file_name": "a.png"}, {"id": 1, "file_name": "a.png"}], "annotations": [], '
     '"categories": [{"id": 1, "keypoints": ["mouth", "caudal_fin"]}]}', r"image 2 \(id 1\), field 'id': image id 1 is used twice"),
    ('{"images": [{"id": [1], "file_name": "a.png"}], "annotations": [], "categories": [{"id": 1, "keypoints": ["mouth", "caudal_fin"]}]}',
     r"image 1 \(id \[1\]\), field 'id': \[1\] is not an id"),
    ('{"images": [], "annotations": [], "categories": [{"name": "fish"}]}', r"category 1: a category is an object with an 'id'"),
    ('{"images": [], "annotations": [], "categories": [{"id": 1, "keypoints": "mouth"}]}', r"category 1 \(id 1\), field 'keypoints': a list"),
    ('{"images": [], "annotations": [], "categories": [{"id": 1, "keypoints": ["snout", "tail"]}]}',
     r"category 1 \(id 1\), field 'keypoints': no keypoint for fishnb's mouth among snout, tail"),
    ('{"images": [], "annotations": [7], "categories": [{"id": 1, "keypoints": ["mouth", "caudal_fin"]}]}',
     "annotation 1: an annotation is a JSON object"),
])
def test_malformed_coco_files_are_refused(tmp_path, text, message):
    _image(tmp_path / "a.png")
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(FishnbInputError, match=message) as caught:
        read_annotations(path)
    assert str(path) in str(caught.value)


def _turned_jpeg(path: Path, size=(40, 20)) -> Path:
    """A JPEG stored ``size`` (width, height) wide with EXIF orientation 6: shown turned 90 degrees clockwise."""
    ok, encoded = cv2.imencode(".jpg", np.full((size[1], size[0], 3), 90, np.uint8))
    ifd = struct.pack("<H", 1) + struct.pack("<HHIHH", 0x0112, 3, 1, 6, 0) + struct.pack("<I", 0)  # one entry: Orientation, SHORT, 6
    exif = b"Exif\x00\x00" + b"II*\x00" + struct.pack("<I", 8) + ifd
    app1 = b"\xff\xe1" + struct.pack(">H", len(exif) + 2) + exif
    path.write_bytes(encoded.tobytes()[:2] + app1 + encoded.tobytes()[2:])  # APP1 right after the start-of-image marker
    return path


def test_exif_orientation_gives_the_size_of_the_image_as_shown(tmp_path):
    """The size a COCO file without width/height gets is the decoded image's, turned as the tools show it."""
    image = _turned_jpeg(tmp_path / "turned.jpg")
    assert image_size(image) == (20, 40) and read_image(image).shape[:2] == (40, 20)
    path = tmp_path / "labels.json"
    path.write_text(json.dumps({"images": [{"id": 1, "file_name": "turned.jpg"}], "categories": [{"id": 1, "keypoints": list(KEYPOINTS)}],
                                "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [1, 1, 18, 38], "keypoints": [2, 3, 2] * 5}]}))
    item = read_annotations(path).images[0]
    assert item.size == (20, 40)
    np.testing.assert_allclose(item.boxes_px, [[0.5, 0.5, 18.5, 38.5]])  # inside the upright image, so not clipped to 40 x 20's height


# ---------------------------------------------------------------- YOLO-pose


def test_yolo_round_trip_links_the_images(tmp_path, labelled):
    yaml = write_yolo(labelled, tmp_path / "yolo")
    back = read_annotations(tmp_path / "yolo")
    assert back.kind == "yolo" and yaml.name == "dataset.yaml" and back.notes == []
    assert [item.image.name for item in back.images] == ["a.png", "empty.jpg", "grey.png"]  # read in name order
    _assert_same([labelled[0], labelled[2], labelled[1]], back.images, atol=1e-6, scores=False)  # 10 decimals of a normalised coordinate
    assert (tmp_path / "yolo" / "labels" / "a.quality").read_text().splitlines() == ["2 fish0", "-1 fish1"]
    assert read_annotations(yaml).fish == 3  # the yaml itself names the folder


def test_ultralytics_folder_with_unnamed_two_value_keypoints(tmp_path):
    """kpt_shape [6, 2] without kpt_names: keypoints numbered, mapped by index; 0 0 is missing; a .txt split list."""
    _image(tmp_path / "ds" / "images" / "train" / "x.jpg", (200, 100))
    _image(tmp_path / "ds" / "images" / "train" / "none.jpg", (200, 100))
    (tmp_path / "ds" / "labels" / "train").mkdir(parents=True)
    values = [0.5, 0.5, 0.4, 0.2] + [0.3025, 0.505, 0, 0, 0.5, 0.405, 0.45, 0.605, 0.6025, 0.505, 0.9, 0.9]
    (tmp_path / "ds" / "labels" / "train" / "x.txt").write_text("3 " + " ".join(map(str, values)) + "\n")
    (tmp_path / "ds" / "train.txt").write_text("./images/train/x.jpg\nimages/train/none.jpg\n")
    (tmp_path / "ds" / "data.yaml").write_text("path: /somewhere/on/their/machine\ntrain: train.txt\nkpt_shape: [6, 2]\nnames: {0: guppy, 3: zebrafish}\n")
    with pytest.raises(FishnbInputError, match="no keypoint for fishnb's mouth among 0, 1, 2, 3, 4, 5"):
        read_annotations(tmp_path / "ds")
    back = read_annotations(tmp_path / "ds", parse_keypoint_map("mouth=0,eye=1,dorsal_fin=2,ventral_fin=3,caudal_fin=4"))
    first, second = back.images
    np.testing.assert_allclose(first.boxes_px[0], [59.5, 39.5, 139.5, 59.5])
    np.testing.assert_allclose(first.keypoints_px[0], [[60, 50], [np.nan, np.nan], [99.5, 40], [89.5, 60], [120, 50]])
    assert first.visibility.tolist() == [[2, 0, 2, 2, 2]] and first.quality.tolist() == [-1] and len(second) == 0
    assert any("keypoints left out" in note and "5" in note for note in back.notes)


@pytest.mark.parametrize("line, sidecar, message", [
    ("0 0.5 0.5 0.1", None, r"x\.txt, line 1: 4 columns, a label line with kpt_shape \[5, 3\] has 20"),
    ("0 0.5 0.5 0.1 0.1 " + " ".join(["0.5 0.5 2"] * 4) + " 0.5 oops 2", None, r"x\.txt, line 1, column 19: 'oops' is not a number"),
    ("0 0.5 0.5 0.1 0.1 " + " ".join(["0.5 0.5 2"] * 4) + " 0.5 0.5 7", None, r"x\.txt, line 1, column 20: visibility 7"),
    ("0 0.5 0.5 -0.1 0.1 " + " ".join(["0.5 0.5 2"] * 5), None, r"x\.txt, line 1, columns 4-5: a box of negative size"),
    ("0 0.5 0.5 0.1 0.1 " + " ".join(["0.5 0.5 2"] * 5), "5 fish0\n", r"x\.quality, line 1, column 1: quality index '5'"),
    ("0 0.5 0.5 0.1 0.1 " + " ".join(["0.5 0.5 2"] * 5), "1 a\n2 b\n", r"x\.quality: 2 lines but x\.txt has 1"),
])
def test_malformed_yolo_labels_are_refused(tmp_path, line, sidecar, message):
    _image(tmp_path / "ds" / "images" / "x.png")
    (tmp_path / "ds" / "labels").mkdir(parents=True)
    (tmp_path / "ds" / "labels" / "x.txt").write_text(line + "\n")
    if sidecar:
        (tmp_path / "ds" / "labels" / "x.quality").write_text(sidecar)
    (tmp_path / "ds" / "dataset.yaml").write_text(f"path: ''\ntrain: images\nkpt_shape: [5, 3]\nkpt_names: {{0: [{', '.join(KEYPOINTS)}]}}\n")
    with pytest.raises(FishnbInputError, match=message):
        read_annotations(tmp_path / "ds")


YAML = f"path: ''\ntrain: images\nkpt_shape: [5, 3]\nkpt_names: {{0: [{', '.join(KEYPOINTS)}]}}\n"


@pytest.mark.parametrize("yaml, listed, message", [
    (YAML.replace("[5, 3]", "[5, 4]"), None, r"dataset\.yaml, field 'kpt_shape': \[5, 4\]; expected \[K, 3\]"),
    (YAML.replace("[5, 3]", "[6, 3]"), None, r"dataset\.yaml, field 'kpt_names': .* does not name the 6 keypoints of kpt_shape"),
    (YAML.replace("mouth", "snout"), None, r"dataset\.yaml, field 'kpt_names': no keypoint for fishnb's mouth among snout"),
    (YAML.replace("train: images", "train: images/train"), None, r"dataset\.yaml, field 'train': 'images/train' is neither a folder nor a \.txt list"),
    (YAML.replace("train: images", "train: [images, 7]"), None, r"dataset\.yaml, field 'train': a split is a folder"),
    (YAML.replace("train: images", "train: list.txt"), "images/x.png\nimages/gone.png\n", r"list\.txt, line 2: no image 'images/gone.png'"),
])
def test_malformed_yolo_dataset_yamls_are_refused(tmp_path, yaml, listed, message):
    _image(tmp_path / "ds" / "images" / "x.png")
    (tmp_path / "ds" / "labels").mkdir(parents=True)
    (tmp_path / "ds" / "dataset.yaml").write_text(yaml)
    if listed:
        (tmp_path / "ds" / "list.txt").write_text(listed)
    with pytest.raises(FishnbInputError, match=message) as caught:
        read_annotations(tmp_path / "ds")
    assert str(tmp_path / "ds") in str(caught.value)


def test_fishnb_dataset_reads_as_its_labels(tmp_path, rng):
    toy = toy_dataset(tmp_path / "toy", rng, pairs=2)
    back = read_annotations(toy)
    assert back.kind == "fishnb" and annotation_kind(toy) == "fishnb" and len(back.images) == 4 and back.fish == 12
    assert [item.image.parent.name for item in back.images] == ["left", "left", "right", "right"]
    _assert_same(back.images, read_annotations(write_coco(back.images, tmp_path / "toy.json")).images)


# ---------------------------------------------------------------- DeepLabCut


def _dlc(tmp_path: Path, text: str) -> Path:
    folder = tmp_path / "project" / "labeled-data" / "tank1"
    _image(folder / "img001.png", (120, 90))
    _image(folder / "img002.png", (120, 90))
    path = folder / "CollectedData_alice.csv"
    path.write_text(text)
    return path


SINGLE = """scorer,,,alice,alice,alice,alice,alice,alice,alice,alice
bodyparts,,,snout,snout,eye,eye,tail,tail,ventral_fin,ventral_fin
coords,,,x,y,x,y,x,y,x,y
labeled-data,tank1,img001.png,10.5,20,14,19,,,30,25
labeled-data,tank1,img002.png,,,,,,,,
"""


def test_deeplabcut_single_animal(tmp_path):
    back = read_annotations(_dlc(tmp_path, SINGLE), parse_keypoint_map("mouth=snout,caudal_fin=tail"))
    assert back.kind == "deeplabcut" and back.fish == 1
    first, second = back.images
    np.testing.assert_allclose(first.keypoints_px[0], [[10.5, 20], [14, 19], [np.nan, np.nan], [30, 25], [np.nan, np.nan]])
    assert first.visibility.tolist() == [[2, 2, 0, 2, 0]] and first.quality.tolist() == [-1] and first.size == (120, 90)
    assert len(second) == 0  # a frame without labels: no fish
    assert any("no dorsal_fin" in note for note in back.notes) and any("no box" in note for note in back.notes)


def test_deeplabcut_multi_animal_and_the_old_single_index_column(tmp_path):
    text = """scorer,alice,alice,alice,alice,alice,alice,alice,alice,alice,alice
individuals,fish1,fish1,fish1,fish1,fish2,fish2,fish2,fish2,single,single
bodyparts,mouth,mouth,caudal_fin,caudal_fin,mouth,mouth,caudal_fin,caudal_fin,heater,heater
coords,x,y,x,y,x,y,x,y,x,y
labeled-data/tank1/img001.png,1,2,40,2,NaN,NaN,NaN,NaN,100,80
labeled-data/tank1/img002.png,1,2,40,2,60,50,90,52,100,80
"""
    back = read_annotations(_dlc(tmp_path, text))
    assert [len(item) for item in back.images] == [1, 2]  # fish2 is not in the first frame; 'single' is no fish
    np.testing.assert_allclose(back.images[1].keypoints_px[1, [0, 4]], [[60, 50], [90, 52]])
    assert any("unique bodyparts" in note for note in back.notes)


@pytest.mark.parametrize("text, message", [
    (SINGLE.replace("10.5", "ten"), r"line 4, column 4 \(fish, snout, x\): 'ten' is not a number"),
    (SINGLE.replace("coords,,,x,y,x,y,x,y,x,y\n", ""), "no 'coords' header row"),
    (SINGLE.replace("coords,,,x,y,x,y,", "coords,,,x,y,x,z,"), r"line 3, column 7: coords 'z'"),
    (SINGLE.replace("img002", "img001"), r"line 5, column 1: the frame 'labeled-data/tank1/img001.png' is labelled twice"),
    (SINGLE.replace("img002", "img003"), r"line 5, column 1: image 'labeled-data/tank1/img003.png' not found"),
    (SINGLE.replace("alice", ""), r"line 1: the scorer row names no scorer"),
    (SINGLE.replace("bodyparts,,,snout,snout,eye,eye,tail,tail,ventral_fin,ventral_fin\n", ""), "no 'bodyparts' header row"),
    (SINGLE.replace("coords,,,x,y,x,y,x,y,", "coords,,,x,y,x,y,x,x,"), r"line 3: individual 'fish', bodypart 'tail' has no y column"),
    (SINGLE.replace("ventral_fin,ventral_fin", "ventral_fin"), r"line 2: the bodyparts row has 10 cells, the coords row 11"),
])
def test_malformed_deeplabcut_files_are_refused(tmp_path, text, message):
    path = _dlc(tmp_path, text)
    with pytest.raises(FishnbInputError, match=message) as caught:
        read_annotations(path, parse_keypoint_map("mouth=snout,caudal_fin=tail"))
    assert str(path) in str(caught.value)


# ---------------------------------------------------------------- VIAME / DIVE

VIAME_HEADER = ("# 1: Detection or Track-id,2: Video or Image Identifier,3: Unique Frame Identifier,4-7: Img-bbox(TL_x,TL_y,BR_x,BR_y),"
                "8: Detection or Length Confidence,9: Target Length (0 or -1 if invalid),10-11+: Repeated Species,Confidence Pairs or Attributes\n")
# The keypoint fields as DIVE's parser matches them (decimal numbers, no exponent).
DIVE_KEYPOINT = re.compile(r"^\(kp\) (\S+) (-?[0-9]+\.*-?[0-9]*) (-?[0-9]+\.*-?[0-9]*)$")


def test_viame_round_trip_keeps_all_five_keypoints(tmp_path, labelled):
    """Every keypoint, hidden ones and missing ones, boxes and quality back exactly; numbers written as DIVE parses them."""
    path = write_viame_detections(labelled, tmp_path / "pics" / "pre.csv")
    back = read_annotations(path)
    assert back.kind == "viame" and annotation_kind(path) == "viame" and back.notes == []
    assert [item.image for item in back.images] == [item.image for item in labelled[:2]]  # found beside the CSV
    _assert_same(labelled[:2], back.images, atol=0, scores=False)  # a person's fish come back with score 1
    rows = list(csv.reader(path.read_text().splitlines()))[1:]
    assert [cell.split()[1] for cell in rows[0] if cell.startswith("(kp)")] == ["head", "eye", "ventral_fin", "tail"]  # dorsal fin missing
    assert all(DIVE_KEYPOINT.match(cell) for row in rows for cell in row if cell.startswith("(kp)"))


def test_dive_export_with_head_and_tail_only(tmp_path):
    """What DIVE exports after a correction: integer boxes, head and tail, its metadata row and its own attributes."""
    _image(tmp_path / "frames" / "f1.png", (100, 80))
    _image(tmp_path / "frames" / "f2.png", (100, 80))
    path = tmp_path / "corrected.csv"
    path.write_text(VIAME_HEADER + '# metadata,"exported_by: ""dive:python"""\n'
                    "1,f1.png,0,10,20,60,40,1,-1,fish,1,(atr) quality medium,(atr) hidden_keypoints eye ventral_fin,(trk-atr) tank 3,"
                    "(kp) head 12 30,(kp) tail 58 31\n"
                    "2,f2.png,1,0,0,0,0,0.5,-1,fish,0.5,(kp) tail 40 41,(kp) fin 20 20\n")
    back = read_annotations(path, images=tmp_path / "frames")
    first, second = back.images
    np.testing.assert_allclose(first.boxes_px, [[10, 20, 60, 40]])
    np.testing.assert_allclose(first.keypoints_px[0], [[12, 30]] + [[np.nan, np.nan]] * 3 + [[58, 31]])
    assert first.visibility.tolist() == [[2, 0, 0, 0, 2]] and first.quality.tolist() == [1] and first.score.tolist() == [1.0]
    assert second.visibility.tolist() == [[0, 0, 0, 0, 2]] and second.quality.tolist() == [-1] and second.score.tolist() == [0.5]
    assert any("no eye, dorsal_fin, ventral_fin in the file" in note for note in back.notes)
    assert any("left out (not fishnb's): fin" in note for note in back.notes) and any("no box" in note for note in back.notes)
    mapped = read_annotations(path, parse_keypoint_map("dorsal_fin=fin"), images=tmp_path / "frames")
    np.testing.assert_allclose(mapped.images[1].keypoints_px[0, 2], [20, 20])


VIAME_ROW = "1,a.png,0,1,1,10,10,0.9,-1,fish,0.9,(kp) head 2 5,(kp) tail 9 5"


@pytest.mark.parametrize("row, message", [
    (VIAME_ROW.replace("a.png", ""), r"line 2, column 2 \(image\): empty"),
    (VIAME_ROW.replace("a.png", "b.png"), r"line 2, column 2 \(image\): image 'b.png' not found"),
    (VIAME_ROW.replace(",0.9,-1", ",high,-1"), r"line 2, column 8 \(confidence\): 'high' is not a number"),
    (VIAME_ROW.replace("(kp) tail 9 5", "(kp) tail 9"), r"line 2, column 13: '\(kp\) tail 9' is not '\(kp\) NAME X Y'"),
    (VIAME_ROW + ",(atr) quality superb", r"line 2, field '\(atr\) quality': quality 'superb' is not one of low, medium, high"),
    (VIAME_ROW.replace(",1,1,10,10,", ",1,1,,10,"), r"line 2, columns 4-7 \(box\): give all four"),
    (VIAME_ROW.replace(",1,1,10,10,", ",10,1,1,10,"), r"line 2, columns 4-7 \(box\): the bottom-right corner \(1, 10\) lies left of"),
    ("1,a.png,0,,,,,0.9,-1,fish,0.9,(kp) fin 2 5", r"line 2: neither a box \(columns 4-7\) nor a keypoint"),
    ("1,a.png,0,1,1,10,10", r"line 2: 7 fields; a VIAME CSV row has at least 9"),
])
def test_malformed_viame_rows_are_refused(tmp_path, row, message):
    _image(tmp_path / "a.png")
    path = tmp_path / "bad.csv"
    path.write_text(VIAME_HEADER + row + "\n")
    with pytest.raises(FishnbInputError, match=message) as caught:
        read_annotations(path)
    assert str(path) in str(caught.value)


# ---------------------------------------------------------------- quality sidecars


def _without_quality(labelled, folder: Path) -> Path:
    """A COCO file of ``labelled`` whose fish carry no quality attribute."""
    folder.mkdir(exist_ok=True)
    path = write_coco(labelled, folder / "labels.json")
    document = json.loads(path.read_text())
    for entry in document["annotations"]:
        entry["attributes"] = {}
    path.write_text(json.dumps(document))
    return path


def test_quality_sidecar_beside_a_coco_file_round_trips(tmp_path, labelled):
    path = _without_quality(labelled, tmp_path / "out")
    assert not read_annotations(path).has_quality
    names = [image["file_name"] for image in json.loads(path.read_text())["images"]]
    rows = [f"{name},{n + 1},{QUALITY_CLASSES[q]}" for item, name in zip(labelled, names) for n, q in enumerate(item.quality) if q >= 0]
    (tmp_path / "out" / "labels.quality.csv").write_text("image,fish,quality\n" + "\n".join(rows) + "\n")
    back = read_annotations(path)
    _assert_same(labelled, back.images)  # the qualities the attributes had, the fish without one still without
    assert back.has_quality and any("quality classes of 2 fish from" in note for note in back.notes)


def test_a_named_sidecar_wins_over_the_coco_attribute(tmp_path, labelled):
    path = write_coco(labelled, tmp_path / "labels.json")
    sidecar = tmp_path / "checked.csv"
    sidecar.write_text("image,fish,quality,comment\ngrey.png,1,high,file name alone: unique\npics/a.png,2,1,\n")
    back = read_annotations(path, quality=sidecar)
    assert [item.quality.tolist() for item in back.images] == [[2, 1], [2], []]
    assert [item.quality.tolist() for item in read_annotations(path).images] == [[2, -1], [0], []]  # the attribute, without it


MULTI = """scorer,alice,alice,alice,alice,alice,alice,alice,alice
individuals,fish1,fish1,fish1,fish1,fish2,fish2,fish2,fish2
bodyparts,mouth,mouth,caudal_fin,caudal_fin,mouth,mouth,caudal_fin,caudal_fin
coords,x,y,x,y,x,y,x,y
labeled-data/tank1/img001.png,NaN,NaN,NaN,NaN,1,2,40,2
labeled-data/tank1/img002.png,1,2,40,2,60,50,90,52
"""


def test_quality_sidecar_of_a_deeplabcut_file_names_fish_by_number_or_individual(tmp_path):
    path = _dlc(tmp_path, MULTI)
    assert not read_annotations(path).has_quality
    path.with_name("CollectedData_alice.quality.csv").write_text(
        "image,fish,quality\nlabeled-data/tank1/img001.png,1,high\nimg002.png,fish2,low\nimg002.png,1,medium\n")
    back = read_annotations(path)
    assert [item.quality.tolist() for item in back.images] == [[2], [1, 0]]  # fish 1 of img001 is fish2, its only one


@pytest.mark.parametrize("text, message", [
    ("image,fish,quality\nimg001.png,1,great\n", r"line 2, field 'quality': quality 'great' is not one of low, medium, high"),
    ("image,fish\nimg001.png,1\n", r"line 1: no column 'quality'"),
    ("image,fish,quality\nimg001.png,,low\n", r"line 2, field 'fish': empty"),
    ("image,fish,quality\nimg001.png,1,low\nimg009.png,1,low\n", r"line 3, field 'image': no image 'img009.png' in "),
    ("image,fish,quality\nimg001.png,2,low\n", r"line 2, field 'fish': image 'img001.png' has 1 fish in .*, no fish '2'"),
    ("image,fish,quality\nimg002.png,fish3,low\n", r"line 2, field 'fish': image 'img002.png' has 2 fish in .*, no fish 'fish3'"),
    ("image,fish,quality\nimg002.png,1,low\n\nimg002.png,1,high\n", r"line 4, field 'fish': fish '1' of image 'img002.png' is given twice \(also line 2\)"),
])
def test_malformed_quality_sidecars_are_refused(tmp_path, text, message):
    path = _dlc(tmp_path, MULTI)
    sidecar = path.with_name("CollectedData_alice.quality.csv")
    sidecar.write_text(text)
    with pytest.raises(FishnbInputError, match=message) as caught:
        read_annotations(path)
    assert str(sidecar) in str(caught.value)


def test_quality_sidecars_are_for_coco_and_deeplabcut(tmp_path, labelled):
    folder = write_yolo(labelled, tmp_path / "yolo")
    with pytest.raises(FishnbInputError, match="keeps quality classes in .quality files"):
        read_annotations(folder, quality=tmp_path / "q.csv")
    with pytest.raises(FishnbInputError, match="no such quality sidecar"):
        read_annotations(write_coco(labelled, tmp_path / "labels.json"), quality=tmp_path / "q.csv")


# ---------------------------------------------------------------- recognising, keypoint maps


def test_a_mapped_keypoint_the_file_lacks_is_refused(tmp_path, labelled):
    """--keypoint-map mouth=nose on a file with neither 'nose' nor 'mouth': refused in every format, naming the file and where
    its keypoint names are."""
    coco = write_coco(labelled, tmp_path / "labels.json")
    coco.write_text(coco.read_text().replace('"mouth"', '"snout"'))
    yaml = write_yolo(labelled, tmp_path / "yolo")
    yaml.write_text(yaml.read_text().replace("mouth", "snout"))
    cases = [(coco, r"category 1 \(id 1\), field 'keypoints'"),
             (tmp_path / "yolo", r"dataset\.yaml, field 'kpt_names'"),
             (_dlc(tmp_path, SINGLE), r"line 2 \(bodyparts\)"),
             (write_viame_detections(labelled, tmp_path / "pics" / "pre.csv"), r"pre\.csv, its \(kp\) fields")]
    for path, where in cases:
        with pytest.raises(FishnbInputError, match=where + r": no keypoint 'nose' \(--keypoint-map mouth=nose\); its keypoints are ") as caught:
            read_annotations(path, parse_keypoint_map("mouth=nose"))
        assert str(path) in str(caught.value)


def test_unknown_inputs_and_keypoint_maps_are_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("hello\n")
    with pytest.raises(FishnbInputError, match="not an annotation file fishnb recognises"):
        read_annotations(tmp_path / "notes.txt")
    with pytest.raises(FishnbInputError, match="no such annotation file"):
        read_annotations(tmp_path / "missing.json")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FishnbInputError, match="without dataset.yaml or images/"):
        read_annotations(tmp_path / "empty")
    assert parse_keypoint_map("caudal_fin = tail, mouth=snout") == {"caudal_fin": "tail", "mouth": "snout"}
    for text, message in (("tail", "not FISHNB=THEIRS"), ("fin=tail", "'fin' is not a fishnb keypoint"), ("mouth=a,mouth=b", "mapped twice")):
        with pytest.raises(FishnbInputError, match=message):
            parse_keypoint_map(text)


# ---------------------------------------------------------------- pre-labels


def _detections(images: list[Path]):
    import pandas as pd

    rows = []
    for n, (image, keypoints) in enumerate(zip(images, ([[5, 6], [9, 7], [20, 3], [21, 12], [38, 8]], [[50, 40], [46, 39], [30, 33], [31, 44], [12, 41]]))):
        row = {"image": str(image), "detection": n, "x1": 3.25, "y1": 1.5, "x2": 40.125, "y2": 14.0, "score": 0.875 - n / 4, "class_name": "fish",
               "quality": ("high", "unknown")[n], "p_low": 0.1, "p_medium": 0.2, "p_high": 0.7}
        for k, (name, (u, v)) in enumerate(zip(KEYPOINTS, keypoints)):
            row.update({f"{name}_u": u + 0.125, f"{name}_v": v, f"{name}_conf": 0.9 if k != 2 else 0.2, f"{name}_sd_px": 1.0})
        rows.append(row)
    return pd.DataFrame(rows)


def test_prelabels_round_trip_through_every_format(tmp_path):
    images = [_image(tmp_path / "new" / "a.png", (64, 48)), _image(tmp_path / "new" / "b.png", (64, 48)), _image(tmp_path / "new" / "c.png", (64, 48))]
    table = _detections(images[:2])
    labelled = detections_as_images(table, images)
    assert [len(item) for item in labelled] == [1, 1, 0] and labelled[0].visibility.tolist() == [[2, 2, 1, 2, 2]]  # conf 0.2: hidden
    assert labelled[0].quality.tolist() == [2] and labelled[1].quality.tolist() == [-1] and labelled[0].score.tolist() == [0.875]
    _assert_same(labelled, read_annotations(write_coco(labelled, tmp_path / "new" / "pre.json")).images)
    write_yolo(labelled, tmp_path / "yolo")
    _assert_same(labelled, read_annotations(tmp_path / "yolo").images, atol=1e-6, scores=False)
    path = write_viame_detections(labelled, tmp_path / "pre.csv")
    back = read_annotations(path)
    assert back.kind == "viame" and back.notes == []
    _assert_same(labelled[:2], back.images, atol=0)  # exactly; the image without fish has no row in a VIAME CSV
    viame = read_viame(path)
    assert viame["image"].tolist() == ["new/a.png", "new/b.png"] and viame["frame"].tolist() == [0, 1] and viame["track"].tolist() == [1, 2]
    assert viame["attributes"].tolist() == [{"quality": "high", "hidden_keypoints": "dorsal_fin"}, {"hidden_keypoints": "dorsal_fin"}]


@pytest.mark.skipif(not SAMPLE_IMAGE.is_file(), reason="no sample images")
def test_fishnb_detect_writes_prelabels_that_import_as_its_table(tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "fishnb", "detect", str(SAMPLE_IMAGE), *args], capture_output=True, text=True, cwd=tmp_path)

    assert run("--out", "table.csv").returncode == 0
    import pandas as pd

    table = pd.read_csv(tmp_path / "table.csv")
    done = run("--format", "coco", "--out", "pre.json")
    assert done.returncode == 0, done.stderr
    assert "as coco pre-labels" in done.stdout
    back = read_annotations(tmp_path / "pre.json").images[0]
    assert len(back) == len(table) > 0
    np.testing.assert_allclose(back.boxes_px, table[["x1", "y1", "x2", "y2"]].to_numpy(), atol=1e-4)
    np.testing.assert_allclose(back.keypoints_px[:, 0], table[["mouth_u", "mouth_v"]].to_numpy(), atol=1e-4)
    np.testing.assert_allclose(back.score, table["score"], atol=1e-6)
    refused = run("--format", "yolo", "--out", "pre.json")
    assert refused.returncode == 2 and "not a folder" in refused.stderr and len(refused.stderr.strip().splitlines()) == 1
