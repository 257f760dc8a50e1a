"""``fishnb detect``: the ONNX detector on images, one row per detection or pre-labels for an annotation tool."""

from pathlib import Path

from fishnb.cli.common import PROBABILITY, claim
from fishnb.cli.detector import MODEL_HELP, add_keypoint_model_option
from fishnb.validate import number

PARSER = dict(help="detect fish, keypoints and quality in images (ONNX model)",
              description="Run the YOLO11-pose + quality-head ONNX model on images and write one row per detection.")
FORMATS = ("table", "coco", "yolo", "viame")


def add_arguments(p) -> None:
    from fishnb.detect.decode import CONF, IOU
    from fishnb.detect.detect import BATCH_SIZE
    from fishnb.detect.topdown import MIN_SCORE

    p.add_argument("images", nargs="+", type=Path, help="image files; give a pair's left and right image next to each other")
    p.add_argument("--model", type=Path, default=None, help=MODEL_HELP)
    p.add_argument("--out", required=True, type=Path, help="output: a CSV (or .parquet) with one row per detection, or what --format names")
    p.add_argument("--format", choices=FORMATS, default="table",
                   help="table: one row per detection (default); pre-labels to correct in an annotation tool and train on again "
                        "(fishnb train): coco (--out FILE.json, for CVAT's COCO Keypoints import or Label Studio), "
                        "yolo (--out DIR: dataset.yaml, images/, labels/; CVAT's Ultralytics YOLO Pose import), "
                        "viame (--out FILE.csv, for DIVE: box, all five keypoints, quality)")
    p.add_argument("--conf", type=PROBABILITY, default=None,
                   help=f"minimum detection score, in (0, 1] (default {CONF:g}; {MIN_SCORE:g} with the keypoint stage, which judges each detection again)")
    p.add_argument("--iou", type=PROBABILITY, default=IOU, help="NMS IoU threshold, in (0, 1] (default %(default)s)")
    p.add_argument("--batch", type=number(1, 256, integer=True), default=BATCH_SIZE, help="images per network call (default %(default)s: one stereo pair)")
    p.add_argument("--without-quality", action="store_true", help="run a model that has no quality head (quality 'unknown')")
    add_keypoint_model_option(p)


def run(args, timer) -> int:
    from fishnb.detect import detect, load_detector
    from fishnb.detect.topdown import load_keypoint_model
    from fishnb.output import write_table

    with claim(args, args.out, folder=args.format == "yolo"):
        with timer.stage("load model"):
            model = load_detector(args.model, allow_without_quality=args.without_quality)
            keypoint_model = load_keypoint_model(args.keypoint_model) if args.keypoint_model is not False else None
        table = detect(model, args.images, conf=args.conf, iou=args.iou, batch_size=args.batch, timer=timer, progress=len(args.images) > 4,
                       keypoint_model=keypoint_model)
        with timer.stage("write"):
            if args.format == "table":
                write_table(table, args.out)
            else:
                _write_prelabels(table, args.images, args.format, args.out)
    mix = ", ".join(f"{quality} {n}" for quality, n in table["quality"].value_counts().items())
    kind = "" if args.format == "table" else f" as {args.format} pre-labels"
    print(f"{len(table)} detections in {len(args.images)} images ({mix or 'none'}) -> {args.out}{kind}")
    return 0


def _write_prelabels(table, images: list[Path], kind: str, out: Path) -> None:
    """Detections as an annotation file (:mod:`fishnb.formats.annotations`) that a tool imports for correction."""
    from fishnb.formats import detections_as_images, write_coco, write_viame_detections, write_yolo

    labelled = detections_as_images(table, images)
    {"coco": write_coco, "yolo": write_yolo, "viame": write_viame_detections}[kind](labelled, out)
