"""``python -m fishnb.train``: both training stages, the ONNX export and the evaluation, in one run.

    python -m fishnb.train --data TRAIN/dataset.yaml [MORE ...] --eval HELD_OUT/ [...] \\
        --out runs/fishnb --scale n --imgsz 1024 --crop 640 --epochs 30

See :mod:`fishnb.train.recipe` for the run folder, the README for the command
that trained the shipped model.
"""

import argparse
import sys

from fishnb.errors import FishnbInputError
from fishnb.train.recipe import STAGES, TrainingCheckFailed, run_recipe


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m fishnb.train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", nargs="+", required=True, help="training datasets (fishnb dataset folders or their dataset.yaml)")
    p.add_argument("--eval", nargs="*", default=[], help="held-out datasets to report metrics on (one per scene)")
    p.add_argument("--out", default="runs/fishnb-train", help="run folder (default %(default)s)")
    p.add_argument("--model-out", help="also copy the model here (NAME.onnx) with its summary (NAME.json, NAME.md)")
    p.add_argument("--stages", nargs="+", choices=STAGES, help="run only these steps (default: all)")
    g = p.add_argument_group("stage 1 (ultralytics trainer)")
    g.add_argument("--scale", default="n", choices=list("nsmlx"), help="YOLO11 backbone scale (default %(default)s)")
    g.add_argument("--imgsz", type=int, default=1024, help="network input at inference and export (default %(default)s)")
    g.add_argument("--crop", type=int, default=640, help="train stage 1 on crops of this size cut at the --imgsz scale; 0: whole images (default %(default)s)")
    g.add_argument("--crops-per-image", type=int, default=1, help="crops cut from each training image (default %(default)s)")
    g.add_argument("--val-fraction", type=float, default=0.05, help="share of training images held out for stage-1 validation")
    g.add_argument("--epochs", type=int, default=30)
    g.add_argument("--batch", type=int, default=16)
    g.add_argument("--close-mosaic", type=int, default=10, help="last epochs without mosaic (default %(default)s)")
    g.add_argument("--patience", type=int, default=100, help="early-stopping patience in epochs")
    g.add_argument("--workers", type=int, default=2, help="data-loader workers (ultralytics uses none on the CPU)")
    g.add_argument("--device", default="cpu", help="cpu, 0 (first CUDA GPU), ...")
    g.add_argument("--resume", action="store_true", help="continue an interrupted stage 1 from RUN/stage1/weights/last.pt")
    g.add_argument("--init", metavar="WEIGHTS", help="start stage 1 from an earlier run's RUN/stage1/weights/best.pt or an exported detector (.onnx, "
                   "which a run without stage 1 evaluates) instead of from scratch")
    g.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", type=_setting,
                   help="more ultralytics training settings, e.g. warmup_epochs=1 scale=0.3 (numbers and true/false are parsed)")
    g.add_argument("--seed", type=int, default=0)
    g = p.add_argument_group("stage 2 (quality head only)")
    g.add_argument("--quality-data", nargs="+", help="datasets whose quality labels stage 2 learns (default: --data)")
    g.add_argument("--quality-epochs", type=int, default=30)
    g.add_argument("--quality-balance", action="store_true", help="weight the cross entropy by inverse class frequency (default: plain, as the paper)")
    g.add_argument("--quality-batch", type=int, default=16)
    g.add_argument("--quality-lr", type=float, default=1e-3)
    g.add_argument("--quality-images", type=int, default=0, help="at most this many training images (0: all; features are cached in memory)")
    g = p.add_argument_group("keypoint stage [Kp] (a top-down network on full-resolution crops of each fish)")
    g.add_argument("--kp-data", nargs="+", help="datasets whose fish it learns (default: --data); --eval sets choose its best epoch")
    g.add_argument("--kp-epochs", type=int, default=20)
    g.add_argument("--kp-batch", type=int, default=64)
    g.add_argument("--kp-lr", type=float, default=3e-3)
    g.add_argument("--kp-width", type=int, default=16, help="channels of its first stage (default %(default)s)")
    g.add_argument("--kp-minutes", type=float, default=None, help="stop its training after this many minutes (the checkpoint is kept)")
    return p


def _setting(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    for parse in (int, float):
        try:
            return key, parse(value)
        except ValueError:
            pass
    return key, {"true": True, "false": False}.get(value.lower(), value)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    try:
        run_recipe(args)
    except FishnbInputError as err:
        print(f"python -m fishnb.train: error: {err}", file=sys.stderr)
        return 2
    except TrainingCheckFailed as err:
        print(f"python -m fishnb.train: check failed: {err}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
