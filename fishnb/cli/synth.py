"""``fishnb synth``: a synthetic aquarium dataset with ground truth, a keypoint sample, or a stereo recording."""

import argparse
from pathlib import Path

from fishnb.cli.common import PIXELS, SEED, claim, provenance
from fishnb.cli.fields import Flag, add_fields, field_values
from fishnb.errors import FishnbInputError
from fishnb.validate import iso_date, number

PARSER = dict(
    help="render a synthetic aquarium dataset with ground truth",
    description="Render stereo pairs of a tank of ricefish through the glass (exact refraction), with YOLO-pose labels, "
    "quality labels, 3D truth and growth over dated sessions; layout in data/README.md.",
)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels, e.g. 2448x2048, not {text!r}") from None
    if not (64 <= w <= 20000 and 64 <= h <= 20000):
        raise argparse.ArgumentTypeError(f"images must be 64 to 20000 px wide and high, not {text}")
    return w, h


def _fish_range(text: str) -> tuple[int, int]:
    try:
        low, high = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MIN,MAX, e.g. 20,50, not {text!r}") from None
    if not 1 <= low <= high <= 500:
        raise argparse.ArgumentTypeError(f"--fish MIN,MAX needs 1 <= MIN <= MAX <= 500, not {text!r}")
    return low, high


# Fields of fishnb.synth.dataset.SynthOptions: the scene and its sessions, then the image files.
SCENE = {
    "scene": Flag("noBG (plants, gravel, busy back wall), wBG (white paper on the back wall), plain (flat walls, ideal camera) "
                  "or murky (turbid green water, a soft lens: a tank the shipped models have not seen)"),
    "pairs": Flag("stereo pairs in all (default %(default)s)", number(1, 100_000, integer=True)),
    "seed": Flag("random seed; the same seed gives the same dataset (default %(default)s)", SEED),
    "sessions": Flag("dated recording sessions the pairs are split over (default %(default)s)", number(1, 1000, integer=True)),
    "days_between": Flag("days between sessions (default %(default)s)", number(0, 3650)),
    "start_date": Flag("ISO date of the first session (default %(default)s)", iso_date),
    "frames": Flag("consecutive frames per clip, in which the fish swim on (default %(default)s)", number(1, 1000, integer=True)),
    "fps": Flag("frame rate within a clip (default %(default)s)", number(0, 1000, low_open=True)),
    "fish": Flag("fish placed in the cameras' view per clip; about 80%% are labelled (default %(default)s: about 20-50 labelled)",
                 _fish_range, metavar="MIN,MAX"),
    "population": Flag("fish in the tank (default: max(60, 1.5 x MAX))", number(0, 10_000, integer=True)),
}
FILES = {
    "image_format": Flag("image files (default %(default)s; jpg is ~10x smaller)", choices=("png", "jpg")),
    "jpeg_quality": Flag("JPEG quality, 1 to 100 (default %(default)s)", number(1, 100, integer=True)),
}


def add_arguments(p) -> None:
    from fishnb.synth.dataset import SynthOptions
    from fishnb.synth.keypoints import SAMPLE_NOISE_PX
    from fishnb.synth.recording import OFFSET_FRAMES

    p.add_argument("--out", required=True, type=Path, help="dataset folder to write")
    add_fields(p, SynthOptions, SCENE)
    p.add_argument("--size", type=_size, default=None, metavar="WxH", help="image size; the rig's sensors are resampled (default: the rig's)")
    p.add_argument("--rig", type=Path, default=None, help="rig.json to render with (default: a random rig of the paper's family from the seed)")
    add_fields(p, SynthOptions, FILES)
    p.add_argument("--keypoints-only", action="store_true", help="write only rig.json, keypoints.csv and lengths_true.csv for `fishnb lengths`")
    p.add_argument("--noise-px", type=PIXELS, default=SAMPLE_NOISE_PX, help="with --keypoints-only: Gaussian keypoint noise (px; default %(default)s)")
    p.add_argument("--workers", type=number(1, 64, integer=True), default=None, help="processes rendering in parallel (default: 1 below 8 pairs, else 2)")
    p.add_argument("--video", action="store_true", help="write a recording instead: OUT/left.mkv and right.mkv of one clip of --frames frames, "
                   "the right camera --offset-frames ahead, a torch flash at the second frame (README, Recordings and archives)")
    p.add_argument("--offset-frames", type=number(-1000, 1000, integer=True), default=OFFSET_FRAMES, help="with --video: left frame i = right frame i + K (default %(default)s)")
    p.add_argument("--side-by-side", action="store_true", help="with --video: one video OUT/stereo.mkv, left camera in the left half")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args, timer) -> int:
    from fishnb.formats.detect import load_calibration
    from fishnb.synth.dataset import SynthOptions, synthesize
    from fishnb.synth.keypoints import KEYPOINT_SAMPLE_FILES, write_keypoint_sample
    from fishnb.synth.rig import random_rig, scaled_rig

    with timer.stage("rig"):
        rig = load_calibration(args.rig, dlt=False) if args.rig else None
    if rig is not None and (rig.port_left is None or rig.port_right is None):
        raise FishnbInputError(f"{args.rig}: the rig has no glass port ('port'); the synthetic aquarium renders through the glass")
    if args.keypoints_only:
        import numpy as np

        rig = rig or random_rig(np.random.default_rng([args.seed, 0]))
        rig = scaled_rig(rig, args.size) if args.size else rig
        with claim(args, args.out, folder=True) as target, timer.stage("keypoints"):
            target.plan(KEYPOINT_SAMPLE_FILES)
            truth = write_keypoint_sample(args.out, rig, n_fish=max(args.fish[0], 1), seed=args.seed, noise_px=args.noise_px)
        print(f"{len(truth)} fish -> {args.out}/keypoints.csv (rig.json, lengths_true.csv beside it)")
        return 0
    options = SynthOptions(**field_values(args, SynthOptions, SCENE, FILES))
    if args.video:
        from fishnb.synth.recording import synthesize_recording

        with timer.stage("synth"):
            made = synthesize_recording(args.out, options, rig, args.size, args.offset_frames, args.side_by_side, args.overwrite,
                                        progress=not args.no_progress, provenance=provenance(args))
        print(f"recording of {made['frames']} frames at {made['fps']:g} fps, offset {made['offset_frames']} frames -> {args.out}")
        return 0
    with timer.stage("synth"):
        stats = synthesize(
            args.out, options, rig=rig, size=args.size, overwrite=args.overwrite, progress=not args.no_progress, timer=timer, workers=args.workers,
            provenance=provenance(args),
        )
    seconds = timer.seconds["synth"]
    left = stats["left"]
    mix = ", ".join(f"{q} {v:.0%}" for q, v in left["quality_mix"].items())
    print(f"{stats['pairs']} pairs -> {args.out} in {seconds:.1f} s ({stats['pairs'] / seconds:.2f} pairs/s)")
    print(f"left images: {left['fish_per_image']['mean']:.1f} labelled fish per image (min {left['fish_per_image']['min']}, max {left['fish_per_image']['max']}); quality {mix}")
    return 0
