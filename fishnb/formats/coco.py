"""COCO keypoints JSON: what CVAT ("COCO Keypoints 1.0") and Label Studio's COCO converters write, read and written.

The parts fishnb reads::

    {"images": [{"id": 1, "file_name": "tank/0001.jpg", "width": 2448, "height": 2048}, ...],
     "categories": [{"id": 1, "name": "fish", "keypoints": ["mouth", "eye", ...], "skeleton": [[1, 2], ...]}],
     "annotations": [{"id": 7, "image_id": 1, "category_id": 1, "bbox": [x, y, w, h],
                      "keypoints": [x1, y1, v1, x2, y2, v2, ...], "attributes": {"quality": "high"}}, ...]}

Coordinates are continuous with 0 at the left edge of the image (COCO's and
CVAT's convention), so fishnb's pixel is ``u = x - 0.5``.  ``v`` is 0 for a
keypoint that was not labelled (its ``x, y`` are ignored), 1 labelled but
hidden, 2 visible.  Every category with a ``keypoints`` list is a kind of
fish (its names map to fishnb's, :func:`fishnb.formats.annotations.keypoint_columns`);
annotations of other categories are left out.  ``file_name`` is looked up
relative to ``--images DIR``, the JSON's folder, its ``images/`` subfolder,
the ``images/`` folder beside it (CVAT's export puts the JSON in
``annotations/``) and then the subset folders of these ``images/`` folders
(CVAT's ``images/<subset>/``): the one the JSON's name ends with
(``person_keypoints_<subset>.json``) first, else the only one that holds
the image.  An optional attribute ``quality`` (``low``, ``medium``,
``high``) is the fish's quality class, or a quality sidecar gives it
(:mod:`fishnb.formats.annotations`); ``score`` marks a prediction.
"""

import json
from pathlib import Path

import numpy as np

from fishnb.errors import FishnbInputError
from fishnb.formats.annotations import (
    N_KEYPOINTS,
    Annotations,
    LabelledImage,
    QualitySidecar,
    box_notes,
    find_image,
    json_number,
    keypoint_columns,
    keypoint_notes,
    labelled_image,
    quality_index,
    relative_name,
    with_quality_sidecar,
)
from fishnb.keypoints import KEYPOINTS, QUALITY_CLASSES
from fishnb.output import write_json
from fishnb.validate import image_size

CORNER = 0.5  # COCO's x of fishnb's pixel u is u + 0.5
# mouth-eye-dorsal fin-caudal fin-ventral fin-mouth, 1-based as COCO's skeleton
SKELETON = [[1, 2], [2, 3], [3, 5], [5, 4], [4, 1]]


def _load(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8-sig"))
    except UnicodeDecodeError:
        raise FishnbInputError(f"{path}: not a text file; expected a COCO keypoints JSON") from None
    except json.JSONDecodeError as err:
        raise FishnbInputError(f"{path}: not valid JSON (line {err.lineno}, column {err.colno}: {err.msg})") from None
    if not isinstance(data, dict):
        raise FishnbInputError(f"{path}: a COCO file is a JSON object with 'images', 'annotations' and 'categories'")
    for key in ("images", "annotations", "categories"):
        if not isinstance(data.get(key), list):
            raise FishnbInputError(f"{path}: no {key!r} list; a COCO keypoints file has 'images', 'annotations' and 'categories'")
    return data


def _entry_name(kind: str, index: int, entry: dict) -> str:
    return f"{kind} {index + 1}" + (f" (id {entry['id']})" if isinstance(entry, dict) and "id" in entry else "")


def _id(value, where: str, field_name: str):
    """An id as COCO gives it (a number or a string; None where there is none), else an error naming the field."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float, str))):
        raise FishnbInputError(f"{where}, field {field_name!r}: {json.dumps(value)} is not an id (a number or a string)")
    return value


def _categories(path: Path, data: dict, keypoint_map: dict) -> tuple[dict, list[str]]:
    """``{category id: keypoint columns}`` of the categories with keypoints, and the notes on their names."""
    columns, notes = {}, []
    for i, category in enumerate(data["categories"]):
        where = f"{path}, {_entry_name('category', i, category)}"
        if not isinstance(category, dict) or "id" not in category:
            raise FishnbInputError(f"{where}: a category is an object with an 'id'")
        names = category.get("keypoints")
        if names is None:
            continue
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise FishnbInputError(f"{where}, field 'keypoints': a list of keypoint names")
        found, unused = keypoint_columns(names, keypoint_map, f"{where}, field 'keypoints'")
        columns[_id(category["id"], where, "id")] = (found, len(names))
        notes += keypoint_notes(found, unused)
    if not columns:
        raise FishnbInputError(f"{path}: no category with 'keypoints'; export 'COCO Keypoints' (CVAT) rather than plain COCO boxes")
    return columns, list(dict.fromkeys(notes))


def _fish(path: Path, index: int, entry: dict, columns: np.ndarray, count: int) -> dict:
    """One annotation as :func:`fishnb.formats.annotations.labelled_image` takes it."""
    where = f"{path}, {_entry_name('annotation', index, entry)}"
    values = entry.get("keypoints")
    if not isinstance(values, list) or len(values) != 3 * count:
        got = f"{len(values)} numbers" if isinstance(values, list) else json.dumps(values)
        raise FishnbInputError(f"{where}, field 'keypoints': {got}; its category has {count} keypoints, so 3 x {count} = {3 * count} numbers (x, y, v)")
    triples = np.array([json_number(v, where, "keypoints") for v in values]).reshape(count, 3)
    if not np.isin(triples[:, 2], (0, 1, 2)).all():
        bad = triples[~np.isin(triples[:, 2], (0, 1, 2)), 2][0]
        raise FishnbInputError(f"{where}, field 'keypoints': visibility {bad:g}; COCO's v is 0 (not labelled), 1 (hidden) or 2 (visible)")
    keypoints, visibility = np.full((N_KEYPOINTS, 2), np.nan), np.zeros(N_KEYPOINTS, np.int64)
    for k, column in enumerate(columns):
        if column >= 0 and triples[column, 2] > 0:
            keypoints[k] = triples[column, :2] - CORNER
            visibility[k] = int(triples[column, 2])
    fish = {"keypoints": keypoints, "visibility": visibility}
    box = entry.get("bbox")
    if box is not None and box != []:
        if not isinstance(box, list) or len(box) != 4:
            raise FishnbInputError(f"{where}, field 'bbox': {json.dumps(box)} is not [x, y, width, height]")
        x, y, w, h = (json_number(v, where, "bbox") for v in box)
        if w < 0 or h < 0:
            raise FishnbInputError(f"{where}, field 'bbox': width and height must not be negative, got {w:g} x {h:g}")
        if w > 0 and h > 0:
            fish["box"] = np.array([x - CORNER, y - CORNER, x + w - CORNER, y + h - CORNER])
    attributes = entry.get("attributes")
    if attributes is not None and not isinstance(attributes, dict):
        raise FishnbInputError(f"{where}, field 'attributes': an object of attribute names and values")
    fish["quality"] = quality_index((attributes or {}).get("quality"), f"{where}, field 'attributes.quality'")
    if "score" in entry:
        fish["score"] = json_number(entry["score"], where, "score")
    return fish


def _image_folders(path: Path, folders: list[Path]) -> tuple[list[Path], list[Path]]:
    """Where the images of a COCO file are looked for (module docstring): the folders in order, then the subset
    folders where only one may hold an image."""
    roots = [path.parent / "images", path.parent.parent / "images"]
    subsets = [sub for root in roots if root.is_dir() for sub in sorted(root.iterdir()) if sub.is_dir()]
    own = [sub for sub in subsets if path.stem.endswith(f"_{sub.name}")]
    return [*folders, path.parent, *roots, *own], subsets


def read_coco(path: str | Path, keypoint_map: dict[str, str] | None = None, folders: list[Path] = (), quality: QualitySidecar | None = None) -> Annotations:
    """The images and fish of a COCO keypoints JSON (module docstring); ``folders`` are searched for the images first;
    ``quality``: a quality sidecar's classes for its fish."""
    path = Path(path)
    data = _load(path)
    columns, notes = _categories(path, data, keypoint_map or {})
    search, subsets = _image_folders(path, folders)
    images, order, names = {}, [], []
    for i, entry in enumerate(data["images"]):
        where = f"{path}, {_entry_name('image', i, entry)}"
        if not isinstance(entry, dict) or "id" not in entry or not isinstance(entry.get("file_name"), str):
            raise FishnbInputError(f"{where}: an image needs an 'id' and a 'file_name'")
        if _id(entry["id"], where, "id") in images:
            raise FishnbInputError(f"{where}, field 'id': image id {entry['id']} is used twice")
        file = find_image(entry["file_name"], search, f"{where}, field 'file_name'", subsets)
        if "width" in entry and "height" in entry:
            size = (int(json_number(entry["width"], where, "width")), int(json_number(entry["height"], where, "height")))
        else:
            size = image_size(file)
        images[entry["id"]] = (file, size, [])
        order.append(entry["id"])
        names.append(entry["file_name"])
    skipped = 0
    for i, entry in enumerate(data["annotations"]):
        if not isinstance(entry, dict):
            raise FishnbInputError(f"{path}, annotation {i + 1}: an annotation is a JSON object")
        where = f"{path}, {_entry_name('annotation', i, entry)}"
        if _id(entry.get("category_id"), where, "category_id") not in columns:
            skipped += 1
            continue
        if _id(entry.get("image_id"), where, "image_id") not in images:
            raise FishnbInputError(f"{where}, field 'image_id': {json.dumps(entry.get('image_id'))} is no image of the file")
        found, count = columns[entry["category_id"]]
        images[entry["image_id"]][2].append(_fish(path, i, entry, found, count))
    result, made = [], 0
    for image_id in order:
        file, size, fish = images[image_id]
        item, boxes = labelled_image(file, size, fish, f"{path}, image id {image_id}")
        result.append(item)
        made += boxes
    if skipped:
        notes.append(f"{skipped} annotations of categories without keypoints left out")
    return with_quality_sidecar(Annotations(path, "coco", result, notes + box_notes(made, sum(len(item) for item in result))), quality, names)


def coco_document(images: list[LabelledImage], folder: Path) -> dict:
    """The COCO keypoints document of ``images``, file names relative to ``folder`` (where the JSON goes)."""
    document = {"info": {"description": "fishnb annotations", "keypoint_convention": "x, y with 0 at the left and top image edges"},
                "images": [], "annotations": [],
                "categories": [{"id": 1, "name": "fish", "supercategory": "fish", "keypoints": list(KEYPOINTS), "skeleton": SKELETON}]}
    for image_id, item in enumerate(images, 1):
        document["images"].append({"id": image_id, "file_name": relative_name(item.image, folder), "width": int(item.size[0]), "height": int(item.size[1])})
        for n in range(len(item)):
            x1, y1, x2, y2 = (float(v) for v in item.boxes_px[n])
            keypoints = []
            for (u, v), state in zip(item.keypoints_px[n], item.visibility[n]):
                keypoints += [float(u) + CORNER, float(v) + CORNER, int(state)] if state > 0 else [0.0, 0.0, 0]
            entry = {"id": len(document["annotations"]) + 1, "image_id": image_id, "category_id": 1,
                     "bbox": [x1 + CORNER, y1 + CORNER, x2 - x1, y2 - y1], "area": (x2 - x1) * (y2 - y1), "iscrowd": 0,
                     "keypoints": keypoints, "num_keypoints": int(np.sum(item.visibility[n] > 0)), "attributes": {}}
            if item.quality[n] >= 0:
                entry["attributes"]["quality"] = QUALITY_CLASSES[item.quality[n]]
            if item.score is not None and np.isfinite(item.score[n]):
                entry["score"] = float(item.score[n])
            document["annotations"].append(entry)
    return document


def write_coco(images: list[LabelledImage], path: str | Path) -> Path:
    """Write ``images`` as a COCO keypoints JSON (atomically) that CVAT, Label Studio's converters and fishnb read."""
    path = Path(path)
    return write_json(path, coco_document(images, path.parent), indent=1)
