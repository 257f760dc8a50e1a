"""OpenCV FileStorage stereo calibrations (YAML ``%YAML:1.0`` or XML ``<opencv_storage>``).

The keys are those of OpenCV's stereo samples and of VIAME: ``M1 D1 M2 D2``
(camera matrices, distortion in OpenCV's order, 4 to 14 coefficients) and
``R T`` from ``stereoCalibrate`` (``x_right = R x_left + T``), with the image
size in ``image_width``/``image_height`` (or ``width``/``height``, or
``imageSize``).  The conventions are fishnb's own (pixel (0, 0) is the centre
of the top-left pixel, world frame = left camera), so no value changes.

OpenCV knows no glass.  fishnb writes the port as extra keys
(``port_normal``, ``port_distance``, ``port_thickness``, ``port_n_air``,
``port_n_glass``, ``port_n_water``; ``port_right_*`` when the right camera
has its own), the right image size as ``image_width_right``/
``image_height_right`` when it differs, the rig's other keys as the JSON
string ``fishnb_extra``, and ``R1 R2 P1 P2 Q`` of ``stereoRectify`` for
tools that rectify; other readers ignore what they do not know, and
:func:`load_opencv` reads it all back.
"""

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from fishnb.errors import FishnbInputError
from fishnb.output import atomic_path
from fishnb.rig import FORMAT_VERSION, PORT_FIELDS, WORLD_POSE, StereoRig, rig_from_dict, rig_to_dict

_REQUIRED = ("M1", "D1", "M2", "D2", "R", "T")


def _open(path: Path, write: bool):
    import cv2

    try:
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE if write else cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as err:  # SystemError: the Python binding's form of some parse errors
        cause = getattr(err, "__cause__", None) or err
        raise FishnbInputError(f"{path}: OpenCV cannot parse it as FileStorage YAML/XML ({str(cause).strip().splitlines()[-1]})") from None
    if not storage.isOpened():
        raise FishnbInputError(f"{path}: OpenCV cannot open it as FileStorage YAML/XML")
    return storage


def _node_matrix(node, path: Path, key: str):
    """A FileStorage node as a matrix (None when it is not one); its data must fill its ``rows`` x ``cols``."""
    import cv2

    try:
        return node.mat()
    except cv2.error:
        raise FishnbInputError(f"{path}: {key!r} has a data list that does not fill its rows x cols; write rows, cols and data of the same matrix") from None


def _scalar(storage, key):
    node = storage.getNode(key)
    return None if node.empty() else node.real()


def _port(storage, prefix: str, path: Path) -> dict | None:
    node = storage.getNode(f"{prefix}normal")
    if node.empty():
        return None
    normal = _node_matrix(node, path, f"{prefix}normal")
    if normal is None:
        raise FishnbInputError(f"{path}: '{prefix}normal' is not a matrix (write it as !!opencv-matrix with rows, cols, dt, data)")
    port = {"normal": np.asarray(normal, float).ravel().tolist()}
    for field in PORT_FIELDS[1:]:
        value = _scalar(storage, f"{prefix}{field}")
        if value is not None:
            port[field] = value
    return port


def _size(storage, path: Path, suffix: str = ""):
    for w_key, h_key in ((f"image_width{suffix}", f"image_height{suffix}"), (f"width{suffix}", f"height{suffix}")):
        w, h = _scalar(storage, w_key), _scalar(storage, h_key)
        if w is not None and h is not None:
            return [int(w), int(h)]
    node = storage.getNode(f"imageSize{suffix}")
    if node.isSeq() and node.size() >= 2:  # cv::Size is written as the sequence [w, h]
        return [int(node.at(i).real()) for i in range(2)]
    matrix = _node_matrix(node, path, f"imageSize{suffix}") if node.isMap() else None
    if matrix is not None:
        return [int(v) for v in np.asarray(matrix).ravel()[:2]]
    return None


def load_opencv(path: str | Path, port: Mapping | None = None, image_size=None) -> StereoRig:
    """Read an OpenCV FileStorage stereo calibration (``M1 D1 M2 D2 R T``; YAML or XML).

    ``port`` gives the flat-port values (``normal``, ``distance``,
    ``thickness`` and optionally the indices) when the file has none (OpenCV
    does not know glass); without either the rig is in air.  The image size
    is read from the file when present, else taken from ``image_size`` or
    twice the principal point.
    """
    path = Path(path)
    if not path.is_file():
        raise FishnbInputError(f"{path}: no such calibration file")
    storage = _open(path, write=False)
    try:
        values = {}
        for key in _REQUIRED:
            node = storage.getNode(key)
            if node.empty():
                raise FishnbInputError(f"{path}: no {key!r} (an OpenCV stereo calibration has M1, D1, M2, D2, R, T)")
            values[key] = _node_matrix(node, path, key)
            if values[key] is None:
                raise FishnbInputError(f"{path}: {key!r} is not a matrix (write it as !!opencv-matrix with rows, cols, dt, data)")
        size_left = _size(storage, path) or (list(image_size) if image_size is not None else None)
        size_right = _size(storage, path, "_right") or size_left
        ports = _port(storage, "port_", path), _port(storage, "port_right_", path)
        extra_node = storage.getNode("fishnb_extra")
        extra_text = None if extra_node.empty() else extra_node.string()
    finally:
        storage.release()
    if size_left is None:
        size_left = size_right = [round(2 * values["M1"][0, 2] + 1), round(2 * values["M1"][1, 2] + 1)]
    try:
        extra = json.loads(extra_text) if extra_text else {}
    except json.JSONDecodeError as err:
        raise FishnbInputError(f"{path}: 'fishnb_extra' is not valid JSON ({err})") from None
    cameras = {
        "left": {"K": values["M1"], "dist": values["D1"].ravel(), "size": size_left, **WORLD_POSE},
        "right": {"K": values["M2"], "dist": values["D2"].ravel(), "size": size_right, "R": values["R"], "t": values["T"].ravel()},
    }
    shared = ports[0] if ports[0] is not None else port
    if ports[1] is not None:
        cameras["right"]["port"] = ports[1]
    data = {**extra, "fishnb_rig": FORMAT_VERSION, "units": "mm", "cameras": _lists(cameras), "port": shared}
    return rig_from_dict(data, str(path))


def _lists(value):
    if isinstance(value, dict):
        return {key: _lists(item) for key, item in value.items()}
    return np.asarray(value).tolist() if isinstance(value, np.ndarray) else value


def save_opencv(rig: StereoRig, path: str | Path) -> None:
    """Write ``rig`` as OpenCV FileStorage: YAML for ``.yml``/``.yaml``, XML for ``.xml``.

    Inverse of :func:`load_opencv` (the port, per-camera sizes and extra keys
    travel in the fishnb keys listed in the module docstring).
    """
    path = Path(path)
    if path.suffix.lower() not in (".yml", ".yaml", ".xml"):
        raise FishnbInputError(f"{path}: an OpenCV calibration is written as .yml, .yaml or .xml")
    data = rig_to_dict(rig)
    left, right = data["cameras"]["left"], data["cameras"]["right"]
    if np.abs(np.asarray(left["R"]) - np.eye(3)).max() > 1e-12 or np.abs(left["t"]).max() > 1e-12:
        raise FishnbInputError("the rig's left camera is not at the world origin; OpenCV's R, T need world = left camera")
    with atomic_path(path) as temp:
        storage = _open(temp, write=True)
        try:
            storage.write("image_width", int(left["size"][0]))
            storage.write("image_height", int(left["size"][1]))
            if right["size"] != left["size"]:
                storage.write("image_width_right", int(right["size"][0]))
                storage.write("image_height_right", int(right["size"][1]))
            matrices = {"M1": left["K"], "D1": [left["dist"]], "M2": right["K"], "D2": [right["dist"]], "R": right["R"], "T": np.reshape(right["t"], (3, 1))}
            for key, value in matrices.items():
                storage.write(key, np.asarray(value, dtype=np.float64))
            if right["size"] == left["size"]:
                for key, value in zip(("R1", "R2", "P1", "P2", "Q"), _rectify(matrices, left["size"])):
                    storage.write(key, value)
            for prefix, port in (("port_", data.get("port")), ("port_right_", right.get("port"))):
                if port is not None:
                    storage.write(f"{prefix}normal", np.asarray([port["normal"]], dtype=np.float64))
                    for field in PORT_FIELDS[1:]:
                        storage.write(f"{prefix}{field}", float(port[field]))
            if rig.extra:
                storage.write("fishnb_extra", json.dumps(rig.extra.as_dict()))
        finally:
            storage.release()


def _rectify(matrices, size):
    import cv2

    array = {key: np.asarray(value, dtype=np.float64) for key, value in matrices.items()}
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
        array["M1"], array["D1"], array["M2"], array["D2"], tuple(int(s) for s in size), array["R"], array["T"]
    )
    return R1, R2, P1, P2, Q
