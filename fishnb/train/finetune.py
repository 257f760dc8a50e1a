"""``fishnb train``: fishnb's detector and keypoint stage fine-tuned on your own annotations, within a wall-clock budget.

The loop it serves: label a few hundred images in a tool you know (CVAT,
Label Studio, DeepLabCut, ...); train; let the model pre-label the next
images (``fishnb detect --format coco|yolo|viame``); correct them in the
tool; train again, from the model you made (``--init OUT/model``).

One run, within ``settings.minutes`` from the start (the import before and
the held-out evaluation after come on top):

1. held-out images: ``val``, or a share of the training images (whole
   image files, never fish of a training image);
2. preparation: the starting weights (the shipped models, or a model
   folder, rebuilt from ONNX with their batch norms measured on your images;
   ``init="scratch"``: untrained ones), the detector's training crops at the
   inference scale, ``crops_per_image`` small windows around labelled fish
   (:func:`fishnb.train.dataset.prepare_crops`), and one patch per fish for
   the keypoint stage (:func:`fishnb.train.keypoint_data.extract_patches`);
3. the detector, for ``detector_share`` of the time left: ultralytics'
   trainer on the crops (no mosaic, no warm-up from trained weights; from
   trained weights its first ``freeze`` layers, the backbone, stay as they
   are, so that a step costs less and the few images cannot spoil the
   features), its best epoch on held-out crops; then its quality head
   (stage 2, on a few images) when the annotations have quality classes,
   else the head keeps its weights; exported to ONNX.  Its training stops
   when what must follow it would no longer fit (:class:`DetectorReserve`:
   the last epoch's and ultralytics' final validation, the quality head, the
   export, estimated from the steps and validations this run measured);
4. the keypoint stage until the end: a one-cycle schedule over the time
   left, rounds of a sixth of it each validated on held-out fish, the best
   round kept (round 0 is the starting weights, so fine-tuning never ends
   worse than it began); without quality classes its quality branch is
   frozen; exported with box margins fitted to your fish;
5. the held-out images through both models as ``fishnb detect`` runs them:
   box recall, median keypoint error per keypoint, head-tail order.

Run folder ``out``::

    out/model/            the model: give this folder to --model (detector.onnx, keypoints.onnx,
                          summary.json, summary.md, learning_curves.png)
    out/work/             crops, patches, checkpoints, ultralytics' run; made anew by every run
    out/train.log         everything the trainers said
"""

import json
import logging
import os
import platform
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fishnb import __version__
from fishnb.errors import FishnbInputError
from fishnb.formats.annotations import Annotations, LabelledImage
from fishnb.output import atomic_path, save_figure, write_json, write_text

__all__ = ["Budget", "TrainSettings", "split_held_out", "starting_models", "train_own"]


SCALE = "n"  # the shipped detector's YOLO11 scale; a model trained from scratch gets the same
KEYPOINT_RESERVE_S = 10.0  # of the keypoint stage's time, kept for its export
ROUNDS = 6  # validations of the keypoint stage over its time
HELD_OUT_CROPS = 12  # held-out images whose crops (crops_per_image each) validate the detector's epochs
# What follows the detector's training, priced in what the run measures: the seconds of a training step per input
# pixel, times the imgsz x imgsz pixels of the inference input (a "step at imgsz").  Measured in two runs with the
# defaults on 2448 x 2048 murky images (README, Your own fish; one thread, load average 4-6): steps of 16 crops of
# 320 px took 3.7 and 2.5 s (2.4 and 1.6 s at 1024); the quality head on 24 graded images 40.7 and 39.8 s (0.71 and
# 1.04 a graded image: cached features, ultralytics' anchor assignment, the head's epochs, loading the model, parts
# that do not all follow the step's speed), the export 8.5 and 10.2 s (3.6 and 6.4: tracing, onnxslim, checks), and
# a validation of 48 crops 10.9 and 7.6 s (a validation crop costs what a training crop costs: the validator's
# matching and metrics make up for the backward pass it does not do).
QUALITY_COST = 1.0
EXPORT_COST = 6.0
VALIDATION_COST = 1.0  # per crop, in training steps per crop, until a validation is measured
RESERVE_SLACK = 1.25  # the estimate times this: a shared machine's speed changes within a run
STEPS_AVERAGED = 8  # the last training steps whose mean is the next step's time


@dataclass(frozen=True)
class TrainSettings:
    """What ``fishnb train`` may be told (its options)."""

    minutes: float = 15.0
    init: str = "shipped"  # "shipped", "scratch" or a model folder
    val_share: float = 0.2
    detector_share: float = 0.5
    imgsz: int = 1024
    crop: int = 320
    crops_per_image: int = 4
    freeze: int = 10  # ultralytics layers 0 to freeze - 1 kept when fine-tuning (YOLO11's backbone is 0-10); 0: all train
    batch: int = 16
    kp_batch: int = 32
    kp_lr: float | None = None  # default: 1e-3 from trained weights, 3e-3 from scratch
    quality_images: int = 24
    val_fish: int = 600
    seed: int = 0
    device: str = "cpu"


def split_held_out(images: list[LabelledImage], share: float, seed: int) -> tuple[list[LabelledImage], list[LabelledImage]]:
    """``share`` of the image files held out (at least one), at random with ``seed``; the rest trains."""
    if len(images) < 2:
        raise FishnbInputError(f"{len(images)} annotated image(s): training needs at least two (one of them held out), or --val ANNOTATIONS")
    held = np.random.default_rng(seed).permutation(len(images)) < min(max(1, round(share * len(images))), len(images) - 1)
    return [im for im, h in zip(images, held) if not h], [im for im, h in zip(images, held) if h]


class Budget:
    """The wall clock of a run and its progress bar (seconds used of the budget, and what runs now)."""

    def __init__(self, seconds: float, progress: bool):
        from tqdm.auto import tqdm

        self.start, self.seconds = time.monotonic(), seconds
        self.bar = tqdm(total=round(seconds), unit="s", desc="fishnb train", disable=not progress,
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} s")

    def elapsed(self) -> float:
        return time.monotonic() - self.start

    def left(self) -> float:
        return self.seconds - self.elapsed()

    def show(self, phase: str) -> None:
        self.bar.n = min(round(self.elapsed()), self.bar.total)
        self.bar.set_description_str(f"fishnb train, {phase}", refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()


class DetectorReserve:
    """When the detector's training must stop so that what follows it ends within its time, from what this run measured.

    After the step that stops it, ultralytics validates the last epoch and then the best checkpoint again (each a
    pass over the held-out crops); then come the quality head (a forward pass over each graded image at the
    inference size, then epochs of the head alone) and the ONNX export.  The run measures each training step and
    each validation (from an epoch's end to its saved checkpoint).  A validation now costs the last one scaled by
    how much slower or faster the steps have become since (a shared machine's load changes), before the first one
    :data:`VALIDATION_COST` training steps per crop; the quality head and the export are priced in the seconds of a
    training step per pixel (:data:`QUALITY_COST` per graded image, :data:`EXPORT_COST`, at the inference size).
    Training stops at the first step after which one more step and the reserve (times :data:`RESERVE_SLACK`)
    would pass ``end``.
    After each epoch the trainer's time (``args.time``, the span ultralytics fits its epochs and its learning-rate
    schedule to) becomes the predicted stop, so that the schedule has annealed when the reserve stops training.
    ``clock`` is the wall clock (a test gives a fake one); the methods ``on_*`` are ultralytics trainer callbacks.
    """

    def __init__(self, end: float, val_crops: int, crop: int, imgsz: int, quality_images: int, batch: int, clock=time.monotonic):
        self.end, self.val_crops, self.crop, self.imgsz, self.quality_images, self.batch = end, val_crops, crop, imgsz, quality_images, batch
        self.clock = clock
        self.steps: list[float] = []
        self.validations: list[tuple[float, float]] = []  # seconds, and the step's seconds then
        self.stopped_at: float | None = None
        self.planned: dict | None = None  # the reserve's parts when training stopped
        self._started = self._mark = self._epoch_end = None

    def step_seconds(self) -> float:
        return float(np.mean(self.steps[-STEPS_AVERAGED:]))

    def parts(self) -> dict:
        """The reserve's parts in seconds (needs a measured step)."""
        step = self.step_seconds()
        if self.validations:
            seconds, step_then = self.validations[-1]
            validation = seconds * step / step_then
        else:
            validation = VALIDATION_COST * step * self.val_crops / self.batch
        step_at_imgsz = step / (self.batch * self.crop**2) * self.imgsz**2
        return {"validations": 2 * validation, "quality_head": self.quality_images * QUALITY_COST * step_at_imgsz, "export": EXPORT_COST * step_at_imgsz}

    def seconds(self) -> float:
        return RESERVE_SLACK * sum(self.parts().values())

    def plan(self) -> dict:
        """The reserve's parts with the slack, as the summary gives them."""
        return {key: RESERVE_SLACK * value for key, value in self.parts().items()}

    def on_train_epoch_start(self, trainer=None) -> None:
        self._mark = self.clock()
        if self._started is None:
            self._started = self._mark

    def on_train_batch_end(self, trainer) -> None:
        now = self.clock()
        self.steps.append(now - self._mark)
        self._mark = now
        if self.stopped_at is None and now + self.step_seconds() + self.seconds() > self.end:
            self.stopped_at, self.planned = now, self.plan()
        trainer.stop |= self.stopped_at is not None  # the epoch ends here: validated and saved

    def on_train_epoch_end(self, trainer) -> None:
        self._epoch_end = self.clock()
        if self.steps:  # ultralytics re-fits its epochs and schedule to args.time after this epoch's validation
            stop = max(self.end - self.seconds() - self.step_seconds(), self._epoch_end)
            # two steps later than the predicted stop: ultralytics checks its time before this reserve, and the reserve decides
            trainer.args.time = (stop + 2 * self.step_seconds() - self._started) / 3600

    def on_fit_epoch_end(self, trainer=None) -> None:
        if self._epoch_end is not None:  # not after ultralytics' final validation, which calls it too
            self.validations.append((self.clock() - self._epoch_end, self.step_seconds()))
            self._epoch_end = None

    def callbacks(self, show) -> dict:
        """The trainer callbacks, ``show(trainer)`` after each step (the progress bar)."""
        def step(trainer):
            self.on_train_batch_end(trainer)
            show(trainer)

        return {"on_train_epoch_start": self.on_train_epoch_start, "on_train_batch_end": step,
                "on_train_epoch_end": self.on_train_epoch_end, "on_fit_epoch_end": self.on_fit_epoch_end}


def starting_models(init: str) -> tuple[Path | None, Path | None]:
    """The detector and keypoint stage to start from: the shipped ones, a model folder's, or none (scratch)."""
    from fishnb.detect.model import FOLDER_DETECTOR, SHIPPED_MODEL
    from fishnb.detect.topdown import FOLDER_KEYPOINTS, SHIPPED_KEYPOINT_MODEL

    if init == "scratch":
        return None, None
    if init == "shipped":
        return SHIPPED_MODEL, SHIPPED_KEYPOINT_MODEL
    folder = Path(init)
    detector, keypoints = folder / FOLDER_DETECTOR, folder / FOLDER_KEYPOINTS
    if not (detector.is_file() and keypoints.is_file()):
        raise FishnbInputError(f"--init {init}: not a model folder (no {FOLDER_DETECTOR} and {FOLDER_KEYPOINTS}); "
                               "give shipped, scratch or the model folder a fishnb train run wrote (OUT/model)")
    return detector, keypoints


def _shuffled(images: list[LabelledImage]) -> list[LabelledImage]:
    """The held-out images in a fixed random order (the validations take its first ones)."""
    return [images[i] for i in np.random.default_rng(1).permutation(len(images))]


def _holding(images: list[LabelledImage], fish: int) -> list[LabelledImage]:
    """The first of ``images`` that together hold ``fish`` fish (all, where they hold fewer)."""
    counts = np.cumsum([len(item) for item in images])
    return images[: int(np.searchsorted(counts, fish)) + 1]


def train_own(train: list[Annotations], out: str | Path, settings: TrainSettings = TrainSettings(), val: list[Annotations] | None = None,
              progress: bool = True, command: str | None = None) -> dict:
    """Fine-tune on ``train`` (module docstring) into ``out``; returns the summary (also ``out/model/summary.json``)."""
    out = Path(out)
    work = out / "work"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    log_file = (out / "train.log").open("w")

    def log(line: str) -> None:
        log_file.write(line.rstrip() + "\n")
        log_file.flush()

    from ultralytics.utils import LOGGER

    level = LOGGER.level
    LOGGER.setLevel(logging.ERROR)  # its epochs, validations, export and warnings go to no screen: the progress bar shows them
    try:
        return _run(train, val, out, work, settings, progress, command, log)
    finally:
        LOGGER.setLevel(level)
        log_file.close()


def _run(train_sets, val_sets, out: Path, work: Path, settings: TrainSettings, progress: bool, command, log) -> dict:
    images = [item for annotations in train_sets for item in annotations.images]
    if val_sets:
        train_images, val_images = images, [item for annotations in val_sets for item in annotations.images]
    else:
        train_images, val_images = split_held_out(images, settings.val_share, settings.seed)
    graded = any(bool(np.any(item.quality >= 0)) for item in train_images)
    detector_init, keypoint_init = starting_models(settings.init)
    summary = {
        "fishnb_version": __version__, "command": command, "settings": asdict(settings),
        "annotations": {"train": [a.describe() for a in train_sets], "val": [a.describe() for a in val_sets or []]},
        "notes": list(dict.fromkeys(note for a in [*train_sets, *(val_sets or [])] for note in a.notes)),
        "split": "--val" if val_sets else f"{settings.val_share:.0%} of the image files held out (seed {settings.seed})",
        "images": {"train": len(train_images), "val": len(val_images)},
        "fish": {"train": sum(map(len, train_images)), "val": sum(map(len, val_images))},
        "quality_labels": graded, "init": settings.init, "budget_seconds": 60 * settings.minutes, "machine": _machine(settings.device),
    }
    if not summary["fish"]["train"]:
        raise FishnbInputError("the training images hold no labelled fish")
    budget = Budget(60 * settings.minutes, progress)
    try:
        budget.show("preparing")
        from fishnb.train.dataset import prepare_crops
        from fishnb.train.keypoint_data import extract_patches

        shuffled = _shuffled(val_images)
        crops = prepare_crops(train_images, work / "crops", settings.imgsz, settings.crop, settings.crops_per_image, seed=settings.seed,
                              val=shuffled[:HELD_OUT_CROPS], around_fish=True)
        extract_patches(train_images, work / "keypoints" / "patches-train", log=log)
        extract_patches(_holding(shuffled, settings.val_fish), work / "keypoints" / "patches-val", log=log)
        summary["preparation_seconds"] = round(budget.elapsed(), 1)
        detector_seconds = settings.detector_share * max(budget.left(), 0.0)
        summary["detector"] = _detector(crops, train_images, work, settings, detector_init, detector_seconds, graded, budget, log)
        summary["keypoints"] = _keypoint_stage(train_images, work, settings, keypoint_init, graded, budget, log)
        summary["training_seconds"] = round(budget.elapsed(), 1)
        summary["time"] = {"budget_seconds": budget.seconds, "seconds": summary["training_seconds"],
                           "phases": [_phase("preparation", None, summary["preparation_seconds"]), *summary["detector"]["phases"],
                                      *summary["keypoints"]["phases"]]}
    finally:
        budget.close()
    summary["keypoints"]["held_out"] = _keypoints_held_out(work / "keypoints", val_images, log)
    summary["evaluation"] = _evaluate(work / "detector.onnx", work / "keypoints.onnx", val_images, progress)
    return _publish(summary, out, work)


def _keypoints_held_out(folder: Path, images: list[LabelledImage], log) -> dict:
    """The best keypoint network on every held-out fish, its box jittered as a detector's (the rounds saw a subset)."""
    from fishnb.train.keypoint_data import extract_patches
    from fishnb.train.keypoint_stage import held_out_sampler, load_net, validate

    start = time.monotonic()
    extract_patches(images, folder / "patches-held-out", log=log)
    return {**validate(load_net(folder / "best.pt"), held_out_sampler(folder / "patches-held-out")), "seconds": round(time.monotonic() - start, 1)}


def _detector(crops: Path, train_images, work: Path, settings: TrainSettings, init: Path | None, seconds: float, graded: bool, budget: Budget, log) -> dict:
    """Stage 1 until :class:`DetectorReserve` stops it, the quality head, the export, all within ``seconds``; returns the summary's part."""
    start = time.monotonic()
    import pandas as pd

    from fishnb.train.export import export_onnx
    from fishnb.train.from_onnx import detector_checkpoints
    from fishnb.train.stage1 import train_stage1
    from fishnb.train.stage2 import quality_stage

    stage1_init, quality_init = detector_checkpoints(init, work / "init", train_images, settings.imgsz) if init is not None else (None, None)
    graded_images = [item for item in train_images if np.any(item.quality >= 0)][: settings.quality_images] if graded else []
    val_crops = len(list((crops.parent / "images" / "val").glob("*.jpg")))
    reserve = DetectorReserve(start + seconds, val_crops, settings.crop, settings.imgsz, len(graded_images), settings.batch)
    # From trained weights half ultralytics' learning rate for short runs (AdamW, 0.002), as the shipped detector was continued;
    # their backbone stays (ultralytics' freeze: those layers' weights and batch-norm statistics are kept).
    tuned = {"optimizer": "AdamW", "lr0": 0.001, "freeze": settings.freeze} if init is not None else {}
    trained = time.monotonic()
    best, stage1_seconds = train_stage1(crops, work, SCALE, settings.crop, epochs=100, batch=settings.batch, device=settings.device, workers=0,
                                        seed=settings.seed, init=stage1_init,
                                        callbacks=reserve.callbacks(lambda trainer: budget.show(f"detector, epoch {trainer.epoch + 1}")),
                                        time=max(reserve.end - time.monotonic(), 1.0) / 3600, mosaic=0.0, patience=1000, verbose=False, **tuned)
    validated = time.monotonic()
    results = work / "stage1" / "results.csv"
    history = json.loads(pd.read_csv(results).rename(columns=str.strip).to_json(orient="records")) if results.is_file() else []
    budget.show("detector, quality head")
    quality = quality_stage(best, work / "quality_head.pt", graded_images, settings.imgsz, epochs=10, seed=settings.seed, device=settings.device,
                            balance=True, start_weights=quality_init, log=log)
    exported = time.monotonic()
    budget.show("detector, export")
    export_onnx(best, work / "quality_head.pt", work / "detector.onnx", settings.imgsz, {"fishnb_version": __version__, "init": settings.init})
    done = time.monotonic()
    stopped = validated if reserve.stopped_at is None else reserve.stopped_at  # ultralytics' own stop (its time, or the epochs) validates after it
    # the plan at the stop; where ultralytics stopped first (its epochs, fitted to the predicted stop, ran out), the plan then
    planned = reserve.planned or (reserve.plan() if reserve.steps else dict.fromkeys(("validations", "quality_head", "export")))
    training = None if planned["export"] is None else max(reserve.end - sum(planned.values()) - trained, 0.0)  # what the reserve left it
    phases = [_phase("detector, starting weights", None, trained - start), _phase("detector, training", training, stopped - trained),
              _phase("detector, last validations", planned["validations"], validated - stopped),
              _phase("detector, quality head", planned["quality_head"], exported - validated), _phase("detector, export", planned["export"], done - exported)]
    return {"init": str(init) if init else "untrained yolo11n-pose", "budget_seconds": round(seconds, 1), "seconds": round(done - start, 1),
            "stage1_seconds": round(stage1_seconds, 1), "epochs": len(history), "steps": len(reserve.steps), "history": history, "best": best.name,
            "frozen_layers": tuned.get("freeze", 0), "crops": {"train": len(list((crops.parent / "images" / "train").glob("*.jpg"))), "val": val_crops,
                                                              "size": settings.crop},
            "measured": {"step_seconds": round(float(np.mean(reserve.steps)), 2) if reserve.steps else None,
                         "validation_seconds": [round(v, 1) for v, _ in reserve.validations]},
            "phases": phases, "quality_stage": {k: v for k, v in quality.items() if k != "history"} if graded_images else None}


def _phase(name: str, planned: float | None, actual: float) -> dict:
    return {"phase": name, "planned_seconds": None if planned is None else round(planned, 1), "seconds": round(actual, 1)}


def _keypoint_stage(train_images, work: Path, settings: TrainSettings, init: Path | None, graded: bool, budget: Budget, log) -> dict:
    """The keypoint stage until the end of the budget, then its export; returns the summary's part."""
    start = time.monotonic()
    import torch

    from fishnb.detect.topdown import load_keypoint_model
    from fishnb.train.from_onnx import keypoint_checkpoint_from_onnx
    from fishnb.train.keypoint_data import CropSampler
    from fishnb.train.keypoint_stage import box_margins_of, export_keypoint_onnx, train_keypoint_net

    folder = work / "keypoints"
    start_weights, width = None, 16
    if init is not None:
        sampler = CropSampler(folder / "patches-train")
        crops = np.stack([sampler.sample(i)[0] for i in range(min(len(sampler), 64))])
        start_weights = keypoint_checkpoint_from_onnx(init, folder / "init.pt", crops)
        width = torch.load(start_weights, map_location="cpu", weights_only=False)["width"]
    began = time.monotonic()
    minutes = max(budget.left() - KEYPOINT_RESERVE_S, 20.0) / 60
    lr = settings.kp_lr or (1e-3 if init is not None else 3e-3)
    state = train_keypoint_net(folder / "patches-train", folder / "patches-val", folder, epochs=None, batch=settings.kp_batch, lr=lr, width=width,
                               seed=settings.seed, minutes=minutes, init=start_weights, device=settings.device, log=log,
                               round_minutes=minutes / ROUNDS, freeze_quality=not graded, select="all",
                               on_step=lambda done: budget.show(f"keypoint stage, {min(done, 1.0):.0%}"))
    exported = time.monotonic()
    budget.show("keypoint stage, export")
    fitted = box_margins_of(train_images)
    margins = fitted or (load_keypoint_model(init).box_margins if init is not None else None)
    best = state["best"]
    export_keypoint_onnx(folder / "best.pt", work / "keypoints.onnx", {"fishnb_version": __version__, "init": settings.init, "round": best["epoch"]},
                         margins, best["error_over_sd_rms"])
    done = time.monotonic()
    phases = [_phase("keypoint stage, starting weights", None, began - start), _phase("keypoint stage, training", 60 * minutes, exported - began),
              _phase("keypoint stage, export", KEYPOINT_RESERVE_S, done - exported)]
    return {"init": str(init) if init else "untrained", "learning_rate": lr, "seconds": round(done - start, 1), "phases": phases,
            "rounds": state["epoch"], "selection": state["selection"], "best": best, "history": state["history"],
            "quality_branch": "trained" if graded else "frozen (no quality labels)",
            "box_margins": "fitted to the training fish" if fitted else "the starting model's" if margins else "none (the detector's boxes stay)"}


def _evaluate(detector: Path, keypoints: Path, images: list[LabelledImage], progress: bool) -> dict:
    """The held-out images through both models (:func:`fishnb.train.evaluate.evaluate_detector`, operating point only)."""
    import torch

    from fishnb.detect import load_detector
    from fishnb.detect.topdown import load_keypoint_model
    from fishnb.train.evaluate import evaluate_detector

    start, threads = time.monotonic(), torch.get_num_threads()  # as many as training used (OMP_NUM_THREADS)
    metrics = evaluate_detector(load_detector(detector, threads=threads), images, keypoint_model=load_keypoint_model(keypoints, threads=threads),
                                average_precision=False, progress=progress)
    return {**metrics, "seconds": round(time.monotonic() - start, 1)}


def _publish(summary: dict, out: Path, work: Path) -> dict:
    """The model folder: both ONNX models, the summary and the learning curves."""
    import pandas as pd

    from fishnb.detect.model import FOLDER_DETECTOR
    from fishnb.detect.topdown import FOLDER_KEYPOINTS
    from fishnb.plotting import plot_learning_curves
    from fishnb.train.summary import own_summary_markdown

    model = out / "model"
    model.mkdir(exist_ok=True)
    for source, name in ((work / "detector.onnx", FOLDER_DETECTOR), (work / "keypoints.onnx", FOLDER_KEYPOINTS)):
        with atomic_path(model / name) as temp:
            shutil.copyfile(source, temp)
    summary["model"] = str(model)
    detector = pd.DataFrame(summary["detector"]["history"])
    figure = plot_learning_curves(detector if len(detector) else None, pd.DataFrame(summary["keypoints"]["history"]), group="all")
    save_figure(figure, model / "learning_curves.png", dpi=110, bbox_inches="tight")
    write_json(model / "summary.json", summary, indent=1)
    write_text(model / "summary.md", own_summary_markdown(summary))
    return summary


def _machine(device: str) -> dict:
    import torch
    import ultralytics

    return {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(), "device": device, "torch": torch.__version__,
            "ultralytics": ultralytics.__version__, "threads": torch.get_num_threads()}
