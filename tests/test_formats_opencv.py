"""OpenCV FileStorage calibrations: hand-made files, round trips, errors."""

from pathlib import Path

import numpy as np
import pytest

from fishnb.errors import FishnbInputError
from fishnb.formats.opencv import load_opencv, save_opencv
from fishnb.formats.rig_file import load_rig
from fishnb.geometry.port import FlatPort
from fishnb.rig import StereoRig, rig_to_dict
from fishnb.synth.rig import paper_rig, random_rig

DATA = Path(__file__).parent / "data" / "formats"
K = [[1000.0, 0.0, 640.0], [0.0, 1000.0, 480.0], [0.0, 0.0, 1.0]]

XML = """<?xml version="1.0"?>
<opencv_storage>
<imageSize>1280 960</imageSize>
<M1 type_id="opencv-matrix"><rows>3</rows><cols>3</cols><dt>d</dt><data>1000. 0. 640. 0. 1000. 480. 0. 0. 1.</data></M1>
<D1 type_id="opencv-matrix"><rows>1</rows><cols>4</cols><dt>d</dt><data>-0.1 0.01 0. 0.</data></D1>
<M2 type_id="opencv-matrix"><rows>3</rows><cols>3</cols><dt>d</dt><data>1000. 0. 640. 0. 1000. 480. 0. 0. 1.</data></M2>
<D2 type_id="opencv-matrix"><rows>1</rows><cols>4</cols><dt>d</dt><data>0. 0. 0. 0.</data></D2>
<R type_id="opencv-matrix"><rows>3</rows><cols>3</cols><dt>d</dt><data>0. -1. 0. 1. 0. 0. 0. 0. 1.</data></R>
<T type_id="opencv-matrix"><rows>3</rows><cols>1</cols><dt>d</dt><data>-100. 0. 5.</data></T>
</opencv_storage>
"""


def test_hand_made_yaml_reads_the_known_rig():
    rig = load_opencv(DATA / "opencv_rig.yml")
    np.testing.assert_array_equal(rig.left.K, K)
    np.testing.assert_array_equal(rig.right.t_cam_world, [-100, 0, 0])
    assert rig.left.size == rig.right.size == (1280, 960) and rig.port_left is None
    np.testing.assert_allclose(rig.right.centre_world, [100, 0, 0])
    uv_left, uv_right, _, _ = rig.project(np.array([[0.0, 0.0, 1000.0]]))
    np.testing.assert_allclose(uv_left, [[640, 480]], atol=1e-9)
    np.testing.assert_allclose(uv_right, [[540, 480]], atol=1e-9)


def test_hand_made_xml_reads_the_known_rig(tmp_path):
    path = tmp_path / "stereo.xml"
    path.write_text(XML)
    rig = load_opencv(path)
    np.testing.assert_array_equal(rig.left.dist_coefficients(), [-0.1, 0.01, 0, 0])
    np.testing.assert_array_equal(rig.right.R_cam_world, [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_array_equal(rig.right.t_cam_world, [-100, 0, 5])
    assert rig.left.size == (1280, 960)


def _rigs():
    rng = np.random.default_rng(7)
    in_air = random_rig(rng).in_air()
    refractive = random_rig(rng).with_extra(calibration={"rms_px": 0.31, "images": 24})
    # Its own port for the right camera, a 14-coefficient lens, another image size.
    left = paper_rig().left
    right = refractive.right.__class__.create(
        refractive.right.K, np.linspace(-0.1, 0.05, 14) * 0.1, refractive.right.R_cam_world, refractive.right.t_cam_world, (2000, 1500)
    )
    own_port = FlatPort.create(np.array([0.05, 0.0, 1.0]) / np.hypot(0.05, 1.0), 45.0, 8.0, 1.0, 1.49, 1.34)
    mixed = StereoRig(left, right, refractive.port_left, own_port)
    return {"in_air": in_air, "refractive": refractive, "mixed": mixed}


@pytest.mark.parametrize("suffix", [".yml", ".yaml", ".xml"])
@pytest.mark.parametrize("name", ["in_air", "refractive", "mixed"])
def test_round_trip_gives_the_same_rig(tmp_path, suffix, name):
    rig = _rigs()[name]
    path = tmp_path / f"stereo{suffix}"
    save_opencv(rig, path)
    again = load_opencv(path)
    assert rig_to_dict(again) == rig_to_dict(rig)
    assert rig_to_dict(load_rig(path)) == rig_to_dict(rig)  # load_rig reads OpenCV by suffix


def test_written_file_is_plain_opencv(tmp_path):
    import cv2

    rig = _rigs()["refractive"]
    save_opencv(rig, tmp_path / "stereo.yml")
    storage = cv2.FileStorage(str(tmp_path / "stereo.yml"), cv2.FILE_STORAGE_READ)
    np.testing.assert_array_equal(storage.getNode("M1").mat(), rig.left.K)
    np.testing.assert_array_equal(storage.getNode("T").mat().ravel(), rig.right.t_cam_world)
    assert storage.getNode("port_distance").real() == float(rig.port.distance)
    # The rectification OpenCV would compute for this rig is there too.
    assert storage.getNode("Q").mat().shape == (4, 4)
    storage.release()


def test_port_given_separately(tmp_path):
    rig = load_opencv(DATA / "opencv_rig.yml", port={"normal": [0, 0, 1], "distance": 40.0, "thickness": 10.0})
    assert float(rig.port_left.distance) == 40.0 and float(rig.port_right.n_water) == 1.333


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace("T: !!opencv-matrix", "T_other: !!opencv-matrix"), "no 'T'"),
        (lambda t: t.replace("data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]", "data: [ 2., 0., 0., 0., 1., 0., 0., 0., 1. ]"), "cameras.right.R is not a rotation"),
        (lambda t: t.replace("rows: 1\n   cols: 5", "rows: 1\n   cols: 3", 1).replace("data: [ 0., 0., 0., 0., 0. ]", "data: [ 0., 0., 0. ]", 1), "cameras.left.dist has 3 coefficients"),
        (lambda t: t.replace("%YAML:1.0", "%YAML:1.0\n: : :"), "OpenCV cannot"),
    ],
)
def test_errors_name_file_and_field(tmp_path, edit, message):
    path = tmp_path / "bad.yml"
    path.write_text(edit((DATA / "opencv_rig.yml").read_text()))
    with pytest.raises(FishnbInputError, match=message) as error:
        load_opencv(path)
    assert "bad.yml" in str(error.value)


def test_writer_refuses_other_suffixes_and_moved_world(tmp_path):
    with pytest.raises(FishnbInputError, match="written as .yml"):
        save_opencv(paper_rig(), tmp_path / "rig.json")
    rig = paper_rig()
    moved = StereoRig(rig.right, rig.left, rig.port_left, rig.port_right)
    with pytest.raises(FishnbInputError, match="not at the world origin"):
        save_opencv(moved, tmp_path / "rig.yml")
