"""EventMeasure (SeaGIS) point-pair tables: ``Lx, Ly, Rx, Ry`` per point, two points per length.

EventMeasure exports its stereo measurements as tab-separated text; the
image point pairs (``..._ImagePtPair.txt``, also read by CheckEM) have one row
per point, with the measurement's ``OpCode`` and ``ImagePtPair`` number, the
point's ``Index`` (0 and 1 for the two ends of a length) and its pixels in
the left (``Lx, Ly``) and right (``Rx, Ry``) image::

    OpCode  ImagePtPair  Index  Lx      Ly      Rx      Ry      Frame
    FH50    4            0      1021.5  655.0   803.25  650.5   38005
    FH50    4            1      1212.0  690.5   990.0   684.0   38005

A comma-separated copy reads the same.  Each ``OpCode:ImagePtPair`` is one
fish: point 0 (the snout) becomes the mouth and point 1 (the fork) the caudal
fin; without an ``Index`` column the points keep their order in the file.  A
pair with one point (a 3D point measurement) is triangulated and reported
without a length.  Pixels are used as written.
"""

from pathlib import Path

import numpy as np
import pandas as pd

from fishnb.errors import FishnbInputError
from fishnb.keypoints import LENGTH_FROM, LENGTH_TO

PIXEL_COLUMNS = ("Lx", "Ly", "Rx", "Ry")


def _delimiter(path: Path) -> str:
    with path.open(errors="replace") as handle:
        header = handle.readline()
    return "\t" if "\t" in header else ","


def _numbers(table: pd.DataFrame, column: str, where: str) -> np.ndarray:
    text = table[column].astype(str).str.strip()
    values = pd.to_numeric(text.where(text != "", np.nan), errors="coerce")
    bad = values.isna() & text.ne("") & text.str.lower().ne("nan")
    for i in np.flatnonzero(bad.to_numpy())[:1]:
        raise FishnbInputError(f"{where}, line {i + 2}, column {column}: {text.iloc[i]!r} is not a number")
    return values.to_numpy(float)


def read_eventmeasure(path: str | Path) -> pd.DataFrame:
    """Stereo keypoint table of an EventMeasure point-pair table (see the module docstring).

    Columns ``fish, keypoint, u_left, v_left, u_right, v_right`` plus
    ``image`` and ``frame`` when the table names the left file and frame.
    """
    path = Path(path)
    if not path.is_file():
        raise FishnbInputError(f"{path}: no such EventMeasure table")
    try:
        # EventMeasure writes the Windows code page: undecodable bytes (in names, comments) must not stop the pixels.
        table = pd.read_csv(path, sep=_delimiter(path), dtype=str, keep_default_na=False, encoding_errors="replace")
    except (pd.errors.ParserError, pd.errors.EmptyDataError) as err:
        raise FishnbInputError(f"{path}: not a readable tab- or comma-separated table ({err})") from None
    table.columns = [str(c).strip() for c in table.columns]
    missing = [c for c in ("ImagePtPair", *PIXEL_COLUMNS) if c not in table.columns]
    if missing:
        raise FishnbInputError(
            f"{path}: missing column(s) {', '.join(missing)}; an EventMeasure point-pair table has "
            f"ImagePtPair, Lx, Ly, Rx, Ry (and OpCode, Index) (found {', '.join(table.columns)})"
        )
    pixels = np.stack([_numbers(table, c, str(path)) for c in PIXEL_COLUMNS], 1)
    pair = table["ImagePtPair"].astype(str).str.strip()
    opcode = table["OpCode"].astype(str).str.strip() if "OpCode" in table else pd.Series("", index=table.index)
    fish = np.where(opcode.ne(""), opcode + ":" + pair, pair)
    order = _numbers(table, "Index", str(path)) if "Index" in table else np.arange(len(table), dtype=float)
    rows = []
    for name, index in pd.Series(range(len(table))).groupby(fish, sort=False).indices.items():
        index = index[np.argsort(order[index], kind="stable")]
        if index.size > 2:
            lines = ", ".join(str(i + 2) for i in index)
            raise FishnbInputError(f"{path}, lines {lines}: ImagePtPair {name} has {index.size} points; fishnb measures two-point lengths")
        for i, keypoint in zip(index, (LENGTH_FROM, LENGTH_TO)):
            row = {"fish": name, "keypoint": keypoint, "u_left": pixels[i, 0], "v_left": pixels[i, 1],
                   "u_right": pixels[i, 2], "v_right": pixels[i, 3]}
            for column, key in (("FilenameLeft", "image"), ("Filename", "image"), ("FrameLeft", "frame"), ("Frame", "frame")):
                if column in table and key not in row and table[column].iloc[i].strip():
                    row[key] = table[column].iloc[i].strip()
            rows.append(row)
    keypoints = pd.DataFrame(rows)
    if "frame" in keypoints:
        keypoints["frame"] = pd.to_numeric(keypoints["frame"], errors="coerce")
        if keypoints["frame"].isna().any() or not np.all(keypoints["frame"] == np.round(keypoints["frame"])):
            keypoints = keypoints.drop(columns="frame")
    return keypoints
