"""``fishnb train``: the command, its model folder and the loop (import, train, pre-label, train again).

The command's own checks run everywhere; the training runs need the training
extra (torch, ultralytics, onnx) and are skipped without it.  They train a
few seconds on the toy fish of ``tests/train_cases.py``, exported to COCO
with other keypoint names and no quality classes.
"""

import contextlib
import importlib.util
import io
import json
from pathlib import Path

import numpy as np
import pytest

from fishnb.cli import main
from fishnb.errors import FishnbInputError
from fishnb.formats import read_annotations, write_coco
from fishnb.train.finetune import split_held_out
from tests.train_cases import toy_dataset

THEIRS = {"mouth": "snout", "eye": "eye", "dorsal_fin": "dorsal", "ventral_fin": "belly", "caudal_fin": "tail"}
TINY = ["--minutes", "0.5", "--imgsz", "256", "--crop", "160", "--batch", "4", "--kp-batch", "8", "--no-progress"]


def _run(argv) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = main([str(a) for a in argv])
    return status, out.getvalue()


def test_without_the_training_extra_one_line_names_the_install_command(monkeypatch, tmp_path, capsys):
    found = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *rest: None if name == "torch" else found(name, *rest))
    assert main(["train", str(tmp_path / "labels.json"), "--out", str(tmp_path / "run")]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "torch" in error
    assert 'pip install "fishnb[train]"' in error and "pip install -r fishnb/train/requirements.txt" in error  # a wheel, a checkout
    root = Path(__file__).parents[1]
    assert "\ntrain = [" in (root / "pyproject.toml").read_text() and (root / "fishnb" / "train" / "requirements.txt").is_file()  # the extra's name
    assert not (tmp_path / "run").exists()


def test_held_out_split_is_by_image_file(rng):
    images = list(range(10))
    train, val = split_held_out(images, 0.2, seed=3)
    assert len(val) == 2 and sorted(train + val) == images
    assert split_held_out(images, 0.2, seed=3) == (train, val) and split_held_out(images, 0.01, seed=3)[1]  # at least one held out
    with pytest.raises(FishnbInputError, match="at least two"):
        split_held_out(images[:1], 0.2, seed=3)


@pytest.fixture(scope="module")
def training():
    for name in ("torch", "ultralytics", "onnx"):
        pytest.importorskip(name)


@pytest.fixture(scope="module")
def labelled(tmp_path_factory, training) -> Path:
    """A toy COCO file as another tool writes it: its own keypoint names, no quality classes."""
    root = tmp_path_factory.mktemp("own")
    toy = read_annotations(toy_dataset(root / "toy", np.random.default_rng(0), pairs=6))
    path = write_coco(toy.images, root / "labels.json")
    document = json.loads(path.read_text())
    document["categories"][0]["keypoints"] = [THEIRS[name] for name in document["categories"][0]["keypoints"]]
    for entry in document["annotations"]:
        entry["attributes"] = {}
    path.write_text(json.dumps(document))
    return path


@pytest.fixture(scope="module")
def first_run(labelled):
    keypoint_map = ",".join(f"{ours}={theirs}" for ours, theirs in THEIRS.items() if ours != theirs)
    status, out = _run(["train", labelled, "--out", labelled.parent / "run1", "--keypoint-map", keypoint_map, *TINY])
    return status, out, labelled.parent / "run1" / "model"


def test_train_writes_a_model_folder_that_detect_and_measure_accept(first_run):
    from fishnb.detect import load_detector
    from fishnb.detect.topdown import load_keypoint_model
    from fishnb.stereo.run import OnnxDetector

    status, out, model = first_run
    assert status == 0, out
    assert out.strip().splitlines()[-1].startswith(f"model: {model}  (fishnb detect --model {model}")
    for name in ("detector.onnx", "keypoints.onnx", "summary.json", "summary.md", "learning_curves.png"):
        assert (model / name).is_file(), name
    assert load_detector(model).has_quality and load_keypoint_model(model).path == model / "keypoints.onnx"
    assert OnnxDetector(model, keypoint_model=model).keypoint_model.path == model / "keypoints.onnx"


def test_summary_reports_the_split_the_rounds_and_the_skipped_quality_stage(first_run):
    status, out, model = first_run
    summary = json.loads((model / "summary.json").read_text())
    assert summary["images"] == {"train": 10, "val": 2} and summary["fish"] == {"train": 30, "val": 6} and not summary["quality_labels"]
    assert summary["detector"]["quality_stage"] is None and "quality stage skipped" in out
    keypoints = summary["keypoints"]
    assert keypoints["quality_branch"].startswith("frozen") and keypoints["history"][0]["epoch"] == 0  # round 0: the shipped weights
    assert keypoints["best"]["median_error_px_all"] <= keypoints["history"][0]["median_error_px_all"]  # the best round is never worse
    assert keypoints["held_out"]["fish"] == 6
    for key in ("recall50_all", "keypoint_error_median_px_all", "head_tail_right_all"):
        assert key in summary["evaluation"]
    assert "median keypoint error" in out and "head-tail order right" in out and "keypoint stage on all 6 held-out fish" in out
    assert (model / "summary.md").read_text().startswith("# fishnb train: summary")


def test_summary_gives_each_phase_planned_and_taken(first_run):
    status, out, model = first_run
    summary = json.loads((model / "summary.json").read_text())
    timing, detector = summary["time"], summary["detector"]
    assert [phase["phase"] for phase in timing["phases"]] == [
        "preparation", "detector, starting weights", "detector, training", "detector, last validations", "detector, quality head", "detector, export",
        "keypoint stage, starting weights", "keypoint stage, training", "keypoint stage, export"]
    assert sum(phase["seconds"] for phase in timing["phases"]) == pytest.approx(timing["seconds"], abs=1.0)  # the phases are the whole run
    planned = {phase["phase"]: phase["planned_seconds"] for phase in timing["phases"]}
    assert planned["detector, last validations"] > 0 and planned["detector, export"] > 0
    assert planned["detector, quality head"] == 0  # no quality classes: no quality head to wait for
    assert detector["steps"] > 0 and detector["frozen_layers"] == 10 and detector["measured"]["step_seconds"] > 0
    assert detector["crops"] == {"train": 4 * 10, "val": 4 * 2, "size": 160}  # four crops per image, the held-out images' too
    assert "time (planned / taken, s): preparation - / " in out and "frozen" in out


def test_the_loop_prelabel_then_train_again_from_the_model(first_run, labelled):
    """The model pre-labels images as a YOLO-pose folder; a second model trains on everything, starting from the first."""
    _, _, model = first_run
    images = sorted((labelled.parent / "toy" / "images" / "right").glob("*.png"))
    status, out = _run(["detect", *images, "--model", model, "--format", "yolo", "--out", labelled.parent / "prelabels", "--conf", "0.01"])
    assert status == 0, out
    prelabels = read_annotations(labelled.parent / "prelabels")
    assert prelabels.kind == "yolo" and [item.image.name for item in prelabels.images] == [image.name for image in images]
    keypoint_map = "mouth=snout,dorsal_fin=dorsal,ventral_fin=belly,caudal_fin=tail"  # the pre-labels use fishnb's names: both read
    status, out = _run(["train", labelled, labelled.parent / "prelabels", "--keypoint-map", keypoint_map, "--out", labelled.parent / "run2", "--init", model, *TINY])
    assert status == 0, out
    summary = json.loads((labelled.parent / "run2" / "model" / "summary.json").read_text())
    assert summary["init"] == str(model) and summary["images"]["train"] + summary["images"]["val"] == 12 + len(images)


def test_bad_train_input_is_one_line(labelled, tmp_path, capsys):
    assert main(["train", str(tmp_path / "missing.json"), "--out", str(tmp_path / "run")]) == 2
    assert "no such annotation file" in capsys.readouterr().err
    assert main(["train", str(labelled), "--out", str(tmp_path / "run"), "--init", str(tmp_path)]) == 2
    assert "not a model folder" in capsys.readouterr().err
    assert main(["train", str(labelled), "--out", str(tmp_path / "run"), "--keypoint-map", "fin=tail"]) == 2
    assert "'fin' is not a fishnb keypoint" in capsys.readouterr().err
    assert main(["train", str(labelled), str(labelled), "--quality", str(tmp_path / "q.csv"), "--out", str(tmp_path / "run")]) == 2
    assert "one sidecar is for one ANNOTATIONS file" in capsys.readouterr().err


def test_keypoint_stage_rebuilt_from_onnx_computes_the_export(training, rng, tmp_path):
    import onnxruntime as ort
    import torch

    from fishnb.detect.topdown import SHIPPED_KEYPOINT_MODEL, crops_blob
    from fishnb.train.from_onnx import keypoint_checkpoint_from_onnx
    from fishnb.train.keypoint_stage import load_net

    crops = rng.integers(0, 256, (12, 80, 192, 3), dtype=np.uint8)
    net = load_net(keypoint_checkpoint_from_onnx(SHIPPED_KEYPOINT_MODEL, tmp_path / "init.pt", crops))
    blob = crops_blob(crops[:4])
    with torch.no_grad():
        ours = [t.numpy() for t in net(torch.from_numpy(blob))[:4]]
    session = ort.InferenceSession(str(SHIPPED_KEYPOINT_MODEL), providers=["CPUExecutionProvider"])
    for mine, theirs in zip(ours, session.run(None, {session.get_inputs()[0].name: blob})):
        np.testing.assert_allclose(mine, theirs, atol=1e-3 * max(np.abs(theirs).max(), 1.0))


def test_time_schedule_is_one_cycle(training):
    from fishnb.train.keypoint_stage import one_cycle

    fractions = np.linspace(0, 1, 101)
    factors = np.array([one_cycle(f) for f in fractions])
    assert factors[0] == pytest.approx(1 / 25) and one_cycle(0.1) == pytest.approx(1.0) and factors[-1] == pytest.approx(1 / 25e4)
    assert np.all(np.diff(factors[:11]) > 0) and np.all(np.diff(factors[10:]) < 0) and one_cycle(1.5) == factors[-1]
