"""Labelled fish in single images, read from the annotation tools people label with, and written back.

An annotation set is a list of :class:`LabelledImage`: per image its fish's
boxes, five keypoints in fishnb's order (``mouth, eye, dorsal_fin,
ventral_fin, caudal_fin``), their visibility and an optional quality class,
all in fishnb's pixel convention (0 = the centre of the first pixel).
:func:`read_annotations` recognises the file by its content:

- a COCO keypoints JSON (CVAT "COCO Keypoints 1.0", Label Studio through a
  COCO converter, fishnb's own writer): :mod:`fishnb.formats.coco`;
- an ultralytics YOLO-pose folder (``dataset.yaml`` + ``images/`` +
  ``labels/``), fishnb's synthetic layout among them:
  :mod:`fishnb.formats.yolo`;
- a DeepLabCut ``CollectedData_*.csv`` (one animal or several):
  :mod:`fishnb.formats.deeplabcut`;
- a VIAME / DIVE CSV (one camera): :mod:`fishnb.formats.viame`.

Keypoints map to fishnb's by name (case, spaces and hyphens do not count);
others by a map ``{fishnb: theirs}`` (``--keypoint-map
dorsal_fin=backfin,caudal_fin=tail``).  A keypoint a file does not give is
missing (NaN, visibility 0), never a zero.  A fish without a box gets one
around its keypoints.  Every malformed entry is refused with the file, the
entry and the field.

A quality class per fish is optional.  COCO gives it as the attribute
``quality``, VIAME as ``(atr) quality``, fishnb's YOLO folders in
``.quality`` files; for COCO, DeepLabCut and VIAME files (DeepLabCut has no
place for it) a quality sidecar
(:func:`read_quality_sidecar`) is a CSV beside the file, ``NAME.quality.csv``
(``labels.json`` -> ``labels.quality.csv``), or named with ``--quality``::

    image,fish,quality
    tank/0001.jpg,1,high
    tank/0001.jpg,2,low

``image`` as the annotation file names it (COCO ``file_name``, DeepLabCut's
frame path, VIAME's column 2), or its file name alone where that is unique; ``fish`` the
fish's number in that image, from 1, in the file's order (COCO: its
annotations of that image; DeepLabCut: its individuals labelled in that
frame), or a DeepLabCut individual's name; ``quality`` ``low``, ``medium``,
``high`` or 0, 1, 2.  Fish the sidecar leaves out keep what the file gives
(none, or COCO's attribute); a sidecar's class wins over the attribute.
"""

import csv
import json
import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from fishnb.errors import FishnbInputError
from fishnb.keypoints import KEYPOINTS, LENGTH_FROM, LENGTH_TO, QUALITY_CLASSES
from fishnb.validate import image_size

N_KEYPOINTS = len(KEYPOINTS)
BOX_MARGIN = 0.1  # a box made from keypoints reaches this share of their extent's diagonal beyond them
ANNOTATION_KINDS = {
    "coco": "COCO keypoints JSON",
    "yolo": "ultralytics YOLO-pose folder",
    "fishnb": "fishnb dataset folder",
    "deeplabcut": "DeepLabCut CollectedData CSV",
    "viame": "VIAME / DIVE CSV",
}


@dataclass(frozen=True)
class LabelledImage:
    """One image and its fish, in image pixels (fishnb's centre convention).

    ``boxes_px`` ``(n, 4)`` x1, y1, x2, y2; ``keypoints_px`` ``(n, 5, 2)``,
    NaN where not labelled; ``visibility`` ``(n, 5)`` YOLO flags (0
    unlabelled, 1 labelled but hidden, 2 visible); ``quality`` ``(n,)``
    class index, -1 where there is none; ``score`` ``(n,)`` detection scores
    of predicted fish (pre-labels), None for fish a person labelled.
    """

    image: Path
    size: tuple[int, int]  # (width, height)
    boxes_px: np.ndarray
    keypoints_px: np.ndarray
    visibility: np.ndarray
    quality: np.ndarray
    score: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.quality)


@dataclass(frozen=True)
class Annotations:
    """What one annotation file or folder holds: its images and what the import had to decide (``notes``)."""

    path: Path
    kind: str
    images: list[LabelledImage]
    notes: list[str] = field(default_factory=list)

    @property
    def fish(self) -> int:
        return sum(len(item) for item in self.images)

    @property
    def has_quality(self) -> bool:
        return any(bool(np.any(item.quality >= 0)) for item in self.images)

    def describe(self) -> str:
        """One line: kind, images, fish, quality labels."""
        quality = "with quality labels" if self.has_quality else "no quality labels"
        return f"{self.path}: {ANNOTATION_KINDS[self.kind]}, {len(self.images)} images, {self.fish} fish, {quality}"


def empty_image(image: Path, size: tuple[int, int]) -> LabelledImage:
    """An image without fish."""
    return LabelledImage(Path(image), tuple(size), np.zeros((0, 4)), np.zeros((0, N_KEYPOINTS, 2)), np.zeros((0, N_KEYPOINTS), np.int64),
                         np.zeros(0, np.int64))


# ---------------------------------------------------------------- keypoint names


def _normalised(name: str) -> str:
    return re.sub(r"[\s\-]+", "_", str(name).strip().lower())


def parse_keypoint_map(text: str | None) -> dict[str, str]:
    """``"dorsal_fin=backfin,caudal_fin=tail"`` (fishnb=theirs) as ``{fishnb: theirs}``; checked against fishnb's names."""
    if not text:
        return {}
    mapping = {}
    for part in text.split(","):
        ours, sep, theirs = (p.strip() for p in part.partition("="))
        if not sep or not ours or not theirs:
            raise FishnbInputError(f"--keypoint-map: {part.strip()!r} is not FISHNB=THEIRS (e.g. caudal_fin=tail)")
        if ours not in KEYPOINTS:
            raise FishnbInputError(f"--keypoint-map: {ours!r} is not a fishnb keypoint; the left side names one of {', '.join(KEYPOINTS)}")
        if ours in mapping:
            raise FishnbInputError(f"--keypoint-map: {ours} is mapped twice")
        mapping[ours] = theirs
    return mapping


def keypoint_columns(theirs: list[str], keypoint_map: dict[str, str], where: str) -> tuple[np.ndarray, list[str]]:
    """For each fishnb keypoint the index of its keypoint among ``theirs`` (-1: the file has none), and their unused names.

    A keypoint maps by ``keypoint_map`` (fishnb name -> theirs), or by its
    fishnb name (so one map serves a tool's files and fishnb's pre-labels).
    Mouth and caudal fin (the length) must be found.
    """
    index = {}
    for i, name in enumerate(theirs):
        index.setdefault(_normalised(name), i)
    columns = np.full(N_KEYPOINTS, -1)
    for k, ours in enumerate(KEYPOINTS):
        wanted = keypoint_map.get(ours, ours)
        found = index.get(_normalised(wanted), index.get(_normalised(ours), -1))
        if found < 0 and ours in keypoint_map:
            raise FishnbInputError(f"{where}: no keypoint {wanted!r} (--keypoint-map {ours}={wanted}); its keypoints are {', '.join(map(str, theirs))}")
        columns[k] = found
    for ours in (LENGTH_FROM, LENGTH_TO):
        if columns[KEYPOINTS.index(ours)] < 0:
            raise FishnbInputError(f"{where}: no keypoint for fishnb's {ours} among {', '.join(map(str, theirs)) or 'none'}; "
                                   f"name theirs with --keypoint-map {ours}=THEIRS")
    used = set(columns[columns >= 0].tolist())
    return columns, [str(name) for i, name in enumerate(theirs) if i not in used]


def keypoint_notes(columns: np.ndarray, unused: list[str]) -> list[str]:
    """What a summary should say about the keypoints a file lacks or fishnb leaves out."""
    notes = []
    missing = [name for name, column in zip(KEYPOINTS, columns) if column < 0]
    if missing:
        notes.append(f"no {', '.join(missing)} in the file: those keypoints are missing for every fish")
    if unused:
        notes.append(f"keypoints left out (not fishnb's): {', '.join(unused)}")
    return notes


def quality_index(value, where: str) -> int:
    """A quality class given as ``low``/``medium``/``high`` or 0/1/2 (empty: -1, none)."""
    if value is None or (isinstance(value, str) and not value.strip()):
        return -1
    text = str(value).strip().lower()
    if text in QUALITY_CLASSES:
        return QUALITY_CLASSES.index(text)
    if text in {"0", "1", "2"}:
        return int(text)
    raise FishnbInputError(f"{where}: quality {value!r} is not one of {', '.join(QUALITY_CLASSES)} (or 0, 1, 2)")


# ---------------------------------------------------------------- building images


def box_around(points_px: np.ndarray) -> np.ndarray:
    """``(4,)`` box around the finite ``(m, 2)`` points, :data:`BOX_MARGIN` of their extent's diagonal beyond them."""
    points = points_px[np.isfinite(points_px).all(axis=1)]
    lo, hi = points.min(axis=0), points.max(axis=0)
    margin = BOX_MARGIN * max(float(np.linalg.norm(hi - lo)), 1.0)
    return np.concatenate([lo - margin, hi + margin])


def labelled_image(image: Path, size, fish: list[dict], where: str) -> tuple[LabelledImage, int]:
    """A :class:`LabelledImage` from per-fish dicts (``keypoints`` ``(5, 2)`` NaN where missing, ``visibility`` ``(5,)``,
    optional ``box``, ``quality``, ``score``); returns it and how many boxes were made from keypoints.

    A fish needs at least one keypoint or a box; boxes are clipped to the image.
    """
    width, height = size
    boxes, made = [], 0
    for n, entry in enumerate(fish):
        box = entry.get("box")
        if box is None:
            if not np.isfinite(entry["keypoints"]).all(axis=1).any():
                raise FishnbInputError(f"{where}: fish {n + 1} has neither a box nor a keypoint")
            box, made = box_around(entry["keypoints"]), made + 1
        boxes.append(np.clip(box, -0.5, [width - 0.5, height - 0.5] * 2))
    if not fish:
        return empty_image(image, size), 0
    scores = [entry.get("score") for entry in fish]
    item = LabelledImage(
        image=Path(image),
        size=(int(width), int(height)),
        boxes_px=np.array(boxes, float).reshape(-1, 4),
        keypoints_px=np.array([entry["keypoints"] for entry in fish], float).reshape(-1, N_KEYPOINTS, 2),
        visibility=np.array([entry["visibility"] for entry in fish], np.int64).reshape(-1, N_KEYPOINTS),
        quality=np.array([entry.get("quality", -1) for entry in fish], np.int64),
        score=None if all(s is None for s in scores) else np.array([np.nan if s is None else s for s in scores], float),
    )
    return item, made


def box_notes(made: int, fish: int) -> list[str]:
    return [f"{made} of {fish} fish had no box: boxes drawn around their keypoints ({BOX_MARGIN:.0%} margin)"] if made else []


def find_image(name: str, folders: list[Path], where: str, subsets: list[Path] = ()) -> Path:
    """The image file ``name`` (a path as an annotation file gives it) in the first of ``folders`` that holds it,
    by its relative path or else by its file name; else in the one of ``subsets`` that holds it (an image in two
    of them is refused: which one the file means is unknown)."""
    relative = Path(str(name).replace("\\", "/"))
    if relative.is_absolute() and relative.is_file():
        return relative
    tries = [folder / relative for folder in folders] + [folder / relative.name for folder in folders]
    for path in tries:
        if path.is_file():
            return path
    found = sorted({path for folder in subsets for path in (folder / relative, folder / relative.name) if path.is_file()})
    if len(found) == 1:
        return found[0]
    if found:
        raise FishnbInputError(f"{where}: image {name!r} is in {len(found)} folders ({', '.join(map(str, found))}); "
                               "give the one that holds this file's images with --images DIR")
    looked = ", ".join(dict.fromkeys(str(folder) for folder in [*folders, *subsets]))
    raise FishnbInputError(f"{where}: image {name!r} not found in {looked}; give the folder that holds the images with --images DIR")


def relative_name(image: Path, folder: Path) -> str:
    """How an annotation file in ``folder`` names ``image``: its path relative to the folder, with ``/``."""
    return Path(os.path.relpath(Path(image).resolve(), Path(folder).resolve())).as_posix()


# ---------------------------------------------------------------- predictions


def detections_as_images(table, images: list[Path], names: list[str] | None = None, min_visible: float = 0.5) -> list[LabelledImage]:
    """Pre-labels: the rows of a :func:`fishnb.detect.detect` table as one :class:`LabelledImage` per image (in ``images`` order).

    ``names`` are the table's ``image`` values of ``images`` (default: their
    paths as strings).  A keypoint whose ``{name}_conf`` is below
    ``min_visible`` is written as labelled but hidden (visibility 1);
    ``quality`` ``unknown`` (a model without quality head) is none.
    """
    names = [str(p) for p in images] if names is None else names
    groups = {name: rows for name, rows in table.groupby("image", sort=False)}
    result = []
    for image, name in zip(images, names):
        size = image_size(Path(image))
        rows = groups.get(name, table.iloc[:0])
        fish = []
        for _, row in rows.iterrows():
            keypoints = np.array([[row[f"{k}_u"], row[f"{k}_v"]] for k in KEYPOINTS], float)
            confidence = np.array([row.get(f"{k}_conf", 1.0) for k in KEYPOINTS], float)
            labelled = np.isfinite(keypoints).all(axis=1)
            visibility = np.where(labelled, np.where(confidence >= min_visible, 2, 1), 0)
            quality = QUALITY_CLASSES.index(row["quality"]) if row["quality"] in QUALITY_CLASSES else -1
            fish.append({"box": row[["x1", "y1", "x2", "y2"]].to_numpy(float), "keypoints": np.where(labelled[:, None], keypoints, np.nan),
                         "visibility": visibility, "quality": quality, "score": float(row["score"])})
        result.append(labelled_image(Path(image), size, fish, str(image))[0])
    return result


def annotations_table(images: list[LabelledImage]):
    """Labelled fish as a table with the columns of :func:`fishnb.detect.detect`'s (to plot or compare them alike).

    ``score`` is 1 for a fish a person labelled; ``{name}_conf`` is 1 for a
    visible keypoint, 0 for a hidden one; ``quality`` is the class name or
    ``unknown``.
    """
    import pandas as pd

    rows = []
    for item in images:
        for n in range(len(item)):
            row = {"image": str(item.image), "detection": n, **dict(zip(("x1", "y1", "x2", "y2"), item.boxes_px[n].tolist())),
                   "score": float(item.score[n]) if item.score is not None else 1.0,
                   "quality": QUALITY_CLASSES[item.quality[n]] if item.quality[n] >= 0 else "unknown"}
            for k, name in enumerate(KEYPOINTS):
                u, v = item.keypoints_px[n, k]
                row.update({f"{name}_u": u, f"{name}_v": v, f"{name}_conf": float(item.visibility[n, k] == 2)})
            rows.append(row)
    columns = ["image", "detection", "x1", "y1", "x2", "y2", "score", "quality"] + [f"{k}_{c}" for k in KEYPOINTS for c in ("u", "v", "conf")]
    return pd.DataFrame(rows, columns=columns)


def json_number(value, where: str, field_name: str) -> float:
    """A finite number from a JSON value, else an error naming the field."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise FishnbInputError(f"{where}, field {field_name!r}: {json.dumps(value)} is not a finite number")
    return float(value)


# ---------------------------------------------------------------- quality sidecar

QUALITY_SIDECAR_COLUMNS = ("image", "fish", "quality")


def quality_sidecar_path(path: Path) -> Path:
    """Where the quality sidecar of an annotation file lies: ``NAME.quality.csv`` beside it."""
    return path.with_name(f"{path.stem}.quality.csv")


@dataclass(frozen=True)
class QualitySidecar:
    """The rows of a quality sidecar (module docstring): ``{(image, fish): (quality index, line)}``."""

    path: Path
    rows: dict

    def apply(self, images: list[LabelledImage], names: list[str], fish_names: list[list[list[str]]], source: Path) -> tuple[list[LabelledImage], list[str]]:
        """``images`` with the sidecar's classes; ``names[i]``: what the annotation file calls image ``i``;
        ``fish_names[i][n]``: what fish ``n`` of it may be called besides its number.  Every row must name a fish."""
        by_name, by_file = {}, {}
        for i, name in enumerate(names):
            by_name[_image_key(name)] = i
            by_file.setdefault(Path(_image_key(name)).name, []).append(i)
        qualities = [item.quality.copy() for item in images]
        for (image, fish), (quality, line) in self.rows.items():
            where = f"{self.path}, line {line}"
            index = by_name.get(_image_key(image))
            if index is None:
                found = by_file.get(Path(_image_key(image)).name, [])
                if len(found) > 1:
                    raise FishnbInputError(f"{where}, field 'image': {image!r} is the file name of {len(found)} images of {source}; "
                                           "give its path as the annotation file names it")
                if not found:
                    raise FishnbInputError(f"{where}, field 'image': no image {image!r} in {source}")
                index = found[0]
            keys = {str(n + 1): n for n in range(len(images[index]))}
            for n, aliases in enumerate(fish_names[index]):
                keys.update({alias: n for alias in aliases})
            if fish not in keys:
                raise FishnbInputError(f"{where}, field 'fish': image {image!r} has {len(images[index])} fish in {source}, no fish {fish!r} "
                                       "(a number from 1 in the file's order" + (", or an individual's name)" if any(fish_names[index]) else ")"))
            qualities[index][keys[fish]] = quality
        note = f"quality classes of {len(self.rows)} fish from {self.path}"
        return [replace(item, quality=quality) for item, quality in zip(images, qualities)], [note]


def _image_key(name: str) -> str:
    return str(name).strip().replace("\\", "/").removeprefix("./")


def read_quality_sidecar(path: str | Path) -> QualitySidecar:
    """A quality sidecar CSV (module docstring); a malformed row is refused with the file, its line and the field."""
    path = Path(path)
    if not path.is_file():
        raise FishnbInputError(f"{path}: no such quality sidecar; a CSV with columns {', '.join(QUALITY_SIDECAR_COLUMNS)}")
    with path.open(newline="", encoding="utf-8-sig", errors="replace") as handle:
        reader = csv.DictReader(handle)
        header = [name.strip() for name in reader.fieldnames or []]
        missing = [name for name in QUALITY_SIDECAR_COLUMNS if name not in header]
        if missing:
            raise FishnbInputError(f"{path}, line 1: no column {', '.join(map(repr, missing))}; a quality sidecar has the columns "
                                   f"{', '.join(QUALITY_SIDECAR_COLUMNS)} (e.g. tank/0001.jpg,1,high)")
        reader.fieldnames = header
        rows = {}
        for row in reader:
            line = reader.line_num
            cells = {name: (row.get(name) or "").strip() for name in QUALITY_SIDECAR_COLUMNS}
            if not any(cells.values()):
                continue
            for name in ("image", "fish", "quality"):
                if not cells[name]:
                    raise FishnbInputError(f"{path}, line {line}, field {name!r}: empty")
            quality = quality_index(cells["quality"], f"{path}, line {line}, field 'quality'")
            key = (cells["image"], cells["fish"])
            if key in rows:
                raise FishnbInputError(f"{path}, line {line}, field 'fish': fish {key[1]!r} of image {key[0]!r} is given twice "
                                       f"(also line {rows[key][1]})")
            rows[key] = (quality, line)
    return QualitySidecar(path, rows)


def with_quality_sidecar(annotations: Annotations, sidecar: QualitySidecar | None, names: list[str],
                         fish_names: list[list[list[str]]] | None = None) -> Annotations:
    """``annotations`` with the classes of ``sidecar`` (none: as they are); ``names``, ``fish_names``: :meth:`QualitySidecar.apply`."""
    if sidecar is None:
        return annotations
    fish_names = fish_names or [[[] for _ in range(len(item))] for item in annotations.images]
    images, notes = sidecar.apply(annotations.images, names, fish_names, annotations.path)
    return replace(annotations, images=images, notes=annotations.notes + notes)
