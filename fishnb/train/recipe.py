"""The whole recipe: crops, stage 1, stage 2, export, evaluation, and a training summary.

Each step writes into one run folder and can be run again on its own
(``stages``), e.g. to re-export or re-evaluate without training:

    RUN/crops/          stage-1 training crops (ultralytics dataset)
    RUN/stage1/         ultralytics' run: weights/best.pt, results.csv
    RUN/stage2/         quality_head.pt (+ .json, the epoch history)
    RUN/model.onnx      the exported detector
    RUN/summary.json    datasets, settings, times, metrics (and summary.md)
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

STAGES = ("prepare", "stage1", "stage2", "export", "evaluate")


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
        init = Path(args.init) if args.init else None
        stage1_weights, seconds = train_stage1(
            crops_yaml, run, args.scale, crop, args.epochs, args.batch, args.device, args.workers, args.seed, args.resume, init, **extra
        )
        summary["stage1"] = {"model": str(init) if init else f"yolo11{args.scale}-pose.yaml", "imgsz": crop, "epochs": args.epochs, "batch": args.batch,
                             "settings": extra, "seconds": round(seconds, 1), "final_validation_on_crops": _stage1_metrics(run)}
        if init is not None:
            summary["stage1"]["init_run"] = _init_run(init)
        _save(summary, run)
    quality_weights = run / "stage2" / "quality_head.pt"
    if "stage2" in stages:
        quality_sets = [dataset_folder(p) for p in args.quality_data] if args.quality_data else train_sets
        summary["stage2"] = _stage2(args, quality_sets, stage1_weights, quality_weights, log)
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
    if "evaluate" in stages and args.eval:
        summary["evaluation"] = _evaluate(model_path, [dataset_folder(p) for p in args.eval], log)
        _save(summary, run)
    if args.model_out:
        _publish(run, Path(args.model_out))
    return summary


def _init_run(init: Path) -> dict | None:
    """What the run that made ``init`` (``RUN/stage1/weights/best.pt``) did, from its summary."""
    path = init.resolve().parents[2] / "summary.json"
    if not path.is_file():
        return None
    earlier = json.loads(path.read_text())
    stage1 = earlier.get("stage1", {})
    return {"command": earlier.get("command"), "train_datasets": earlier.get("train_datasets"), "crops": earlier.get("crops"),
            "model": stage1.get("model"), "epochs": stage1.get("epochs"), "seconds": stage1.get("seconds")}


def _stage2(args, train_sets, stage1_weights: Path, quality_weights: Path, log) -> dict:
    from ultralytics import YOLO

    from fishnb.train.head import attach_quality_head
    from fishnb.train.stage2 import anchor_quality_counts, cache_features, save_quality_head, train_quality_head

    start = time.perf_counter()
    yolo = YOLO(stage1_weights)
    head = attach_quality_head(yolo.model)
    items = [item for folder in train_sets for item in read_dataset(folder)]
    if args.quality_images and len(items) > args.quality_images:
        chosen = np.random.default_rng(args.seed).choice(len(items), args.quality_images, replace=False)
        items = [items[i] for i in sorted(chosen)]
    cached = cache_features(yolo.model, items, args.imgsz, device=args.device, log=log)
    cache_seconds = time.perf_counter() - start
    history = train_quality_head(
        head, cached, args.quality_epochs, args.quality_batch, args.quality_lr, seed=args.seed, device=args.device, balance=args.quality_balance, log=log
    )
    save_quality_head(head, quality_weights, history)
    return {
        "datasets": [str(folder) for folder in train_sets],
        "images": len(items),
        "input_size": args.imgsz,
        "epochs": args.quality_epochs,
        "class_balanced": args.quality_balance,
        "foreground_anchors": anchor_quality_counts(cached),
        "cache_seconds": round(cache_seconds, 1),
        "seconds": round(time.perf_counter() - start, 1),
        "final": history[-1] if history else None,
        "history": history,
    }


def _evaluate(model_path: Path, folders: list[Path], log) -> dict:
    from fishnb.detect import load_detector
    from fishnb.train.evaluate import evaluate_detector

    model = load_detector(model_path)
    results = {}
    for folder in folders:
        start = time.perf_counter()
        description = describe_dataset(folder)
        name = description["scene"] or folder.name
        metrics = evaluate_detector(model, read_dataset(folder))
        results[name] = {"dataset": description, **metrics, "seconds": round(time.perf_counter() - start, 1)}
        log(f"evaluation on {folder}: " + json.dumps({k: v for k, v in metrics.items() if not isinstance(v, list)}))
    return results


def _environment(args) -> dict:
    import torch
    import ultralytics

    return {
        "fishnb_version": __version__,
        "command": "python -m fishnb.train " + shlex.join(getattr(args, "argv", None) or sys.argv[1:]),
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "argv"},
        "ultralytics": ultralytics.__version__,
        "torch": torch.__version__,
        "machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(), "device": args.device},
    }


def _save(summary: dict, run: Path) -> None:
    from fishnb.train.summary import summary_markdown

    (run / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (run / "summary.md").write_text(summary_markdown(summary))


def _publish(run: Path, model_out: Path) -> None:
    """Copy the model and its summary to ``model_out`` (``NAME.onnx``, ``NAME.json``, ``NAME.md``)."""
    model_out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run / "model.onnx", model_out)
    shutil.copyfile(run / "summary.json", model_out.with_suffix(".json"))
    shutil.copyfile(run / "summary.md", model_out.with_suffix(".md"))
