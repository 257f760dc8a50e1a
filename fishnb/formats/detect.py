"""Recognise a calibration or a keypoint input by its content, and read it.

Calibrations: fishnb ``rig.json`` (``"fishnb_rig": 1``), OpenCV FileStorage
(``%YAML`` or ``<opencv_storage>``), StereoMorph (``<calibration type=list>``
with ``cal.coeff``), MATLAB (a ``.mat`` file, or JSON with
``CameraParameters1`` or ``fc_left``).  Keypoints: fishnb's CSV (``fish,
keypoint, u_left, ...``), EventMeasure point pairs (``Lx, Ly, Rx, Ry``), a
StereoMorph shapes folder (two view subfolders) or a VIAME stereo folder
(two CSVs).  Annotation sets (:func:`read_annotations`): COCO keypoints
JSON, a DeepLabCut CSV, a VIAME / DIVE CSV, a YOLO-pose folder or a fishnb
dataset.  File names and suffixes are not trusted; the first bytes decide.
"""

import json
from pathlib import Path

from fishnb.errors import FishnbInputError
from fishnb.formats.annotations import Annotations, quality_sidecar_path, read_quality_sidecar
from fishnb.formats.coco import read_coco
from fishnb.formats.deeplabcut import read_deeplabcut
from fishnb.formats.eventmeasure import read_eventmeasure
from fishnb.formats.matlab import load_matlab
from fishnb.formats.opencv import load_opencv
from fishnb.formats.rig_file import load_rig
from fishnb.formats.stereomorph import DEFAULT_LANDMARKS, load_stereomorph_calibration, read_stereomorph_shapes
from fishnb.formats.viame import is_viame_csv, read_viame_annotations, read_viame_stereo
from fishnb.formats.yolo import is_fishnb_dataset, read_yolo, yolo_yaml
from fishnb.lengths import check_keypoints, read_keypoints
from fishnb.rig import StereoRig

CALIBRATION_KINDS = {
    "fishnb": "fishnb rig.json",
    "opencv": "OpenCV FileStorage calibration",
    "stereomorph": "StereoMorph DLT calibration",
    "matlab": "MATLAB stereo calibration",
}
KEYPOINT_KINDS = {
    "fishnb": "fishnb keypoint CSV",
    "eventmeasure": "EventMeasure point-pair table",
    "stereomorph": "StereoMorph shapes folder",
    "viame": "VIAME stereo folder",
}
_HEAD_BYTES = 65536


def _head(path: Path) -> str:
    with path.open("rb") as handle:
        raw = handle.read(_HEAD_BYTES)
    return raw.decode("utf-8", errors="replace").lstrip("\ufeff \t\r\n")


def _is_matlab_json(data) -> bool:
    markers = ("CameraParameters1", "fc_left")
    if not isinstance(data, dict):
        return False
    return any(m in data for m in markers) or any(isinstance(v, dict) and any(m in v for m in markers) for v in data.values())


def calibration_kind(path: str | Path) -> str:
    """``"fishnb"``, ``"opencv"``, ``"stereomorph"`` or ``"matlab"``; an error says what was found instead."""
    path = Path(path)
    if not path.is_file():
        raise FishnbInputError(f"{path}: no such rig file")
    if path.read_bytes()[:6] == b"MATLAB":
        return "matlab"
    text = _head(path)
    if text.startswith("%YAML") or (text.startswith("<?xml") and "<opencv_storage>" in text) or text.startswith("<opencv_storage>"):
        return "opencv"
    if text.startswith("<calibration"):
        return "stereomorph"
    if text.startswith("<shapes"):
        raise FishnbInputError(f"{path}: a StereoMorph shape file, not a calibration (give it, in its shapes folder, to --keypoints)")
    if text.startswith("{"):
        try:
            data = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise FishnbInputError(f"{path}: starts like JSON but is not valid JSON ({err})") from None
        if isinstance(data, dict) and "fishnb_rig" in data:
            return "fishnb"
        if _is_matlab_json(data):
            return "matlab"
        raise FishnbInputError(f"{path}: JSON without 'fishnb_rig' (a fishnb rig) or 'CameraParameters1' (a MATLAB stereoParameters export)")
    raise FishnbInputError(
        f"{path}: not a calibration fishnb recognises; expected a fishnb rig.json, an OpenCV YAML/XML "
        "(%YAML or <opencv_storage>), a StereoMorph calibration (<calibration type=list>) or a MATLAB export (.mat, or JSON)"
    )


def load_calibration(path: str | Path, port=None, dlt: bool = True):
    """Read any calibration :func:`calibration_kind` recognises: the one loader of every ``--rig``.

    Returns a :class:`fishnb.rig.StereoRig` (fishnb, OpenCV, MATLAB; ``port``
    adds a flat port to OpenCV and MATLAB files, which know none) or a
    :class:`fishnb.geometry.dlt.DLTRig` (StereoMorph; DLT has no port).
    ``dlt=False`` turns a StereoMorph calibration into the StereoRig of its
    pinhole cameras too (:meth:`fishnb.rig.StereoRig.from_dlt`), for what
    needs cameras: matching along epipolar curves, image sizes.
    """
    kind = calibration_kind(path)
    if kind == "fishnb":
        return load_rig(path)
    if kind == "opencv":
        return load_opencv(path, port)
    if kind == "matlab":
        return load_matlab(path, port)
    rig = load_stereomorph_calibration(path)
    if dlt:
        return rig
    if rig.left.size is None or rig.right.size is None:
        raise FishnbInputError(f"{path}: the StereoMorph calibration has no image sizes ('img.size'); measuring images needs them")
    return StereoRig.from_dlt(rig)


def _header_cells(text: str) -> set:
    first = text.splitlines()[0] if text else ""
    return {cell.strip().strip('"') for cell in first.replace("\t", ",").split(",")}


def keypoints_kind(path: str | Path) -> str:
    """``"fishnb"``, ``"eventmeasure"``, ``"stereomorph"`` or ``"viame"``; an error says what was found instead."""
    path = Path(path)
    if path.is_dir():
        views = [p for p in path.iterdir() if p.is_dir() and not p.name.startswith(".") and any(p.glob("*.txt"))]
        if views:
            return "stereomorph"
        if any(path.glob("*.csv")):
            return "viame"
        raise FishnbInputError(
            f"{path}: a folder with neither view subfolders of .txt shape files (StereoMorph) nor CSVs (VIAME, left and right)"
        )
    if not path.is_file():
        raise FishnbInputError(f"{path}: no such keypoint file or folder")
    text = _head(path)
    if text.startswith("<shapes"):
        raise FishnbInputError(f"{path}: one StereoMorph shape file; give the shapes folder (one subfolder per view) instead")
    cells = _header_cells(text)
    if {"fish", "keypoint"} <= cells:
        return "fishnb"
    if {"Lx", "Ly", "Rx", "Ry"} <= cells:
        return "eventmeasure"
    if is_viame_csv(text):
        raise FishnbInputError(f"{path}: a VIAME CSV holds one camera; give the folder that holds the left and right CSVs")
    raise FishnbInputError(
        f"{path}: not a keypoint table fishnb recognises; expected the header fish,keypoint,u_left,v_left,u_right,v_right "
        "or an EventMeasure table with Lx, Ly, Rx, Ry (header found: "
        f"{', '.join(sorted(c for c in cells if c)) or 'none'})"
    )


def read_stereo_keypoints(path: str | Path, landmarks=DEFAULT_LANDMARKS):
    """Read any keypoint input :func:`keypoints_kind` recognises as a fishnb keypoint table (checked).

    ``landmarks`` are the head and tail prefixes of StereoMorph landmark
    names (``HT_1``, ``CFP_1``).
    """
    kind = keypoints_kind(path)
    if kind == "fishnb":
        return read_keypoints(path)
    if kind == "eventmeasure":
        table = read_eventmeasure(path)
    elif kind == "stereomorph":
        table = read_stereomorph_shapes(path, landmarks)
    else:
        table = read_viame_stereo(path)
    return check_keypoints(table, str(path))


# ---------------------------------------------------------------- annotation sets


def annotation_kind(path: str | Path) -> str:
    """``"coco"``, ``"yolo"``, ``"fishnb"``, ``"deeplabcut"`` or ``"viame"`` from the content; an error says what was found instead."""
    path = Path(path)
    if path.is_dir():
        if is_fishnb_dataset(path):
            return "fishnb"
        if yolo_yaml(path) is not None or ((path / "images").is_dir() and (path / "labels").is_dir()):
            return "yolo"
        raise FishnbInputError(f"{path}: a folder without dataset.yaml or images/ + labels/ (a YOLO-pose dataset); "
                               "give a COCO JSON, a DeepLabCut or VIAME / DIVE CSV, or a YOLO-pose folder")
    if not path.is_file():
        raise FishnbInputError(f"{path}: no such annotation file or folder")
    with path.open("rb") as handle:
        head = handle.read(4096).decode("utf-8", errors="replace").lstrip("\ufeff \t\r\n")
    if head.startswith("{"):
        return "coco"
    if head.split(",", 1)[0].strip().strip('"').lower() == "scorer":
        return "deeplabcut"
    if is_viame_csv(head):
        return "viame"
    if path.suffix.lower() in (".yaml", ".yml"):
        return "fishnb" if path.parent.joinpath("meta.json").is_file() else "yolo"
    raise FishnbInputError(f"{path}: not an annotation file fishnb recognises; expected a COCO keypoints JSON, a DeepLabCut "
                           "CollectedData CSV (first cell 'scorer'), a VIAME / DIVE CSV (track id, image, frame, box, ...) "
                           "or a YOLO-pose folder (dataset.yaml, images/, labels/)")


def read_annotations(path: str | Path, keypoint_map: dict[str, str] | None = None, images: str | Path | None = None,
                     quality: str | Path | None = None) -> Annotations:
    """Read any annotation set :func:`annotation_kind` recognises.

    ``keypoint_map`` (fishnb name -> theirs, :func:`fishnb.formats.annotations.parse_keypoint_map`)
    names keypoints that differ from fishnb's; ``images`` is a folder to
    look for the image files in (COCO, DeepLabCut and VIAME name them
    relative to somewhere else).  ``quality``: a quality sidecar CSV for a
    COCO, DeepLabCut or VIAME file (default: ``NAME.quality.csv`` beside it,
    where there is one; :func:`fishnb.formats.annotations.read_quality_sidecar`).
    """
    path, keypoint_map = Path(path), keypoint_map or {}
    kind = annotation_kind(path)
    folders = [Path(images)] if images is not None else []
    readers = {"coco": read_coco, "deeplabcut": read_deeplabcut, "viame": read_viame_annotations}
    if kind in readers:
        beside = quality_sidecar_path(path)
        sidecar = read_quality_sidecar(quality) if quality is not None else read_quality_sidecar(beside) if beside.is_file() else None
        return readers[kind](path, keypoint_map, folders, sidecar)
    if quality is not None:
        raise FishnbInputError(f"{quality}: a quality sidecar is for COCO, DeepLabCut and VIAME files; {path} is a YOLO-pose folder, "
                               "which keeps quality classes in .quality files beside its labels")
    return read_yolo(path.parent if path.is_file() else path, keypoint_map)
