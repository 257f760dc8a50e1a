"""``fishnb train``: fine-tune the detector and its keypoint stage on a user's own annotations (training extra)."""

import argparse
from pathlib import Path

from fishnb.cli.common import SEED, claim
from fishnb.cli.fields import Flag, add_fields, field_values
from fishnb.errors import FishnbInputError
from fishnb.validate import number

# ultralytics requires opencv-python, whose cv2 replaces fishnb's opencv-contrib-python-headless (the same folder): the
# second command puts fishnb's back.  A checkout's pinned set installs a placeholder for opencv-python instead.
WHEEL_INSTALL = 'pip install "fishnb[train]" && pip install --force-reinstall --no-deps opencv-contrib-python-headless'
CHECKOUT_INSTALL = "pip install -r fishnb/train/requirements.txt"
DESCRIPTION = f"""Fine-tune fishnb's detector and its keypoint stage on your own labelled fish, on a CPU in minutes.

The loop:
  1. label a few hundred images in a tool you know: CVAT (export "COCO Keypoints 1.0"
     or "Ultralytics YOLO Pose"), Label Studio (through a COCO keypoints converter),
     DeepLabCut (labeled-data/*/CollectedData_*.csv), DIVE (a VIAME CSV); keypoints
     named mouth, eye, dorsal_fin, ventral_fin, caudal_fin, or mapped with --keypoint-map;
  2. fishnb train ANNOTATIONS --out run1            (from the shipped models)
  3. pre-label new images with it:
     fishnb detect --model run1/model new/*.jpg --format coco --out new/prelabels.json
  4. correct the pre-labels in the tool (fix, add, delete; much faster than labelling)
  5. train again on everything, from the model you made:
     fishnb train ANNOTATIONS new/corrected.json --out run2 --init run1/model

Annotations are recognised by content: a COCO keypoints JSON, a YOLO-pose folder
(dataset.yaml, images/, labels/), a DeepLabCut CollectedData CSV, a VIAME / DIVE CSV
or a fishnb dataset folder. Keypoints a file lacks are missing, not zero; a quality
class per fish (COCO attribute "quality", VIAME "(atr) quality": low, medium, high;
YOLO: fishnb's .quality sidecars; COCO, DeepLabCut and VIAME: a CSV NAME.quality.csv
beside the file or --quality, columns image, fish, quality) is optional: without it
the quality stage is skipped. Images of any
size, grey or colour, and images without fish are fine.

--minutes is the wall-clock budget of the training (the held-out evaluation comes on
top): a share for the detector (its backbone kept, trained on small crops around your
fish, stopped when its last validations, quality head and export, priced from the
steps and validations the run measured, would no longer fit), the rest for the
keypoint stage; each keeps its best checkpoint on held-out images (--val, or a share
of the image files). The summary gives the held-out box recall, the median keypoint
error per keypoint, the head-tail order, the learning curves and the seconds each
phase was planned and took; its last line names the model folder, which
fishnb detect --model, fishnb measure --model and the notebooks accept.
Needs the training extra (PyTorch, ultralytics):
  {WHEEL_INSTALL}
  or in a fishnb checkout: {CHECKOUT_INSTALL}"""
PARSER = dict(help="fine-tune the detector and keypoint stage on your own annotations (training extra)",
              description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
# Fields of fishnb.train.finetune.TrainSettings, in the order of --help.
HELD_OUT = {"val_share": Flag("share of the image files held out without --val (default %(default)s)", number(0, 0.9, low_open=True))}
SETTINGS = {
    "minutes": Flag("wall-clock training budget (default %(default)s)", number(0.5, 100_000)),
    "init": Flag("start from the shipped models (default), from untrained ones (scratch), or from a model folder an earlier run wrote",
                 metavar="shipped|scratch|MODEL"),
    "detector_share": Flag("share of the budget for the detector (default %(default)s)", number(0, 1, low_open=True)),
    "imgsz": Flag("detector input size, as at inference (default %(default)s)", number(64, 4096, integer=True)),
    "crop": Flag("detector training crops of this size, cut around labelled fish at the --imgsz scale (default %(default)s)",
                 number(64, 4096, integer=True)),
    "crops_per_image": Flag("detector training crops per image (default %(default)s)", number(1, 64, integer=True)),
    "freeze": Flag("fine-tuning keeps the detector's first FREEZE layers as they are (10: its backbone but the last block; "
                   "0: all train; default %(default)s)", number(0, 23, integer=True)),
    "batch": Flag("detector batch (default %(default)s)", number(1, 256, integer=True)),
    "kp_batch": Flag("keypoint-stage batch (default %(default)s)", number(1, 1024, integer=True)),
    "seed": Flag("held-out split and training seed (default %(default)s)", SEED),
    "device": Flag("cpu, or 0 for the first CUDA GPU (default %(default)s)"),
}


def _keypoint_map(text: str) -> dict:
    from fishnb.formats import parse_keypoint_map

    try:
        return parse_keypoint_map(text)
    except FishnbInputError as err:
        raise argparse.ArgumentTypeError(str(err).removeprefix("--keypoint-map: ")) from None


def add_arguments(p) -> None:
    from fishnb.train.finetune import TrainSettings

    p.add_argument("annotations", nargs="+", type=Path, metavar="ANNOTATIONS",
                   help="COCO keypoints JSON, YOLO-pose folder, DeepLabCut CollectedData CSV, VIAME / DIVE CSV or fishnb dataset folder")
    p.add_argument("--out", required=True, type=Path, help="run folder; the model goes to OUT/model")
    p.add_argument("--val", nargs="+", type=Path, metavar="ANNOTATIONS", help="held-out annotations (default: --val-share of the training image files)")
    add_fields(p, TrainSettings, HELD_OUT)
    p.add_argument("--images", type=Path, metavar="DIR", help="folder that holds the images a COCO, DeepLabCut or VIAME file names (default: found beside it)")
    p.add_argument("--keypoint-map", type=_keypoint_map, default={}, metavar="FISHNB=THEIRS,...",
                   help="keypoints named otherwise in your files, e.g. dorsal_fin=backfin,caudal_fin=tail")
    p.add_argument("--quality", type=Path, metavar="CSV",
                   help="quality sidecar (columns image, fish, quality) of the one COCO, DeepLabCut or VIAME ANNOTATIONS file "
                        "(default: NAME.quality.csv beside each file, where there is one)")
    add_fields(p, TrainSettings, SETTINGS)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args, timer) -> int:
    import importlib.util
    import shlex

    from fishnb.formats import read_annotations

    missing = [name for name in ("torch", "ultralytics", "onnx") if importlib.util.find_spec(name) is None]
    if missing:
        raise FishnbInputError(f"training needs the training extra ({', '.join(missing)} missing): {WHEEL_INSTALL} "
                               f"(in a fishnb checkout: {CHECKOUT_INSTALL})")
    from fishnb.train.finetune import TrainSettings, starting_models, train_own
    from fishnb.train.summary import own_summary_lines

    starting_models(args.init)  # a wrong --init is refused before any work
    if args.quality is not None and len(args.annotations) > 1:
        raise FishnbInputError(f"--quality {args.quality}: one sidecar is for one ANNOTATIONS file; with {len(args.annotations)}, "
                               "put each file's beside it as NAME.quality.csv")
    with claim(args, args.out, folder=True):
        with timer.stage("import"):
            train = [read_annotations(path, args.keypoint_map, args.images, args.quality) for path in args.annotations]
            val = [read_annotations(path, args.keypoint_map, args.images) for path in args.val or []]
        for annotations in train + val:
            print(annotations.describe())
        settings = TrainSettings(**field_values(args, TrainSettings, HELD_OUT, SETTINGS))
        with timer.stage("train"):
            summary = train_own(train, args.out, settings, val or None, progress=not args.no_progress,
                                command="fishnb " + shlex.join(args.argv))
    print("\n".join(own_summary_lines(summary)))
    model = summary["model"]
    print(f"model: {model}  (fishnb detect --model {model} ...; fishnb measure --model {model} ...)")
    return 0
