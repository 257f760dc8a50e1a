"""EventMeasure point-pair tables as stereo keypoints."""

from pathlib import Path

import numpy as np
import pytest

from fishnb.errors import FishnbInputError
from fishnb.formats.eventmeasure import read_eventmeasure
from fishnb.formats.opencv import load_opencv
from fishnb.lengths import check_keypoints, measure_lengths

DATA = Path(__file__).parent / "data" / "formats"


def _lengths(path):
    keypoints = check_keypoints(read_eventmeasure(path), str(path))
    return measure_lengths(load_opencv(DATA / "opencv_rig.yml"), keypoints).set_index("fish")


def test_hand_made_table_gives_the_known_lengths():
    keypoints = read_eventmeasure(DATA / "eventmeasure_ImagePtPair.txt")
    # Rows of pair 2 are in the file as Index 1, 0: Index decides which end is which.
    pair_2 = keypoints[keypoints.fish == "TANK1:2"].set_index("keypoint")
    assert pair_2.loc["mouth", "u_left"] == 540 and pair_2.loc["caudal_fin", "u_left"] == 560
    assert keypoints["frame"].tolist() == [12] * 4
    lengths = _lengths(DATA / "eventmeasure_ImagePtPair.txt")
    np.testing.assert_allclose(lengths.loc[["TANK1:1", "TANK1:2"], "length_mm"], [50.0, 250.0], atol=1e-6)


def test_comma_separated_without_opcode_or_index(tmp_path):
    path = tmp_path / "points.csv"
    path.write_text("ImagePtPair,Lx,Ly,Rx,Ry\n5,640,480,540,480\n5,690,480,590,480\n6,640,480,540,480\n")
    lengths = _lengths(path)
    assert lengths.loc["5", "length_mm"] == pytest.approx(50.0, abs=1e-6)
    # A single point (a 3D point measurement) is triangulated, without a length.
    assert np.isnan(lengths.loc["6", "length_mm"]) and "no caudal_fin" in lengths.loc["6", "reason"]
    np.testing.assert_allclose(lengths.loc["6", ["mouth_x", "mouth_y", "mouth_z"]].to_numpy(float), [0, 0, 1000], atol=1e-6)


def test_windows_code_page_comments_do_not_stop_the_pixels(tmp_path):
    path = tmp_path / "ImagePtPair.txt"
    path.write_bytes(b"OpCode\tImagePtPair\tIndex\tLx\tLy\tRx\tRy\tComment\nA\t1\t0\t640\t480\t540\t480\tp\xe9che\nA\t1\t1\t690\t480\t590\t480\t\n")
    assert _lengths(path).loc["A:1", "length_mm"] == pytest.approx(50.0, abs=1e-6)


@pytest.mark.parametrize(
    "text, message",
    [
        ("ImagePtPair\tLx\tLy\tRx\n1\t1\t2\t3\n", r"missing column\(s\) Ry"),
        ("ImagePtPair\tLx\tLy\tRx\tRy\n1\t1\t2\t3\t4\n1\t1\tabc\t3\t4\n", "line 3, column Ly: 'abc' is not a number"),
        ("ImagePtPair\tLx\tLy\tRx\tRy\n1\t1\t2\t3\t4\n1\t1\t2\t3\t4\n1\t1\t2\t3\t4\n", "lines 2, 3, 4: ImagePtPair 1 has 3 points"),
        ("", "not a readable"),
    ],
)
def test_errors_name_line_and_column(tmp_path, text, message):
    path = tmp_path / "ImagePtPair.txt"
    path.write_text(text)
    with pytest.raises(FishnbInputError, match=message):
        read_eventmeasure(path)
