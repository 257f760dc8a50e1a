"""The synthetic aquarium's dataset: labels agree with the geometry, the quality rule holds, seeds reproduce.

One small dataset (quarter-size images, few fish, two sessions of two-frame
clips) is rendered once for the module; the checks compare what was written
with the exact projection of the 3D truth and with the documented rules.
"""

import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from fishnb.formats.rig_file import load_rig
from fishnb.keypoints import KEYPOINTS, QUALITY_CLASSES
from fishnb.synth import quality
from fishnb.synth.dataset import SynthOptions, synthesize
from fishnb.synth.labels import N_COLUMNS, read_labels
from fishnb.synth.population import von_bertalanffy

SIZE = (612, 512)
OPTIONS = SynthOptions(scene="noBG", pairs=4, seed=11, sessions=2, days_between=30, frames=2, fps=5.0, fish=(8, 12), image_format="png")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "ds"
    stats = synthesize(out, OPTIONS, size=SIZE, progress=False)
    truth = pd.read_csv(out / "truth.csv", keep_default_na=False, na_values=[""])
    return out, truth, stats


def test_layout(dataset):
    out, truth, _ = dataset
    for name in ("rig.json", "truth.csv", "dataset.yaml", "meta.json", "population.csv"):
        assert (out / name).is_file(), name
    pairs = sorted(truth["pair"].unique())
    assert len(pairs) == OPTIONS.pairs
    for side in ("left", "right"):
        assert sorted(p.stem for p in (out / "images" / side).glob("*.png")) == pairs
        assert sorted(p.stem for p in (out / "labels" / side).glob("*.txt")) == pairs
        assert sorted(p.stem for p in (out / "labels" / side).glob("*.quality")) == pairs
    meta = json.loads((out / "meta.json").read_text())
    assert meta["scene"] == "noBG" and meta["seed"] == OPTIONS.seed and meta["generator_version"] >= 1
    assert [p["pair"] for p in meta["pairs"]] == pairs
    assert set(truth["keypoint"]) == set(KEYPOINTS)


def test_truth_pixels_are_the_exact_projection_of_the_3d_keypoints(dataset):
    out, truth, _ = dataset
    rig = load_rig(out / "rig.json")
    uv_left, uv_right, ok_left, ok_right = (np.asarray(a) for a in rig.project(truth[["x", "y", "z"]].to_numpy()))
    assert ok_left.all() and ok_right.all()
    np.testing.assert_allclose(uv_left, truth[["u_left", "v_left"]].to_numpy(), atol=2e-3)
    np.testing.assert_allclose(uv_right, truth[["u_right", "v_right"]].to_numpy(), atol=2e-3)


def test_label_files_reproduce_the_truth_pixels_and_boxes(dataset):
    out, truth, _ = dataset
    for pair, rows in truth.groupby("pair"):
        for side in ("left", "right"):
            text = (out / "labels" / side / f"{pair}.txt").read_text().splitlines()
            assert all(len(line.split()) == N_COLUMNS for line in text)
            labels = read_labels(out / "labels" / side / f"{pair}.txt", SIZE)
            labelled = rows[rows[f"quality_{side}"].notna()]
            fish = list(dict.fromkeys(labelled["fish"]))
            assert labels["fish"] == fish
            for i, name in enumerate(fish):
                one = labelled[labelled["fish"] == name].set_index("keypoint").loc[list(KEYPOINTS)]
                inside = one[f"inside_{side}"].to_numpy() == 1
                visible = one[f"visible_{side}"].to_numpy() == 1
                expected_state = np.where(~inside, 0, np.where(visible, 2, 1))
                np.testing.assert_array_equal(labels["state"][i], expected_state)
                uv = one[[f"u_{side}", f"v_{side}"]].to_numpy()
                np.testing.assert_allclose(labels["uv"][i][inside], uv[inside], atol=2e-3)
                box = one.iloc[0][[f"x1_{side}", f"y1_{side}", f"x2_{side}", f"y2_{side}"]].to_numpy(float)
                np.testing.assert_allclose(labels["box"][i], box, atol=2e-3)
                # The box holds every keypoint inside the image.
                assert np.all(uv[inside] >= box[:2] - 1e-3) and np.all(uv[inside] <= box[2:] + 1e-3)
                assert QUALITY_CLASSES[labels["quality"][i]] == one.iloc[0][f"quality_{side}"]


def _fish_table(truth, side):
    rows = truth[truth[f"quality_{side}"].notna()]
    first = rows.drop_duplicates(["pair", "fish"]).set_index(["pair", "fish"])
    by_kp = rows.set_index(["pair", "fish", "keypoint"])
    mouth = by_kp.xs("mouth", level="keypoint")[[f"u_{side}", f"v_{side}"]].reindex(first.index).to_numpy()
    tail = by_kp.xs("caudal_fin", level="keypoint")[[f"u_{side}", f"v_{side}"]].reindex(first.index).to_numpy()
    visible = rows.groupby(["pair", "fish"])[f"visible_{side}"].sum().reindex(first.index).to_numpy()
    return first, visible, np.linalg.norm(mouth - tail, axis=1)


@pytest.mark.parametrize("side", ["left", "right"])
def test_quality_labels_follow_the_documented_rule(dataset, side):
    _, truth, _ = dataset
    first, visible, length_px = _fish_table(truth, side)
    hidden = 1 - (1 - first[f"outside_{side}"]) * (1 - first[f"occluded_{side}"])
    expected = quality.quality_class(
        visible, first[f"contrast_{side}"], first[f"blur_px_{side}"], first[f"defocus_px_{side}"], length_px, hidden, SIZE[0]
    )
    names = np.asarray(QUALITY_CLASSES)[expected]
    # Inputs are rounded to 1e-4 in truth.csv; a fish exactly at a threshold may flip.
    assert np.mean(names == first[f"quality_{side}"].to_numpy()) > 0.97


def test_quality_rule_on_known_cases():
    good = dict(visible_count=5, contrast=0.2, blur_px=1.0, defocus_px=0.5, length_px=200.0, hidden=0.0)
    assert quality.quality_class(**good) == 2
    assert quality.quality_class(**{**good, "visible_count": 4}) == 1
    assert quality.quality_class(**{**good, "visible_count": 2}) == 0
    assert quality.quality_class(**{**good, "contrast": quality.CONTRAST_LOW / 2}) == 0
    assert quality.quality_class(**{**good, "contrast": (quality.CONTRAST_LOW + quality.CONTRAST_HIGH) / 2}) == 1
    assert quality.quality_class(**{**good, "blur_px": 0.5 * good["length_px"]}) == 0
    assert quality.quality_class(**{**good, "hidden": 0.3}) == 1
    assert quality.quality_class(**{**good, "length_px": 10.0}) == 0
    # Pixel thresholds scale with the image width: the same fish at half width is half as long.
    assert quality.quality_class(**{**good, "length_px": 30.0}, image_width_px=1224) == 2
    assert quality.quality_class(**{**good, "length_px": 30.0}) == 1


def test_class_mix_is_like_a_real_tank(dataset):
    _, _, stats = dataset
    for side in ("left", "right"):
        mix = stats[side]["quality_mix"]
        assert mix["high"] < 0.5, mix
        assert abs(sum(mix.values()) - 1) < 2e-3  # rounded to 3 decimals


def test_identities_and_lengths_follow_the_population(dataset):
    out, truth, _ = dataset
    population = pd.read_csv(out / "population.csv").rename(columns={"length_mm": "population_length_mm"})
    meta = json.loads((out / "meta.json").read_text())
    day = {s["session"]: s["day"] for s in meta["sessions"]}
    fish = truth.drop_duplicates(["pair", "fish"]).merge(population, left_on=["fish", "session"], right_on=["fish", "session"])
    assert len(fish) == len(truth.drop_duplicates(["pair", "fish"]))
    expected = von_bertalanffy(fish["session"].map(day), fish["L_inf_mm"], fish["k_per_day"], fish["t0_day"])
    np.testing.assert_allclose(fish["body_length_mm"], expected, atol=1e-3)
    # The measured length (mouth -> caudal fin) is the chord of the body: at most its arc length.
    assert np.all(fish["length_mm"] <= fish["body_length_mm"] + 1e-3)
    assert np.all(fish["length_mm"] >= 0.85 * fish["body_length_mm"])
    np.testing.assert_allclose(fish["body_length_mm"], fish["population_length_mm"], atol=1e-3)
    assert population["population_length_mm"].between(15, 80).all()
    assert meta["growth"]["model"] == "von_bertalanffy" and meta["growth"]["L_inf_mm"] > 0


def test_fish_swim_smoothly_within_a_clip(dataset):
    out, truth, _ = dataset
    meta = json.loads((out / "meta.json").read_text())
    mouths = truth[truth["keypoint"] == "mouth"].set_index(["session", "clip", "frame", "fish"])
    steps = []
    for (session, clip), rows in mouths.groupby(level=[0, 1]):
        frames = sorted(rows.index.get_level_values(2).unique())
        for a, b in zip(frames, frames[1:]):
            first, second = rows.xs(a, level=2), rows.xs(b, level=2)
            common = first.index.intersection(second.index)
            move = np.linalg.norm(second.loc[common, ["x", "y", "z"]].to_numpy() - first.loc[common, ["x", "y", "z"]].to_numpy(), axis=1)
            dt = 1.0 / meta["options"]["fps"]
            # At most ~6 body lengths per second, and a mouth also moves when the fish turns.
            assert np.all(move <= 6 * first.loc[common, "body_length_mm"].to_numpy() * dt + 0.6 * first.loc[common, "body_length_mm"].to_numpy())
            turn = np.sum(first.loc[common, ["dir_x", "dir_y", "dir_z"]].to_numpy() * second.loc[common, ["dir_x", "dir_y", "dir_z"]].to_numpy(), axis=1)
            steps.append(turn)
    assert steps, "the dataset has no consecutive frames"
    assert np.median(np.concatenate(steps)) > np.cos(np.radians(30))


def test_seed_reproduces_and_differs(tmp_path):
    options = SynthOptions(scene="wBG", pairs=1, seed=5, fish=(3, 4), image_format="jpg")
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    synthesize(a, options, size=(306, 256), progress=False)
    synthesize(b, replace(options, pairs=2, frames=2), size=(306, 256), progress=False, workers=2)
    synthesize(c, replace(options, seed=6), size=(306, 256), progress=False)
    # Two worker processes give the same first clip frame as one process (and b has a second frame).
    for name in ("labels/left/s00_c0000_f00.txt", "labels/right/s00_c0000_f00.quality", "images/left/s00_c0000_f00.jpg"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    first = pd.read_csv(b / "truth.csv")
    pd.testing.assert_frame_equal(pd.read_csv(a / "truth.csv"), first[first["frame"] == 0].reset_index(drop=True), check_dtype=False)
    assert (a / "images/left/s00_c0000_f00.jpg").read_bytes() != (c / "images/left/s00_c0000_f00.jpg").read_bytes()


def test_the_plain_scene_records_no_blur(tmp_path):
    synthesize(tmp_path, SynthOptions(scene="plain", pairs=1, seed=5, fish=(6, 8)), size=(306, 256), progress=False)
    truth = pd.read_csv(tmp_path / "truth.csv")
    blur = truth[["blur_px_left", "blur_px_right", "defocus_px_left", "defocus_px_right"]].to_numpy(float)
    assert len(truth) and np.all(np.nan_to_num(blur) == 0)
    pair = json.loads((tmp_path / "meta.json").read_text())["pairs"][0]
    assert pair["exposure_ms"] == 0 and pair["f_number"] is None and pair["haze_per_mm"] == 0  # a pinhole: JSON has no infinity


def test_ultralytics_label_checker_accepts_the_dataset(dataset):
    utils = pytest.importorskip("ultralytics.data.utils", reason="ultralytics is not installed (it lives in the training environment)")
    out, _, _ = dataset
    for side in ("left", "right"):
        for image in sorted((out / "images" / side).glob("*.png")):
            label = out / "labels" / side / f"{image.stem}.txt"
            result = utils.verify_image_label((str(image), str(label), "", True, 1, 5, 3, False))
            assert result[8] == 0 and result[9] == "", result[9]
            assert result[4].shape[1:] == (5, 3)
    data = utils.YAML.load(out / "dataset.yaml")
    assert data["kpt_shape"] == [5, 3] and data["names"] == {0: "fish"} and data["path"] == ""
