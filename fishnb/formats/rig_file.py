"""The rig file at the edge: read a ``rig.json`` (or an OpenCV calibration by its suffix) and write one, atomically.

The rig and its JSON object are :mod:`fishnb.rig`'s; other calibration
formats, recognised by content, are :func:`fishnb.formats.detect.load_calibration`'s.
"""

import json
from pathlib import Path

from fishnb.errors import FishnbInputError
from fishnb.formats.opencv import load_opencv
from fishnb.output import write_json
from fishnb.rig import StereoRig, rig_from_dict, rig_to_dict

OPENCV_SUFFIXES = (".yml", ".yaml", ".xml")


def load_rig(path: str | Path) -> StereoRig:
    """Read a ``rig.json`` (or an OpenCV calibration, see :func:`fishnb.formats.opencv.load_opencv`, by its suffix)."""
    path = Path(path)
    if not path.is_file():
        raise FishnbInputError(f"{path}: no such rig file")
    if path.suffix.lower() in OPENCV_SUFFIXES:
        return load_opencv(path)
    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise FishnbInputError(f"{path}: not valid JSON ({err})") from None
    return rig_from_dict(data, str(path))


def save_rig(rig: StereoRig, path: str | Path) -> None:
    """Write ``rig.json`` (full float precision, extra keys preserved), atomically."""
    write_json(path, rig_to_dict(rig))
