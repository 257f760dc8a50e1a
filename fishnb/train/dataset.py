"""fishnb datasets for training: read the labelled images, cut training crops at the inference scale.

A fishnb dataset (``fishnb synth``, layout in data/README.md) has
``DIR/images/{left,right}/<pair>.png|jpg`` and beside each image a YOLO-pose
label file ``DIR/labels/{side}/<pair>.txt`` (per fish ``class cx cy w h`` and
``x y v`` for the five keypoints, normalised with the corner convention of
:mod:`fishnb.detect.letterbox`) with its quality sidecar ``<pair>.quality``;
:mod:`fishnb.synth.labels` reads and writes both.

Training crops.  At inference the network sees the whole image letterboxed
to ``input_size`` (1024); :func:`prepare_crops` scales each image by that same
gain and cuts ``crop_size`` (640) windows from it, so fish have the size the
network sees at inference while an epoch costs ``(640 / 1024)^2`` of a
full-input one.  Fish cut by a window keep the part inside it (their keypoints
outside get visibility 0); fish with less than ``min_visible`` of their box
inside are dropped.  Windows lie at random, or (``around_fish``, what
``fishnb train`` fine-tunes on) each around a labelled fish chosen at random,
shifted by up to a quarter window, so that small windows still hold fish.
Quality labels are not written: ultralytics' augmentation would not keep them
attached, and stage 2 reads them from the full images.
"""

from pathlib import Path

import cv2
import numpy as np

from fishnb.detect.letterbox import CORNER_OFFSET_PX, Letterbox
from fishnb.errors import FishnbInputError
from fishnb.formats.annotations import LabelledImage
from fishnb.formats.yolo import dataset_yaml_text, read_label_lines, read_yolo, yolo_pose_lines
from fishnb.keypoints import KEYPOINTS
from fishnb.validate import read_image

N_KEYPOINTS = len(KEYPOINTS)


def read_label_file(path: Path, size: tuple[int, int], image: Path | None = None) -> LabelledImage:
    """The fish of one label file (and its quality sidecar) of an image of ``(w, h)``; no file means no fish."""
    return read_label_lines(Path(path), tuple(size), image if image is not None else Path(path), np.arange(N_KEYPOINTS), N_KEYPOINTS, 3)[0]


def read_dataset(root: str | Path) -> list[LabelledImage]:
    """Every labelled image of a fishnb dataset folder, sorted by side then pair (:func:`fishnb.formats.yolo.read_yolo`)."""
    return read_yolo(Path(root)).images


def labelled_images(datasets) -> list[LabelledImage]:
    """The images of ``datasets``: fishnb dataset folders (read) or :class:`LabelledImage` s (taken as they are)."""
    return [item for source in datasets for item in ([source] if isinstance(source, LabelledImage) else read_dataset(source))]


def read_colour(item: LabelledImage) -> np.ndarray:
    """The BGR image of ``item`` (greyscale made colour), checked against the size its annotations give."""
    image = read_image(item.image)
    if (image.shape[1], image.shape[0]) != tuple(item.size):
        raise FishnbInputError(f"{item.image}: {image.shape[1]} x {image.shape[0]} px, but its annotations give {item.size[0]} x {item.size[1]} px; "
                               "is it the image they were made on?")
    return image


def crop_item(item: LabelledImage, gain_xy, window_px: tuple[int, int, int, int], min_visible: float = 0.4) -> LabelledImage:
    """``item`` scaled by ``gain_xy`` (per axis) and cut to ``window_px`` (x0, y0, width, height) of the scaled image.

    Coordinates become those of the crop (centre convention); boxes are clipped
    to it; fish keeping less than ``min_visible`` of their box area are dropped.
    """
    x0, y0, width, height = window_px
    gain, offset = np.asarray(gain_xy, dtype=np.float64), np.array([x0, y0], dtype=np.float64)

    def scaled(uv):
        return (uv + CORNER_OFFSET_PX) * gain - CORNER_OFFSET_PX - offset

    def area(corners):
        return np.prod(np.maximum(corners[:, 1] - corners[:, 0], 0), axis=1)

    corners = scaled(item.boxes_px.reshape(-1, 2, 2))
    clipped = np.clip(corners, -CORNER_OFFSET_PX, np.array([width, height]) - CORNER_OFFSET_PX)
    keep = area(clipped) >= min_visible * np.maximum(area(corners), 1e-9)
    return LabelledImage(
        image=item.image,
        size=(width, height),
        boxes_px=clipped[keep].reshape(-1, 4),
        keypoints_px=scaled(item.keypoints_px[keep]),
        visibility=item.visibility[keep],
        quality=item.quality[keep],
    )


def _window(item: LabelledImage, gain_xy, scaled_size, window, rng: np.random.Generator, around_fish: bool) -> tuple[int, int]:
    """The top-left corner of a ``window`` (w, h) in the scaled image: at random, or around one of ``item``'s fish."""
    (width, height), (cw, ch) = scaled_size, window
    if not around_fish or not len(item):
        return int(rng.integers(0, width - cw + 1)), int(rng.integers(0, height - ch + 1))
    x1, y1, x2, y2 = item.boxes_px[rng.integers(len(item))]
    centre = np.array([(x1 + x2) / 2, (y1 + y2) / 2]) * np.asarray(gain_xy) + rng.uniform(-0.25, 0.25, 2) * (cw, ch)
    corner = np.clip(np.round(centre - np.array([cw, ch]) / 2), 0, [width - cw, height - ch])
    return int(corner[0]), int(corner[1])


def write_dataset_yaml(path: Path, root: Path, train: str, val: str) -> None:
    """An ultralytics dataset yaml for one class ``fish`` with fishnb's five named keypoints."""
    path.write_text(dataset_yaml_text(str(root.resolve()), train, val))


def prepare_crops(
    datasets: list,
    out: Path,
    input_size: int = 1024,
    crop_size: int = 640,
    crops_per_image: int = 1,
    val_fraction: float = 0.05,
    seed: int = 0,
    jpeg_quality: int = 95,
    val: list | None = None,
    around_fish: bool = False,
) -> Path:
    """Write an ultralytics pose dataset of crops at the inference scale; returns its ``dataset.yaml``.

    ``datasets``: fishnb dataset folders or labelled images (:func:`labelled_images`).
    Images of every dataset (both sides) are scaled as the letterbox to
    ``input_size`` scales them; each gives ``crops_per_image`` windows of
    ``crop_size`` at random positions (the whole scaled image where it is
    smaller), or around its fish (``around_fish``, module docstring).  A
    ``val_fraction`` of the source images (whole images, never crops of a
    training image) goes to ``val``, or the images of ``val`` when given (then
    every image of ``datasets`` trains).
    """
    rng = np.random.default_rng(seed)
    items = labelled_images(datasets)
    if val is None:
        is_val = rng.permutation(len(items)) < max(1, round(val_fraction * len(items)))
    else:
        held_out = labelled_images(val)
        items, is_val = items + held_out, np.arange(len(items) + len(held_out)) >= len(items)
    for split in ("train", "val"):
        for kind in ("images", "labels"):
            (out / kind / split).mkdir(parents=True, exist_ok=True)
    for index, (item, val) in enumerate(zip(items, is_val)):
        box = Letterbox.fit(item.size, (input_size, input_size))
        image = cv2.resize(read_colour(item), box.resized_size, interpolation=cv2.INTER_LINEAR)
        height, width = image.shape[:2]
        split = "val" if val else "train"
        for k in range(crops_per_image):
            cw, ch = min(crop_size, width), min(crop_size, height)
            x0, y0 = _window(item, (box.gain_x, box.gain_y), (width, height), (cw, ch), rng, around_fish)
            crop = crop_item(item, (box.gain_x, box.gain_y), (x0, y0, cw, ch))
            stem = f"{index:06d}_{k}_{item.image.parent.name}_{item.image.stem}"
            cv2.imwrite(str(out / "images" / split / f"{stem}.jpg"), image[y0 : y0 + ch, x0 : x0 + cw], [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
            (out / "labels" / split / f"{stem}.txt").write_text("".join(line + "\n" for line in yolo_pose_lines(crop)))
    yaml = out / "dataset.yaml"
    write_dataset_yaml(yaml, out, "images/train", "images/val")
    return yaml
