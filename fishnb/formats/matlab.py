"""MATLAB stereo calibrations exported as plain values (``.mat`` or ``.json``).

Two layouts are read:

* the Computer Vision Toolbox's ``stereoParameters`` as plain values, e.g.
  ``s = toStruct(stereoParams); save("stereo.mat", "-struct", "s")`` or
  ``jsonencode(toStruct(stereoParams))``: ``CameraParameters1/2`` (with
  ``IntrinsicMatrix`` or ``K``, ``RadialDistortion``, ``TangentialDistortion``,
  ``ImageSize``) and ``RotationOfCamera2``/``TranslationOfCamera2`` or
  ``PoseCamera2`` (``R``, ``Translation``);
* Bouguet's Camera Calibration Toolbox ``Calib_Results_stereo.mat``
  (``fc_left``, ``cc_left``, ``kc_left``, ``alpha_c_left``, ... ``om``/``R``, ``T``).

MATLAB's conventions differ from OpenCV's (and fishnb's), and are converted:

* MATLAB multiplies row vectors from the right, ``x_2 = x_1 R + t``:
  ``RotationOfCamera2`` and ``IntrinsicMatrix`` are the transposes of
  OpenCV's ``R`` and ``K``.  ``PoseCamera2`` (R2022b on) is the pose of
  camera 2 in camera 1, ``x_1 = R_pose x_2 + t_pose``, so ``R = R_pose^T``,
  ``T = -R_pose^T t_pose``.
* MATLAB's pixel (1, 1) is the centre of the top-left pixel, OpenCV's is
  (0, 0): the principal point moves by -1 in x and y (as MATLAB's own
  ``stereoParametersToOpenCV`` does).  Bouguet's toolbox already uses (0, 0).
* ``ImageSize`` is ``[rows, columns]``, i.e. height first.
* The distortion model is OpenCV's: ``[k1 k2 p1 p2 k3]``.

MATLAB's world units are those of the board; fishnb needs millimetres
(``WorldUnits`` other than mm raises an error naming the field).
"""

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from fishnb.errors import FishnbInputError
from fishnb.rig import FORMAT_VERSION, WORLD_POSE, StereoRig, rig_from_dict

_UNIT_SCALE = {"mm": 1.0, "millimeters": 1.0, "millimetres": 1.0, "cm": 10.0, "centimeters": 10.0, "m": 1000.0, "meters": 1000.0}


def _load_mat(path: Path) -> dict:
    try:
        from scipy.io import loadmat
    except ImportError:
        raise FishnbInputError(f"{path}: reading .mat files needs scipy (pip install scipy)") from None
    try:
        data = loadmat(str(path), squeeze_me=True, struct_as_record=False, simplify_cells=True)
    except NotImplementedError:
        raise FishnbInputError(f"{path}: a MATLAB v7.3 (HDF5) file; save it with save(..., '-v7') or export JSON") from None
    except (ValueError, OSError) as err:
        raise FishnbInputError(f"{path}: not a readable MATLAB .mat file ({err})") from None
    return {key: value for key, value in data.items() if not key.startswith("__")}


def _fields(data: Mapping) -> Mapping:
    """The struct holding the stereo fields: the top level, or the one variable that holds them."""
    markers = ("CameraParameters1", "fc_left")
    if any(marker in data for marker in markers):
        return data
    inner = [value for value in data.values() if isinstance(value, Mapping) and any(m in value for m in markers)]
    if len(inner) == 1:
        return inner[0]
    return data


def _array(struct: Mapping, key: str, shape, where: str) -> np.ndarray:
    if key not in struct:
        raise FishnbInputError(f"{where}: no field {key!r}")
    try:
        array = np.asarray(struct[key], dtype=float)
    except (TypeError, ValueError):
        raise FishnbInputError(f"{where}.{key} must be numbers, got {struct[key]!r}") from None
    if array.size != int(np.prod(shape)):
        raise FishnbInputError(f"{where}.{key} must have {int(np.prod(shape))} values (shape {shape}), got {array.size}")
    return array.reshape(shape)


def _vision_camera(struct, where: str) -> dict:
    if not isinstance(struct, Mapping):
        raise FishnbInputError(f"{where} must be a struct of camera parameters")
    intrinsics = struct.get("Intrinsics", struct)
    if "K" in intrinsics:
        K = _array(intrinsics, "K", (3, 3), where)
    elif "IntrinsicMatrix" in intrinsics:
        K = _array(intrinsics, "IntrinsicMatrix", (3, 3), where).T
    else:
        raise FishnbInputError(f"{where}: no field 'IntrinsicMatrix' or 'K'")
    K = K.copy()
    K[0, 2] -= 1.0  # MATLAB's pixel (1, 1) is OpenCV's (0, 0)
    K[1, 2] -= 1.0
    radial = np.asarray(intrinsics.get("RadialDistortion", [0.0, 0.0]), float).ravel()
    tangential = np.asarray(intrinsics.get("TangentialDistortion", [0.0, 0.0]), float).ravel()
    if radial.size not in (2, 3) or tangential.size != 2:
        raise FishnbInputError(f"{where}: RadialDistortion needs 2 or 3 values and TangentialDistortion 2")
    k3 = radial[2] if radial.size == 3 else 0.0
    rows_cols = _array(intrinsics, "ImageSize", (2,), where)
    return {"K": K.tolist(), "dist": [radial[0], radial[1], tangential[0], tangential[1], k3], "size": [int(rows_cols[1]), int(rows_cols[0])]}


def _vision_pose(struct: Mapping, where: str) -> tuple[np.ndarray, np.ndarray]:
    if "RotationOfCamera2" in struct:
        R = _array(struct, "RotationOfCamera2", (3, 3), where).T
        T = _array(struct, "TranslationOfCamera2", (3,), where)
        return R, T
    pose = struct.get("PoseCamera2")
    if isinstance(pose, Mapping):
        if "R" in pose and "Translation" in pose:
            R_pose = _array(pose, "R", (3, 3), f"{where}.PoseCamera2")
            t_pose = _array(pose, "Translation", (3,), f"{where}.PoseCamera2")
        else:
            A = _array(pose, "A", (4, 4), f"{where}.PoseCamera2")
            R_pose, t_pose = A[:3, :3], A[:3, 3]
        return R_pose.T, -R_pose.T @ t_pose
    raise FishnbInputError(f"{where}: no 'RotationOfCamera2'/'TranslationOfCamera2' or 'PoseCamera2' (is this a stereoParameters struct?)")


def _units_scale(struct: Mapping, where: str) -> float:
    camera = struct.get("CameraParameters1", {})
    units = camera.get("WorldUnits", struct.get("WorldUnits", "mm")) if isinstance(camera, Mapping) else "mm"
    scale = _UNIT_SCALE.get(str(units).strip().lower())
    if scale is None:
        raise FishnbInputError(f"{where}.CameraParameters1.WorldUnits is {units!r}; fishnb needs mm, cm or m")
    return scale


def _vision(struct: Mapping, where: str) -> dict:
    scale = _units_scale(struct, where)
    left = _vision_camera(struct.get("CameraParameters1"), f"{where}.CameraParameters1")
    right = _vision_camera(struct.get("CameraParameters2"), f"{where}.CameraParameters2")
    R, T = _vision_pose(struct, where)
    right.update(R=R.tolist(), t=(T * scale).tolist())
    return {"left": left, "right": right}


def _bouguet_camera(struct: Mapping, side: str, where: str) -> dict:
    fc = _array(struct, f"fc_{side}", (2,), where)
    cc = _array(struct, f"cc_{side}", (2,), where)
    alpha = float(np.asarray(struct.get(f"alpha_c_{side}", 0.0), float))
    kc = np.asarray(struct.get(f"kc_{side}", np.zeros(5)), float).ravel()
    K = [[fc[0], alpha * fc[0], cc[0]], [0.0, fc[1], cc[1]], [0.0, 0.0, 1.0]]
    size = [int(np.asarray(struct[key])) for key in ("nx", "ny")] if "nx" in struct and "ny" in struct else None
    camera = {"K": K, "dist": np.pad(kc, (0, max(0, 5 - kc.size)))[:5].tolist()}
    if size is None:
        size = [round(2 * cc[0] + 1), round(2 * cc[1] + 1)]
    camera["size"] = size
    return camera


def _bouguet(struct: Mapping, where: str) -> dict:
    left, right = _bouguet_camera(struct, "left", where), _bouguet_camera(struct, "right", where)
    if "R" in struct:
        R = _array(struct, "R", (3, 3), where)
    else:
        import cv2

        R = cv2.Rodrigues(_array(struct, "om", (3,), where))[0]
    right.update(R=R.tolist(), t=_array(struct, "T", (3,), where).tolist())
    return {"left": left, "right": right}


def load_matlab(path: str | Path, port: Mapping | None = None) -> StereoRig:
    """Read a MATLAB stereo calibration (``.mat`` v5/v7 or ``.json``), converting its conventions.

    ``port`` adds the flat-port values, which MATLAB does not know; without
    it the rig is in air.
    """
    path = Path(path)
    if not path.is_file():
        raise FishnbInputError(f"{path}: no such calibration file")
    if path.read_bytes()[:6] == b"MATLAB":
        data = _load_mat(path)
    else:
        try:
            data = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise FishnbInputError(f"{path}: neither a MATLAB .mat file nor JSON ({err})") from None
    struct = _fields(data)
    where = str(path)
    if "CameraParameters1" in struct:
        cameras = _vision(struct, where)
    elif "fc_left" in struct:
        cameras = _bouguet(struct, where)
    else:
        raise FishnbInputError(
            f"{where}: no MATLAB stereo fields (CameraParameters1 of a stereoParameters struct, or fc_left of Bouguet's toolbox)"
        )
    cameras["left"].update(WORLD_POSE)
    return rig_from_dict({"fishnb_rig": FORMAT_VERSION, "units": "mm", "cameras": cameras, "port": port}, where)
