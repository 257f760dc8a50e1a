"""VIAME / DIVE CSV: detections, stereo keypoints, and fishnb's lengths written back for DIVE."""

import re
from pathlib import Path

import numpy as np
import pytest

from fishnb.errors import FishnbInputError
from fishnb.formats.opencv import load_opencv
from fishnb.formats.stereomorph import load_stereomorph_calibration, read_stereomorph_shapes
from fishnb.formats.viame import read_viame, read_viame_stereo, viame_keypoints, write_viame
from fishnb.lengths import check_keypoints, measure_lengths, read_keypoints

DATA = Path(__file__).parent / "data" / "formats"
HEADER = "# 1: Detection or Track-id,2: Video or Image Identifier,3: Unique Frame Identifier,4-7: Img-bbox(TL_x,TL_y,BR_x,BR_y),8: Detection or Length Confidence,9: Target Length (0 or -1 if invalid),10-11+: Repeated Species,Confidence Pairs or Attributes\n"
# The keypoint fields as DIVE's parser matches them (decimal numbers, no exponent).
DIVE_KEYPOINT = re.compile(r"^\(kp\) (head|tail) (-?[0-9]+\.*-?[0-9]*) (-?[0-9]+\.*-?[0-9]*)$")


def test_detection_fields(tmp_path):
    path = tmp_path / "left.csv"
    path.write_text(
        HEADER
        + "# metadata,fps: 10\n"
        + '7,"frame, 12.png",12,1.5,2,30,40,0.75,88.5,seabream,0.2,ricefish,0.7,(kp) head 1.5 2.25,(kp) tail 29 39,(atr) sex female,(note) ok\n'
        + "\n"
        + "8,frame_13.png,13,0,0,10,10,1.0,-1,(kp) tail -1e-3 5\n"
    )
    table = read_viame(path)
    assert table["track"].tolist() == [7, 8] and table["frame"].tolist() == [12, 13]
    first = table.iloc[0]
    assert first.image == "frame, 12.png" and first.species == "ricefish" and first.score == 0.7
    assert (first.head_u, first.head_v, first.tail_u, first.tail_v) == (1.5, 2.25, 29.0, 39.0)
    assert first.length_mm == 88.5 and first.attributes == {"sex": "female"}
    second = table.iloc[1]
    assert np.isnan(second.length_mm) and np.isnan(second.head_u) and second.tail_u == -0.001


@pytest.mark.parametrize(
    "row, message",
    [
        ("x,img.png,0,0,0,1,1,1,-1\n", r"line 2, column 1 \(track id\): 'x' is not a number"),
        ("1,img.png,0.5,0,0,1,1,1,-1\n", r"line 2, column 3 \(frame\): '0.5' is not a whole number"),
        ("1,img.png,0,0,0,1\n", "line 2: 6 fields"),
        ("1,img.png,0,0,0,1,1,1,-1,(kp) head 1\n", r"line 2, column 10: '\(kp\) head 1'"),
        ("1,img.png,0,0,zero,1,1,1,-1\n", r"line 2, column 5 \(tl_y\)"),
    ],
)
def test_errors_name_line_and_column(tmp_path, row, message):
    path = tmp_path / "left.csv"
    path.write_text(HEADER + row)
    with pytest.raises(FishnbInputError, match=message):
        read_viame(path)


def test_hand_made_stereo_folder_gives_the_known_lengths():
    keypoints = check_keypoints(read_viame_stereo(DATA / "viame"), "viame")
    lengths = measure_lengths(load_opencv(DATA / "opencv_rig.yml"), keypoints).set_index("fish")
    np.testing.assert_allclose(lengths.loc[["12:1", "12:2"], "length_mm"], [50.0, 250.0], atol=1e-6)


def test_unpaired_and_duplicated_detections(tmp_path):
    left = read_viame(DATA / "viame" / "cam1_left.csv")
    right = read_viame(DATA / "viame" / "cam2_right.csv").iloc[:1]
    keypoints = check_keypoints(viame_keypoints(left, right), "viame")
    lengths = measure_lengths(load_opencv(DATA / "opencv_rig.yml"), keypoints).set_index("fish")
    assert lengths.loc["12:1", "length_mm"] == pytest.approx(50.0, abs=1e-6)
    assert np.isnan(lengths.loc["12:2", "length_mm"]) and lengths.loc["12:2", "reason"]
    with pytest.raises(FishnbInputError, match="the left CSV has track 1 twice in frame 12"):
        viame_keypoints(left.iloc[[0, 0]], right)


def test_write_then_read_keeps_keypoints_and_lengths(tmp_path):
    rig = load_opencv(DATA / "opencv_rig.yml")
    keypoints = read_keypoints(DATA / "keypoints.csv")
    lengths = measure_lengths(rig, keypoints)
    left_path, right_path = write_viame(keypoints, lengths, tmp_path)
    left = read_viame(left_path)
    np.testing.assert_allclose(left["length_mm"], lengths["length_mm"], atol=1e-3)
    assert left["track"].tolist() == [1, 2] and left["species"].tolist() == ["fish", "fish"]
    assert left.iloc[0].attributes["fishnb_fish"] == "a"
    # Boxes enclose the keypoints.
    assert np.all(left["tl_x"] < left[["head_u", "tail_u"]].min(axis=1)) and np.all(left["br_y"] > left[["head_v", "tail_v"]].max(axis=1))
    again = check_keypoints(read_viame_stereo(tmp_path), "again")
    np.testing.assert_allclose(measure_lengths(rig, again)["length_mm"], lengths["length_mm"], atol=1e-6)
    for line in left_path.read_text().splitlines()[1:]:
        keypoint_fields = [cell for cell in line.split(",") if cell.startswith("(kp)")]
        assert len(keypoint_fields) == 2 and all(DIVE_KEYPOINT.match(cell) for cell in keypoint_fields)


def test_viame_input_keeps_its_tracks_frames_and_species(tmp_path):
    keypoints = check_keypoints(read_viame_stereo(DATA / "viame"), "viame")
    lengths = measure_lengths(load_opencv(DATA / "opencv_rig.yml"), keypoints)
    write_viame(keypoints, lengths, tmp_path)
    left = read_viame(tmp_path / "left.csv")
    assert left["track"].tolist() == [1, 2] and left["frame"].tolist() == [12, 12]
    assert left["image"].tolist() == ["tank_0012.png"] * 2 and left["species"].tolist() == ["ricefish"] * 2


def test_stereomorph_images_become_frames(tmp_path):
    keypoints = check_keypoints(read_stereomorph_shapes(DATA / "stereomorph_shapes"), "shapes")
    lengths = measure_lengths(load_stereomorph_calibration(DATA / "stereomorph_cal.txt"), keypoints)
    write_viame(keypoints, lengths, tmp_path)
    right = read_viame(tmp_path / "right.csv")
    assert right["image"].tolist() == ["frame_0001"] * 2 and right["frame"].tolist() == [0, 0]
    np.testing.assert_allclose(right["length_mm"], [100.0, 150.0], atol=1e-3)


def test_unmeasured_fish_get_minus_one(tmp_path):
    keypoints = read_keypoints(DATA / "keypoints.csv")
    keypoints = keypoints[~((keypoints.fish == "b") & (keypoints.keypoint == "caudal_fin"))]
    lengths = measure_lengths(load_opencv(DATA / "opencv_rig.yml"), keypoints)
    write_viame(keypoints, lengths, tmp_path)
    rows = (tmp_path / "left.csv").read_text().splitlines()
    assert rows[2].split(",")[8] == "-1" and "(kp) tail" not in rows[2]


def test_folder_must_hold_two_csvs(tmp_path):
    (tmp_path / "only.csv").write_text(HEADER)
    with pytest.raises(FishnbInputError, match="exactly two CSVs.*found 1: only.csv"):
        read_viame_stereo(tmp_path)
