import json

import cv2
import numpy as np
import pytest

from fishnb.errors import FishnbInputError
from fishnb.formats.opencv import load_opencv
from fishnb.formats.rig_file import load_rig, save_rig
from fishnb.rig import rig_to_dict
from fishnb.synth.rig import paper_rig
from tests.geometry_cases import rig_from_seed


def _write(tmp_path, data, name="rig.json"):
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def test_round_trip_keeps_values_and_extra_keys(tmp_path):
    rig = rig_from_seed(9).with_extra(calibration={"rms_px": 0.21, "views": ["a.png"]})
    data = rig_to_dict(rig)
    data["cameras"]["left"]["serial"] = "40123456"
    data["notes"] = "tank 3"
    path = _write(tmp_path, data)
    again = load_rig(path)
    assert again.extra["calibration"]["rms_px"] == 0.21
    save_rig(again, tmp_path / "again.json")
    assert json.loads((tmp_path / "again.json").read_text()) == data
    uv = rig.project(np.array([[5.0, 4.0, 250.0]]))
    np.testing.assert_allclose(np.asarray(again.project(np.array([[5.0, 4.0, 250.0]]))[1]), np.asarray(uv[1]), atol=1e-12)


def test_per_camera_port_override(tmp_path):
    data = rig_to_dict(paper_rig())
    data["cameras"]["right"]["port"] = {**data["port"], "thickness": 6.0}
    rig = load_rig(_write(tmp_path, data))
    assert float(rig.port_left.thickness) == 10.0 and float(rig.port_right.thickness) == 6.0
    assert rig_to_dict(rig)["cameras"]["right"]["port"]["thickness"] == 6.0


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d["cameras"]["left"].pop("K"), "cameras.left has no 'K'"),
        (lambda d: d["cameras"]["right"].update(t=[1.0, 2.0]), "cameras.right.t must have shape (3,)"),
        (lambda d: d["cameras"]["right"].update(R=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]), "not a rotation matrix"),
        (lambda d: d["cameras"]["left"].update(dist=[0.1, 0.2, 0.3]), "has 3 coefficients"),
        (lambda d: d["port"].update(distance=-10.0), "on the water side of the glass"),
        (lambda d: d["port"].pop("thickness"), "port has no 'thickness'"),
        (lambda d: d["port"].update(n_water="salty"), "port.n_water must be a number"),
        (lambda d: d.pop("fishnb_rig"), "is this a fishnb rig file"),
        (lambda d: d["cameras"].pop("right"), "'cameras' must hold 'left' and 'right'"),
        (lambda d: d["port"].update(n_water=0.9), "port.n_water is 0.9"),
        (lambda d: d["port"].update(n_glass=1.333, n_water=1.5), "port.n_water is 1.5"),
        (lambda d: d["cameras"]["left"].update(dist=[0.1, float("nan"), 0, 0, 0]), "cameras.left.dist contains NaN"),
        (lambda d: d["cameras"]["right"].update(dist=["a", 0, 0, 0, 0]), "cameras.right.dist must be numbers"),
        (lambda d: d["cameras"]["right"].pop("R"), "cameras.right has no 'R'"),
        (lambda d: d["cameras"]["right"].pop("t"), "cameras.right has no 't'"),
        (lambda d: d["cameras"]["right"].update(R=d["cameras"]["left"]["R"], t=d["cameras"]["left"]["t"]), "sit at the same place"),
        (lambda d: d["port"].update(normal=[-v for v in d["port"]["normal"]]), "normal points back at the left camera"),
    ],
)
def test_bad_rig_files_get_clear_messages(tmp_path, change, message):
    data = rig_to_dict(paper_rig())
    change(data)
    path = _write(tmp_path, data)
    with pytest.raises(FishnbInputError) as err:
        load_rig(path)
    assert message in str(err.value) and str(path) in str(err.value)


def test_non_unit_normal_is_normalised_with_a_warning(tmp_path):
    data = rig_to_dict(paper_rig())
    data["port"]["normal"] = [0.0, 0.0, 2.0]
    with pytest.warns(UserWarning, match="normalising"):
        rig = load_rig(_write(tmp_path, data))
    np.testing.assert_allclose(np.asarray(rig.port.normal), [0.0, 0.0, 1.0])


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(FishnbInputError, match="no such rig file"):
        load_rig(tmp_path / "nothing.json")
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    with pytest.raises(FishnbInputError, match="not valid JSON"):
        load_rig(broken)


@pytest.mark.parametrize("suffix", [".yml", ".xml"])
def test_opencv_stereo_calibration_is_read(tmp_path, suffix):
    rig = rig_from_seed(21)
    path = tmp_path / f"stereo{suffix}"
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, value in (
        ("M1", rig.left.K), ("D1", rig.left.dist_coefficients()), ("M2", rig.right.K),
        ("D2", rig.right.dist_coefficients()), ("R", rig.right.R_cam_world), ("T", rig.right.t_cam_world),
    ):
        storage.write(key, np.asarray(value, dtype=float).reshape(-1, 1) if np.ndim(value) == 1 else np.asarray(value))
    storage.write("image_width", 2448)
    storage.write("image_height", 2048)
    storage.release()
    port = {"normal": np.asarray(rig.port.normal).tolist(), "distance": float(rig.port.distance), "thickness": float(rig.port.thickness)}
    loaded = load_opencv(path, port=port)
    p = np.array([[10.0, -20.0, 300.0]])
    np.testing.assert_allclose(np.asarray(loaded.project(p)[1]), np.asarray(rig.project(p)[1]), atol=1e-9)
    assert loaded.left.size == (2448, 2048)
    in_air = load_rig(path)
    assert in_air.port_left is None and in_air.port_right is None


def test_opencv_file_without_the_stereo_keys(tmp_path):
    path = tmp_path / "mono.yml"
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    storage.write("camera_matrix", np.eye(3))
    storage.release()
    with pytest.raises(FishnbInputError, match="no 'M1'"):
        load_rig(path)


def test_rigs_that_differ_only_in_their_files_other_keys_share_compilations(monkeypatch):
    """``extra`` is static in the compiled functions: each recording of an archive, with its own notes, would trace them again."""
    import fishnb.rig

    rig = rig_from_seed(3)
    uv, right, _, _ = rig.project(np.array([[0.0, 0.0, 250.0], [20.0, 5.0, 260.0]]))
    rig.triangulate(uv, right)  # compiled for this geometry and these shapes
    traced = []
    real = fishnb.rig.triangulate
    monkeypatch.setattr(fishnb.rig, "triangulate", lambda *args, **kwargs: traced.append(1) or real(*args, **kwargs))
    again = rig.with_extra(notes="tank 3, 2025-03-17", calibration={"rms_px": 0.3})
    np.testing.assert_allclose(np.asarray(again.triangulate(uv, right).p_world), np.asarray(rig.triangulate(uv, right).p_world))
    assert traced == []
