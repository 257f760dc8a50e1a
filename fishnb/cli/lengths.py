"""``fishnb lengths``: fish lengths from stereo keypoints, any calibration and keypoint format recognised by content."""

import argparse
import contextlib
from pathlib import Path

from fishnb.cli.common import PIXELS, claim

PARSER = dict(help="fish lengths from stereo keypoints",
              description="Triangulate stereo keypoints through the glass and write one length per fish.")


def add_arguments(p) -> None:
    from fishnb.formats.stereomorph import DEFAULT_LANDMARKS
    from fishnb.lengths import DEFAULT_KEYPOINT_SD_PX

    p.add_argument("--rig", required=True, type=Path,
                   help="calibration, recognised by content: rig.json, OpenCV YAML/XML, StereoMorph calibration (DLT), MATLAB .mat/.json")
    p.add_argument(
        "--keypoints", required=True, type=Path,
        help="keypoints, recognised by content: CSV fish,keypoint,u_left,v_left,u_right,v_right; EventMeasure point pairs "
        "(Lx,Ly,Rx,Ry); StereoMorph shapes folder (one subfolder per view); VIAME folder (left and right CSV)",
    )
    p.add_argument("--out", required=True, type=Path, help="output CSV, one row per fish")
    p.add_argument("--refine", action="store_true", help="refine each 3D point on its reprojection error")
    p.add_argument("--keypoint-sd-px", type=PIXELS, default=None, metavar="SIGMA",
                   help=f"per-axis pixel standard deviation of keypoints without an sd_px cell, for length_sd_mm (default {DEFAULT_KEYPOINT_SD_PX:g} px)")
    p.add_argument(
        "--landmarks", type=_landmark_prefixes, default=DEFAULT_LANDMARKS, metavar="HEAD,TAIL",
        help=f"StereoMorph landmark prefixes of the head and tail points: fish n is HEAD_n, TAIL_n (default {','.join(DEFAULT_LANDMARKS)})",
    )
    p.add_argument("--viame", type=Path, metavar="DIR", help="also write DIR/left.csv and DIR/right.csv as VIAME CSV for DIVE")


def _landmark_prefixes(text: str) -> tuple[str, str]:
    parts = [part.strip() for part in text.split(",")]
    if len(parts) != 2 or not all(parts):
        raise argparse.ArgumentTypeError(f"expected two prefixes HEAD,TAIL (e.g. HT,CFP), got {text!r}")
    return parts[0], parts[1]


def run(args, timer) -> int:
    from fishnb.formats.detect import CALIBRATION_KINDS, KEYPOINT_KINDS, calibration_kind, keypoints_kind
    from fishnb.formats.detect import load_calibration, read_stereo_keypoints
    from fishnb.formats.viame import write_viame
    from fishnb.lengths import DEFAULT_KEYPOINT_SD_PX, SD_COLUMN, measure_lengths
    from fishnb.output import write_table

    with claim(args, args.out), claim(args, args.viame, folder=True) if args.viame else contextlib.nullcontext():
        with timer.stage("read"):
            rig = load_calibration(args.rig)
            keypoints = read_stereo_keypoints(args.keypoints, args.landmarks)
        print(f"rig: {CALIBRATION_KINDS[calibration_kind(args.rig)]}; keypoints: {KEYPOINT_KINDS[keypoints_kind(args.keypoints)]}")
        with timer.stage("triangulate"):
            lengths = measure_lengths(rig, keypoints, refine=args.refine, keypoint_sd_px=args.keypoint_sd_px)
        with timer.stage("write"):
            write_table(lengths, args.out)
            if args.viame is not None:
                paths = write_viame(keypoints, lengths, args.viame)
                print(f"VIAME CSV for DIVE -> {paths[0]}, {paths[1]}")
    measured = lengths["length_mm"].notna()
    print(f"{measured.sum()} of {len(lengths)} fish measured -> {args.out}")
    if measured.any():
        values = lengths.loc[measured, "length_mm"]
        print(f"length: median {values.median():.2f} mm, range {values.min():.2f}-{values.max():.2f} mm")
        sd = args.keypoint_sd_px if args.keypoint_sd_px is not None else DEFAULT_KEYPOINT_SD_PX
        source = f"{SD_COLUMN} column where given, else {sd:g} px" if SD_COLUMN in keypoints.columns else f"{sd:g} px per keypoint"
        print(f"standard error (keypoints: {source}): median {lengths.loc[measured, 'length_sd_mm'].median():.2f} mm")
    for _, row in lengths[~measured].iterrows():
        print(f"  {row['fish']}: {row['reason']}")
    return 0
