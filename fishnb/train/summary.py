"""The training summary as Markdown: datasets, settings, times and metrics per held-out scene."""

from fishnb.keypoints import QUALITY_CLASSES

__all__ = ["own_summary_lines", "own_summary_markdown", "summary_markdown"]


def _table(matrix) -> list[str]:
    """A quality confusion matrix laid out like the paper's Table 1 (rows labelled, columns predicted)."""
    lines = ["| labelled \\ predicted | " + " | ".join(QUALITY_CLASSES) + " |", "|---|" + "---:|" * len(QUALITY_CLASSES)]
    return lines + [f"| {q} | " + " | ".join(_number(v) for v in row) + " |" for q, row in zip(QUALITY_CLASSES, matrix)]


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


def _px(value) -> str:
    return "–" if value is None else f"{value:.2f} px"


def _share(value) -> str:
    return "–" if value is None else f"{100 * value:.1f} %"


def own_summary_lines(summary: dict) -> list[str]:
    """What a ``fishnb train`` run did and how good its model is on the held-out images, one line per item."""
    from fishnb.detect.compare import HEAD_TAIL_MIN
    from fishnb.keypoints import KEYPOINTS

    lines = [f"training: {summary['images']['train']} images ({summary['fish']['train']} fish); held out: {summary['images']['val']} images "
             f"({summary['fish']['val']} fish), {summary['split']}; from {summary['init']}; budget {summary['budget_seconds'] / 60:.1f} min"]
    lines += [f"note: {note}" for note in summary["notes"]]
    detector, keypoints = summary["detector"], summary["keypoints"]
    last = detector["history"][-1] if detector["history"] else {}
    recall = last.get("metrics/recall(B)")
    frozen = f", layers 0-{detector['frozen_layers'] - 1} frozen" if detector.get("frozen_layers") else ""
    lines.append(f"detector: {detector['stage1_seconds'] / 60:.1f} min, {detector['epochs']} epochs ({detector.get('steps', 0)} steps{frozen})"
                 + (f", box recall on held-out crops {recall:.2f} after the last" if recall is not None else ""))
    quality = detector["quality_stage"]
    lines.append(f"quality head: trained on {quality['images']} images, {quality['epochs']} epochs" if quality else
                 "quality stage skipped: the annotations have no quality classes, so the quality heads keep their starting weights "
                 "(from scratch: untrained; measure's Qu filter then means little)")
    group = "high" if keypoints["selection"].endswith("high") else "all"
    start, best = keypoints["history"][0], keypoints["best"]
    begun = f" (round 0, the starting weights: {_px(start[keypoints['selection']])})" if start["epoch"] == 0 else ""
    lines.append(f"keypoint stage: {keypoints['seconds'] / 60:.1f} min, {keypoints['rounds']} rounds; best round {best['epoch']}: held-out median error "
                 f"of {group} fish on labelled boxes {_px(best[keypoints['selection']])}{begun}")
    held = keypoints["held_out"]
    lines.append(f"keypoint stage on all {held['fish']} held-out fish, boxes as a detector's: median error {_px(held['median_error_px_all'])}"
                 + (f" ({_px(held['median_error_px_high'])} for the {held['fish_high']} high ones)" if held["fish_high"] else "")
                 + f", head-tail order right {_share(held['head_tail_right_all'])}")
    metrics = summary["evaluation"]
    lines.append(f"held-out images ({metrics['images']}, detector + keypoint stage, {metrics['seconds'] / 60:.1f} min): "
                 f"box recall (IoU 0.5) {_share(metrics['recall50_all'])} of {metrics['fish']} fish")
    per_keypoint = ", ".join(f"{name} {_px(metrics[f'keypoint_error_median_px_all_{name}'])}" for name in KEYPOINTS)
    lines.append(f"median keypoint error {_px(metrics['keypoint_error_median_px_all'])}: {per_keypoint}")
    if metrics.get("keypoint_error_median_px_high") is not None:
        lines.append(f"median keypoint error of high fish {_px(metrics['keypoint_error_median_px_high'])}")
    share = metrics.get("head_tail_right_all")
    lines.append(f"head-tail order right: {_share(share)} of {metrics.get('head_tail_fish_all', 0)} matched fish"
                 + (f" (below {100 * HEAD_TAIL_MIN:.0f} %: train longer or label more fish)" if share is not None and share < HEAD_TAIL_MIN else ""))
    if "time" in summary:
        lines.append(time_line(summary["time"]))
    lines.append(f"learning curves: {summary['model']}/learning_curves.png")
    return lines


def time_line(timing: dict) -> str:
    """The training's phases, planned against taken (s); a phase without a plan takes what it takes."""
    def seconds(value):
        return "-" if value is None else f"{value:.0f}"

    phases = ", ".join(f"{p['phase']} {seconds(p['planned_seconds'])} / {seconds(p['seconds'])}" for p in timing["phases"])
    return f"time (planned / taken, s): {phases}; in all {timing['seconds']:.0f} s of the {timing['budget_seconds']:.0f} s budget"


def own_summary_markdown(summary: dict) -> str:
    """``summary.md`` of a model folder written by ``fishnb train``."""
    out = ["# fishnb train: summary", ""]
    if summary.get("command"):
        out += ["```", summary["command"], "```", ""]
    machine = summary["machine"]
    out += [f"fishnb {summary['fishnb_version']}, ultralytics {machine['ultralytics']}, torch {machine['torch']}; {machine['cpus']} CPUs "
            f"({machine['processor']}), {machine['threads']} torch threads, device {machine['device']}", ""]
    out += [f"- {line}" for line in own_summary_lines(summary)]
    out += ["", f"Model folder: `{summary['model']}` (`fishnb detect --model {summary['model']}`, `fishnb measure --model {summary['model']}`)."]
    return "\n".join(out) + "\n"
