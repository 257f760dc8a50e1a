"""The whole recipe: crops, stage 1, stage 2, export, evaluation, and a training summary.

Each step writes into one run folder and can be run again on its own
(``stages``), e.g. to re-export or re-evaluate without training:

    RUN/crops/          stage-1 training crops (ultralytics dataset)
    RUN/stage1/         ultralytics' run: weights/best.pt, results.csv
    RUN/stage2/         quality_head.pt (+ .json, the epoch history)
    RUN/model.onnx      the exported detector
    RUN/keypoints/      the keypoint stage [Kp]: patches, last.pt/best.pt, history.json
    RUN/keypoints.onnx  the exported keypoint stage
    RUN/learning_curves.png  held-out curves per epoch (detector recall and mAP, keypoint error)
    RUN/summary.json    datasets, settings, times, metrics (and summary.md)

The evaluation fails the run (:class:`TrainingCheckFailed`) when the head-tail
order is wrong for more than 1 % of the matched ``high`` fish of a held-out
set, and such a model is not published.
"""

import json
import os
import platform
import shlex
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from fishnb import __version__
from fishnb.errors import FishnbInputError
from fishnb.keypoints import QUALITY_CLASSES
from fishnb.train.dataset import prepare_crops, read_dataset

STAGES = ("prepare", "stage1", "stage2", "export", "keypoints", "evaluate")


def dataset_folder(path: str | Path) -> Path:
    """A fishnb dataset folder, given it or its ``dataset.yaml``."""
    path = Path(path)
    folder = path.parent if path.is_file() else path
    if not (folder / "images").is_dir():
        raise FishnbInputError(f"{path}: not a fishnb dataset (no images/ folder beside it); make one with `fishnb synth`")
    return folder


def describe_dataset(folder: Path) -> dict:
    """Path, generator metadata and label counts of a dataset."""
    items = read_dataset(folder)
    quality = np.concatenate([item.quality for item in items])
    meta_path = folder / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    return {
        "path": str(folder),
        "scene": meta.get("scene"),
        "seed": meta.get("seed"),
        "images": len(items),
        "image_size": list(items[0].size),
        "fish": int(len(quality)),
        **{f"fish_{q}": int(np.sum(quality == k)) for k, q in enumerate(QUALITY_CLASSES)},
    }


def _stage1_metrics(run: Path) -> dict:
    """The last row of ultralytics' ``results.csv`` (validation on held-out crops), keys simplified."""
    results = run / "stage1" / "results.csv"
    if not results.is_file():
        return {}
    import pandas as pd

    last = pd.read_csv(results).iloc[-1]
    return {key.strip().replace("metrics/", "").replace("(", "_").replace(")", ""): float(value) for key, value in last.items()}


def run_recipe(args, log=print) -> dict:
    """Run the stages named in ``args.stages`` (all by default) and return the summary."""
    from fishnb.train.evaluate import evaluate_detector  # noqa: F401  (fail early when ultralytics is missing)

    run = Path(args.out)
    run.mkdir(parents=True, exist_ok=True)
    summary_path = run / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    summary.update(_environment(args))
    train_sets = [dataset_folder(p) for p in args.data]
    stages = args.stages or STAGES
    crop = args.crop or args.imgsz
    crops_yaml = run / "crops" / "dataset.yaml"
    if "prepare" in stages:
        start = time.perf_counter()
        summary["train_datasets"] = [describe_dataset(folder) for folder in train_sets]
        shutil.rmtree(run / "crops", ignore_errors=True)
        prepare_crops(train_sets, run / "crops", args.imgsz, crop, args.crops_per_image, args.val_fraction, args.seed)
        summary["crops"] = {
            "input_size": args.imgsz,
            "crop_size": crop,
            "crops_per_image": args.crops_per_image,
            "train": len(list((run / "crops" / "images" / "train").glob("*.jpg"))),
            "val": len(list((run / "crops" / "images" / "val").glob("*.jpg"))),
            "seconds": round(time.perf_counter() - start, 1),
        }
        _save(summary, run)
    stage1_weights = run / "stage1" / "weights" / "best.pt"
    if "stage1" in stages:
        from fishnb.train.stage1 import train_stage1

        extra = {"close_mosaic": args.close_mosaic, "patience": args.patience, **dict(args.set)}
        init = _stage1_init(args, train_sets, run)
        stage1_weights, seconds = train_stage1(
            crops_yaml, run, args.scale, crop, args.epochs, args.batch, args.device, args.workers, args.seed, args.resume, init, **extra
        )
        if args.resume:  # the time of the runs it continues counts too
            seconds += summary.get("stage1", {}).get("seconds", 0.0)
        summary["stage1"] = {"model": str(init) if init else f"yolo11{args.scale}-pose.yaml", "imgsz": crop, "epochs": args.epochs, "batch": args.batch,
                             "settings": extra, "seconds": round(seconds, 1), "final_validation_on_crops": _stage1_metrics(run)}
        if init is not None:
            summary["stage1"]["init_run"] = _init_export(Path(args.init)) if args.init.lower().endswith(".onnx") else _init_run(init)
        _save(summary, run)
    quality_weights = run / "stage2" / "quality_head.pt"
    if "stage2" in stages:
        quality_sets = [dataset_folder(p) for p in args.quality_data] if args.quality_data else train_sets
        summary["stage2"] = _stage2(args, quality_sets, stage1_weights, quality_weights, run / "init" / "quality_head.pt", log)
        _save(summary, run)
    model_path = run / "model.onnx"
    if "export" in stages:
        from fishnb.train.export import export_onnx

        start = time.perf_counter()
        training = {k: summary.get(k) for k in ("fishnb_version", "command", "crops", "stage1")}
        training["stage2"] = {k: v for k, v in summary.get("stage2", {}).items() if k != "history"}
        export_onnx(stage1_weights, quality_weights, model_path, args.imgsz, training)
        summary["export"] = {"imgsz": args.imgsz, "bytes": model_path.stat().st_size, "seconds": round(time.perf_counter() - start, 1)}
        _save(summary, run)
    keypoint_path = run / "keypoints.onnx"
    if "keypoints" in stages:
        summary["keypoints"] = _keypoint_stage(args, train_sets, run, keypoint_path, log)
        _save(summary, run)
    if "evaluate" in stages and args.eval:
        from fishnb.train.evaluate import head_tail_failures

        # a run that trained no detector of its own (--init MODEL.onnx --stages keypoints evaluate) evaluates that one
        detector = Path(args.init) if not model_path.is_file() and args.init and args.init.lower().endswith(".onnx") else model_path
        summary["evaluation"] = _evaluate(detector, keypoint_path if keypoint_path.is_file() else None, [dataset_folder(p) for p in args.eval], log)
        summary["head_tail_failures"] = head_tail_failures(summary["evaluation"])
        _save(summary, run)
        _learning_curves(run, summary)
        if summary["head_tail_failures"]:
            raise TrainingCheckFailed("evaluation: " + "; ".join(summary["head_tail_failures"]) + f" (see {run / 'summary.md'}); the model is not published")
    if args.model_out:
        _publish(run, Path(args.model_out), keypoint_path)
    return summary


class TrainingCheckFailed(RuntimeError):
    """A trained model failed a check that every shipped model must pass."""


def _keypoint_stage(args, train_sets: list[Path], run: Path, out: Path, log) -> dict:
    """Cut the patches (once per set of datasets), train the keypoint network (resuming), export its best epoch."""
    from fishnb.train.keypoint_data import extract_patches
    from fishnb.train.keypoint_stage import box_margins_of, export_keypoint_onnx, train_keypoint_net

    start = time.perf_counter()
    folder = run / "keypoints"
    sets = {"train": [dataset_folder(p) for p in args.kp_data] if args.kp_data else train_sets, "val": [dataset_folder(p) for p in args.eval]}
    if not sets["val"]:
        raise FishnbInputError("the keypoint stage needs held-out datasets (--eval) to choose its best epoch")
    for split, datasets in sets.items():
        patches = folder / f"patches-{split}"
        made = json.loads((patches / "patches.json").read_text())["datasets"] if (patches / "patches.json").is_file() else None
        if made != [str(d) for d in datasets]:
            shutil.rmtree(patches, ignore_errors=True)
            extract_patches(datasets, patches, log=log)
    state = train_keypoint_net(folder / "patches-train", folder / "patches-val", folder, args.kp_epochs, args.kp_batch, args.kp_lr, args.kp_width,
                               args.seed, args.kp_minutes, device=args.device, log=log)
    box_margins = box_margins_of(sets["train"])
    export_keypoint_onnx(folder / "best.pt", out, {"command": summary_command(args), "best_epoch": state["best"]["epoch"]}, box_margins,
                         state["best"]["error_over_sd_rms"])
    return {"datasets": {k: [str(d) for d in v] for k, v in sets.items()}, "fish": json.loads((folder / "patches-train" / "patches.json").read_text())["fish"],
            "epochs": state["epoch"], "best": state["best"], "history": state["history"], "box_margins": box_margins,
            "seconds": round(time.perf_counter() - start, 1)}


def summary_command(args) -> str:
    return "python -m fishnb.train " + shlex.join(getattr(args, "argv", None) or sys.argv[1:])


def _learning_curves(run: Path, summary: dict) -> None:
    """``RUN/learning_curves.png`` from ultralytics' per-epoch validation and the keypoint stage's history."""
    import pandas as pd

    from fishnb.plotting import plot_learning_curves

    results = run / "stage1" / "results.csv"
    detector = pd.read_csv(results).rename(columns=str.strip) if results.is_file() else None
    history = pd.DataFrame(summary.get("keypoints", {}).get("history", []))
    figure = plot_learning_curves(detector, history if len(history) else None)
    figure.savefig(run / "learning_curves.png", dpi=110, bbox_inches="tight")


def _stage1_init(args, train_sets: list[Path], run: Path) -> Path | None:
    """The stage-1 starting weights: none, an earlier run's checkpoint, or an exported ONNX detector made into one."""
    if not args.init:
        return None
    init = Path(args.init)
    if not init.is_file():
        raise FishnbInputError(f"{init}: no such model file for --init (an ONNX detector or a stage-1 checkpoint .pt)")
    if init.suffix.lower() != ".onnx":
        return init
    from fishnb.train.from_onnx import detector_checkpoints

    stage1, _ = detector_checkpoints(init, run / "init", read_dataset(train_sets[0])[:4], args.imgsz)
    return stage1


def _init_export(model: Path) -> dict:
    """What made an exported detector, from the training record in its metadata (empty for a model without one)."""
    from fishnb.detect.model import open_session
    from fishnb.train.export import METADATA_TRAINING

    meta = open_session(model, ["CPUExecutionProvider"]).get_modelmeta().custom_metadata_map
    training = json.loads(meta.get(METADATA_TRAINING, "{}"))
    stage1 = training.get("stage1") or {}
    return {"model": str(model), "command": training.get("command"), "epochs": stage1.get("epochs"), "seconds": stage1.get("seconds"),
            "earlier_epochs": (stage1.get("init_run") or {}).get("epochs")}


def _init_run(init: Path) -> dict | None:
    """What the run that made ``init`` (``RUN/stage1/weights/best.pt``) did, from its summary."""
    path = init.resolve().parents[2] / "summary.json"
    if not path.is_file():
        return None
    earlier = json.loads(path.read_text())
    stage1 = earlier.get("stage1", {})
    return {"command": earlier.get("command"), "train_datasets": earlier.get("train_datasets"), "crops": earlier.get("crops"),
            "model": stage1.get("model"), "epochs": stage1.get("epochs"), "seconds": stage1.get("seconds")}


def _stage2(args, train_sets, stage1_weights: Path, quality_weights: Path, start_weights: Path, log) -> dict:
    """Stage 2; the quality branch starts from ``start_weights`` when ``--init`` was an ONNX detector that had one."""
    from fishnb.train.stage2 import quality_stage

    items = [item for folder in train_sets for item in read_dataset(folder)]
    if args.quality_images and len(items) > args.quality_images:
        chosen = np.random.default_rng(args.seed).choice(len(items), args.quality_images, replace=False)
        items = [items[i] for i in sorted(chosen)]
    result = quality_stage(stage1_weights, quality_weights, items, args.imgsz, args.quality_epochs, args.quality_batch, args.quality_lr,
                           args.seed, args.device, args.quality_balance, start_weights, log)
    return {"datasets": [str(folder) for folder in train_sets], **result}


def _evaluate(model_path: Path, keypoint_path: Path | None, folders: list[Path], log) -> dict:
    from fishnb.detect import load_detector
    from fishnb.detect.topdown import load_keypoint_model
    from fishnb.train.evaluate import evaluate_detector

    model = load_detector(model_path)
    keypoint_model = load_keypoint_model(keypoint_path) if keypoint_path is not None else None
    results = {}
    for folder in folders:
        start = time.perf_counter()
        description = describe_dataset(folder)
        name = description["scene"] or folder.name
        metrics = evaluate_detector(model, read_dataset(folder), keypoint_model=keypoint_model)
        results[name] = {"dataset": description, **metrics, "seconds": round(time.perf_counter() - start, 1)}
        log(f"evaluation on {folder}: " + json.dumps({k: v for k, v in metrics.items() if not isinstance(v, list)}))
    return results


def _environment(args) -> dict:
    import torch
    import ultralytics

    return {
        "fishnb_version": __version__,
        "command": summary_command(args),
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "argv"},
        "ultralytics": ultralytics.__version__,
        "torch": torch.__version__,
        "machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(), "device": args.device},
    }


def _save(summary: dict, run: Path) -> None:
    from fishnb.train.summary import summary_markdown

    (run / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (run / "summary.md").write_text(summary_markdown(summary))


def _publish(run: Path, model_out: Path, keypoint_path: Path) -> None:
    """Copy the models and the summary to ``model_out`` (``NAME.onnx``, ``NAME.json``, ``NAME.md``,
    ``NAME-learning-curves.png``) and the keypoint stage beside it.

    The keypoint stage goes to ``fishnb-keypoints.onnx`` in the same folder
    (the name :mod:`fishnb.detect.topdown` looks for).
    """
    from fishnb.detect.topdown import SHIPPED_KEYPOINT_MODEL

    model_out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run / "model.onnx", model_out)
    if keypoint_path.is_file():
        shutil.copyfile(keypoint_path, model_out.parent / SHIPPED_KEYPOINT_MODEL.name)
    shutil.copyfile(run / "summary.json", model_out.with_suffix(".json"))
    shutil.copyfile(run / "summary.md", model_out.with_suffix(".md"))
    if (run / "learning_curves.png").is_file():
        shutil.copyfile(run / "learning_curves.png", model_out.with_name(f"{model_out.stem}-learning-curves.png"))
