"""`fishnb synth` on the command line: the keypoint demo, clear messages for bad input."""

import json

import pandas as pd
import pytest

from fishnb.cli import main
from fishnb.output import MANIFEST_NAME


def test_keypoints_only_feeds_fishnb_lengths_with_known_lengths(tmp_path, capsys):
    out = tmp_path / "kp"
    assert main(["synth", "--out", str(out), "--keypoints-only", "--seed", "3", "--fish", "8,8"]) == 0
    assert {p.name for p in out.iterdir()} == {"rig.json", "keypoints.csv", "lengths_true.csv", MANIFEST_NAME}
    assert main(["lengths", "--rig", str(out / "rig.json"), "--keypoints", str(out / "keypoints.csv"), "--out", str(tmp_path / "l.csv")]) == 0
    measured = pd.read_csv(tmp_path / "l.csv").set_index("fish")["length_mm"]
    true = pd.read_csv(out / "lengths_true.csv").set_index("fish")["length_mm"]
    assert len(true) == 8
    # Exact pixels (4 decimals) through the exact model: lengths to well below a micrometre per mm.
    assert (measured.loc[true.index] - true).abs().max() < 2e-3


def test_a_small_dataset_from_the_command_line(tmp_path, capsys):
    out = tmp_path / "ds"
    argv = ["synth", "--out", str(out), "--scene", "wBG", "--pairs", "1", "--size", "306x256", "--fish", "3,4", "--image-format", "jpg", "--no-progress"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "1 pairs" in printed and "labelled fish per image" in printed
    assert (out / "images" / "left" / "s00_c0000_f00.jpg").is_file()
    assert json.loads((out / "meta.json").read_text())["image_format"] == "jpg"
    # The same settings make the same dataset again; other settings need --overwrite.
    assert main(argv) == 0
    assert main([*argv, "--seed", "9"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main([*argv, "--seed", "9", "--overwrite"]) == 0


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--scene", "forest"], "--scene must be one of noBG, wBG"),
        (["--pairs", "2", "--sessions", "3"], "must be at least --sessions"),
        (["--fish", "9,3"], "--fish MIN,MAX"),
        (["--start-date", "yesterday"], "ISO date"),
    ],
)
def test_bad_options_give_a_clear_message(tmp_path, capsys, extra, message):
    assert main(["synth", "--out", str(tmp_path / "x"), *extra]) == 2
    assert message in capsys.readouterr().err


def test_a_bad_rig_file_is_named_in_the_message(tmp_path, capsys):
    rig = tmp_path / "rig.json"
    rig.write_text('{"fishnb_rig": 1, "cameras": {"left": {}}}')
    assert main(["synth", "--out", str(tmp_path / "x"), "--rig", str(rig)]) == 2
    err = capsys.readouterr().err
    assert str(rig) in err and "cameras" in err
    assert main(["synth", "--out", str(tmp_path / "x"), "--rig", str(tmp_path / "missing.json")]) == 2
    assert "no such rig file" in capsys.readouterr().err
    in_air = tmp_path / "in_air.json"
    assert main(["synth", "--out", str(tmp_path / "kp"), "--keypoints-only"]) == 0
    data = json.loads((tmp_path / "kp" / "rig.json").read_text())
    data.pop("port")
    in_air.write_text(json.dumps(data))
    assert main(["synth", "--out", str(tmp_path / "x"), "--rig", str(in_air)]) == 2
    err = capsys.readouterr().err
    assert str(in_air) in err and "no glass port" in err


def test_an_unwritable_output_folder_is_reported(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["synth", "--out", str(blocker / "ds"), "--pairs", "1"]) == 2
    err = capsys.readouterr().err
    assert "is a file, not a folder" in err and str(blocker / "ds") in err
