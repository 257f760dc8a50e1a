"""Measure many stereo pairs: read, detect, measure, write as they are produced, resume.

A pair folder is either the synthetic-dataset layout (``DIR/images/left/<pair>.png|jpg``
with the same names under ``images/right``, plus ``rig.json``, ``meta.json``
and ``truth.csv``) or any folder with ``left/`` and ``right/`` subfolders of
images paired by file name.
"""

import json
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from fishnb.errors import FishnbInputError
from fishnb.stereo.config import PipelineConfig
from fishnb.stereo.pipeline import measure_pair
from fishnb.stereo.refine import to_gray
from fishnb.timing import StageTimer

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


@dataclass(frozen=True)
class StereoPair:
    """One pair's image files and where it sits in time (session date, clip, frame within the clip, seconds)."""

    name: str
    left: Path
    right: Path
    session: str = ""
    clip: float = np.nan
    frame: float = np.nan
    time_s: float = np.nan


def _images(folder: Path) -> dict[str, Path]:
    return {p.stem: p for p in sorted(folder.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES}


def find_pairs(folder: str | Path) -> list[StereoPair]:
    """The stereo pairs of a folder (synthetic layout or ``left/`` + ``right/``), with session data from ``meta.json``."""
    folder = Path(folder)
    for left_dir, right_dir in ((folder / "images" / "left", folder / "images" / "right"), (folder / "left", folder / "right")):
        if left_dir.is_dir() and right_dir.is_dir():
            break
    else:
        raise FishnbInputError(f"{folder}: expected images/left and images/right (or left/ and right/) with the pairs' images")
    left, right = _images(left_dir), _images(right_dir)
    unpaired = sorted(set(left) ^ set(right))
    if unpaired:
        raise FishnbInputError(f"{folder}: image(s) without a partner in the other folder: {', '.join(unpaired[:5])}")
    if not left:
        raise FishnbInputError(f"{left_dir}: no images (PNG, JPEG, TIFF or BMP)")
    meta = {}
    if (folder / "meta.json").is_file():
        meta = {p["pair"]: p for p in json.loads((folder / "meta.json").read_text()).get("pairs", [])}
    pairs = []
    for name in left:
        info = meta.get(name, {})
        pairs.append(StereoPair(name, left[name], right[name], info.get("session", ""), info.get("clip", np.nan), info.get("frame", np.nan), info.get("time_s", np.nan)))
    return pairs


def read_pair_images(pair: StereoPair, rig) -> tuple[np.ndarray, np.ndarray]:
    """Both images as BGR arrays, checked against the rig's image sizes."""
    images = []
    for side, path in (("left", pair.left), ("right", pair.right)):
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise FishnbInputError(f"{path}: not a readable image (corrupt or not PNG/JPEG/TIFF/BMP)")
        camera = getattr(rig, side)
        if (image.shape[1], image.shape[0]) != tuple(camera.size):
            raise FishnbInputError(
                f"{path}: the image is {image.shape[1]}x{image.shape[0]} px but the rig's {side} camera is "
                f"{camera.size[0]}x{camera.size[1]}; use the rig calibrated for these images (or the original, unresized images)"
            )
        images.append(image)
    return images[0], images[1]


class OnnxDetector:
    """The ONNX detector of :mod:`fishnb.detect`, run on both images of a pair in one batch, then the keypoint stage [Kp].

    ``keypoint_model``: a keypoint-stage ONNX file, ``None`` for the shipped
    one, or ``False`` for none (the detector's own keypoints).
    """

    def __init__(self, model_path=None, conf: float = 0.25, iou: float = 0.7, allow_without_quality: bool = False, keypoint_model=None):
        from fishnb.detect import SHIPPED_MODEL, load_detector
        from fishnb.detect.topdown import load_keypoint_model

        self.model = load_detector(model_path or SHIPPED_MODEL, allow_without_quality=allow_without_quality)
        self.keypoint_model = load_keypoint_model(keypoint_model) if keypoint_model is not False else None
        self.conf, self.iou = conf, iou

    def __call__(self, pair: str, image_left, image_right, timer: StageTimer, keypoints: bool = True):
        """Detections of both images; ``keypoints``: with the keypoint stage (when the detector has one)."""
        from fishnb.detect import detect_arrays

        keypoint_model = self.keypoint_model if keypoints else None
        left, right = detect_arrays(self.model, [image_left, image_right], self.conf, self.iou, timer=timer, keypoint_model=keypoint_model)
        return left, right


def measure_pairs(rig, pairs: list[StereoPair], detector, out: str | Path | None = None, config: PipelineConfig = PipelineConfig(), timer: StageTimer | None = None, progress: bool = True, resume: bool = True) -> pd.DataFrame:
    """Measure every pair; rows are appended to ``out`` (CSV) after each pair, so an interrupted run keeps them.

    With ``resume``, pairs already present in ``out`` are skipped.  Returns
    the rows of all pairs (read back from ``out`` when given).
    """
    timer = timer or StageTimer()
    out = Path(out) if out is not None else None
    done = set()
    if out is not None and out.exists() and resume:
        try:
            done = set(pd.read_csv(out, usecols=["pair"], dtype=str)["pair"])
        except (ValueError, pd.errors.EmptyDataError, pd.errors.ParserError) as err:
            raise FishnbInputError(f"{out}: cannot resume from it ({err}); delete it or pass --no-resume") from None
    elif out is not None and out.exists():
        out.unlink()
    todo = [p for p in pairs if p.name not in done]
    steps = enumerate(todo)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="measure", unit="pair", initial=len(pairs) - len(todo), total=len(pairs))
    tables = []
    # The next pair is decoded on a second thread while this one is measured (OpenCV releases the GIL);
    # "read" is the time spent waiting for it.  A read error surfaces in order, after the pairs before it are written.
    with ThreadPoolExecutor(1) as reader:
        pending = reader.submit(read_pair_images, todo[0], rig) if todo else None
        for index, pair in steps:
            with timer.stage("read"):
                image_left, image_right = pending.result()
            pending = reader.submit(read_pair_images, todo[index + 1], rig) if index + 1 < len(todo) else None
            tables.append(_measure_one(rig, pair, image_left, image_right, detector, out, config, timer))
    if out is not None:
        return pd.read_csv(out, keep_default_na=True)
    return pd.concat(tables, ignore_index=True) if tables else pd.DataFrame()


def _measure_one(rig, pair: StereoPair, image_left, image_right, detector, out: Path | None, config: PipelineConfig, timer: StageTimer) -> pd.DataFrame:
    """Detect, match, refine, filter and triangulate one pair; append its rows to ``out``."""
    with timer.stage("detect"):
        left, right = detector(pair.name, image_left, image_right, timer, keypoints=config.keypoint_stage)
    gray = (None, None)
    if config.template_refinement:
        with timer.stage("refine"):
            gray = (to_gray(image_left), to_gray(image_right))
    table = measure_pair(rig, left, right, *gray, config=config, timer=timer, pair=pair.name)
    for position, column in enumerate(("session", "clip", "frame", "time_s"), start=1):
        table.insert(position, column, getattr(pair, column))
    if out is not None:
        with timer.stage("write"):
            out.parent.mkdir(parents=True, exist_ok=True)
            table.to_csv(out, mode="a", header=not out.exists(), index=False)
    return table
