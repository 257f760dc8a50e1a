"""Inputs recognised by content, and `fishnb lengths` on every calibration and keypoint kind."""

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fishnb.cli import main
from fishnb.errors import FishnbInputError
from fishnb.formats.detect import calibration_kind, keypoints_kind, load_calibration, read_stereo_keypoints
from fishnb.formats.opencv import load_opencv
from fishnb.formats.rig_file import save_rig
from fishnb.formats.viame import read_viame
from fishnb.geometry.dlt import DLTRig
from fishnb.rig import StereoRig

DATA = Path(__file__).parent / "data" / "formats"


@pytest.fixture
def disguised(tmp_path):
    """Every hand-made input under a name that says nothing about its format."""
    save_rig(load_opencv(DATA / "opencv_rig.yml"), tmp_path / "rig_a.dat")
    shutil.copy(DATA / "opencv_rig.yml", tmp_path / "rig_b.dat")
    shutil.copy(DATA / "matlab_stereo.json", tmp_path / "rig_c.dat")
    shutil.copy(DATA / "stereomorph_cal.txt", tmp_path / "rig_d.dat")
    shutil.copy(DATA / "keypoints.csv", tmp_path / "points_a.dat")
    shutil.copy(DATA / "eventmeasure_ImagePtPair.txt", tmp_path / "points_b.dat")
    shutil.copytree(DATA / "viame", tmp_path / "points_c")
    shutil.copytree(DATA / "stereomorph_shapes", tmp_path / "points_d")
    return tmp_path


def test_kinds_are_recognised_by_content(disguised):
    assert [calibration_kind(disguised / f"rig_{k}.dat") for k in "abcd"] == ["fishnb", "opencv", "matlab", "stereomorph"]
    assert [keypoints_kind(disguised / name) for name in ("points_a.dat", "points_b.dat", "points_c", "points_d")] == [
        "fishnb", "eventmeasure", "viame", "stereomorph"
    ]
    (disguised / "points_c" / "images").mkdir()  # a VIAME folder may hold its images
    assert keypoints_kind(disguised / "points_c") == "viame"
    assert isinstance(load_calibration(disguised / "rig_c.dat"), StereoRig)
    assert isinstance(load_calibration(disguised / "rig_d.dat"), DLTRig)
    table = read_stereo_keypoints(disguised / "points_b.dat")
    assert table["u_left"].dtype == float and set(table["keypoint"]) == {"mouth", "caudal_fin"}


@pytest.mark.parametrize("rig", ["rig_a.dat", "rig_b.dat", "rig_c.dat"])
@pytest.mark.parametrize("points, fish", [("points_a.dat", ["a", "b"]), ("points_b.dat", ["TANK1:1", "TANK1:2"]), ("points_c", ["12:1", "12:2"])])
def test_lengths_command_on_each_pinhole_input(disguised, rig, points, fish, capsys):
    out = disguised / "out.csv"
    assert main(["lengths", "--rig", str(disguised / rig), "--keypoints", str(disguised / points), "--out", str(out)]) == 0
    lengths = pd.read_csv(out, dtype={"fish": str})
    assert lengths["fish"].tolist() == fish
    np.testing.assert_allclose(lengths["length_mm"], [50.0, 250.0], atol=1e-6)
    assert "2 of 2 fish measured" in capsys.readouterr().out


def test_lengths_command_on_stereomorph_input_with_viame_output(disguised, capsys):
    out, viame = disguised / "out.csv", disguised / "viame_out"
    args = ["lengths", "--rig", str(disguised / "rig_d.dat"), "--keypoints", str(disguised / "points_d"), "--out", str(out)]
    assert main([*args, "--refine", "--viame", str(viame)]) == 0
    lengths = pd.read_csv(out)
    assert lengths["fish"].tolist() == ["frame_0001:1", "frame_0001:2"]
    np.testing.assert_allclose(lengths["length_mm"], [100.0, 150.0], atol=1e-9)
    np.testing.assert_allclose(read_viame(viame / "left.csv")["length_mm"], [100.0, 150.0], atol=1e-3)
    assert "StereoMorph DLT calibration; keypoints: StereoMorph shapes folder" in capsys.readouterr().out


def test_landmarks_option(disguised, capsys):
    out = disguised / "out.csv"
    args = ["lengths", "--rig", str(disguised / "rig_d.dat"), "--keypoints", str(disguised / "points_d"), "--out", str(out)]
    assert main([*args, "--landmarks", "CFP,HT"]) == 0  # head and tail swapped: the same lengths
    np.testing.assert_allclose(pd.read_csv(out)["length_mm"], [100.0, 150.0], atol=1e-9)
    assert main([*args, "--landmarks", "SN,FK", "--overwrite"]) == 2
    assert "no landmark is named SN_n or FK_n" in capsys.readouterr().err
    assert main([*args, "--landmarks", "HT"]) == 2  # argparse refuses it: one line, status 2
    assert "HEAD,TAIL" in capsys.readouterr().err


@pytest.mark.parametrize(
    "content, message",
    [
        ('{"cameras": {}}', "JSON without 'fishnb_rig'"),
        ("<shapes type=list>\n</shapes>\n", "a StereoMorph shape file, not a calibration"),
        ("hello", "not a calibration fishnb recognises"),
        ('{"fishnb_rig": 1', "not valid JSON"),
    ],
)
def test_unrecognised_calibrations(tmp_path, content, message):
    path = tmp_path / "cal.txt"
    path.write_text(content)
    with pytest.raises(FishnbInputError, match=message):
        calibration_kind(path)


def test_unrecognised_keypoints(tmp_path, disguised, capsys):
    single = tmp_path / "left.csv"
    shutil.copy(DATA / "viame" / "cam1_left.csv", single)
    with pytest.raises(FishnbInputError, match="a VIAME CSV holds one camera"):
        keypoints_kind(single)
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    with pytest.raises(FishnbInputError, match=r"header found: a, b"):
        keypoints_kind(other)
    (tmp_path / "empty").mkdir()
    with pytest.raises(FishnbInputError, match="neither view subfolders"):
        keypoints_kind(tmp_path / "empty")
    status = main(["lengths", "--rig", str(disguised / "rig_b.dat"), "--keypoints", str(single), "--out", str(tmp_path / "o.csv")])
    assert status == 2 and "left.csv: a VIAME CSV holds one camera" in capsys.readouterr().err
