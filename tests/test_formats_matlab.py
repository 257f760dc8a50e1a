"""MATLAB stereo calibrations: the transposed conventions and 1-based pixels, checked by MATLAB's own maths."""

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.io import savemat
from scipy.spatial.transform import Rotation

from fishnb.errors import FishnbInputError
from fishnb.formats.matlab import load_matlab

DATA = Path(__file__).parent / "data" / "formats"


def _stereo_struct(rng, units="mm"):
    """A toStruct(stereoParameters)-like dict with a skewed, off-centre camera and a turned right camera."""
    K1 = np.array([[1200.0, 0.5, 700.0], [0.0, 1190.0, 500.0], [0.0, 0.0, 1.0]])  # MATLAB's 1-based principal point
    K2 = np.array([[1150.0, 0.0, 660.0], [0.0, 1160.0, 470.0], [0.0, 0.0, 1.0]])
    R_row = Rotation.from_rotvec(rng.normal(0, 0.1, 3)).as_matrix()  # x2 = x1 R_row + t_row
    t_row = np.array([-120.0, 3.0, 8.0])
    camera = lambda K: {"IntrinsicMatrix": K.T, "RadialDistortion": [0.0, 0.0], "TangentialDistortion": [0.0, 0.0],
                        "ImageSize": [960.0, 1280.0], "WorldUnits": units}
    struct = {"CameraParameters1": camera(K1), "CameraParameters2": camera(K2), "RotationOfCamera2": R_row, "TranslationOfCamera2": t_row}
    return struct, K1, K2, R_row, t_row


def _matlab_pixels(points_cam1, K, R_row=np.eye(3), t_row=np.zeros(3)):
    """MATLAB's own maths: row vectors times matrices, then 1-based pixels."""
    x = points_cam1 @ R_row + t_row
    return ((x / x[:, 2:]) @ K.T)[:, :2]


def _json_ready(value):
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    return np.asarray(value).tolist() if isinstance(value, np.ndarray) else value


def _check_against_matlab(rig, K1, K2, R_row, t_row, scale=1.0):
    points = np.array([[0.0, 0.0, 800.0], [50.0, -30.0, 600.0], [-80.0, 40.0, 1000.0]])
    uv_left, uv_right, _, _ = rig.project(points * scale)
    np.testing.assert_allclose(uv_left, _matlab_pixels(points, K1) - 1.0, atol=1e-8)
    np.testing.assert_allclose(uv_right, _matlab_pixels(points, K2, R_row, t_row) - 1.0, atol=1e-8)


def test_json_export_matches_matlabs_projection(tmp_path, rng):
    struct, K1, K2, R_row, t_row = _stereo_struct(rng)
    path = tmp_path / "stereo.json"
    path.write_text(json.dumps(_json_ready(struct)))
    rig = load_matlab(path)
    assert rig.left.size == (1280, 960)
    np.testing.assert_allclose(rig.left.K[:2, 2], [699.0, 499.0])
    _check_against_matlab(rig, K1, K2, R_row, t_row)


def test_mat_file_with_a_nested_struct_and_cm(tmp_path, rng):
    struct, K1, K2, R_row, t_row = _stereo_struct(rng, units="cm")
    savemat(tmp_path / "stereo.mat", {"stereoParams": struct})
    rig = load_matlab(tmp_path / "stereo.mat")
    np.testing.assert_allclose(rig.right.t_cam_world, 10.0 * t_row)
    # In cm the MATLAB rig maps cm points; fishnb's maps the same points in mm.
    _check_against_matlab(rig, K1, K2, R_row, t_row, scale=10.0)


def test_pose_camera2_form_gives_the_same_rig(tmp_path, rng):
    struct, *_ = _stereo_struct(rng)
    path_old = tmp_path / "old.json"
    path_old.write_text(json.dumps(_json_ready(struct)))
    R_row, t_row = struct.pop("RotationOfCamera2"), struct.pop("TranslationOfCamera2")
    # R2022b: camera 2's pose in camera 1, x1 = R_pose x2 + t_pose, with the intrinsics as K.
    struct["PoseCamera2"] = {"R": R_row, "Translation": -R_row @ t_row}
    for key in ("CameraParameters1", "CameraParameters2"):
        camera = struct[key]
        camera["K"] = camera.pop("IntrinsicMatrix").T
    path_new = tmp_path / "new.json"
    path_new.write_text(json.dumps(_json_ready(struct)))
    old, new = load_matlab(path_old), load_matlab(path_new)
    np.testing.assert_allclose(new.right.R_cam_world, old.right.R_cam_world, atol=1e-12)
    np.testing.assert_allclose(new.right.t_cam_world, old.right.t_cam_world, atol=1e-12)
    np.testing.assert_allclose(new.left.K, old.left.K)


def test_distortion_order(tmp_path, rng):
    struct, *_ = _stereo_struct(rng)
    struct["CameraParameters1"].update(RadialDistortion=[-0.2, 0.05, 0.01], TangentialDistortion=[0.001, -0.002])
    path = tmp_path / "stereo.json"
    path.write_text(json.dumps(_json_ready(struct)))
    np.testing.assert_allclose(load_matlab(path).left.dist_coefficients(), [-0.2, 0.05, 0.001, -0.002, 0.01])


def test_bouguet_toolbox_results(tmp_path):
    om = np.array([0.01, -0.2, 0.03])
    T = np.array([-99.0, 1.0, 2.0])
    values = {"fc_left": [1000.0, 1001.0], "cc_left": [639.5, 479.5], "kc_left": [-0.1, 0.01, 0.0, 0.0, 0.0], "alpha_c_left": 0.0,
              "fc_right": [990.0, 991.0], "cc_right": [640.0, 480.0], "kc_right": [0.0] * 5, "alpha_c_right": 0.0,
              "om": om, "T": T, "nx": 1280.0, "ny": 960.0}
    savemat(tmp_path / "Calib_Results_stereo.mat", values)
    rig = load_matlab(tmp_path / "Calib_Results_stereo.mat")
    np.testing.assert_allclose(rig.right.R_cam_world, Rotation.from_rotvec(om).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rig.right.t_cam_world, T)
    np.testing.assert_allclose(rig.left.K[:2, 2], [639.5, 479.5])  # Bouguet's pixel (0, 0) is OpenCV's
    assert rig.left.size == (1280, 960)


def test_hand_made_file_equals_the_opencv_one():
    from fishnb.formats.opencv import load_opencv
    from fishnb.rig import rig_to_dict

    assert rig_to_dict(load_matlab(DATA / "matlab_stereo.json")) == rig_to_dict(load_opencv(DATA / "opencv_rig.yml"))


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda s: s.pop("TranslationOfCamera2"), "no field 'TranslationOfCamera2'"),
        (lambda s: s["CameraParameters2"].pop("IntrinsicMatrix"), r"CameraParameters2: no field 'IntrinsicMatrix' or 'K'"),
        (lambda s: s["CameraParameters1"].update(ImageSize=[960.0]), r"CameraParameters1.ImageSize must have 2 values"),
        (lambda s: s["CameraParameters1"].update(WorldUnits="inches"), "WorldUnits is 'inches'"),
        (lambda s: s.update(RotationOfCamera2=2 * np.eye(3)), "is not a rotation matrix"),
        (lambda s: [s.pop(k) for k in list(s)], "no MATLAB stereo fields"),
    ],
)
def test_errors_name_the_field(tmp_path, rng, edit, message):
    struct, *_ = _stereo_struct(rng)
    edit(struct)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(_json_ready(struct)))
    with pytest.raises(FishnbInputError, match=message):
        load_matlab(path)


def test_unreadable_files(tmp_path):
    (tmp_path / "x.mat").write_bytes(b"MATLAB 5.0 MAT-file, broken" + bytes(200))
    with pytest.raises(FishnbInputError, match="x.mat"):
        load_matlab(tmp_path / "x.mat")
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(FishnbInputError, match="neither a MATLAB .mat file nor JSON"):
        load_matlab(tmp_path / "x.json")
