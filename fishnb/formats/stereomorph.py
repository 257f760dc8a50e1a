"""StereoMorph calibrations (11 DLT coefficients per view) and shape files.

StereoMorph (Olsen & Westneat 2015, used by CheckEM) writes

* a calibration file (``<calibration type=list>``) whose ``cal.coeff`` is an
  11 x V matrix, one column of DLT coefficients per view, named by view
  (``H7_L``, ``H7_R``), with the image sizes in ``img.size`` and the board in
  ``nx``, ``ny``, ``sq.size``;
* one shape file per image and view (``<shapes type=list>``) with the
  digitised 2D landmarks in ``landmarks.pixel`` (a matrix with one named row
  per landmark) or, after reconstruction, the 3D landmarks in ``landmarks``.

A shapes folder holds one subfolder per view (left, then right, by sorted
name) with one file per image; files pair across views by name.  Fish ``n``
of an image is the pair of landmarks ``HT_n`` (head tip) and ``CFP_n``
(caudal fork point); other prefixes are chosen with ``landmarks``.  Its
keypoint table names fish ``IMAGE:n``.  Landmarks named after another fishnb
keypoint (``eye_1``) are read as that keypoint.

Pixel coordinates are used as StereoMorph wrote them: its DLT coefficients
were fitted in the same coordinates, so no offset applies.
"""

import re
from pathlib import Path

import numpy as np
import pandas as pd

from fishnb.errors import FishnbInputError
from fishnb.formats.xml4r import RMatrix, RVector, dump_xml4r, parse_xml4r, xml4r_from_json, xml4r_to_json
from fishnb.geometry.dlt import DLTCamera, DLTRig, fit_dlt_to_view
from fishnb.keypoints import KEYPOINTS, LENGTH_FROM, LENGTH_TO
from fishnb.output import write_text
from fishnb.rig import Extra, StereoRig

DEFAULT_LANDMARKS = ("HT", "CFP")
CALIBRATION_ROOT, SHAPES_ROOT = "calibration", "shapes"


def _read_root(path: Path, root: str) -> dict:
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise FishnbInputError(f"{path}: not a text file; expected a StereoMorph <{root} type=list> file") from None
    name, contents = parse_xml4r(text, str(path))
    if name != root or not isinstance(contents, dict):
        raise FishnbInputError(f"{path}: the file is a <{name}> element; a StereoMorph {root} file starts with <{root} type=list>")
    return contents


def load_stereomorph_calibration(path: str | Path) -> DLTRig:
    """Read a StereoMorph calibration: the first two columns of ``cal.coeff`` are the left and right view.

    Everything else in the file (image sizes, board, errors) is kept in the
    rig's ``extra`` and written back by :func:`save_stereomorph_calibration`.
    """
    path = Path(path)
    contents = _read_root(path, CALIBRATION_ROOT)
    coefficients = contents.get("cal.coeff")
    if not isinstance(coefficients, RMatrix) or not coefficients.numeric:
        raise FishnbInputError(f"{path}: no numeric 'cal.coeff' matrix (11 DLT coefficients per view); is this a StereoMorph calibration?")
    values = coefficients.values
    if values.shape[0] != 11 or values.shape[1] < 2:
        raise FishnbInputError(f"{path}: 'cal.coeff' must be 11 rows x 2 or more views, got {values.shape[0]} x {values.shape[1]}")
    if values.shape[1] > 2:
        raise FishnbInputError(f"{path}: 'cal.coeff' has {values.shape[1]} views; fishnb measures with two (left, right)")
    if not np.all(np.isfinite(values)):
        raise FishnbInputError(f"{path}: 'cal.coeff' has NA values; the calibration did not finish")
    names = coefficients.colnames or ["left", "right"]
    sizes = _image_sizes(contents.get("img.size"), names, path)
    cameras = [DLTCamera.create(values[:, j], sizes[j]) for j in range(2)]
    return DLTRig(cameras[0], cameras[1], Extra({"stereomorph": xml4r_to_json(contents), "views": list(names)}))


def _image_sizes(matrix, names, path: Path) -> list:
    if not isinstance(matrix, RMatrix) or not matrix.numeric or matrix.values.shape[1] != 2:
        return [None, None]
    rows = matrix.rownames or names
    by_name = dict(zip(rows, matrix.values))
    sizes = []
    for j, name in enumerate(names):
        size = by_name.get(name, matrix.values[j] if j < len(matrix.values) else None)
        if size is None or not np.all(np.isfinite(size)) or np.any(np.asarray(size) <= 0):
            raise FishnbInputError(f"{path}: 'img.size' has no valid width and height for view {name!r}")
        sizes.append((int(size[0]), int(size[1])))
    return sizes


def save_stereomorph_calibration(rig: DLTRig | StereoRig, path: str | Path, origin_world=(0.0, 0.0, 300.0)) -> None:
    """Write a StereoMorph calibration file that StereoMorph reads back (``cal.coeff``, ``img.size``).

    Keys read from a StereoMorph file (board, errors) are written back
    unchanged; the coefficients and image sizes come from ``rig``.  A fishnb
    :class:`StereoRig` is first turned into DLTs by
    :func:`fishnb.geometry.dlt.fit_dlt_to_view`, in its world frame moved to
    ``origin_world`` (mm, a point in front of both cameras; recorded as
    ``fishnb.origin.mm``): exact for lens-free cameras in air, the best
    linear approximation through glass.
    """
    if isinstance(rig, StereoRig):
        left, right = (fit_dlt_to_view(*rig.view(side), origin_world) for side in ("left", "right"))
        rig = DLTRig(left, right, Extra({"stereomorph": xml4r_to_json({"fishnb.origin.mm": RVector([float(v) for v in origin_world])})}))
    extra = dict(rig.extra or {})
    contents = xml4r_from_json(extra.get("stereomorph", {"list": {}}))
    names = list(extra.get("views", ["left", "right"]))
    values = np.stack([np.asarray(rig.left.coefficients), np.asarray(rig.right.coefficients)], 1)
    contents["cal.coeff"] = RMatrix(values, None, names)
    if rig.left.size is not None and rig.right.size is not None:
        contents["img.size"] = RMatrix(np.array([rig.left.size, rig.right.size], dtype=float), names, ["w", "h"])
    write_text(path, dump_xml4r(CALIBRATION_ROOT, contents))


# ---------------------------------------------------------------- shapes


def load_stereomorph_shape(path: str | Path) -> dict[str, np.ndarray]:
    """Landmarks of one shape file, ``name -> (x, y)`` (or ``(x, y, z)`` for a 3D shape); NA gives NaN."""
    path = Path(path)
    contents = _read_root(path, SHAPES_ROOT)
    for key in ("landmarks.pixel", "landmarks"):
        matrix = contents.get(key)
        if isinstance(matrix, RMatrix):
            if not matrix.numeric or matrix.rownames is None:
                raise FishnbInputError(f"{path}: '{key}' must be a numeric matrix with one named row per landmark")
            return dict(zip(matrix.rownames, matrix.values))
    return {}


def save_stereomorph_shape(landmarks: dict[str, np.ndarray], path: str | Path) -> None:
    """Write one 2D shape file (``landmarks.pixel``) that StereoMorph's digitiser opens."""
    names = list(landmarks)
    values = np.array([landmarks[name] for name in names], dtype=float).reshape(len(names), 2)
    contents = {"scaling": RVector([None], None, False, True), "landmarks.pixel": RMatrix(values, names, None)}
    write_text(path, dump_xml4r(SHAPES_ROOT, contents))


def _view_folders(directory: Path) -> tuple[Path, Path]:
    views = sorted(p for p in directory.iterdir() if p.is_dir() and not p.name.startswith("."))
    if len(views) != 2:
        raise FishnbInputError(
            f"{directory}: a StereoMorph shapes folder holds exactly two view folders (left, then right by name); "
            f"found {len(views)}: {', '.join(p.name for p in views) or 'none'}"
        )
    return views[0], views[1]


def _keypoint_of(name: str, head: str, tail: str):
    """``(keypoint, fish number)`` of a landmark name, or None when it names no fishnb keypoint."""
    for prefix, keypoint in ((head, LENGTH_FROM), (tail, LENGTH_TO), *((k, k) for k in KEYPOINTS)):
        match = re.fullmatch(re.escape(prefix) + r"_(.+)", name)
        if match:
            return keypoint, match.group(1)
    return None


def read_stereomorph_shapes(directory: str | Path, landmarks=DEFAULT_LANDMARKS) -> pd.DataFrame:
    """Stereo keypoint table of a StereoMorph shapes folder (see the module docstring).

    Columns ``fish, keypoint, u_left, v_left, u_right, v_right, image``; a
    landmark digitised in one view only (or in an image of one view only)
    has NaN pixels in the other, so that its fish is reported unmeasured.
    """
    directory = Path(directory)
    head, tail = landmarks
    left_dir, right_dir = _view_folders(directory)
    left = {p.stem: p for p in left_dir.glob("*.txt")}
    right = {p.stem: p for p in right_dir.glob("*.txt")}
    if not set(left) & set(right):
        raise FishnbInputError(
            f"{directory}: no shape file name appears in both {left_dir.name}/ and {right_dir.name}/ "
            f"({len(left)} and {len(right)} .txt files); files pair across views by name"
        )
    rows, seen_names = [], set()
    for image in sorted(set(left) | set(right)):
        # An image digitised in one view only keeps its fish, unmeasured (NaN in the other view).
        shape_left = load_stereomorph_shape(left[image]) if image in left else {}
        shape_right = load_stereomorph_shape(right[image]) if image in right else {}
        for name in sorted(set(shape_left) | set(shape_right)):
            seen_names.add(name)
            found = _keypoint_of(name, head, tail)
            if found is None:
                continue
            nan = np.full(2, np.nan)
            uv_left = np.asarray(shape_left.get(name, nan), float)[:2]
            uv_right = np.asarray(shape_right.get(name, nan), float)[:2]
            rows.append({"fish": f"{image}:{found[1]}", "keypoint": found[0],
                         "u_left": uv_left[0], "v_left": uv_left[1], "u_right": uv_right[0], "v_right": uv_right[1],
                         "image": image})
    if not any(row["keypoint"] in (LENGTH_FROM, LENGTH_TO) for row in rows):
        raise FishnbInputError(
            f"{directory}: no landmark is named {head}_n or {tail}_n; choose the head and tail prefixes with "
            f"--landmarks HEAD,TAIL (landmarks found: {', '.join(sorted(seen_names)[:12]) or 'none'})"
        )
    return pd.DataFrame(rows, columns=["fish", "keypoint", "u_left", "v_left", "u_right", "v_right", "image"])


def write_stereomorph_shapes(keypoints: pd.DataFrame, directory: str | Path, views=("left", "right"), landmarks=DEFAULT_LANDMARKS) -> None:
    """Write a keypoint table as a StereoMorph shapes folder (inverse of :func:`read_stereomorph_shapes`).

    Fish ``IMAGE:n`` go to ``VIEW/IMAGE.txt`` as landmarks ``HEAD_n``,
    ``TAIL_n`` (and ``eye_n`` ...); a fish id without ``:`` is its own image
    with ``n = 1``.
    """
    if list(views) != sorted(views):
        raise ValueError(f"views must sort left first (StereoMorph folders pair by sorted name), got {views}")
    directory = Path(directory)
    prefix = {LENGTH_FROM: landmarks[0], LENGTH_TO: landmarks[1]}
    shapes: dict = {}
    for row in keypoints.itertuples(index=False):
        fish = str(row.fish)
        image, n = fish.rsplit(":", 1) if ":" in fish else (fish, "1")
        name = f"{prefix.get(row.keypoint, row.keypoint)}_{n}"
        for view, uv in zip(views, ((row.u_left, row.v_left), (row.u_right, row.v_right))):
            shapes.setdefault((view, image), {})[name] = np.asarray(uv, float)
    for (view, image), marks in shapes.items():
        (directory / view).mkdir(parents=True, exist_ok=True)
        save_stereomorph_shape(marks, directory / view / f"{image}.txt")
