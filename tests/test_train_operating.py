"""The operating point of a keypoint model (python -m fishnb.train.operating): quality weights and reprojection limit."""

import json

import numpy as np
import pandas as pd
import pytest

onnx = pytest.importorskip("onnx")

from fishnb.detect.topdown import METADATA_TOPDOWN, SHIPPED_KEYPOINT_MODEL, load_keypoint_model  # noqa: E402
from fishnb.resources import SAMPLE  # noqa: E402
from fishnb.train.operating import class_recalls, fit_operating_point, fit_quality_weights, main  # noqa: E402

SETS = [SAMPLE / "noBG", SAMPLE / "wBG"]


def test_the_weight_is_the_smallest_that_makes_low_fish_low_at_the_asked_share():
    """A network that puts two thirds of the evidence for `low` on `medium`: the weight that gives back its `low` recall is near 3."""
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 3, 6000)
    logits = rng.normal(0.0, 1.0, (6000, 3))
    logits[np.arange(6000), labels] += 1.5
    true = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    biased = true * [1 / 3, 1.0, 1.0]
    target = class_recalls(true, labels, (1, 1, 1))[0] - 0.01
    assert class_recalls(biased, labels, (1, 1, 1))[0] < target - 0.2
    weights, record = fit_quality_weights([(biased, labels)], low_recall=target)
    assert 2.2 < weights[0] < 4.0 and weights[1:] == (1.0, 1.0)
    assert record["recall"]["low"] >= target > class_recalls(biased, labels, (weights[0] / 2 ** (1 / 8), 1, 1))[0]  # the grid's step before
    assert record["balanced_accuracy"] == pytest.approx(np.mean(class_recalls(biased, labels, weights)), abs=1e-4)
    assert fit_quality_weights([(biased, labels)], low_recall=1.0)[0][0] == 8.0  # out of reach: the largest weight


def test_the_fitted_model_carries_its_operating_point_and_the_pipeline_applies_it(tmp_path):
    from dataclasses import replace

    from fishnb.evaluate import detect_dataset, run_config
    from fishnb.stereo.config import PipelineConfig
    from fishnb.stereo.run import OnnxDetector

    out = tmp_path / "kp.onnx"
    record = fit_operating_point(SHIPPED_KEYPOINT_MODEL, SETS, out, min_good=5)
    model = load_keypoint_model(out)
    assert model.quality_weights == pytest.approx(record["quality_weights"], abs=1e-4) and model.max_reprojection_px == record["max_reprojection_px"]
    settings = json.loads(model.session.get_modelmeta().custom_metadata_map[METADATA_TOPDOWN])
    assert settings["training"]["operating_point"]["data"][0].startswith("noBG")
    assert onnx.load(str(SHIPPED_KEYPOINT_MODEL)).graph.SerializeToString() == onnx.load(str(out)).graph.SerializeToString()
    # The limit reaches the rows with [Kp] of a detected dataset, and only those.
    caches = [detect_dataset(folder, OnnxDetector(keypoint_model=out), progress=False) for folder in SETS]
    assert {cache.keypoint_max_reprojection_px for cache in caches} == {model.max_reprojection_px}
    rows = pd.concat([run_config(cache, replace(PipelineConfig(), quality_filter=False, direction_filter=False)) for cache in caches])
    over = rows["reprojection_px"] > model.max_reprojection_px
    assert over.any() and (rows["reason"].str.contains("reprojection") == over).all()
    assert (rows.loc[~over, "status"] == "measured").sum() > 0
    without = pd.concat([run_config(cache, replace(PipelineConfig(), keypoint_stage=False, quality_filter=False, direction_filter=False)) for cache in caches])
    assert not without["reason"].str.contains("reprojection").any()
    off = pd.concat([run_config(cache, replace(PipelineConfig(), keypoint_limit=False, quality_filter=False, direction_filter=False)) for cache in caches])
    assert not off["reason"].str.contains("reprojection").any() and len(off) == len(rows)


def test_inputs_are_never_overwritten_and_too_few_matches_are_refused(tmp_path, capsys):
    from fishnb.detect import SHIPPED_MODEL

    model = tmp_path / "kp.onnx"
    model.write_bytes(SHIPPED_KEYPOINT_MODEL.read_bytes())
    detector = tmp_path / "det.onnx"
    detector.write_bytes(SHIPPED_MODEL.read_bytes())
    for out in (model, detector):
        assert main([str(model), "--model", str(detector), "--data", *map(str, SETS), "--out", str(out)]) == 2
        assert "which this command reads" in capsys.readouterr().err
    assert model.read_bytes() == SHIPPED_KEYPOINT_MODEL.read_bytes() and detector.read_bytes() == SHIPPED_MODEL.read_bytes()
    assert main([str(model), "--data", str(tmp_path), "--out", str(tmp_path / "new.onnx")]) == 2
    assert "not a dataset folder" in capsys.readouterr().err
    assert main([str(model), "--data", *map(str, SETS), "--out", str(tmp_path / "new.onnx")]) == 2  # 2 pairs a scene: too few good matches
    assert "good measured matches" in capsys.readouterr().err and not (tmp_path / "new.onnx").exists()
