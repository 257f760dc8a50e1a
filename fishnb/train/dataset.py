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
inside are dropped.  Quality labels are not written: ultralytics' augmentation
would not keep them attached, and stage 2 reads them from the full images.
"""

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from fishnb.detect.letterbox import CORNER_OFFSET_PX, Letterbox
from fishnb.errors import FishnbInputError
from fishnb.keypoints import FLIP_IDX, KEYPOINT_OKS_SIGMAS, KEYPOINTS, QUALITY_CLASSES
from fishnb.synth.labels import label_line, read_labels

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
N_KEYPOINTS = len(KEYPOINTS)


@dataclass(frozen=True)
class LabelledImage:
    """One image and its fish, in image pixels (fishnb's centre convention).

    ``boxes_px`` ``(n, 4)`` x1, y1, x2, y2; ``keypoints_px`` ``(n, 5, 2)``;
    ``visibility`` ``(n, 5)`` YOLO flags (0 unlabelled, 1 occluded, 2 visible);
    ``quality`` ``(n,)`` class index, -1 where the dataset has none.
    """

    image: Path
    size: tuple[int, int]  # (width, height)
    boxes_px: np.ndarray
    keypoints_px: np.ndarray
    visibility: np.ndarray
    quality: np.ndarray

    def __len__(self) -> int:
        return len(self.quality)


def read_label_file(path: Path, size: tuple[int, int], image: Path | None = None) -> LabelledImage:
    """The fish of one label file (and its quality sidecar) of an image of ``(w, h)``; no file means no fish."""
    if not path.is_file():
        empty = np.zeros((0, N_KEYPOINTS))
        return LabelledImage(image or path, tuple(size), np.zeros((0, 4)), np.zeros((0, N_KEYPOINTS, 2)), empty.astype(np.int64), np.zeros(0, np.int64))
    labels = read_labels(path, size)
    if np.any(labels["quality"] >= len(QUALITY_CLASSES)):
        raise FishnbInputError(f"{path.with_suffix('.quality')}: quality index above {len(QUALITY_CLASSES) - 1} ({', '.join(QUALITY_CLASSES)})")
    return LabelledImage(
        image=image if image is not None else path,
        size=tuple(size),
        boxes_px=labels["box"].reshape(-1, 4),
        keypoints_px=labels["uv"].reshape(-1, N_KEYPOINTS, 2),
        visibility=labels["state"].reshape(-1, N_KEYPOINTS).astype(np.int64),
        quality=np.asarray(labels["quality"], dtype=np.int64),
    )


def image_size(path: Path) -> tuple[int, int]:
    """``(width, height)`` of an image file."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise FishnbInputError(f"{path}: not a readable image")
    return image.shape[1], image.shape[0]


def read_dataset(root: str | Path, sides=("left", "right")) -> list[LabelledImage]:
    """Every labelled image of a fishnb dataset folder, sorted by side then pair.

    All images of one side come from one camera: the size is read from the first.
    """
    root = Path(root)
    items = []
    for side in sides:
        folder = root / "images" / side
        images = sorted(p for p in folder.glob("*") if p.suffix.lower() in IMAGE_SUFFIXES) if folder.is_dir() else []
        size = image_size(images[0]) if images else None
        items += [read_label_file(root / "labels" / side / f"{image.stem}.txt", size, image) for image in images]
    if not items:
        raise FishnbInputError(f"{root}: no images under images/left or images/right; is this a fishnb dataset folder?")
    return items


def yolo_pose_lines(item: LabelledImage) -> list[str]:
    """YOLO-pose label lines (20 columns) of ``item``; keypoints outside the image get ``0 0 0``."""
    lines = []
    for box, uv, visibility in zip(item.boxes_px, item.keypoints_px, item.visibility):
        inside = np.all((uv >= -CORNER_OFFSET_PX) & (uv <= np.array(item.size) - CORNER_OFFSET_PX), axis=1)
        lines.append(label_line(box, uv, np.where(inside, visibility, 0), item.size))
    return lines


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


def write_dataset_yaml(path: Path, root: Path, train: str, val: str) -> None:
    """An ultralytics dataset yaml for one class ``fish`` with fishnb's five named keypoints."""
    names = ", ".join(KEYPOINTS)
    path.write_text(
        f"path: {root.resolve()}\ntrain: {train}\nval: {val}\nnames:\n  0: fish\n"
        f"kpt_shape: [{N_KEYPOINTS}, 3]\nflip_idx: [{', '.join(map(str, FLIP_IDX))}]\n"
        f"kpt_oks_sigmas: [{', '.join(map(str, KEYPOINT_OKS_SIGMAS))}]\n"
        f"kpt_names:\n  0: [{names}]\n"
    )


def prepare_crops(
    datasets: list[Path],
    out: Path,
    input_size: int = 1024,
    crop_size: int = 640,
    crops_per_image: int = 1,
    val_fraction: float = 0.05,
    seed: int = 0,
    jpeg_quality: int = 95,
) -> Path:
    """Write an ultralytics pose dataset of crops at the inference scale; returns its ``dataset.yaml``.

    Images of every dataset (both sides) are scaled as the letterbox to
    ``input_size`` scales them; each gives ``crops_per_image`` windows of
    ``crop_size`` at random positions (the whole scaled image where it is
    smaller).  A ``val_fraction`` of the source images (whole images, never
    crops of a training image) goes to ``val``.
    """
    rng = np.random.default_rng(seed)
    items = [item for root in datasets for item in read_dataset(root)]
    is_val = rng.permutation(len(items)) < max(1, round(val_fraction * len(items)))
    for split in ("train", "val"):
        for kind in ("images", "labels"):
            (out / kind / split).mkdir(parents=True, exist_ok=True)
    for index, (item, val) in enumerate(zip(items, is_val)):
        box = Letterbox.fit(item.size, (input_size, input_size))
        image = cv2.resize(cv2.imread(str(item.image), cv2.IMREAD_COLOR), box.resized_size, interpolation=cv2.INTER_LINEAR)
        height, width = image.shape[:2]
        split = "val" if val else "train"
        for k in range(crops_per_image):
            cw, ch = min(crop_size, width), min(crop_size, height)
            x0, y0 = int(rng.integers(0, width - cw + 1)), int(rng.integers(0, height - ch + 1))
            crop = crop_item(item, (box.gain_x, box.gain_y), (x0, y0, cw, ch))
            stem = f"{index:06d}_{k}_{item.image.parent.name}_{item.image.stem}"
            cv2.imwrite(str(out / "images" / split / f"{stem}.jpg"), image[y0 : y0 + ch, x0 : x0 + cw], [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
            (out / "labels" / split / f"{stem}.txt").write_text("".join(line + "\n" for line in yolo_pose_lines(crop)))
    yaml = out / "dataset.yaml"
    write_dataset_yaml(yaml, out, "images/train", "images/val")
    return yaml
