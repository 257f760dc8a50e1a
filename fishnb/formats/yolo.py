"""Ultralytics YOLO-pose folders (fishnb's synthetic layout is one), read and written.

A folder holds ``dataset.yaml`` (or ``data.yaml``), images under ``images/``
and, for each image ``.../images/<path>/<name>.jpg``, a label file
``.../labels/<path>/<name>.txt`` (ultralytics' rule), one line per fish::

    class cx cy w h  x1 y1 v1  x2 y2 v2 ...

normalised by the image size with 0 at the left and top edges (fishnb's
pixel is ``u = x W - 0.5``), ``kpt_shape: [K, 3]`` (or ``[K, 2]``, without
visibility: ``0 0`` is a missing keypoint).  ``v`` is 0 for a keypoint that
was not labelled, 1 hidden, 2 visible.  Every class is a fish.  Keypoint
names come from ``kpt_names`` (as fishnb and recent ultralytics versions
write it); a yaml without names is taken in fishnb's order when it has five
keypoints (else name them with ``--keypoint-map mouth=0,caudal_fin=4``).
The splits ``train``, ``val`` and ``test`` (folders or lists of images) are
read together, each image once; with no yaml every image under ``images/``.
fishnb's extension: a sidecar ``<name>.quality`` beside a label file holds
one ``quality fish`` line per label line (0 low, 1 medium, 2 high, -1 none).
fishnb's synthetic layout (``images/left``, ``images/right``) is read the
same way; one camera per side, so one image per side is opened for the size.
"""

import os
import shutil
from pathlib import Path

import numpy as np

from fishnb.errors import FishnbInputError
from fishnb.formats.annotations import (
    N_KEYPOINTS,
    Annotations,
    LabelledImage,
    empty_image,
    keypoint_columns,
    keypoint_notes,
    labelled_image,
)
from fishnb.keypoints import FLIP_IDX, KEYPOINT_OKS_SIGMAS, KEYPOINTS, QUALITY_CLASSES
from fishnb.output import atomic_path, write_text
from fishnb.validate import IMAGE_SUFFIXES, image_size

YAML_NAMES = ("dataset.yaml", "data.yaml")
SPLITS = ("train", "val", "test")


def yolo_yaml(folder: Path) -> Path | None:
    """The dataset yaml of a folder: ``dataset.yaml``, ``data.yaml``, or its only ``*.yaml`` with ``kpt_shape``."""
    for name in YAML_NAMES:
        if (folder / name).is_file():
            return folder / name
    found = [p for p in sorted(folder.glob("*.y*ml")) if "kpt_shape" in p.read_text(errors="replace")]
    return found[0] if len(found) == 1 else None


def is_fishnb_dataset(folder: Path) -> bool:
    """A folder in fishnb's synthetic layout: ``images/left`` or ``images/right`` beside ``labels/``."""
    return (folder / "labels").is_dir() and any((folder / "images" / side).is_dir() for side in ("left", "right"))


def _read_yaml(path: Path) -> dict:
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise FishnbInputError(f"{path}: not a readable YAML file ({type(err).__name__}: {err})".replace("\n", " ")) from None
    if not isinstance(data, dict):
        raise FishnbInputError(f"{path}: an ultralytics dataset yaml is a mapping (path, train, val, kpt_shape, names)")
    return data


def _keypoint_names(data: dict, path: Path) -> tuple[list[str] | None, int | None, int]:
    """Names (or None), count K and values per keypoint D of a dataset yaml."""
    shape = data.get("kpt_shape")
    if shape is None:
        return None, None, 3
    if not (isinstance(shape, list) and len(shape) == 2 and all(isinstance(v, int) for v in shape) and shape[1] in (2, 3) and shape[0] > 0):
        raise FishnbInputError(f"{path}, field 'kpt_shape': {shape!r}; expected [K, 3] (x, y, visibility) or [K, 2] (x, y)")
    names = data.get("kpt_names")
    if isinstance(names, dict):  # per class: the first class names them
        names = names.get(0, next(iter(names.values()), None))
    if names is not None and not (isinstance(names, list) and len(names) == shape[0]):
        raise FishnbInputError(f"{path}, field 'kpt_names': {names!r} does not name the {shape[0]} keypoints of kpt_shape")
    return ([str(n) for n in names] if names is not None else None), shape[0], shape[1]


def _split_images(root: Path, entry, path: Path, split: str) -> list[Path]:
    """The images of one split: a folder (searched recursively), a text file listing images, or a list of these."""
    if isinstance(entry, list):
        return [image for part in entry for image in _split_images(root, part, path, split)]
    if not isinstance(entry, str):
        raise FishnbInputError(f"{path}, field {split!r}: a split is a folder, a .txt list of images or a list of those, not {entry!r}")
    where = root / entry
    if where.is_dir():
        return sorted(p for p in where.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    if not (where.is_file() and where.suffix == ".txt"):
        raise FishnbInputError(f"{path}, field {split!r}: {entry!r} is neither a folder nor a .txt list of images under {root}")
    images = []
    for number, line in enumerate(where.read_text().splitlines(), 1):
        if line.strip():
            image = Path(line.strip()) if Path(line.strip()).is_absolute() else root / line.strip()
            if not image.is_file():
                raise FishnbInputError(f"{where}, line {number}: no image {line.strip()!r} (looked for {image})")
            images.append(image)
    return images


def label_path(image: Path) -> Path:
    """Ultralytics' label file of an image: the last ``images`` folder of its path becomes ``labels``, the suffix ``.txt``."""
    parts = list(image.parts)
    for i in range(len(parts) - 2, -1, -1):
        if parts[i] == "images":
            parts[i] = "labels"
            break
    return Path(*parts).with_suffix(".txt")


def _numbers(cells: list[str], where: str) -> np.ndarray:
    values = []
    for column, cell in enumerate(cells, 1):
        try:
            values.append(float(cell))
        except ValueError:
            raise FishnbInputError(f"{where}, column {column}: {cell!r} is not a number") from None
    values = np.array(values)
    if not np.isfinite(values).all():
        raise FishnbInputError(f"{where}, column {int(np.flatnonzero(~np.isfinite(values))[0]) + 1}: not a finite number")
    return values


def read_label_lines(path: Path, size, image: Path, columns: np.ndarray, count: int, per_point: int) -> tuple[LabelledImage, int]:
    """The fish of one label file (and its quality sidecar); no file means no fish.  Also how many boxes came from keypoints (none)."""
    if not path.is_file():
        return empty_image(image, size), 0
    width, height = size
    rows = [(n, line.split()) for n, line in enumerate(path.read_text().splitlines(), 1) if line.strip()]
    expected = 5 + per_point * count
    qualities = _sidecar(path, len(rows))
    fish = []
    for (number, cells), quality in zip(rows, qualities):
        where = f"{path}, line {number}"
        if len(cells) != expected:
            raise FishnbInputError(f"{where}: {len(cells)} columns, a label line with kpt_shape [{count}, {per_point}] has {expected} "
                                   f"(class cx cy w h, then {'x y v' if per_point == 3 else 'x y'} per keypoint)")
        values = _numbers(cells, where)
        cx, cy, bw, bh = values[1] * width - 0.5, values[2] * height - 0.5, values[3] * width, values[4] * height
        if bw < 0 or bh < 0:
            raise FishnbInputError(f"{where}, columns 4-5: a box of negative size ({values[3]:g} x {values[4]:g})")
        points = values[5:].reshape(count, per_point)
        state = points[:, 2] if per_point == 3 else np.where((points[:, 0] == 0) & (points[:, 1] == 0), 0, 2)
        if not np.isin(state, (0, 1, 2)).all():
            column = 5 + per_point * int(np.flatnonzero(~np.isin(state, (0, 1, 2)))[0]) + 3
            raise FishnbInputError(f"{where}, column {column}: visibility {cells[column - 1]}; it is 0 (not labelled), 1 (hidden) or 2 (visible)")
        keypoints, visibility = np.full((N_KEYPOINTS, 2), np.nan), np.zeros(N_KEYPOINTS, np.int64)
        for k, column in enumerate(columns):
            if column >= 0 and state[column] > 0:
                keypoints[k] = points[column, 0] * width - 0.5, points[column, 1] * height - 0.5
                visibility[k] = int(state[column])
        fish.append({"box": np.array([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2]), "keypoints": keypoints,
                     "visibility": visibility, "quality": quality})
    return labelled_image(image, size, fish, str(path))


def _sidecar(path: Path, lines: int) -> list[int]:
    """The quality of each label line from ``<name>.quality`` (fishnb's extension); -1 for all without one."""
    sidecar = path.with_suffix(".quality")
    if not sidecar.is_file():
        return [-1] * lines
    rows = [(n, line.split()) for n, line in enumerate(sidecar.read_text().splitlines(), 1) if line.strip()]
    if len(rows) != lines:
        raise FishnbInputError(f"{sidecar}: {len(rows)} lines but {path.name} has {lines}; they must pair line by line")
    qualities = []
    for number, cells in rows:
        if not cells[0].lstrip("-").isdigit() or not -1 <= int(cells[0]) < len(QUALITY_CLASSES):
            raise FishnbInputError(f"{sidecar}, line {number}, column 1: quality index {cells[0]!r}, expected 0 to {len(QUALITY_CLASSES) - 1} "
                                   f"({', '.join(QUALITY_CLASSES)}) or -1 (none)")
        qualities.append(int(cells[0]))
    return qualities


def _folder_images(root: Path, yaml_path: Path | None, data: dict) -> list[Path]:
    if yaml_path is None or not any(key in data for key in SPLITS):
        return sorted(p for p in (root / "images").rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    base = yaml_path.parent / str(data.get("path") or "")  # an absolute path stays one
    if not base.is_dir():  # a path on the machine that wrote the yaml
        base = yaml_path.parent
    return [image for split in SPLITS if split in data for image in _split_images(base, data[split], yaml_path, split)]


def read_yolo(folder: str | Path, keypoint_map: dict[str, str] | None = None) -> Annotations:
    """The images and fish of a YOLO-pose folder or a fishnb dataset folder (module docstring)."""
    folder = Path(folder)
    yaml_path = yolo_yaml(folder)
    data = _read_yaml(yaml_path) if yaml_path is not None else {}
    names, count, per_point = _keypoint_names(data, yaml_path) if yaml_path is not None else (None, None, 3)
    fishnb_layout = is_fishnb_dataset(folder)
    images = list(dict.fromkeys(p.resolve() for p in _folder_images(folder, yaml_path, data)))
    if not images:
        raise FishnbInputError(f"{folder}: no images under images/ (or in the splits of {yaml_path.name if yaml_path else 'its yaml'}); "
                               "is this a YOLO-pose or fishnb dataset folder?")
    notes = []
    if count is None:
        count = _columns_count(images)
    if names is None:
        names = list(KEYPOINTS) if count == N_KEYPOINTS and (fishnb_layout or not keypoint_map) else [str(i) for i in range(count)]
        if count == N_KEYPOINTS and not keypoint_map and not fishnb_layout:
            notes.append("the dataset yaml names no keypoints (kpt_names): fishnb's order taken (mouth, eye, dorsal_fin, ventral_fin, caudal_fin)")
    columns, unused = keypoint_columns(names, keypoint_map or {}, f"{yaml_path}, field 'kpt_names'" if "kpt_names" in data else str(yaml_path or folder))
    notes += keypoint_notes(columns, unused)
    sizes, items = {}, []
    for image in images:
        if not fishnb_layout or image.parent not in sizes:  # fishnb's layout: one camera per side
            sizes[image.parent] = image_size(image)
        size = sizes[image.parent]
        items.append(read_label_lines(label_path(image), size, image, columns, count, per_point)[0])
    return Annotations(folder, "fishnb" if fishnb_layout else "yolo", items, notes)


def _columns_count(images: list[Path]) -> int:
    """Keypoints per line of a folder without a yaml: from the first label line (``x y v`` per keypoint when it divides)."""
    for image in images:
        path = label_path(image)
        if path.is_file():
            for line in path.read_text().splitlines():
                cells = line.split()
                if cells:
                    extra = len(cells) - 5
                    if extra <= 0 or (extra % 3 and extra % 2):
                        raise FishnbInputError(f"{path}, line 1: {len(cells)} columns fit no keypoint layout (5 + 3 K or 5 + 2 K); add a dataset.yaml with kpt_shape")
                    return extra // 3 if extra % 3 == 0 else extra // 2
    return N_KEYPOINTS


def label_line(box_px, uv_px, state, size, digits: int = 6) -> str:
    """One label line from a box ``(x1, y1, x2, y2)``, keypoints ``(5, 2)`` and states ``(5,)`` (0, 1, 2), ``digits`` decimals."""
    w, h = size
    x1, y1, x2, y2 = box_px
    values = [(x1 + x2) / 2 + 0.5, (y1 + y2) / 2 + 0.5, x2 - x1, y2 - y1]
    values = [values[0] / w, values[1] / h, values[2] / w, values[3] / h]
    for (u, v), s in zip(uv_px, state):
        values += [0.0, 0.0, 0] if s == 0 else [(u + 0.5) / w, (v + 0.5) / h, int(s)]
    numbers = [f"{x:.{digits}f}" if isinstance(x, float) else str(x) for x in values]
    return "0 " + " ".join(numbers)


def yolo_pose_lines(item: LabelledImage, digits: int = 6) -> list[str]:
    """YOLO-pose label lines (20 columns) of ``item``; keypoints outside the image get ``0 0 0``."""
    from fishnb.detect.letterbox import CORNER_OFFSET_PX

    lines = []
    for box, uv, visibility in zip(item.boxes_px, item.keypoints_px, item.visibility):
        inside = np.all((uv >= -CORNER_OFFSET_PX) & (uv <= np.array(item.size) - CORNER_OFFSET_PX), axis=1)
        lines.append(label_line(box, uv, np.where(inside, visibility, 0), item.size, digits))
    return lines


def dataset_yaml_text(root: str, train, val) -> str:
    """An ultralytics dataset yaml for one class ``fish`` with fishnb's five named keypoints."""
    def listed(value):
        return f"[{', '.join(value)}]" if isinstance(value, (list, tuple)) else value

    return (f"path: {root}\ntrain: {listed(train)}\nval: {listed(val)}\nnames:\n  0: fish\n"
            f"kpt_shape: [{N_KEYPOINTS}, 3]\nflip_idx: [{', '.join(map(str, FLIP_IDX))}]\n"
            f"kpt_oks_sigmas: [{', '.join(map(str, KEYPOINT_OKS_SIGMAS))}]\n"
            f"kpt_names:\n  0: [{', '.join(KEYPOINTS)}]\n")


def _unique_names(images: list[Path]) -> list[str]:
    """File names for the images of one folder: their own, or ``<parent>_<name>`` where two share a name."""
    names = [Path(p).name for p in images]
    if len(set(names)) == len(names):
        return names
    names = [f"{Path(p).parent.name}_{Path(p).name}" for p in images]
    if len(set(names)) == len(names):
        return names
    return [f"{i:05d}_{Path(p).name}" for i, p in enumerate(images)]


def write_yolo(images: list[LabelledImage], folder: str | Path) -> Path:
    """Write ``images`` as a YOLO-pose folder (``dataset.yaml``, ``images/``, ``labels/``; quality sidecars where known).

    The images are linked into ``images/`` (copied where a link cannot be
    made), so the folder is complete on its own: zip it for CVAT's
    "Ultralytics YOLO Pose" import.  Returns the yaml's path.
    """
    folder = Path(folder)
    for sub in ("images", "labels"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    for item, name in zip(images, _unique_names([item.image for item in images])):
        target = folder / "images" / name
        if not target.exists() or not os.path.samefile(target, item.image):
            with atomic_path(target) as temp:
                try:
                    os.link(item.image, temp)
                except OSError:
                    shutil.copyfile(item.image, temp)
        label = folder / "labels" / Path(name).with_suffix(".txt")
        write_text(label, "".join(line + "\n" for line in yolo_pose_lines(item, digits=10)))
        if np.any(item.quality >= 0):
            write_text(label.with_suffix(".quality"), "".join(f"{q} fish{n}\n" for n, q in enumerate(item.quality)))
    return write_text(folder / "dataset.yaml", dataset_yaml_text("''", "images", "images"))
