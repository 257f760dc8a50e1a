"""The training summary as Markdown: datasets, settings, times and metrics per held-out scene."""

from fishnb.keypoints import QUALITY_CLASSES


def _table(matrix) -> list[str]:
    """A quality confusion matrix laid out like the paper's Table 1 (rows labelled, columns predicted)."""
    lines = ["| labelled \\ predicted | " + " | ".join(QUALITY_CLASSES) + " |", "|---|" + "---:|" * len(QUALITY_CLASSES)]
    return lines + [f"| {q} | " + " | ".join(f"{v:.3f}" for v in row) + " |" for q, row in zip(QUALITY_CLASSES, matrix)]


def _number(value) -> str:
    return "–" if value is None else f"{value:.3f}" if isinstance(value, float) else str(value)


METRICS = [
    ("pose mAP50", "pose_map50"),
    ("pose mAP50-95", "pose_map50_95"),
    ("box mAP50", "box_map50"),
    ("box mAP50-95", "box_map50_95"),
    ("box recall @ IoU 0.5, high + medium fish", "recall50_high_medium"),
    ("box recall @ IoU 0.5, high fish", "recall50_high"),
    ("box recall @ IoU 0.5, medium fish", "recall50_medium"),
    ("box recall @ IoU 0.5, low fish", "recall50_low"),
    ("median keypoint error, high fish [px]", "keypoint_error_median_px_high"),
    ("median keypoint error, medium fish [px]", "keypoint_error_median_px_medium"),
    ("low fish predicted low", "quality_low_predicted_low"),
    ("predicted low that are low", "quality_predicted_low_is_low"),
    ("predicted high that are low", "quality_predicted_high_is_low"),
]


def summary_markdown(summary: dict) -> str:
    """Render ``summary.json`` of a training run."""
    out = ["# fishnb detector: training summary", ""]
    if summary.get("command"):
        out += ["```", summary["command"], "```", ""]
    machine = summary.get("machine", {})
    out.append(f"fishnb {summary.get('fishnb_version')}, ultralytics {summary.get('ultralytics')}, torch {summary.get('torch')}; "
               f"{machine.get('cpus')} CPUs ({machine.get('processor')}), device {machine.get('device')}")
    out.append("")
    for entry in summary.get("train_datasets", []):
        origin = f"scene {entry['scene']}, seed {entry['seed']}" if entry.get("scene") else "no meta.json"
        out.append(f"- training set `{entry['path']}` ({origin}): {entry['images']} images "
                   f"{entry['image_size']}, {entry['fish']} fish (low {entry['fish_low']}, medium {entry['fish_medium']}, high {entry['fish_high']})")
    if "crops" in summary:
        c = summary["crops"]
        out.append(f"- stage-1 crops: {c['train']} train + {c['val']} val, {c['crop_size']} px cut at the {c['input_size']} input scale")
    if "stage1" in summary:
        s = summary["stage1"]
        out.append(f"- stage 1: {s['model']}, {s['epochs']} epochs at {s['imgsz']} px, batch {s['batch']}, {s['seconds'] / 3600:.2f} h")
        init = s.get("init_run")
        if init and "train_datasets" not in init:  # an exported detector (--init MODEL.onnx)
            earlier = f", after {init['earlier_epochs']} epochs of an earlier run" if init.get("earlier_epochs") else ""
            made = f", made by {init['epochs']} epochs{earlier}: `{init['command']}`" if init.get("command") else ""
            out.append(f"  - continued from the exported detector `{init['model']}`{made}")
        elif init:
            out.append(f"  - started from an earlier run ({init['model']}, {init['epochs']} epochs, {init['seconds'] / 3600:.2f} h, "
                       f"{sum(d['images'] for d in init['train_datasets'] or [])} training images): `{init['command']}`")
    if "stage2" in summary:
        s = summary["stage2"]
        loss = "class-balanced cross entropy" if s.get("class_balanced") else "cross entropy"
        out.append(f"- stage 2: quality head only ({loss}), {s['epochs']} epochs on {s['images']} un-augmented images at {s['input_size']} px, "
                   f"{s['seconds'] / 60:.1f} min; foreground anchors {s['foreground_anchors']}")
    if "export" in summary:
        out.append(f"- export: ONNX at {summary['export']['imgsz']} px, {summary['export']['bytes'] / 1e6:.1f} MB")
    evaluation = summary.get("evaluation", {})
    if evaluation:
        names = list(evaluation)
        out += ["", "## Held-out metrics (full resolution, ONNX model through fishnb.detect)", ""]
        out.append("| metric | " + " | ".join(names) + " |")
        out.append("|---|" + "---:|" * len(names))
        out.append("| images / fish | " + " | ".join(f"{evaluation[n]['images']} / {evaluation[n]['fish']}" for n in names) + " |")
        for label, key in METRICS:
            out.append(f"| {label} | " + " | ".join(_number(evaluation[n].get(key)) for n in names) + " |")
        for name in names:
            if "quality_confusion_per_predicted" in evaluation[name]:
                out += ["", f"### Quality confusion, scene {name}: normalised per predicted class (as the paper's Table 1)", ""]
                out += _table(evaluation[name]["quality_confusion_per_predicted"])
                out += ["", f"Normalised per labelled class (rows sum to 1); counts {evaluation[name]['quality_confusion_counts']}", ""]
                out += _table(evaluation[name]["quality_confusion_per_labelled"])
    return "\n".join(out) + "\n"
