"""StereoMorph: XML4R text, DLT calibrations, shape files and shapes folders."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fishnb.errors import FishnbInputError
from fishnb.formats.stereomorph import (
    load_stereomorph_calibration,
    load_stereomorph_shape,
    read_stereomorph_shapes,
    save_stereomorph_calibration,
    save_stereomorph_shape,
    write_stereomorph_shapes,
)
from fishnb.formats.xml4r import RMatrix, RVector, dump_xml4r, parse_xml4r
from fishnb.lengths import check_keypoints, measure_lengths
from fishnb.synth.rig import random_rig

DATA = Path(__file__).parent / "data" / "formats"

XML4R = (
    "<calibration type=list>\n"
    "\t<nx type=vector names=FALSE length=1 as.numeric=TRUE >9</nx>\n"
    "\t<sq.size type=vector names=FALSE length=1 as.numeric=FALSE >52.45 mm</sq.size>\n"
    "\t<flip.view type=logical names=FALSE length=1 as.numeric=FALSE >FALSE</flip.view>\n"
    "\t<rmse type=vector names=TRUE length=2 as.numeric=TRUE >\n"
    "\n"
    "\t\ta\tb\n"
    "\t\t1.5\n"
    "\t\tNA\n"
    "\t</rmse>\n"
    "\t<m type=matrix rownames=TRUE colnames=TRUE nrow=2 ncol=2 as.numeric=TRUE >\n"
    "\t\t\tw\th\n"
    "\t\tL\t1920\t1080\n"
    "\t\tR\t1280\t720\n"
    "\t</m>\n"
    "\t<inner type=list>\n"
    "\t\t<word type=vector names=FALSE length=2 as.numeric=FALSE >\n"
    "\t\t\tone\n"
    "\t\t\ttwo\n"
    "\t\t</word>\n"
    "\t</inner>\n"
    "\t<corners type=array dim=2,2,1 as.numeric=TRUE >\n"
    "\t\t1\t2\n"
    "\t\t3\t4\n"
    "\t</corners>\n"
    "</calibration>\n"
)


def test_xml4r_parses_each_element_type():
    name, contents = parse_xml4r(XML4R)
    assert name == "calibration"
    assert contents["nx"] == RVector([9.0], None, True, False)
    assert contents["sq.size"].values == ["52.45 mm"] and not contents["sq.size"].numeric
    assert contents["flip.view"].logical and contents["flip.view"].values == ["FALSE"]
    assert contents["rmse"].names == ["a", "b"]
    assert contents["rmse"].values[0] == 1.5 and np.isnan(contents["rmse"].values[1])
    matrix = contents["m"]
    assert matrix.rownames == ["L", "R"] and matrix.colnames == ["w", "h"]
    np.testing.assert_array_equal(matrix.values, [[1920, 1080], [1280, 720]])
    assert contents["inner"]["word"].values == ["one", "two"]
    assert contents["corners"].lines == ["1\t2", "3\t4"]


def test_xml4r_writes_what_it_reads():
    name, contents = parse_xml4r(XML4R)
    text = dump_xml4r(name, contents)
    again_name, again = parse_xml4r(text)
    assert again_name == name and _same(again, contents)
    # StereoMorph's layout, tab for tab.
    assert "\t<m type=matrix rownames=TRUE colnames=TRUE nrow=2 ncol=2 as.numeric=TRUE >\n\t\t\tw\th\n\t\tL\t1920\t1080\n" in text


def _same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, RMatrix):
        return a.rownames == b.rownames and a.colnames == b.colnames and np.array_equal(a.values, b.values, equal_nan=True)
    if isinstance(a, RVector):
        return a.names == b.names and a.numeric == b.numeric and np.array_equal(
            np.asarray(a.values, dtype=object if not a.numeric else float),
            np.asarray(b.values, dtype=object if not b.numeric else float),
            equal_nan=a.numeric,
        )
    return a == b


@pytest.mark.parametrize(
    "text, message",
    [
        ("<calibration type=list>\n\t<nx type=vector as.numeric=TRUE >nine</nx>\n</calibration>\n", "line 2: 'nine' is not a number"),
        ("<calibration type=list>\n\t<nx type=vector as.numeric=TRUE >9</nx>\n", "ends inside a tag"),
        ("<calibration type=list>\n\t<m type=matrix rownames=FALSE colnames=FALSE nrow=2 ncol=2 as.numeric=TRUE >\n\t\t1\t2\n\t\t3\n\t</m>\n</calibration>\n", "line 2: the rows of this matrix"),
        ("<calibration type=list>\n\t<m type=matrix rownames=FALSE colnames=FALSE nrow=3 ncol=2 as.numeric=TRUE >\n\t\t1\t2\n\t</m>\n</calibration>\n", "nrow=3 but the matrix has 1"),
        ("<calibration type=list>\n\t</other>\n</calibration>\n", "line 2: </other> closes a tag"),
        ("hello\n", "line 1: expected an opening tag"),
    ],
)
def test_xml4r_errors_name_the_line(text, message):
    with pytest.raises(FishnbInputError, match=message):
        parse_xml4r(text, "cal.txt")


def test_hand_made_calibration_and_shapes_give_the_known_lengths():
    rig = load_stereomorph_calibration(DATA / "stereomorph_cal.txt")
    assert rig.extra["views"] == ["cam_L", "cam_R"]
    assert rig.left.size == rig.right.size == (1920, 1080)
    np.testing.assert_allclose(rig.right.coefficients, [1, 0, 0.96, 760, 0, 1, 0.54, 540, 0, 0, 0.001])
    keypoints = read_stereomorph_shapes(DATA / "stereomorph_shapes")
    assert sorted(keypoints["fish"].unique()) == ["frame_0001:1", "frame_0001:2"]
    lengths = measure_lengths(rig, check_keypoints(keypoints, "shapes")).set_index("fish")
    np.testing.assert_allclose(lengths.loc[["frame_0001:1", "frame_0001:2"], "length_mm"], [100.0, 150.0], atol=1e-9)
    np.testing.assert_allclose(lengths.loc["frame_0001:1", ["mouth_x", "mouth_y", "mouth_z"]].to_numpy(float), [0, 0, 0], atol=1e-9)


def test_calibration_round_trip_keeps_everything(tmp_path):
    rig = load_stereomorph_calibration(DATA / "stereomorph_cal.txt")
    save_stereomorph_calibration(rig, tmp_path / "cal.txt")
    again = load_stereomorph_calibration(tmp_path / "cal.txt")
    np.testing.assert_array_equal(again.left.coefficients, rig.left.coefficients)
    np.testing.assert_array_equal(again.right.coefficients, rig.right.coefficients)
    assert again.left.size == rig.left.size and again.extra == rig.extra
    assert (tmp_path / "cal.txt").read_text() == (DATA / "stereomorph_cal.txt").read_text()


def test_a_fishnb_rig_becomes_a_stereomorph_calibration(tmp_path, rng):
    rig = random_rig(rng, distortion=False)
    origin = np.array([0.0, 0.0, 300.0])
    p_world = rng.uniform([-100, -50, 250], [100, 50, 500], (50, 3))
    rms = lambda a, b: float(np.sqrt(np.nanmean(np.sum((np.asarray(a) - np.asarray(b)) ** 2, -1))))
    # In air, lens-free: a pinhole is a DLT, the file reproduces it exactly.
    save_stereomorph_calibration(rig.in_air(), tmp_path / "air.txt", origin)
    air = load_stereomorph_calibration(tmp_path / "air.txt")
    for side in (0, 1):
        assert rms(air.project(p_world - origin)[side], rig.in_air().project(p_world)[side]) < 1e-6
    # Through the glass the best DLT absorbs most of the refraction, not all of it.
    save_stereomorph_calibration(rig, tmp_path / "glass.txt", origin)
    glass = load_stereomorph_calibration(tmp_path / "glass.txt")
    for side in (0, 1):
        fitted = rms(glass.project(p_world - origin)[side], rig.project(p_world)[side])
        ignored = rms(air.project(p_world - origin)[side], rig.project(p_world)[side])
        assert 1.0 < fitted < 0.35 * ignored
    assert glass.extra["views"] == ["left", "right"] and glass.left.size == rig.left.size
    assert glass.extra["stereomorph"]["list"]["fishnb.origin.mm"]["vector"] == [0.0, 0.0, 300.0]


def test_shapes_round_trip_and_other_keypoints(tmp_path):
    keypoints = read_stereomorph_shapes(DATA / "stereomorph_shapes")
    extra = keypoints.iloc[:1].assign(keypoint="eye", u_left=1.0, v_left=2.0, u_right=np.nan, v_right=np.nan)
    table = check_keypoints(pd.concat([keypoints, extra], ignore_index=True), "t")
    write_stereomorph_shapes(table, tmp_path, views=("a_left", "b_right"))
    shape = load_stereomorph_shape(tmp_path / "a_left" / "frame_0001.txt")
    np.testing.assert_array_equal(shape["HT_1"], [960, 540])
    np.testing.assert_array_equal(shape["eye_1"], [1, 2])
    assert np.all(np.isnan(load_stereomorph_shape(tmp_path / "b_right" / "frame_0001.txt")["eye_1"]))
    again = read_stereomorph_shapes(tmp_path).sort_values(["fish", "keypoint"]).reset_index(drop=True)
    expected = table.sort_values(["fish", "keypoint"]).reset_index(drop=True)
    np.testing.assert_array_equal(again[["u_left", "v_left", "u_right", "v_right"]], expected[["u_left", "v_left", "u_right", "v_right"]])
    assert again["keypoint"].tolist() == expected["keypoint"].tolist()


def test_custom_landmark_prefixes_and_partial_fish(tmp_path):
    for view, shift in (("left", 0.0), ("right", -200.0)):
        (tmp_path / view).mkdir()
        save_stereomorph_shape({"SN_1": [960 + shift, 540], "FK_1": [860 + shift, 540], "SN_2": [900 + shift, 500]}, tmp_path / view / "img.txt")
    rig = load_stereomorph_calibration(DATA / "stereomorph_cal.txt")
    with pytest.raises(FishnbInputError, match="no landmark is named HT_n or CFP_n.*--landmarks.*FK_1"):
        read_stereomorph_shapes(tmp_path)
    save_stereomorph_shape({"FK_1": [0, 0]}, tmp_path / "left" / "only_left.txt")
    keypoints = read_stereomorph_shapes(tmp_path, ("SN", "FK"))
    lengths = measure_lengths(rig, check_keypoints(keypoints, "t")).set_index("fish")
    assert lengths.loc["img:1", "length_mm"] == pytest.approx(100.0, abs=1e-9)
    assert np.isnan(lengths.loc["img:2", "length_mm"]) and "no caudal_fin" in lengths.loc["img:2", "reason"]
    assert lengths.loc["only_left:1", "reason"] == "no mouth keypoint; no caudal_fin keypoint"  # kept, not dropped


def test_shapes_folder_errors(tmp_path):
    with pytest.raises(FishnbInputError, match="exactly two view folders.*found 0"):
        read_stereomorph_shapes(tmp_path)
    for view in ("a", "b"):
        (tmp_path / view).mkdir()
    save_stereomorph_shape({"HT_1": [1, 2]}, tmp_path / "a" / "x.txt")
    save_stereomorph_shape({"HT_1": [1, 2]}, tmp_path / "b" / "y.txt")
    with pytest.raises(FishnbInputError, match="no shape file name appears in both a/ and b/"):
        read_stereomorph_shapes(tmp_path)
    (tmp_path / "a" / "y.txt").write_text("<shapes type=list>\n\t<landmarks.pixel type=matrix rownames=TRUE colnames=FALSE nrow=1 ncol=2 as.numeric=TRUE >\n\t\tHT_1\t1\tx\n\t</landmarks.pixel>\n</shapes>\n")
    with pytest.raises(FishnbInputError, match=r"y.txt, line 3, column 2: 'x' is not a number"):
        read_stereomorph_shapes(tmp_path)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace("cal.coeff", "cal.other"), "no numeric 'cal.coeff'"),
        (lambda t: t.replace("\t\t0.001\t0.001\n", ""), "nrow=11 but the matrix has 10"),
        (lambda t: t.replace("\t\t960\t760\n", "\t\t960\tNA\n"), "NA values"),
        (lambda t: t.replace("<calibration type=list>", "<shapes type=list>").replace("</calibration>", "</shapes>"), "a <shapes> element"),
        (lambda t: t.replace("\t\tcam_R\t1920\t1080\n", "\t\tcam_R\t-1\t1080\n"), "no valid width and height for view 'cam_R'"),
    ],
)
def test_calibration_errors(tmp_path, edit, message):
    path = tmp_path / "cal.txt"
    path.write_text(edit((DATA / "stereomorph_cal.txt").read_text()))
    with pytest.raises(FishnbInputError, match=message):
        load_stereomorph_calibration(path)
