"""DeepLabCut's labelled frames (``CollectedData_<scorer>.csv``), one animal per frame or several.

The CSV has a multi-row header and one row per labelled frame::

    scorer,,,alice,alice,alice,alice,...
    individuals,,,fish1,fish1,fish1,fish1,...     (multi-animal projects only)
    bodyparts,,,mouth,mouth,tail,tail,...
    coords,,,x,y,x,y,...
    labeled-data,tank1,img0042.png,812.4,433.0,,,...

The frame is named by the index columns (``labeled-data, tank1,
img0042.png``; older versions write one column ``labeled-data/tank1/img0042.png``),
relative to the project folder, two levels above the CSV; the image is
looked up there, beside the CSV, and in ``--images DIR``.  An empty cell or
NaN is a keypoint that was not labelled; an individual with no keypoint in a
frame is not in it, and a frame without any is an image without fish.
DeepLabCut's clicks are in image pixels with 0 at the centre of the first
pixel (matplotlib's ``imshow``), fishnb's convention, so they are used as
they are; every labelled keypoint counts as visible (DeepLabCut has no flag
for hidden ones), and a likelihood column (machine labels) is ignored.
The multi-animal individual ``single`` (DeepLabCut's unique bodyparts) is
not a fish.  Boxes are drawn around each fish's keypoints.  Quality classes
come from a quality sidecar, where there is one (:mod:`fishnb.formats.annotations`:
a fish is named by its number in the frame or its individual's name).
"""

import csv
from pathlib import Path

import numpy as np

from fishnb.errors import FishnbInputError
from fishnb.formats.annotations import (
    N_KEYPOINTS,
    Annotations,
    QualitySidecar,
    box_notes,
    find_image,
    keypoint_columns,
    keypoint_notes,
    labelled_image,
    with_quality_sidecar,
)
from fishnb.validate import image_size

HEADER_ROWS = ("scorer", "individuals", "bodyparts", "coords")
UNIQUE = "single"


def _header(rows: list[list[str]], path: Path) -> tuple[dict, int]:
    """The header rows by name and the number of index columns."""
    header = {}
    for number, row in enumerate(rows[:4], 1):
        name = row[0].strip().lower() if row else ""
        if name not in HEADER_ROWS:
            break
        header[name] = row
    for needed in ("scorer", "bodyparts", "coords"):
        if needed not in header:
            raise FishnbInputError(f"{path}: no {needed!r} header row; a DeepLabCut CollectedData CSV starts with scorer, "
                                   "(individuals,) bodyparts and coords rows")
    first = header["scorer"]
    index_columns = next((i for i, cell in enumerate(first) if i > 0 and cell.strip()), None)
    if index_columns is None:
        raise FishnbInputError(f"{path}, line 1: the scorer row names no scorer")
    return header, index_columns


def _groups(header: dict, index_columns: int, path: Path) -> dict:
    """``{(individual, bodypart): (x column, y column)}``."""
    width = len(header["coords"])
    for line, (name, row) in enumerate(header.items(), 1):
        if len(row) < width:
            raise FishnbInputError(f"{path}, line {line}: the {name} row has {len(row)} cells, the coords row {width}; "
                                   "every header row names each column")
    individuals = header.get("individuals", ["individuals"] + ["fish"] * (width - 1))
    groups = {}
    for column in range(index_columns, width):
        coord = header["coords"][column].strip().lower()
        key = (individuals[column].strip(), header["bodyparts"][column].strip())
        if coord in ("x", "y"):
            groups.setdefault(key, {})[coord] = column
        elif coord != "likelihood":
            raise FishnbInputError(f"{path}, line {len(header)}, column {column + 1}: coords {coord!r}; DeepLabCut writes x, y (and likelihood)")
    for (individual, bodypart), found in groups.items():
        if set(found) != {"x", "y"}:
            raise FishnbInputError(f"{path}, line {len(header)}: individual {individual!r}, bodypart {bodypart!r} has no "
                                   f"{'x' if 'x' not in found else 'y'} column")
    return groups


def _value(cell: str, where: str) -> float:
    text = cell.strip()
    if not text or text.lower() == "nan":
        return np.nan
    try:
        value = float(text)
    except ValueError:
        raise FishnbInputError(f"{where}: {cell!r} is not a number") from None
    if not np.isfinite(value):
        raise FishnbInputError(f"{where}: {cell!r} is not a finite number")
    return value


def read_deeplabcut(path: str | Path, keypoint_map: dict[str, str] | None = None, folders: list[Path] = (),
                    quality: QualitySidecar | None = None) -> Annotations:
    """The frames and fish of a DeepLabCut CollectedData CSV (module docstring); ``quality``: a quality sidecar's classes for its fish."""
    path = Path(path)
    with path.open(newline="", encoding="utf-8-sig", errors="replace") as handle:
        rows = list(csv.reader(handle))
    header, index_columns = _header(rows, path)
    groups = _groups(header, index_columns, path)
    individuals = [name for name in dict.fromkeys(individual for individual, _ in groups) if name != UNIQUE]
    bodyparts = list(dict.fromkeys(bodypart for individual, bodypart in groups if individual != UNIQUE))
    columns, unused = keypoint_columns(bodyparts, keypoint_map or {}, f"{path}, line {list(header).index('bodyparts') + 1} (bodyparts)")
    notes = keypoint_notes(columns, unused)
    if UNIQUE in {individual for individual, _ in groups}:
        notes.append(f"DeepLabCut's unique bodyparts (individual '{UNIQUE}') left out: they belong to no fish")
    search = [*folders, path.parent.parent.parent, path.parent]
    items, made, seen, names, individuals_of = [], 0, set(), [], []
    for number, row in enumerate(rows[len(header):], len(header) + 1):
        if not row or not "".join(row).strip():
            continue
        where = f"{path}, line {number}"
        name = "/".join(cell.strip() for cell in row[:index_columns] if cell.strip())
        if not name:
            raise FishnbInputError(f"{where}, column 1: no image name")
        if name in seen:
            raise FishnbInputError(f"{where}, column 1: the frame {name!r} is labelled twice")
        seen.add(name)
        if len(row) < len(header["coords"]):
            row = row + [""] * (len(header["coords"]) - len(row))
        image = find_image(name, search, f"{where}, column 1")
        fish, labelled_individuals = [], []
        for individual in individuals:
            keypoints = np.full((N_KEYPOINTS, 2), np.nan)
            for k, column in enumerate(columns):
                if column < 0 or (individual, bodyparts[column]) not in groups:
                    continue
                cells = groups[(individual, bodyparts[column])]
                keypoints[k] = [_value(row[cells[c]], f"{where}, column {cells[c] + 1} ({individual}, {bodyparts[column]}, {c})") for c in "xy"]
            labelled = np.isfinite(keypoints).all(axis=1)
            if labelled.any():
                fish.append({"keypoints": np.where(labelled[:, None], keypoints, np.nan), "visibility": np.where(labelled, 2, 0)})
                labelled_individuals.append([individual])
        item, boxes = labelled_image(image, image_size(image), fish, where)
        items.append(item)
        names.append(name)
        individuals_of.append(labelled_individuals)
        made += boxes
    annotations = Annotations(path, "deeplabcut", items, notes + box_notes(made, sum(len(item) for item in items)))
    return with_quality_sidecar(annotations, quality, names, individuals_of)
