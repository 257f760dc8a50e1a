"""The ``fishnb`` command (also ``python -m fishnb``).

Each subcommand is a pair of functions here: ``_add_NAME(subparsers)``
declares its options, ``_run_NAME(args, timer)`` does the work with the
library's functions (imported inside, so that ``fishnb --help`` is quick).
Bad input raises :class:`fishnb.errors.FishnbInputError`; ``main`` prints its
message without a traceback and returns 2.  ``--timings`` on any subcommand
prints how long each stage took (``--timings-json FILE`` writes it).
"""

import argparse
import sys
from pathlib import Path

from fishnb.errors import FishnbInputError
from fishnb.timing import StageTimer


def _common() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--timings", action="store_true", help="print the time each stage took")
    common.add_argument("--timings-json", type=Path, metavar="FILE", help="write the stage timings as JSON")
    return common


def _add_lengths(sub, common):
    p = sub.add_parser(
        "lengths",
        parents=[common],
        help="fish lengths from stereo keypoints",
        description="Triangulate stereo keypoints through the glass and write one length per fish.",
    )
    p.add_argument(
        "--rig", required=True, type=Path,
        help="calibration, recognised by content: rig.json, OpenCV YAML/XML, StereoMorph calibration (DLT), MATLAB .mat/.json",
    )
    p.add_argument(
        "--keypoints", required=True, type=Path,
        help="keypoints, recognised by content: CSV fish,keypoint,u_left,v_left,u_right,v_right; EventMeasure point pairs "
        "(Lx,Ly,Rx,Ry); StereoMorph shapes folder (one subfolder per view); VIAME folder (left and right CSV)",
    )
    p.add_argument("--out", required=True, type=Path, help="output CSV, one row per fish")
    p.add_argument("--refine", action="store_true", help="refine each 3D point on its reprojection error")
    p.add_argument(
        "--landmarks", type=_landmark_prefixes, default=("HT", "CFP"), metavar="HEAD,TAIL",
        help="StereoMorph landmark prefixes of the head and tail points: fish n is HEAD_n, TAIL_n (default HT,CFP)",
    )
    p.add_argument("--viame", type=Path, metavar="DIR", help="also write DIR/left.csv and DIR/right.csv as VIAME CSV for DIVE")
    p.set_defaults(run=_run_lengths)


def _landmark_prefixes(text: str) -> tuple[str, str]:
    parts = [part.strip() for part in text.split(",")]
    if len(parts) != 2 or not all(parts):
        raise argparse.ArgumentTypeError(f"expected two prefixes HEAD,TAIL (e.g. HT,CFP), got {text!r}")
    return parts[0], parts[1]


def _run_lengths(args, timer: StageTimer) -> int:
    from fishnb.formats.detect import CALIBRATION_KINDS, KEYPOINT_KINDS, calibration_kind, keypoints_kind
    from fishnb.formats.detect import load_calibration, read_stereo_keypoints
    from fishnb.formats.viame import write_viame
    from fishnb.lengths import measure_lengths

    with timer.stage("read"):
        rig = load_calibration(args.rig)
        keypoints = read_stereo_keypoints(args.keypoints, args.landmarks)
    print(f"rig: {CALIBRATION_KINDS[calibration_kind(args.rig)]}; keypoints: {KEYPOINT_KINDS[keypoints_kind(args.keypoints)]}")
    with timer.stage("triangulate"):
        lengths = measure_lengths(rig, keypoints, refine=args.refine)
    with timer.stage("write"):
        _write_table(lengths, args.out)
        if args.viame is not None:
            paths = write_viame(keypoints, lengths, args.viame)
            print(f"VIAME CSV for DIVE -> {paths[0]}, {paths[1]}")
    measured = lengths["length_mm"].notna()
    print(f"{measured.sum()} of {len(lengths)} fish measured -> {args.out}")
    if measured.any():
        values = lengths.loc[measured, "length_mm"]
        print(f"length: median {values.median():.2f} mm, range {values.min():.2f}-{values.max():.2f} mm")
    for _, row in lengths[~measured].iterrows():
        print(f"  {row['fish']}: {row['reason']}")
    return 0


def _write_table(table, path: Path) -> None:
    """Write CSV, or Parquet when the name ends in ``.parquet``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".parquet":
        table.to_parquet(path, index=False)
    else:
        table.to_csv(path, index=False)


def _add_detect(sub, common):
    p = sub.add_parser(
        "detect",
        parents=[common],
        help="detect fish, keypoints and quality in images (ONNX model)",
        description="Run the YOLO11-pose + quality-head ONNX model on images and write one row per detection.",
    )
    p.add_argument("images", nargs="+", type=Path, help="image files; give a pair's left and right image next to each other")
    p.add_argument("--model", type=Path, default=None, help="ONNX model (default: the shipped data/models/fishnb-yolo11n-pose-quality.onnx)")
    p.add_argument("--out", required=True, type=Path, help="output CSV (or .parquet), one row per detection")
    p.add_argument("--conf", type=float, default=0.25, help="minimum detection score (default %(default)s)")
    p.add_argument("--iou", type=float, default=0.7, help="NMS IoU threshold (default %(default)s)")
    p.add_argument("--batch", type=int, default=2, help="images per network call (default %(default)s: one stereo pair)")
    p.add_argument("--without-quality", action="store_true", help="run a model that has no quality head (quality 'unknown')")
    p.set_defaults(run=_run_detect)


def _run_detect(args, timer: StageTimer) -> int:
    from fishnb.detect import detect, load_detector

    with timer.stage("load model"):
        model = load_detector(args.model, allow_without_quality=args.without_quality)
    table = detect(model, args.images, conf=args.conf, iou=args.iou, batch_size=args.batch, timer=timer, progress=len(args.images) > 4)
    with timer.stage("write"):
        _write_table(table, args.out)
    mix = ", ".join(f"{quality} {n}" for quality, n in table["quality"].value_counts().items())
    print(f"{len(table)} detections in {len(args.images)} images ({mix or 'none'}) -> {args.out}")
    return 0


_COMMANDS = [_add_lengths, _add_detect]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fishnb", description="Measure fish in an aquarium from stereo pairs taken through the glass."
    )
    parser.add_argument("--version", action="version", version=f"fishnb {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    common = _common()
    for add in _COMMANDS:
        add(sub, common)
    return parser


def _version() -> str:
    from fishnb import __version__

    return __version__


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    timer = StageTimer()
    try:
        status = args.run(args, timer)
    except FishnbInputError as err:
        print(f"fishnb {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fishnb {args.command}: interrupted; results written so far are kept", file=sys.stderr)
        return 130
    if args.timings:
        print(timer.report())
    if args.timings_json:
        timer.write_json(args.timings_json)
    return status
