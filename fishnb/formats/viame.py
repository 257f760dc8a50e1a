"""VIAME / DIVE CSV: detections with head and tail keypoints and a length, one file per camera.

VIAME's CSV, as DIVE reads and writes it, has one row per detection::

    # 1: Detection or Track-id, 2: Video or Image Identifier, 3: Unique Frame Identifier,
    #   4-7: Img-bbox(TL_x, TL_y, BR_x, BR_y), 8: Detection or Length Confidence,
    #   9: Target Length (0 or -1 if invalid), 10-11+: Repeated Species, Confidence Pairs or Attributes
    3,img_0001.png,0,410.0,220.5,690.0,300.0,1.0,84.2,fish,0.97,(kp) head 420.0 260.0,(kp) tail 680.0 262.0

followed by optional ``(kp) head X Y``, ``(kp) tail X Y``, ``(atr) NAME VALUE``,
``(poly) ...`` and ``(note) ...`` fields.  A stereo pair is one CSV per
camera; detections with the same track id and frame in both are the same
fish (DIVE's multi-camera convention).  A stereo folder holds the two CSVs,
left then right by sorted name.

In the keypoint table a fish is ``FRAME:TRACK``; ``head`` becomes the mouth
and ``tail`` the caudal fin.  Pixels are used as written (VIAME measures in
OpenCV's pixel convention, as fishnb does).  :func:`write_viame` writes
fishnb's lengths back so that DIVE shows each fish's box, head-tail line and
length.

A single CSV is also an annotation set (:func:`read_viame_annotations`): one
fish per row, in the image column 2 names, with all five keypoints
(``(kp) head``, ``(kp) eye``, ``(kp) dorsal_fin``, ``(kp) ventral_fin``,
``(kp) tail``), the quality class ``(atr) quality`` and the keypoints
labelled but hidden ``(atr) hidden_keypoints``; :func:`write_viame_detections`
writes pre-labels that way.  Numbers are written in full, without exponent
(DIVE's parser takes none), so a file read back gives what was written.
"""

import csv
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd

from fishnb.errors import FishnbInputError
from fishnb.formats.annotations import (
    N_KEYPOINTS,
    Annotations,
    LabelledImage,
    QualitySidecar,
    box_around,
    box_notes,
    find_image,
    keypoint_columns,
    keypoint_notes,
    labelled_image,
    quality_index,
    relative_name,
    with_quality_sidecar,
)
from fishnb.keypoints import KEYPOINTS, LENGTH_FROM, LENGTH_TO, QUALITY_CLASSES
from fishnb.output import atomic_path
from fishnb.validate import image_size

HEADER = [
    "# 1: Detection or Track-id", "2: Video or Image Identifier", "3: Unique Frame Identifier",
    "4-7: Img-bbox(TL_x", "TL_y", "BR_x", "BR_y)", "8: Detection or Length Confidence",
    "9: Target Length (0 or -1 if invalid)", "10-11+: Repeated Species", "Confidence Pairs or Attributes",
]
DETECTION_COLUMNS = [
    "track", "image", "frame", "tl_x", "tl_y", "br_x", "br_y", "confidence", "length_mm",
    "species", "score", "head_u", "head_v", "tail_u", "tail_v", "keypoints", "attributes",
]
ENDS = {LENGTH_FROM: "head", LENGTH_TO: "tail"}  # VIAME's names of fishnb's mouth and caudal fin; other keypoints keep fishnb's
HIDDEN = "hidden_keypoints"  # attribute: the VIAME names of a fish's keypoints labelled but hidden (visibility 1)
_FIXED = ("track", "image", "frame", "tl_x", "tl_y", "br_x", "br_y", "confidence", "length")
_NUMBER = r"(-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)"
_KEYPOINT = re.compile(rf"^\(kp\)\s+(\S+)\s+{_NUMBER}\s+{_NUMBER}\s*$")
_ATTRIBUTE = re.compile(r"^\(atr\)\s+(\S+)\s+(.+)$")


def _number(text: str, where: str, column: str, integer: bool = False):
    try:
        value = float(text)
    except ValueError:
        raise FishnbInputError(f"{where}, column {column}: {text!r} is not a number") from None
    if integer:
        if not value.is_integer():
            raise FishnbInputError(f"{where}, column {column}: {text!r} is not a whole number")
        return int(value)
    return value


def _row(cells: list, where: str) -> dict:
    if len(cells) < 9:
        raise FishnbInputError(
            f"{where}: {len(cells)} fields; a VIAME CSV row has at least 9 "
            "(track, image, frame, TL_x, TL_y, BR_x, BR_y, confidence, length)"
        )
    row = {"track": _number(cells[0], where, "1 (track id)", integer=True), "image": cells[1].strip(),
           "frame": _number(cells[2], where, "3 (frame)", integer=True)}
    for column, name in zip(range(3, 9), _FIXED[3:]):
        row[name] = _number(cells[column], where, f"{column + 1} ({name})") if cells[column].strip() else math.nan
    length = row.pop("length")
    row["length_mm"] = length if length > 0 else math.nan
    row.update(species="", score=math.nan, head_u=math.nan, head_v=math.nan, tail_u=math.nan, tail_v=math.nan, keypoints={}, attributes={})
    i = 9
    while i + 1 < len(cells) and cells[i].strip() and not cells[i].lstrip().startswith("("):
        score = _number(cells[i + 1], where, f"{i + 2} (species score)")
        if not row["species"] or score > row["score"]:
            row.update(species=cells[i].strip(), score=score)
        i += 2
    for j, cell in enumerate(cells[i:], i + 1):
        cell = cell.strip()
        if cell.startswith("(kp)"):
            match = _KEYPOINT.match(cell)
            if match is None:
                raise FishnbInputError(f"{where}, column {j}: {cell!r} is not '(kp) NAME X Y' (e.g. '(kp) head 12.5 30')")
            name, uv = match.group(1), (float(match.group(2)), float(match.group(3)))
            row["keypoints"][name] = uv
            if name in ("head", "tail"):
                row[f"{name}_u"], row[f"{name}_v"] = uv
        elif cell.startswith("(atr)"):
            match = _ATTRIBUTE.match(cell)
            if match:
                row["attributes"][match.group(1)] = match.group(2)
    return row


def _rows(path: Path) -> list[tuple[str, dict]]:
    """The detections of a VIAME CSV, each with where it is (``FILE, line N``) for later messages."""
    if not path.is_file():
        raise FishnbInputError(f"{path}: no such VIAME CSV")
    rows = []
    with path.open(newline="", errors="replace") as handle:
        for number, cells in enumerate(csv.reader(handle), 1):
            if not cells or not "".join(cells).strip() or cells[0].lstrip().startswith("#"):
                continue
            where = f"{path}, line {number}"
            rows.append((where, _row(cells, where)))
    return rows


def read_viame(path: str | Path) -> pd.DataFrame:
    """Detections of one VIAME CSV: columns :data:`DETECTION_COLUMNS` (invalid lengths are NaN; ``keypoints``
    maps every ``(kp)`` name to ``(u, v)``)."""
    return pd.DataFrame([row for _, row in _rows(Path(path))], columns=DETECTION_COLUMNS)


def is_viame_csv(text: str) -> bool:
    """Whether a file's first characters are a VIAME CSV: its header comment, or a row of track id, image, frame, ... ."""
    first = text.splitlines()[0] if text else ""
    if first.startswith("#"):
        return "Detection or Track-id" in first
    cells = first.split(",")
    return len(cells) >= 9 and cells[0].strip().isdigit() and cells[2].strip().lstrip("-").isdigit()


def viame_keypoints(left: pd.DataFrame, right: pd.DataFrame, where: str = "VIAME") -> pd.DataFrame:
    """Stereo keypoint table from the detections of the left and right camera (paired by track and frame)."""
    for side, table in (("left", left), ("right", right)):
        duplicated = table.duplicated(["track", "frame"])
        if duplicated.any():
            row = table[duplicated].iloc[0]
            raise FishnbInputError(f"{where}: the {side} CSV has track {row.track} twice in frame {row.frame}")
    pairs = pd.merge(left, right, on=["track", "frame"], how="outer", suffixes=("_left", "_right"), sort=True)
    rows = []
    for pair in pairs.itertuples(index=False):
        image = pair.image_left if isinstance(pair.image_left, str) else pair.image_right
        for end, keypoint in (("head", LENGTH_FROM), ("tail", LENGTH_TO)):
            rows.append({
                "fish": f"{pair.frame}:{pair.track}", "keypoint": keypoint,
                "u_left": getattr(pair, f"{end}_u_left"), "v_left": getattr(pair, f"{end}_v_left"),
                "u_right": getattr(pair, f"{end}_u_right"), "v_right": getattr(pair, f"{end}_v_right"),
                "image": image, "frame": pair.frame, "track": pair.track,
                "species": pair.species_left if isinstance(pair.species_left, str) and pair.species_left else pair.species_right,
            })
    columns = ["fish", "keypoint", "u_left", "v_left", "u_right", "v_right", "image", "frame", "track", "species"]
    return pd.DataFrame(rows, columns=columns)


def stereo_csvs(directory: Path) -> tuple[Path, Path]:
    """The two CSVs of a VIAME stereo folder, left then right by sorted name."""
    files = sorted(p for p in directory.glob("*.csv") if not p.name.startswith("."))
    if len(files) != 2:
        raise FishnbInputError(
            f"{directory}: a VIAME stereo folder holds exactly two CSVs (left, then right by name); "
            f"found {len(files)}: {', '.join(p.name for p in files) or 'none'}"
        )
    return files[0], files[1]


def read_viame_stereo(directory: str | Path) -> pd.DataFrame:
    """Stereo keypoint table of a folder with the left and right VIAME CSVs."""
    left, right = stereo_csvs(Path(directory))
    return viame_keypoints(read_viame(left), read_viame(right), str(directory))


# ---------------------------------------------------------------- annotation sets


def _fish(where: str, row: dict, names: list[str], columns: np.ndarray) -> dict:
    """One row as :func:`fishnb.formats.annotations.labelled_image` takes it; ``names[columns[k]]`` is the VIAME name of
    fishnb's keypoint ``k``."""
    # DIVE keeps the attributes but only the head and tail points: a hidden keypoint without its (kp) is missing
    hidden = row["attributes"].get(HIDDEN, "").split()
    keypoints, visibility = np.full((N_KEYPOINTS, 2), np.nan), np.zeros(N_KEYPOINTS, np.int64)
    for k, column in enumerate(columns):
        name = names[column] if column >= 0 else None
        if name in row["keypoints"]:
            keypoints[k], visibility[k] = row["keypoints"][name], 1 if name in hidden else 2
    fish = {"keypoints": keypoints, "visibility": visibility,
            "quality": quality_index(row["attributes"].get("quality"), f"{where}, field '(atr) quality'")}
    box = np.array([row[name] for name in ("tl_x", "tl_y", "br_x", "br_y")])
    if np.isfinite(box).any():
        if not np.isfinite(box).all():
            raise FishnbInputError(f"{where}, columns 4-7 (box): give all four of TL_x, TL_y, BR_x, BR_y, or none")
        if box[2] < box[0] or box[3] < box[1]:
            raise FishnbInputError(f"{where}, columns 4-7 (box): the bottom-right corner ({box[2]:g}, {box[3]:g}) lies left of "
                                   f"or above the top-left one ({box[0]:g}, {box[1]:g})")
        if box[2] > box[0] and box[3] > box[1]:  # DIVE writes an empty box for a fish given by its keypoints
            fish["box"] = box
    if "box" not in fish and not np.isfinite(keypoints).all(axis=1).any():
        raise FishnbInputError(f"{where}: neither a box (columns 4-7) nor a keypoint of fishnb's")
    if np.isfinite(row["confidence"]):
        fish["score"] = row["confidence"]
    return fish


def read_viame_annotations(path: str | Path, keypoint_map: dict[str, str] | None = None, folders: list[Path] = (),
                           quality: QualitySidecar | None = None) -> Annotations:
    """The images and fish of one VIAME CSV (module docstring); ``quality``: a quality sidecar's classes for its fish.

    Each row is a fish of the image column 2 names, looked up in ``folders``
    and beside the CSV; the images come in the order the file first names
    them.  ``head`` and ``tail`` are the mouth and the caudal fin, other
    ``(kp)`` names map as in every format (``keypoint_map``); a keypoint a row
    lacks is missing.  The confidence (column 8) is the fish's score.  A
    VIAME CSV has rows for fish only, so images without fish are not in it.
    """
    path = Path(path)
    rows = _rows(path)
    names = list(dict.fromkeys(["head", "tail", *(name for _, row in rows for name in row["keypoints"])]))
    columns, unused = keypoint_columns(names, {**ENDS, **(keypoint_map or {})}, f"{path}, its (kp) fields")
    search, images = [*folders, path.parent], {}
    for where, row in rows:
        if not row["image"]:
            raise FishnbInputError(f"{where}, column 2 (image): empty; a VIAME CSV names each fish's image there")
        if row["image"] not in images:
            images[row["image"]] = (find_image(row["image"], search, f"{where}, column 2 (image)"), [])
        images[row["image"]][1].append(_fish(where, row, names, columns))
    result, made = [], 0
    for name, (file, fish) in images.items():
        item, boxes = labelled_image(file, image_size(file), fish, f"{path}, image {name!r}")
        result.append(item)
        made += boxes
    annotations = Annotations(path, "viame", result, keypoint_notes(columns, unused) + box_notes(made, sum(len(item) for item in result)))
    return with_quality_sidecar(annotations, quality, list(images))


# ---------------------------------------------------------------- writing


def _fish_metadata(keypoints: pd.DataFrame) -> pd.DataFrame:
    """Track id, frame, image and species of every fish, from the table's columns where it has them."""
    first = keypoints.groupby("fish", sort=False).first()
    images = first["image"].astype(str) if "image" in first else pd.Series("", index=first.index)
    if "frame" in first:
        frames = first["frame"].astype(int)
    else:
        # One frame per image, in image-name order (StereoMorph folders have no frame numbers).
        order = {name: i for i, name in enumerate(sorted(images.unique()))}
        frames = images.map(order).astype(int)
    tracks = first["track"].astype(int) if "track" in first else pd.Series(np.arange(1, len(first) + 1), index=first.index)
    species = first["species"].fillna("fish").replace("", "fish") if "species" in first else pd.Series("fish", index=first.index)
    return pd.DataFrame({"track": tracks, "frame": frames, "image": images, "species": species})


def _decimal(value: float) -> str:
    """``value`` in the fewest digits that read back as it, without exponent (DIVE's keypoint parser takes none)."""
    return np.format_float_positional(float(value), trim="-")


def viame_row(track: int, image: str, frame: int, box, confidence: float, length_mm: float, species: str, score: float,
              keypoints: dict, attributes: dict) -> list[str]:
    """The cells of one VIAME CSV row, numbers in full: ``keypoints`` maps VIAME names (``head``, ``tail``, ...) to
    ``(u, v)``, ``attributes`` become ``(atr)`` fields."""
    row = [str(int(track)), image, str(int(frame)), *(_decimal(v) for v in box), _decimal(confidence),
           _decimal(length_mm) if np.isfinite(length_mm) else "-1", species, _decimal(score)]
    row += [f"(kp) {name} {_decimal(u)} {_decimal(v)}" for name, (u, v) in keypoints.items()]
    return row + [f"(atr) {name} {value}" for name, value in attributes.items()]


def _viame_rows(keypoints: pd.DataFrame, lengths: pd.DataFrame, side: str) -> list[list[str]]:
    metadata = _fish_metadata(keypoints)
    by_fish = lengths.set_index("fish")
    rows = []
    for fish, points in keypoints.groupby("fish", sort=False):
        uv = points[[f"u_{side}", f"v_{side}"]].to_numpy(float)
        seen = np.isfinite(uv).all(1)
        if not seen.any():
            continue
        meta = metadata.loc[fish]
        length = by_fish["length_mm"].get(fish, math.nan) if fish in by_fish.index else math.nan
        ends = {}
        for keypoint, end in ENDS.items():
            at = np.flatnonzero((points["keypoint"] == keypoint).to_numpy() & seen)
            if at.size:
                ends[end] = uv[at[0]]
        attributes = {"fishnb_fish": fish}
        if fish in by_fish.index and np.isfinite(by_fish["reprojection_px"].get(fish, math.nan)):
            attributes["reprojection_px"] = f"{by_fish['reprojection_px'][fish]:.3f}"
        rows.append(viame_row(meta.track, meta.image, meta.frame, box_around(uv[seen]), 1.0, length, str(meta.species), 1.0, ends, attributes))
    return rows


def write_viame(keypoints: pd.DataFrame, lengths: pd.DataFrame, directory: str | Path, names=("left.csv", "right.csv")) -> tuple[Path, Path]:
    """Write fishnb's measurements as one VIAME CSV per camera, which DIVE loads as a stereo dataset.

    ``keypoints`` is the stereo keypoint table that was measured, ``lengths``
    the result of :func:`fishnb.lengths.measure_lengths`.  Each fish becomes a
    detection with a box around its keypoints (10 % margin), its head and
    tail keypoints, ``length_mm`` in column 9 (-1 when unmeasured) and the
    attributes ``fishnb_fish`` and ``reprojection_px``.  Track ids, frames,
    images and species come from the table when it has them (VIAME input),
    else fish are numbered 1, 2, ... and images get frames in name order.
    Returns the two paths.
    """
    if list(names) != sorted(names):
        raise ValueError(f"names must sort left first (stereo folders pair by sorted name), got {names}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = directory / names[0], directory / names[1]
    for side, path in zip(("left", "right"), paths):
        _write_rows(_viame_rows(keypoints, lengths, side), path)
    return paths


def _write_rows(rows: list[list[str]], path: Path) -> Path:
    with atomic_path(path) as temp, temp.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(HEADER)
        writer.writerows(rows)
    return path


def write_viame_detections(images: list[LabelledImage], path: str | Path) -> Path:
    """Pre-labels for DIVE: the fish of :class:`fishnb.formats.annotations.LabelledImage` s as one VIAME CSV.

    One row per fish: a track id of its own, the image's path relative to
    the CSV's folder, its index as the frame, the box, the detection score as
    the confidence (1 without one), no length (-1), species ``fish``, its
    labelled keypoints (mouth and caudal fin as VIAME's ``head`` and
    ``tail``, the others by fishnb's names), those labelled but hidden in the
    attribute ``hidden_keypoints`` and its quality class as the attribute
    ``quality``, every number in full.  :func:`read_viame_annotations` reads
    back what was written (images without fish aside: VIAME has no row for them).
    """
    path, rows = Path(path), []
    for frame, item in enumerate(images):
        name = relative_name(item.image, path.parent)
        for n in range(len(item)):
            labelled = [(ENDS.get(keypoint, keypoint), k) for k, keypoint in enumerate(KEYPOINTS) if item.visibility[n, k] > 0]
            score = float(item.score[n]) if item.score is not None and np.isfinite(item.score[n]) else 1.0
            attributes = {"quality": QUALITY_CLASSES[item.quality[n]]} if item.quality[n] >= 0 else {}
            hidden = [viame for viame, k in labelled if item.visibility[n, k] == 1]
            if hidden:
                attributes[HIDDEN] = " ".join(hidden)
            rows.append(viame_row(len(rows) + 1, name, frame, item.boxes_px[n], score, math.nan, "fish", score,
                                  {viame: item.keypoints_px[n, k] for viame, k in labelled}, attributes))
    return _write_rows(rows, path)
