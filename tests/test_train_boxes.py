"""Refitting the boxes a keypoint model draws (python -m fishnb.train.boxes) on the sample's labelled pairs."""

import json

import numpy as np
import pytest

pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")

from fishnb.detect.topdown import METADATA_TOPDOWN, SHIPPED_KEYPOINT_MODEL, keypoint_boxes, load_keypoint_model  # noqa: E402
from fishnb.resources import SAMPLE  # noqa: E402
from fishnb.train.boxes import main  # noqa: E402
from fishnb.train.dataset import labelled_images  # noqa: E402

SETS = [str(SAMPLE / "noBG"), str(SAMPLE / "wBG")]


def test_refitted_boxes_fit_the_labelled_fish_and_the_network_is_unchanged(tmp_path, capsys):
    out = tmp_path / "refit.onnx"
    assert main([str(SHIPPED_KEYPOINT_MODEL), "--data", *SETS, "--out", str(out)]) == 0
    model = load_keypoint_model(out)
    fish = [(item.keypoints_px[i], item.boxes_px[i]) for item in labelled_images(SETS) for i in range(len(item))
            if item.quality[i] == 2 and (item.visibility[i] == 2).all()]
    keypoints, boxes = (np.stack(a) for a in zip(*fish))
    error = keypoint_boxes(keypoints, model.box_margins) - boxes
    centre = np.linalg.norm(0.5 * (error[:, :2] + error[:, 2:]), axis=1)
    assert np.median(centre) < 6.0, centre  # the evaluation maps a box to its fish within 30 px
    settings = json.loads(model.session.get_modelmeta().custom_metadata_map[METADATA_TOPDOWN])
    assert settings["training"]["box_margins_data"][0].startswith("noBG")
    # the operating point belonged to the old boxes: it is not carried over
    assert load_keypoint_model().max_reprojection_px is not None and model.max_reprojection_px is None and model.quality_weights is None
    assert "operating_point" not in settings["training"]
    before, after = onnx.load(str(SHIPPED_KEYPOINT_MODEL)), onnx.load(str(out))
    assert before.graph.SerializeToString() == after.graph.SerializeToString()
    assert "box margins" in capsys.readouterr().out


def test_the_model_read_is_never_overwritten(tmp_path, capsys):
    model = tmp_path / "kp.onnx"
    model.write_bytes(SHIPPED_KEYPOINT_MODEL.read_bytes())
    assert main([str(model), "--data", *SETS, "--out", str(model)]) == 2
    assert model.read_bytes() == SHIPPED_KEYPOINT_MODEL.read_bytes()
    assert "another file" in capsys.readouterr().err
    assert main([str(tmp_path / "missing.onnx"), "--data", *SETS, "--out", str(tmp_path / "x.onnx")]) == 2
    assert "no such keypoint model" in capsys.readouterr().err
