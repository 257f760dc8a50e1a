"""fishnb.train: the quality head, the stage-2 loop, and a smoke run of the whole recipe (needs the [train] extra).

The smoke run trains one tiny epoch of each stage on a toy dataset, exports,
and checks the ONNX model in fishnb.detect: layout, metadata, and that its
boxes and keypoints are those of ultralytics' own predictor on the stage-1
weights (stage 2 leaves them untouched).
"""

import json
import os

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("ultralytics")
pytest.importorskip("onnx")

import fishnb.train  # noqa: E402,F401  (offline switches before ultralytics is imported)
from fishnb.detect import detect, load_detector  # noqa: E402
from fishnb.keypoints import KEYPOINTS, QUALITY_CLASSES  # noqa: E402
from tests.train_cases import toy_dataset  # noqa: E402

IMGSZ = 256


@pytest.fixture(scope="module")
def pose_model():
    from ultralytics.nn.tasks import PoseModel

    torch.manual_seed(0)
    return PoseModel("yolo11n-pose.yaml", nc=1, data_kpt_shape=(5, 3), verbose=False).eval()


def test_quality_head_keeps_the_pose_outputs_and_adds_probabilities(pose_model):
    from fishnb.train.head import QualityPose, attach_quality_head

    x = torch.rand(2, 3, 128, 160)
    with torch.no_grad():
        before, _ = pose_model(x)
        head = attach_quality_head(pose_model)
        after, raw = pose_model(x)
        assert isinstance(pose_model.model[-1], QualityPose) and attach_quality_head(pose_model) is head
        torch.testing.assert_close(before, after)
        assert raw["quality"].shape == (2, 3, before.shape[2])
        head.export = True
        try:
            exported = pose_model(x)
        finally:
            head.export = False
    assert exported.shape == (2, 4 + 1 + 15 + 3, before.shape[2])
    torch.testing.assert_close(exported[:, -3:].sum(dim=1), torch.ones(2, before.shape[2]))
    assert len(head.cv5) == 3 and all(branch[-1].out_channels == 3 for branch in head.cv5)


def test_stage2_learns_a_quality_that_the_features_show():
    """Quality given by the sign of one feature channel: the head alone must learn it; the rest stays frozen."""
    from fishnb.train.head import QualityPose
    from fishnb.train.stage2 import CachedImage, train_quality_head

    generator = torch.Generator().manual_seed(0)
    ch, sizes = (16, 32, 64), (16, 8, 4)
    head = QualityPose(1, (5, 3), 16, False, ch)
    frozen = {k: v.clone() for k, v in head.state_dict().items() if not k.startswith("cv5.")}
    cached = []
    for _ in range(24):
        feats = [torch.randn(c, s, s, generator=generator) for c, s in zip(ch, sizes)]
        quality = torch.randint(0, 3, (sizes[0] * sizes[0],), generator=generator)
        feats[0][0] = (quality.view(sizes[0], sizes[0]).float() - 1) * 3  # channel 0 of the finest scale tells
        anchors = torch.arange(sizes[0] * sizes[0])
        cached.append(CachedImage([f.half() for f in feats], anchors, quality))
    history = train_quality_head(head, cached, epochs=25, batch=8, lr=1e-2, log=lambda *_: None)
    assert history[-1]["anchor_accuracy"] > 0.9 and history[-1]["loss"] < history[0]["loss"]
    balanced = train_quality_head(head, cached, epochs=2, batch=8, lr=1e-3, balance=True, log=lambda *_: None)
    assert balanced[-1]["anchor_accuracy"] > 0.9
    for key, value in head.state_dict().items():
        if key in frozen:
            torch.testing.assert_close(value, frozen[key])


def test_letterbox_image_matches_ultralytics(rng):
    from ultralytics.data import augment

    from fishnb.detect import Letterbox

    for size in [(2448, 2048), (611, 999), (1200, 701)]:
        image = rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
        theirs = augment.LetterBox((1024, 1024), auto=False, scaleup=True, center=True)(image=image)
        ours = Letterbox.fit(size, (1024, 1024)).apply(image)
        np.testing.assert_array_equal(ours, theirs)


def test_class_weights_even_out_the_quality_mix():
    from fishnb.train.stage2 import CachedImage, class_weights

    cached = [CachedImage([], torch.arange(7), torch.tensor([0, 1, 1, 1, 1, 2, -1]))]
    weights = class_weights(cached)
    torch.testing.assert_close(weights, torch.tensor([2.0, 0.5, 2.0]))  # 6 labelled anchors: 1, 4, 1
    counts = torch.tensor([1.0, 4.0, 1.0])
    torch.testing.assert_close(weights * counts, torch.full((3,), 2.0))  # every class weighs the same in all


def test_evaluation_metrics_on_known_cases():
    from fishnb.train.dataset import LabelledImage
    from fishnb.train.evaluate import greedy_correct, keypoint_similarity

    correct = greedy_correct(np.array([[0.9, 0.8], [0.0, 0.6]]), np.array([0.5, 0.7]))
    assert correct.tolist() == [[True, True], [True, False]]  # the second prediction gets the second truth at 0.5 only
    keypoints = np.zeros((1, 5, 2))
    truth = LabelledImage(None, (100, 100), np.array([[0, 0, 10, 10.0]]), keypoints, np.full((1, 5), 2), np.array([2]))
    np.testing.assert_allclose(keypoint_similarity(truth, keypoints), [[1.0]], atol=1e-6)
    assert keypoint_similarity(truth, keypoints + 50)[0, 0] < 1e-6


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """One tiny epoch of each stage, run with relative paths from the data folder (as the README's command)."""
    from fishnb.train.__main__ import main

    root = tmp_path_factory.mktemp("train")
    rng = np.random.default_rng(0)
    train = toy_dataset(root / "toy", rng, pairs=4)
    toy_dataset(root / "held_out", rng, pairs=2)
    argv = ["--data", "toy", "--eval", "held_out", "--out", "run", "--imgsz", str(IMGSZ), "--crop", "160",
            "--epochs", "1", "--batch", "4", "--val-fraction", "0.25", "--quality-epochs", "1", "--quality-batch", "4",
            "--set", "warmup_epochs=0", "--quality-data", "held_out", "--quality-balance",
            "--kp-epochs", "1", "--kp-batch", "8", "--model-out", "published/toy.onnx"]
    cwd = os.getcwd()
    os.chdir(root)
    try:
        # One epoch cannot tell the toy fish's head from its tail: the head-tail check fails the run (status 3).
        assert main(argv) == 3
    finally:
        os.chdir(cwd)
    return root / "run", train, root / "published"


def test_smoke_run_exports_a_model_that_fishnb_detect_accepts(smoke_run):
    run, train, published = smoke_run
    model = load_detector(run / "model.onnx")
    assert model.input_size == (IMGSZ, IMGSZ) and model.fixed_batch is None
    assert model.keypoints == KEYPOINTS and model.quality_classes == QUALITY_CLASSES
    assert model.session.get_outputs()[0].shape[1] == 23
    training = json.loads(model.session.get_modelmeta().custom_metadata_map["fishnb_training"])
    assert training["stage1"]["epochs"] == 1 and training["stage2"]["epochs"] == 1
    table = detect(model, sorted((train / "images" / "left").glob("*.png"))[:2], conf=0.0001)
    assert table[["p_low", "p_medium", "p_high"]].sum(axis=1).sub(1).abs().max() < 1e-4
    for name in ("model.onnx", "keypoints.onnx", "summary.json", "summary.md", "learning_curves.png", "stage2/quality_head.pt",
                 "stage1/weights/best.pt", "keypoints/last.pt", "keypoints/best.pt", "keypoints/history.json"):
        assert (run / name).is_file(), name
    assert not published.exists()  # a model that fails the head-tail check is not published


def test_smoke_run_keypoint_stage_runs_in_fishnb_detect(smoke_run):
    from fishnb.detect.topdown import load_keypoint_model

    run, train, _ = smoke_run
    keypoints = load_keypoint_model(run / "keypoints.onnx")
    stage = json.loads((run / "summary.json").read_text())["keypoints"]
    assert keypoints.box_margins == stage["box_margins"]  # fitted, or None for too few fish
    assert keypoints.sd_scale == pytest.approx(stage["best"]["error_over_sd_rms"])
    table = detect(load_detector(run / "model.onnx"), sorted((train / "images" / "left").glob("*.png"))[:2], conf=0.0001, max_det=5,
                   keypoint_model=keypoints)
    # the toy detector's boxes pile up on the same fish, so Kp's one-fish-one-row rule keeps 1 to 5 of each image's 5 boxes
    assert table["image"].nunique() == 2 and table.groupby("image").size().between(1, 5).all()
    assert np.isfinite(table[[f"{k}_sd_px" for k in KEYPOINTS]].to_numpy()).all()
    assert (table[[f"{k}_sd_px" for k in KEYPOINTS]].to_numpy() > 0).all()


def test_smoke_run_summary(smoke_run):
    run, _, _ = smoke_run
    summary = json.loads((run / "summary.json").read_text())
    assert summary["train_datasets"][0]["images"] == 8 and summary["crops"]["val"] == 2
    assert summary["command"].startswith("python -m fishnb.train --data toy")
    assert summary["stage1"]["settings"]["warmup_epochs"] == 0
    assert summary["stage2"]["datasets"] == ["held_out"] and summary["stage2"]["images"] == 4
    assert summary["stage2"]["class_balanced"] is True
    metrics = summary["evaluation"]["toy"]
    assert metrics["images"] == 4 and metrics["fish"] == 12
    for key in ("pose_map50", "pose_map50_95", "recall50_high_medium", "quality_confusion_per_predicted"):
        assert key in metrics
    assert "Held-out metrics" in (run / "summary.md").read_text()
    assert metrics["keypoint_stage"] is True and "head_tail_right" in metrics and "duplicate_detection_share" in metrics
    assert summary["head_tail_failures"] and summary["head_tail_failures"][0].startswith("toy: head-tail order right for")
    assert summary["keypoints"]["epochs"] == 1 and len(summary["keypoints"]["history"]) == 1


def test_an_exported_detector_converts_back_to_the_same_network(smoke_run, tmp_path):
    """``--init MODEL.onnx``: the checkpoints rebuilt from the ONNX export give the export's output again."""
    from fishnb.detect.letterbox import fit_batch, to_blob
    from fishnb.detect.model import run_network
    from fishnb.train.export import export_onnx
    from fishnb.train.from_onnx import checkpoints_from_onnx

    run, train, _ = smoke_run
    images = [__import__("cv2").imread(str(p)) for p in sorted((train / "images" / "left").glob("*.png"))[:2]]
    boxes = fit_batch([(im.shape[1], im.shape[0]) for im in images], (IMGSZ, IMGSZ), 32)
    blob = to_blob([b.apply(im) for b, im in zip(boxes, images)])
    stage1, quality = checkpoints_from_onnx(run / "model.onnx", tmp_path / "init", list(blob))
    again = export_onnx(stage1, quality, tmp_path / "again.onnx", IMGSZ)
    before, after = run_network(load_detector(run / "model.onnx"), blob), run_network(load_detector(again), blob)
    np.testing.assert_allclose(after, before, atol=2e-3 * np.abs(before).max())


def test_onnx_detections_are_ultralytics_predictions(smoke_run):
    """Same boxes and keypoints as ultralytics' predictor on the stage-1 weights, shifted to pixel centres.

    The predictor letterboxes a PyTorch model to the stride-multiple rectangle, as fishnb.detect does by default.
    An untrained model scores many anchors almost alike, so NMS is switched off (iou 1) to compare anchors, not ties:
    each of our best ten must be among their best 300.
    """
    from ultralytics import YOLO

    run, train, _ = smoke_run
    image = sorted((train / "images" / "left").glob("*.png"))[0]
    model = load_detector(run / "model.onnx")
    ours = detect(model, [image], conf=0.0001, iou=1.0, max_det=10)
    predictor = YOLO(run / "stage1" / "weights" / "best.pt")
    theirs = predictor.predict(str(image), imgsz=IMGSZ, conf=0.0001, iou=1.0, max_det=300, verbose=False)[0]
    their_boxes = theirs.boxes.xyxy.numpy() - 0.5
    their_keypoints = theirs.keypoints.data.numpy()
    assert len(ours) == 10
    their_rows = np.concatenate([their_boxes, their_keypoints[:, :, :2].reshape(len(their_boxes), -1) - 0.5], axis=1)
    matched = 0
    for _, row in ours.iterrows():
        keypoints = np.stack([row[[f"{k}_u", f"{k}_v"]].to_numpy(float) for k in KEYPOINTS]).ravel()
        distance = np.abs(their_rows - np.concatenate([row[["x1", "y1", "x2", "y2"]].to_numpy(float), keypoints])).max(axis=1)
        j = int(distance.argmin())
        if distance[j] < 0.05:
            matched += 1
            np.testing.assert_allclose(row["score"], float(theirs.boxes.conf[j]), atol=1e-3)
    assert matched == 10


def test_stage1_can_start_from_an_earlier_checkpoint(smoke_run, tmp_path):
    """``--init``: a new schedule from trained weights (the shipped model was trained so, in two runs)."""
    from ultralytics import YOLO

    from fishnb.train.stage1 import train_stage1

    run, _, _ = smoke_run
    init = run / "stage1" / "weights" / "best.pt"
    key = "model.0.conv.weight"
    before = YOLO(init).model.state_dict()[key].flatten().float()
    best, seconds = train_stage1(run / "crops" / "dataset.yaml", tmp_path, imgsz=160, epochs=1, batch=4, init=init)
    after = YOLO(best).model.state_dict()[key].flatten().float()
    assert best.is_file() and seconds > 0
    # One tiny epoch moves the first convolution a little: it starts from the checkpoint, not from a new init.
    assert torch.corrcoef(torch.stack([before, after]))[0, 1] > 0.95


def test_summary_names_the_exported_detector_a_run_continued():
    from fishnb.train.summary import summary_markdown

    made = {"model": "shipped.onnx", "command": "python -m fishnb.train --epochs 6", "epochs": 6, "seconds": 9.0, "earlier_epochs": 8}
    stage1 = {"model": "m.pt", "epochs": 2, "imgsz": 640, "batch": 8, "seconds": 60, "init_run": made}
    assert ("continued from the exported detector `shipped.onnx`, made by 6 epochs, after 8 epochs of an earlier run: "
            "`python -m fishnb.train --epochs 6`") in summary_markdown({"stage1": stage1})
    stage1["init_run"] = {"model": "theirs.onnx", "command": None}  # a detector without a training record
    assert "continued from the exported detector `theirs.onnx`\n" in summary_markdown({"stage1": stage1}) + "\n"


def test_a_keypoint_stage_for_an_exported_detector_is_evaluated_with_it(smoke_run, tmp_path):
    from fishnb.train.__main__ import main

    run, train, _ = smoke_run
    argv = ["--data", str(train), "--eval", str(train.parent / "held_out"), "--out", str(tmp_path / "kp"), "--init", str(run / "model.onnx"),
            "--stages", "keypoints", "evaluate", "--kp-epochs", "1", "--kp-batch", "8"]
    assert main(argv) == 3  # one epoch: the head-tail check fails, as in the smoke run
    summary = json.loads((tmp_path / "kp" / "summary.json").read_text())
    assert not (tmp_path / "kp" / "model.onnx").exists() and (tmp_path / "kp" / "keypoints.onnx").is_file()
    assert all(metrics["keypoint_stage"] for metrics in summary["evaluation"].values())
