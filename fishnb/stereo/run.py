"""Measure many stereo pairs: read, detect, measure, write as they are produced, resume.

A pair folder is either the synthetic-dataset layout (``DIR/images/left/<pair>.png|jpg``
with the same names under ``images/right``, plus ``rig.json``, ``meta.json``
and ``truth.csv``) or any folder with ``left/`` and ``right/`` subfolders of
images paired by file name.
"""

import json
import os
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd

from fishnb import output
from fishnb.detect.decode import IOU
from fishnb.errors import FishnbInputError
from fishnb.lanes import in_order
from fishnb.stereo.config import PipelineConfig
from fishnb.stereo.pipeline import measure_pair
from fishnb.stereo.refine import to_gray
from fishnb.timing import StageTimer
from fishnb.validate import image_files, parse_timestamp, read_image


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

    def read_images(self, rig) -> tuple[np.ndarray, np.ndarray]:
        """Both images (:func:`read_pair_images`)."""
        return read_pair_images(self, rig)

    def identity(self) -> dict:
        """What this pair is made from, for a resumable table: its image files (path, size, time) and where it sits in time."""
        def plain(value):
            return None if isinstance(value, float) and np.isnan(value) else value

        return {"images": output.stat_fingerprint(self.left, self.right), "session": self.session, "clip": plain(self.clip),
                "frame": plain(self.frame), "time_s": plain(self.time_s)}


def _images(folder: Path) -> dict[str, Path]:
    return {p.stem: p for p in image_files(folder)}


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
    meta = read_pair_meta(folder / "meta.json")
    pairs = []
    for name in left:
        info = meta.get(name, {})
        pairs.append(StereoPair(name, left[name], right[name], info.get("session", ""), info.get("clip", np.nan), info.get("frame", np.nan), info.get("time_s", np.nan)))
    return pairs


def read_dataset_meta(path: Path) -> dict:
    """A dataset's ``meta.json`` (empty without one), its pairs' session dates and numbers checked; errors name the file."""
    if not path.is_file():
        return {}
    try:
        meta = json.loads(path.read_text())
        entries = meta.get("pairs", [])
        names = [str(entry["pair"]) for entry in entries]
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError, TypeError, KeyError) as err:
        raise FishnbInputError(f"{path}: not a dataset meta.json fishnb can read ({type(err).__name__}: {err}); "
                               "it needs \"pairs\": [{\"pair\": NAME, \"session\": DATE, ...}] (or remove it)") from None
    for name, entry in zip(names, entries):
        try:
            if entry.get("session"):
                parse_timestamp(str(entry["session"]))
            _ = [float(entry.get(key, np.nan)) for key in ("clip", "frame", "time_s")]
        except (ValueError, TypeError) as err:
            raise FishnbInputError(f"{path}, pair {name!r}: {err}") from None
    return meta


def read_pair_meta(path: Path) -> dict:
    """``{pair: {session, clip, frame, time_s}}`` from a dataset's ``meta.json`` (:func:`read_dataset_meta`)."""
    return {str(entry["pair"]): entry for entry in read_dataset_meta(path).get("pairs", [])}


def read_pair_images(pair: StereoPair, rig) -> tuple[np.ndarray, np.ndarray]:
    """Both images as BGR arrays, decoded completely, distinct, and of the rig's image sizes."""
    if pair.left.exists() and pair.right.exists() and os.path.samefile(pair.left, pair.right):
        raise FishnbInputError(f"{pair.right}: the same file as the left image {pair.left}; give the right camera's image")
    images = []
    for side, path in (("left", pair.left), ("right", pair.right)):
        image = read_image(path)
        camera = getattr(rig, side)
        if (image.shape[1], image.shape[0]) != tuple(camera.size):
            raise FishnbInputError(
                f"{path}: the image is {image.shape[1]}x{image.shape[0]} px but the rig's {side} camera is "
                f"{camera.size[0]}x{camera.size[1]}; use the rig calibrated for these images (or the original, unresized images)"
            )
        images.append(image)
    # every 97th row first: two cameras' pictures differ there already, so only a copy pays for the whole comparison
    if np.array_equal(images[0][::97], images[1][::97]) and np.array_equal(images[0], images[1]):
        raise FishnbInputError(f"{pair.right}: the same picture as the left image {pair.left}; give the right camera's image")
    return images[0], images[1]


class OnnxDetector:
    """The ONNX detector of :mod:`fishnb.detect`, run on both images of a pair in one batch, then the keypoint stage [Kp].

    ``keypoint_model``: a keypoint-stage ONNX file, ``None`` for the shipped
    one, or ``False`` for none (the detector's own keypoints).  ``conf``: the
    score threshold (default 0.25 alone, 0.15 with the keypoint stage:
    :func:`fishnb.detect.topdown.score_threshold`).  ``providers``:
    onnxruntime's execution providers for both networks (default: a GPU
    provider when one is installed, see :func:`fishnb.detect.model.default_providers`).
    ``lanes``: the pairs :func:`measure_pairs` works on at once, ``threads``:
    each network's CPU threads; either follows from the other, by default
    one lane per core (up to 4) with the cores shared out on a CPU (on two
    cores single-thread networks: a lone pair then runs on one core), two
    lanes on a CUDA GPU (:func:`fishnb.lanes.plan`).
    """

    def __init__(self, model_path=None, conf: float | None = None, iou: float = IOU, allow_without_quality: bool = False, keypoint_model=None, providers=None,
                 threads: int | None = None, lanes: int | None = None):
        from fishnb import lanes as lane_plan
        from fishnb.detect import SHIPPED_MODEL, load_detector
        from fishnb.detect.model import default_providers, on_gpu
        from fishnb.detect.topdown import load_keypoint_model

        providers = providers or default_providers()

        def open_detector(provider: str):
            self.lanes, session_threads = lane_plan.plan(provider, lanes, threads)
            self.model = load_detector(model_path or SHIPPED_MODEL, providers, allow_without_quality=allow_without_quality, threads=session_threads)
            return session_threads

        session_threads = open_detector(providers[0])
        if providers[0] != lane_plan.CPU and not on_gpu(self.model.session):  # the accelerator did not start: lanes of the CPU
            session_threads = open_detector(lane_plan.CPU)
        self.keypoint_model = load_keypoint_model(keypoint_model, providers, session_threads) if keypoint_model is not False else None
        self.conf, self.iou = conf, iou

    @property
    def score_thresholds(self) -> tuple[float, float]:
        """The detector's score thresholds without and with the keypoint stage (``conf`` for both where given)."""
        from fishnb.detect.topdown import score_threshold

        return score_threshold(self.conf, None), score_threshold(self.conf, self.keypoint_model)

    def __call__(self, pair: str, image_left, image_right, timer: StageTimer, keypoints: bool = True, conf: float | None = None):
        """Detections of both images; ``keypoints``: with the keypoint stage (when the detector has one);
        ``conf``: a score threshold instead of the detector's (:attr:`score_thresholds`)."""
        from fishnb.detect import detect_arrays

        keypoint_model = self.keypoint_model if keypoints else None
        left, right = detect_arrays(self.model, [image_left, image_right], self.conf if conf is None else conf, self.iou, timer=timer,
                                    keypoint_model=keypoint_model)
        return left, right


def model_files(model_path=None, keypoint_model=None) -> dict:
    """The files the networks of ``OnnxDetector(model_path, keypoint_model=keypoint_model)`` are read from (a model folder's
    files; the shipped ones for None; no keypoint model for ``False``): what makes its detections, for a resumable output's record."""
    from fishnb.detect import SHIPPED_MODEL
    from fishnb.detect.model import FOLDER_DETECTOR
    from fishnb.detect.topdown import FOLDER_KEYPOINTS, SHIPPED_KEYPOINT_MODEL

    def file(path, shipped, in_folder):
        path = Path(path) if path is not None else shipped
        return path / in_folder if path.is_dir() else path

    files = {"model": file(model_path, SHIPPED_MODEL, FOLDER_DETECTOR)}
    if keypoint_model is not False:
        files["keypoint_model"] = file(keypoint_model, SHIPPED_KEYPOINT_MODEL, FOLDER_KEYPOINTS)
    return files


def pair_units(pairs: list[StereoPair]) -> dict:
    """Each pair's identity in a resumable table (:meth:`StereoPair.identity`)."""
    return json.loads(json.dumps({p.name: p.identity() for p in pairs}, default=float))


def measure_provenance(config: PipelineConfig, rig) -> output.Provenance:
    """What makes a measurement table by default: the pipeline's settings and the rig."""
    from fishnb.rig import rig_to_dict

    return output.Provenance("fishnb.stereo.measure_pairs", {"pipeline": asdict(config), "rig": rig_to_dict(rig)})


def measure_pairs(rig, pairs: list[StereoPair], detector, out: str | Path | None = None, config: PipelineConfig = PipelineConfig(), timer: StageTimer | None = None,
                  progress: bool = True, resume: bool = True, provenance: output.Provenance | None = None, overwrite: bool = False,
                  lanes: int | None = None) -> pd.DataFrame:
    """Measure every pair; with ``out`` (CSV, or ``.parquet``) the rows are written pair by pair, so an interrupted run keeps them.

    ``out`` is a :class:`fishnb.output.ResumableTable` claimed with
    ``provenance`` (default :func:`measure_provenance`): the pairs that an
    earlier run of the same provenance finished are skipped, a table of
    other settings or pairs is refused unless ``overwrite``, and
    ``resume=False`` starts again (both replace only a table that fishnb
    wrote).  Returns the rows of all pairs.

    ``lanes`` pairs are detected and measured at once, each on a thread of
    its own (:mod:`fishnb.lanes`; default the detector's ``lanes``, else
    one: everything in order on this thread), their images read ahead on
    this thread in order; the rows come in the pairs' order either way.
    ``config`` takes the reprojection limit of the detector's keypoint model
    (:meth:`PipelineConfig.with_keypoint_model`).
    """
    timer = timer or StageTimer()
    config = config.with_keypoint_model(getattr(detector, "keypoint_model", None))
    lanes = lanes or getattr(detector, "lanes", 1)
    if out is None:
        return _measure_all(rig, pairs, detector, None, config, timer, progress, lanes)
    provenance = provenance or measure_provenance(config, rig)
    provenance = replace(provenance, reads=(*provenance.reads, *dict.fromkeys(path for p in pairs for path in (p.left, p.right))))
    with output.open_table(out, provenance, pair_units(pairs), overwrite=overwrite or not resume, resume=resume) as table:
        _measure_all(rig, pairs, detector, table, config, timer, progress, lanes)
        return table.finish()


def _measure_all(rig, pairs: list[StereoPair], detector, table: output.ResumableTable | None, config: PipelineConfig, timer: StageTimer,
                 progress: bool, lanes: int):
    """Measure the pairs not yet in ``table``, appending each in order as it is done; without a table, return all rows.

    An error (an unreadable image, say) surfaces in the pairs' order, after
    the rows of the pairs before it are written.
    """
    todo = [p for p in pairs if table is None or not table.done(p.name)]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(desc="measure", unit="pair", initial=len(pairs) - len(todo), total=len(pairs))
    measure = partial(_measure_one, rig, detector, config, timer)
    rows = []
    try:
        for pair, pair_rows in zip(todo, in_order(measure, _read_in_order(rig, todo, timer), lanes)):
            if table is None:
                rows.append(pair_rows)
            else:
                with timer.stage("write"):
                    table.append(pair.name, pair_rows)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    if table is None:
        return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()
    return None


def _read_in_order(rig, pairs: list[StereoPair], timer: StageTimer):
    """Each pair with its images, read on this thread in the pairs' order (a video's frames forwards, never a seek back), or the error reading gave."""
    for pair in pairs:
        try:
            with timer.stage("read"):
                images = pair.read_images(rig)
        except Exception as err:  # raised again in the pair's lane, so that it surfaces in order
            images = err
        yield pair, images


def _measure_one(rig, detector, config: PipelineConfig, timer: StageTimer, pair_images) -> pd.DataFrame:
    """One pair detected and measured from its images (:func:`_read_in_order`): its rows."""
    pair, images = pair_images
    if isinstance(images, Exception):
        raise images
    gray = (None, None)
    if config.template_refinement:
        with timer.stage("refine"):
            gray = (to_gray(images[0]), to_gray(images[1]))
    with timer.stage("detect"):
        detections = detector(pair.name, *images, timer, keypoints=config.keypoint_stage)
    rows = measure_pair(rig, *detections, *gray, config=config, timer=timer, pair=pair.name)
    for position, column in enumerate(("session", "clip", "frame", "time_s"), start=1):
        rows.insert(position, column, getattr(pair, column))
    return rows
