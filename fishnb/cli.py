"""The ``fishnb`` command (also ``python -m fishnb``).

Each subcommand is a pair of functions here: ``_add_NAME(subparsers)``
declares its options, ``_run_NAME(args, timer)`` does the work with the
library's functions (imported inside, so that ``fishnb --help`` is quick).
Bad input raises :class:`fishnb.errors.FishnbInputError`; ``main`` prints its
message without a traceback and returns 2, as it does for an option that
argparse refuses (every numeric option has a range, :func:`fishnb.validate.number`).
Every output is claimed first (:func:`fishnb.output.claim`): checked, locked,
written atomically and recorded with the options and inputs that made it.
``--timings`` on any subcommand prints how long each stage took
(``--timings-json FILE`` writes it).
"""

import argparse
import contextlib
import signal
import sys
import threading
from pathlib import Path

from fishnb.errors import FishnbInputError
from fishnb.rig import INDEX_RANGES
from fishnb.timing import StageTimer
from fishnb.validate import iso_date, iso_timestamp, number

PROBABILITY = number(0, 1, low_open=True)
SEED = number(0, 2**32 - 1, integer=True)
PIXELS = number(0, 100)
DETECT_FORMATS = ("table", "coco", "yolo", "viame")
# Options that do not change what a command writes: they stay out of its outputs' records.
_NOT_SETTINGS = frozenset({"command", "argv", "run", "out", "viame", "timings", "timings_json", "overwrite", "no_resume", "no_progress", "workers",
                           "scheduler", "chunk_frames", "csv"})


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error message (and exit status 2), like every other fishnb error."""

    def error(self, message):
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def _common() -> argparse.ArgumentParser:
    common = _Parser(add_help=False)
    common.add_argument("--timings", action="store_true", help="print the time each stage took")
    common.add_argument("--timings-json", type=Path, metavar="FILE", help="write the stage timings as JSON")
    common.add_argument("--overwrite", action="store_true",
                        help="replace an output made with other options or inputs (only files fishnb wrote are deleted)")
    return common


def _provenance(args, reads=()):
    """What makes this command's outputs: its option values, and its path options (not outputs) as inputs.

    ``reads`` names path options whose files are tracked elsewhere (the
    pairs of a resumable table): they are checked against the outputs only.
    """
    from fishnb.output import Provenance

    settings, inputs, paths = {}, {}, []
    for name, value in sorted(vars(args).items()):
        if name in _NOT_SETTINGS:
            continue
        is_path = isinstance(value, Path) or (isinstance(value, list) and value and all(isinstance(v, Path) for v in value))
        if is_path and name in reads:
            paths.append(value)
        else:
            (inputs if is_path else settings)[name] = value
    return Provenance(f"fishnb {args.command}", settings, inputs, tuple(paths))


def _claim(args, path: Path, folder: bool = False):
    """Claim an output of this command (:func:`fishnb.output.claim`), replaceable with ``--overwrite``."""
    from fishnb.output import claim

    return claim(path, _provenance(args), folder=folder, overwrite=args.overwrite)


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
    p.add_argument("--keypoint-sd-px", type=PIXELS, default=None, metavar="SIGMA",
                   help="per-axis pixel standard deviation of keypoints without an sd_px cell, for length_sd_mm (default 1 px)")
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
    from fishnb.lengths import DEFAULT_KEYPOINT_SD_PX, SD_COLUMN, measure_lengths
    from fishnb.output import write_table

    with _claim(args, args.out), _claim(args, args.viame, folder=True) if args.viame else contextlib.nullcontext():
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


def _add_detect(sub, common):
    p = sub.add_parser(
        "detect",
        parents=[common],
        help="detect fish, keypoints and quality in images (ONNX model)",
        description="Run the YOLO11-pose + quality-head ONNX model on images and write one row per detection.",
    )
    p.add_argument("images", nargs="+", type=Path, help="image files; give a pair's left and right image next to each other")
    p.add_argument("--model", type=Path, default=None, help="ONNX detector, or a model folder from fishnb train (with its keypoint stage); default: the shipped data/models/fishnb-yolo11n-pose-quality.onnx")
    p.add_argument("--out", required=True, type=Path, help="output: a CSV (or .parquet) with one row per detection, or what --format names")
    p.add_argument("--format", choices=DETECT_FORMATS, default="table",
                   help="table: one row per detection (default); pre-labels to correct in an annotation tool and train on again "
                        "(fishnb train): coco (--out FILE.json, for CVAT's COCO Keypoints import or Label Studio), "
                        "yolo (--out DIR: dataset.yaml, images/, labels/; CVAT's Ultralytics YOLO Pose import), "
                        "viame (--out FILE.csv, for DIVE; head and tail only)")
    p.add_argument("--conf", type=PROBABILITY, default=0.25, help="minimum detection score, in (0, 1] (default %(default)s)")
    p.add_argument("--iou", type=PROBABILITY, default=0.7, help="NMS IoU threshold, in (0, 1] (default %(default)s)")
    p.add_argument("--batch", type=number(1, 256, integer=True), default=2, help="images per network call (default %(default)s: one stereo pair)")
    p.add_argument("--without-quality", action="store_true", help="run a model that has no quality head (quality 'unknown')")
    _add_keypoint_model_option(p)
    p.set_defaults(run=_run_detect)


def _run_detect(args, timer: StageTimer) -> int:
    from fishnb.detect import detect, load_detector
    from fishnb.detect.topdown import load_keypoint_model
    from fishnb.output import write_table

    with _claim(args, args.out, folder=args.format == "yolo"):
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


def _add_calibrate(sub, common):
    p = sub.add_parser(
        "calibrate",
        parents=[common],
        help="calibrate the stereo rig and its glass port from checkerboard shots",
        description="Calibrate both cameras in air (OpenCV), then the glass normal and distance, the stereo pose and "
        "every board pose jointly through the glass (refraction-aware Levenberg-Marquardt). "
        "DIR holds air/left, air/right, water/left, water/right; pairs by sorted file name.",
    )
    p.add_argument("directory", type=Path, metavar="DIR", help="calibration folder")
    p.add_argument("--board", required=True, metavar="COLSxROWS", help="inner corners of the checkerboard, e.g. 9x6")
    p.add_argument("--square-mm", required=True, type=number(0, 1000, low_open=True), help="side of one square (mm)")
    p.add_argument("--glass-thickness-mm", required=True, type=number(0, 100), help="measured glass thickness (mm; 0 for a bare water surface)")
    p.add_argument("--n-glass", type=number(*INDEX_RANGES["n_glass"]), default=1.5, help="refractive index of the glass (default 1.5)")
    p.add_argument("--n-water", type=number(*INDEX_RANGES["n_water"]), default=1.333, help="refractive index of the water (default 1.333: fresh, 20 C)")
    p.add_argument("--glass-distance-mm", type=number(0, 10000, low_open=True), metavar="GUESS", help="rough camera-glass distance; searched for when omitted")
    p.add_argument("--free-intrinsics", action="store_true", help="refine focal lengths, principal points and distortion under water too")
    p.add_argument("--loss", choices=("huber", "cauchy", "linear"), default="huber", help="robust loss for stray corners (default huber)")
    p.add_argument("--out", required=True, type=Path, metavar="RIG.json", help="where to write the rig (the report under 'calibration')")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=_run_calibrate)


def _run_calibrate(args, timer: StageTimer) -> int:
    from fishnb.calibration.board import Board
    from fishnb.calibration.refractive import Options
    from fishnb.calibration.session import calibrate_folder, summary
    from fishnb.formats.rig_file import save_rig

    board = Board.parse(args.board, args.square_mm)
    # The output is checked before the calibration's minute of work, not after.
    with _claim(args, args.out):
        result = calibrate_folder(
            args.directory, board, args.glass_thickness_mm, args.n_glass, args.n_water,
            distance_guess_mm=args.glass_distance_mm, options=Options(free_intrinsics=args.free_intrinsics, loss=args.loss),
            progress=not args.no_progress, timer=timer,
        )
        with timer.stage("write"):
            save_rig(result.rig, args.out)
    print(summary(result.rig.extra["calibration"]))
    print(f"rig -> {args.out}")
    return 0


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


def _add_synth(sub, common):
    p = sub.add_parser(
        "synth",
        parents=[common],
        help="render a synthetic aquarium dataset with ground truth",
        description="Render stereo pairs of a tank of ricefish through the glass (exact refraction), with YOLO-pose labels, "
        "quality labels, 3D truth and growth over dated sessions; layout in data/README.md.",
    )
    p.add_argument("--out", required=True, type=Path, help="dataset folder to write")
    p.add_argument("--scene", default="noBG", help="noBG (plants, gravel, busy back wall), wBG (white paper on the back wall), plain (flat walls, ideal camera) "
                   "or murky (turbid green water, a soft lens: a tank the shipped models have not seen)")
    p.add_argument("--pairs", type=number(1, 100_000, integer=True), default=4, help="stereo pairs in all (default %(default)s)")
    p.add_argument("--seed", type=SEED, default=0, help="random seed; the same seed gives the same dataset (default %(default)s)")
    p.add_argument("--sessions", type=number(1, 1000, integer=True), default=1, help="dated recording sessions the pairs are split over (default %(default)s)")
    p.add_argument("--days-between", type=number(0, 3650), default=14.0, help="days between sessions (default %(default)s)")
    p.add_argument("--start-date", type=iso_date, default="2025-03-03", help="ISO date of the first session (default %(default)s)")
    p.add_argument("--frames", type=number(1, 1000, integer=True), default=1, help="consecutive frames per clip, in which the fish swim on (default %(default)s)")
    p.add_argument("--fps", type=number(0, 1000, low_open=True), default=4.0, help="frame rate within a clip (default %(default)s)")
    p.add_argument(
        "--fish", type=_fish_range, default=(30, 70), metavar="MIN,MAX",
        help="fish placed in the cameras' view per clip; about 80%% are labelled (default 30,70: about 20-50 labelled)",
    )
    p.add_argument("--population", type=number(0, 10_000, integer=True), default=0, help="fish in the tank (default: max(60, 1.5 x MAX))")
    p.add_argument("--size", type=_size, default=None, metavar="WxH", help="image size; the rig's sensors are resampled (default: the rig's)")
    p.add_argument("--rig", type=Path, default=None, help="rig.json to render with (default: a random rig of the paper's family from the seed)")
    p.add_argument("--image-format", default="png", choices=("png", "jpg"), help="image files (default %(default)s; jpg is ~10x smaller)")
    p.add_argument("--jpeg-quality", type=number(1, 100, integer=True), default=92, help="JPEG quality, 1 to 100 (default %(default)s)")
    p.add_argument("--keypoints-only", action="store_true", help="write only rig.json, keypoints.csv and lengths_true.csv for `fishnb lengths`")
    p.add_argument("--noise-px", type=PIXELS, default=0.0, help="with --keypoints-only: Gaussian keypoint noise (px)")
    p.add_argument("--workers", type=number(1, 64, integer=True), default=None, help="processes rendering in parallel (default: 1 below 8 pairs, else 2)")
    p.add_argument("--video", action="store_true", help="write a recording instead: OUT/left.mkv and right.mkv of one clip of --frames frames, "
                   "the right camera --offset-frames ahead, a torch flash at the second frame (README, Recordings and archives)")
    p.add_argument("--offset-frames", type=number(-1000, 1000, integer=True), default=3, help="with --video: left frame i = right frame i + K (default %(default)s)")
    p.add_argument("--side-by-side", action="store_true", help="with --video: one video OUT/stereo.mkv, left camera in the left half")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=_run_synth)


def _run_synth(args, timer: StageTimer) -> int:
    from fishnb.formats.rig_file import load_rig
    from fishnb.synth.dataset import SynthOptions, synthesize
    from fishnb.synth.keypoints import KEYPOINT_SAMPLE_FILES, write_keypoint_sample
    from fishnb.synth.rig import random_rig, scaled_rig

    with timer.stage("rig"):
        rig = load_rig(args.rig) if args.rig else None
    if rig is not None and (rig.port_left is None or rig.port_right is None):
        raise FishnbInputError(f"{args.rig}: the rig has no glass port ('port'); the synthetic aquarium renders through the glass")
    if args.keypoints_only:
        import numpy as np

        rig = rig or random_rig(np.random.default_rng([args.seed, 0]))
        rig = scaled_rig(rig, args.size) if args.size else rig
        with _claim(args, args.out, folder=True) as target, timer.stage("keypoints"):
            target.plan(KEYPOINT_SAMPLE_FILES)
            truth = write_keypoint_sample(args.out, rig, n_fish=max(args.fish[0], 1), seed=args.seed, noise_px=args.noise_px)
        print(f"{len(truth)} fish -> {args.out}/keypoints.csv (rig.json, lengths_true.csv beside it)")
        return 0
    options = SynthOptions(
        scene=args.scene, pairs=args.pairs, seed=args.seed, sessions=args.sessions, days_between=args.days_between,
        start_date=args.start_date, frames=args.frames, fps=args.fps, fish=tuple(args.fish), population=args.population,
        image_format=args.image_format, jpeg_quality=args.jpeg_quality,
    )
    if args.video:
        from fishnb.synth.recording import synthesize_recording

        with timer.stage("synth"):
            made = synthesize_recording(args.out, options, rig, args.size, args.offset_frames, args.side_by_side, args.overwrite,
                                        progress=not args.no_progress, provenance=_provenance(args))
        print(f"recording of {made['frames']} frames at {made['fps']:g} fps, offset {made['offset_frames']} frames -> {args.out}")
        return 0
    with timer.stage("synth"):
        stats = synthesize(
            args.out, options, rig=rig, size=args.size, overwrite=args.overwrite, progress=not args.no_progress, timer=timer, workers=args.workers,
            provenance=_provenance(args),
        )
    seconds = timer.seconds["synth"]
    left = stats["left"]
    mix = ", ".join(f"{q} {v:.0%}" for q, v in left["quality_mix"].items())
    print(f"{stats['pairs']} pairs -> {args.out} in {seconds:.1f} s ({stats['pairs'] / seconds:.2f} pairs/s)")
    print(f"left images: {left['fish_per_image']['mean']:.1f} labelled fish per image (min {left['fish_per_image']['min']}, max {left['fish_per_image']['max']}); quality {mix}")
    return 0


def _add_growth(sub, common):
    p = sub.add_parser(
        "growth",
        parents=[common],
        help="growth statistics and curves from measurement tables",
        description="Link measurements into tracks, summarise each session's lengths, fit von Bertalanffy and linear growth "
        "with uncertainties, flag anomalies and compare groups. Tables need session (ISO date) and length_mm; "
        "fishnb measure's columns (fish, frame, 3D keypoints, quality, ...) are used when present.",
    )
    p.add_argument("tables", nargs="+", type=Path, metavar="LENGTHS", help="measurement tables (.csv or .parquet)")
    p.add_argument("--out", required=True, type=Path, help="folder for growth_fit.json, sessions.csv, tracks.csv, figures, report.md")
    p.add_argument("--group", default=None, metavar="COLUMN|file", help="compare groups: a column naming the tank/group, or 'file' for one group per table")
    p.add_argument("--min-quality", default="high", choices=("low", "medium", "high", "off"), help="quality class both views need (default %(default)s)")
    p.add_argument("--min-aspect", type=number(0, 100), default=1.5, help="minimum box aspect w/h in both views; 0 = off (default %(default)s)")
    p.add_argument("--min-angle", type=number(0, 90), default=45.0, help="minimum angle (deg) of the fish's axis to the optical axis; 0 = off (default %(default)s)")
    p.add_argument("--max-reprojection", type=number(0, 10_000, low_open=True), default=None, metavar="PX", help="drop measurements with a larger reprojection error (default: off)")
    p.add_argument("--no-link", action="store_true", help="do not link frames into tracks (each measurement counts alone)")
    p.add_argument("--max-step-mm", type=number(0, 10_000, low_open=True), default=40.0, help="track linking: body-centre move per frame (default %(default)s, for ~4 fps)")
    p.add_argument("--max-turn-deg", type=number(0, 180, low_open=True), default=30.0, help="track linking: turn of the fish's axis per frame (default %(default)s)")
    p.add_argument("--max-gap", type=number(0, 1000, integer=True), default=2, help="track linking: frames a fish may be missed inside a track (default %(default)s)")
    p.add_argument("--min-tracks", type=number(1, 100_000, integer=True), default=5, help="tracks a session needs to enter the fit (default %(default)s)")
    p.add_argument("--bootstrap", type=number(20, 100_000, integer=True), default=1000, help="bootstrap resamples per session, at least 20 (default %(default)s)")
    p.add_argument("--fit-bootstrap", type=number(0, 100_000, integer=True), default=200, help="bootstrap refits of the growth curve (default %(default)s)")
    p.add_argument("--anomaly-z", type=number(0, 100, low_open=True), default=2.5, help="z-score beyond which a session is flagged (default %(default)s)")
    p.add_argument("--absolute-sigma", action="store_true", help="trust the session errors (never scale them by chi2/dof)")
    p.add_argument("--seed", type=SEED, default=0, help="bootstrap seed (default %(default)s)")
    p.set_defaults(run=_run_growth)


def _run_growth(args, timer: StageTimer) -> int:
    from fishnb.growth import GrowthOptions, MeasurementFilters, SessionOptions, TrackOptions, analyse_growth, read_measurements
    from fishnb.growth.report import OUTPUT_FILES, summary_lines
    from fishnb.results import write_growth_outputs

    options = GrowthOptions(
        filters=MeasurementFilters(
            min_quality=None if args.min_quality == "off" else args.min_quality, min_box_aspect=args.min_aspect or None,
            min_direction_angle_deg=args.min_angle or None, max_reprojection_px=args.max_reprojection,
        ),
        tracks=TrackOptions(link=not args.no_link, max_step_mm=args.max_step_mm, max_turn_deg=args.max_turn_deg, max_gap_frames=args.max_gap),
        sessions=SessionOptions(n_boot=args.bootstrap, seed=args.seed, min_tracks=args.min_tracks),
        fit_bootstrap=args.fit_bootstrap, absolute_sigma=args.absolute_sigma, anomaly_z=args.anomaly_z,
    )
    with _claim(args, args.out, folder=True) as target:
        target.plan(OUTPUT_FILES)
        with timer.stage("read"):
            table = read_measurements(args.tables, args.group)
        print(f"read {len(table)} rows from {len(args.tables)} table(s); groups: {', '.join(table['group'].unique())}", flush=True)
        with timer.stage("analyse"):
            analysis = analyse_growth(table, options, progress=lambda line: print(f"  {line} ...", flush=True))
        with timer.stage("write"):
            paths = write_growth_outputs(analysis, args.out)
    print("\n".join(summary_lines(analysis)))
    print(f"-> {args.out}/: {', '.join(paths)}")
    return 0


def _add_detector_options(p):
    source = p.add_mutually_exclusive_group()
    source.add_argument("--model", type=Path, default=None, help="ONNX detector, or a model folder from fishnb train (with its keypoint stage); default: the shipped data/models/fishnb-yolo11n-pose-quality.onnx")
    source.add_argument("--oracle-noise-px", type=PIXELS, metavar="SIGMA", default=None,
                        help="instead of the network, ground-truth keypoints (truth.csv) with Gaussian noise of SIGMA px")
    _add_keypoint_model_option(p)
    p.add_argument("--conf", type=PROBABILITY, default=0.25, help="minimum detection score, in (0, 1] (default %(default)s)")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the oracle's noise (default %(default)s)")
    p.add_argument("--max-reprojection-px", type=number(0, 10_000, low_open=True), default=None, metavar="PX",
                   help="also drop matches whose keypoints miss each other by more than PX (RMS reprojection; default: off, as the paper)")


def _add_keypoint_model_option(p):
    p.add_argument("--keypoint-model", type=_keypoint_model, default=None, metavar="ONNX|none",
                   help="the keypoint stage [Kp] that finds each fish's keypoints again at full resolution (default: the shipped "
                        "data/models/fishnb-keypoints.onnx; 'none': the detector's own keypoints)")


def _keypoint_model(text: str):
    """``--keypoint-model`` as :class:`fishnb.stereo.run.OnnxDetector` takes it: a path, or ``False`` for none."""
    return False if text.lower() == "none" else Path(text)


def _pipeline_config(args, components: str | None = None):
    from dataclasses import replace

    from fishnb.stereo.config import PipelineConfig

    config = PipelineConfig() if components is None else PipelineConfig().with_components(components)
    # The oracle's keypoints are the truth: it has no keypoint stage.
    keypoint_stage = args.keypoint_model is not False and args.oracle_noise_px is None
    return replace(config, max_reprojection_px=args.max_reprojection_px, keypoint_stage=keypoint_stage)


def _detector(args, folder: Path | None):
    from fishnb.stereo.run import OnnxDetector

    if args.oracle_noise_px is None:
        return OnnxDetector(args.model, conf=args.conf, keypoint_model=args.keypoint_model)
    from fishnb.detect.oracle import OracleDetector
    from fishnb.evaluate import read_truth

    if folder is None:
        raise FishnbInputError("--oracle-noise-px needs a dataset folder with truth.csv (--pairs DIR)")
    return OracleDetector(read_truth(folder / "truth.csv"), args.oracle_noise_px, args.seed, str(folder / "truth.csv"))


def _add_measure(sub, common):
    p = sub.add_parser(
        "measure",
        parents=[common],
        help="measure fish lengths in stereo pairs (detect, match, refine, filter, triangulate)",
        description="Detect fish in stereo pairs, match them along refractive epipolar curves, optionally refine the "
        "keypoints, filter, and triangulate through the glass. One row per matched fish, kept or dropped with the reason.",
    )
    p.add_argument("--rig", type=Path, help="rig.json (default: DIR/rig.json with --pairs)")
    _add_detector_options(p)
    p.add_argument("--left", type=Path, help="left image of one pair")
    p.add_argument("--right", type=Path, help="right image of one pair")
    p.add_argument("--pairs", type=Path, metavar="DIR", help="a folder of pairs: images/left + images/right (or left/ + right/)")
    p.add_argument("--video-left", type=Path, metavar="L", help="the left camera's video of a recording (with --video-right and --rig)")
    p.add_argument("--video-right", type=Path, metavar="R", help="the right camera's video of the recording")
    p.add_argument("--video", type=Path, metavar="V", help="one stereo video, both cameras side by side (with --side-by-side and --rig)")
    p.add_argument("--side-by-side", action="store_true", help="--video holds the left camera in its left half, the right in its right half")
    p.add_argument("--every", type=number(0, 100_000, low_open=True), default=None, metavar="SECONDS", help="videos: measure one frame every SECONDS (default: every frame)")
    p.add_argument("--offset-frames", type=number(-100_000, 100_000, integer=True), default=None, metavar="K",
                   help="videos: left frame i shows the instant of right frame i + K (default: estimated from the videos)")
    p.add_argument("--recordings", type=Path, metavar="DIR", help="an archive of recordings, TANK/SESSION/ folders or a recordings.csv "
                   "(README, Recordings and archives); --out is then a folder")
    p.add_argument("--workers", type=number(1, 1024, integer=True), default=None, metavar="N", help="--recordings: measure on a local Dask cluster of N processes")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786", help="--recordings: measure on the Dask cluster of this scheduler")
    p.add_argument("--chunk-frames", type=number(1, 100_000, integer=True), default=32, help="--recordings: pairs per unit of work (default %(default)s)")
    p.add_argument("--csv", action="store_true", help="--recordings: also write OUT/measurements.csv beside the Parquet dataset")
    p.add_argument("--out", required=True, type=Path, help="output CSV (rows appended pair by pair; .parquet written at the end)")
    p.add_argument("--filters", default="Qu,Di", help="components to use, any of Qu,Te,Di or none (default %(default)s)")
    p.add_argument("--session", type=iso_timestamp, default=None, help="session date (ISO) for these pairs, if the folder's meta.json has none")
    p.add_argument("--no-resume", action="store_true", help="start again instead of skipping the pairs already in --out (replaces only a table fishnb wrote)")
    p.set_defaults(run=_run_measure)


def _run_measure(args, timer: StageTimer) -> int:
    from dataclasses import replace

    from fishnb.formats.rig_file import load_rig
    from fishnb.stereo.run import StereoPair, find_pairs, measure_pairs
    from fishnb.validate import check_distinct

    sources = [args.pairs, args.left or args.right, args.video_left or args.video_right, args.video, args.recordings]
    if sum(source is not None for source in sources) != 1:
        raise FishnbInputError("give one of --left L.png --right R.png, --pairs DIR, --video-left L --video-right R, --video V --side-by-side, --recordings DIR")
    if args.pairs is None and (args.left is None) != (args.right is None):
        raise FishnbInputError("--left and --right go together")
    if (args.workers or args.scheduler) and args.recordings is None:
        raise FishnbInputError("--workers and --scheduler measure archives: use them with --recordings DIR")
    config = _pipeline_config(args, args.filters)
    if args.recordings is not None:
        return _run_archive(args, config)
    with timer.stage("setup"):
        if args.pairs is not None:
            pairs = find_pairs(args.pairs)
            rig = load_rig(args.rig or args.pairs / "rig.json")
        elif args.left is None:
            pairs, rig = _video_pairs(args)
        else:
            if args.rig is None:
                raise FishnbInputError("--rig RIG.json is needed with --left/--right")
            check_distinct((args.left, args.right), "stereo image (--left, --right)")
            pairs = [StereoPair(args.left.stem, args.left, args.right)]
            rig = load_rig(args.rig)
        if args.session:
            pairs = [p if p.session else replace(p, session=args.session) for p in pairs]
        detector = _detector(args, args.pairs)
    rows = measure_pairs(rig, pairs, detector, args.out, config, timer, progress=True, resume=not args.no_resume,
                         provenance=_provenance(args, reads=("pairs", "left", "right", "video_left", "video_right", "video")), overwrite=args.overwrite)
    measured = rows[rows["status"] == "measured"] if len(rows) else rows
    print(f"{len(pairs)} pair(s), {len(rows)} matched fish, {len(measured)} measured with {config.components} -> {args.out}")
    if len(measured):
        print(f"length: median {measured['length_mm'].median():.1f} mm, range {measured['length_mm'].min():.1f}-{measured['length_mm'].max():.1f} mm")
    if not args.timings:
        print(timer.report())
    return 0


def _video_pairs(args):
    """The sampled pairs of ``--video-left/--video-right`` or ``--video --side-by-side``, and the rig; prints the camera offset."""
    from fishnb.formats.rig_file import load_rig
    from fishnb.video import open_recording

    if args.rig is None:
        raise FishnbInputError("--rig RIG.json is needed with videos")
    if args.video is not None and not args.side_by_side:
        raise FishnbInputError("--video takes one side-by-side stereo video: add --side-by-side (or give --video-left L --video-right R)")
    if args.video is None and (args.video_left is None or args.video_right is None):
        raise FishnbInputError("--video-left and --video-right go together")
    rig = load_rig(args.rig)
    if args.video is not None:
        recording = open_recording(args.video, None, rig, session=args.session or "", clip=0.0)
        print(f"{args.video}: side by side, {recording.fps:g} fps, {recording.left.frames} frames")
    else:
        recording = open_recording(args.video_left, args.video_right, rig, args.offset_frames, session=args.session or "", clip=0.0)
        how = f"estimated, correlation {recording.offset_score:.2f}" if args.offset_frames is None else "given"
        print(f"{args.video_left.name} + {args.video_right.name}: {recording.fps:g} fps, offset {recording.offset_frames} frames ({how})")
    return recording.pairs(args.every), rig


def _run_archive(args, config) -> int:
    """``fishnb measure --recordings DIR``: every recording of the archive, in this process or on a Dask cluster."""
    import importlib.util

    from fishnb.archive import local_cluster, measure_archive

    if args.oracle_noise_px is not None:
        raise FishnbInputError("--oracle-noise-px needs a dataset folder (--pairs DIR), not an archive")
    if args.rig is not None or args.session is not None:
        raise FishnbInputError("an archive names each recording's rig (rig.json) and session itself (README, Recordings and archives): leave out --rig and --session")
    detector = {"model_path": args.model, "conf": args.conf, "keypoint_model": args.keypoint_model}
    if (args.workers or args.scheduler) and importlib.util.find_spec("distributed") is None:
        raise FishnbInputError("--workers and --scheduler need Dask: pip install 'dask[distributed]' (or fishnb's extra: pip install -e '.[cluster]')")
    if args.scheduler:
        from distributed import Client

        try:
            cluster = Client(args.scheduler, timeout=30)
        except (OSError, TimeoutError, ValueError) as err:
            raise FishnbInputError(f"--scheduler {args.scheduler}: no Dask scheduler answers there ({err}); start one (dask scheduler) "
                                   "and its workers (dask worker ADDRESS --nthreads 1), or check the address") from None
    elif args.workers:
        cluster = local_cluster(args.workers)
    else:
        cluster = contextlib.nullcontext()
    with cluster as client:
        if client is not None:
            detector["threads"] = 1
            print(f"Dask: {len(client.scheduler_info()['workers'])} worker(s); dashboard {client.dashboard_link}", flush=True)
        rows = measure_archive(args.recordings, args.out, detector, config, args.every, args.offset_frames, args.chunk_frames, client,
                               args.csv, provenance=_provenance(args, reads=("recordings",)), overwrite=args.overwrite)
    measured = rows[rows["status"] == "measured"] if len(rows) else rows
    print(f"{len(rows)} matched fish, {len(measured)} measured -> {args.out}/measurements/ (Parquet, by tank and session)"
          f"{'; measurements.csv' if args.csv else ''}")
    print(f"growth per tank: fishnb growth {args.out}/measurements --group tank --out GROWTH")
    return 0


def _add_ablate(sub, common):
    p = sub.add_parser(
        "ablate",
        parents=[common],
        help="the paper's ablation: all 8 combinations of Qu, Te, Di per scene, without and with Kp",
        description="Run all 8 on/off combinations of the quality filter (Qu), template refinement (Te) and the "
        "direction filter (Di), each without and with the keypoint stage (Kp), on synthetic datasets and compare "
        "bad matches and length RMSE with the ground truth.",
    )
    p.add_argument("datasets", nargs="+", type=Path, help="dataset folders in the synthetic layout (scene from meta.json)")
    _add_detector_options(p)
    p.add_argument("--out", required=True, type=Path, help="output folder: ablation.csv, measurements.csv, figures, timings.json")
    p.set_defaults(run=_run_ablate)


def _run_ablate(args, timer: StageTimer) -> int:
    import pandas as pd

    from fishnb.evaluate import ablate, ablation_text, detect_dataset, scene_confusion
    from fishnb.results import write_ablation

    summaries, measurements, confusions = [], [], []
    with _claim(args, args.out, folder=True):
        for folder in args.datasets:
            cache = detect_dataset(folder, _detector(args, folder), timer)
            rows, measured = ablate([cache], _pipeline_config(args), timer=timer)
            summaries.append(rows)
            measurements.append(measured)
            confusions.append(scene_confusion(cache))
            # Everything so far is written after each dataset: an interrupted run keeps the datasets it finished.
            write_ablation(args.out, pd.concat(summaries, ignore_index=True), pd.concat(measurements, ignore_index=True), pd.concat(confusions))
        timer.write_json(args.out / "timings.json")
    print(ablation_text(pd.concat(summaries, ignore_index=True)))
    print(f"-> {args.out}/ablation.csv, measurements.csv, quality_confusion.csv, ablation_*.png, timings.json")
    return 0


def _add_demo(sub, common):
    p = sub.add_parser(
        "demo",
        parents=[common],
        help="the whole pipeline on the embedded sample (under a minute)",
        description="Lengths from stereo keypoints; detection, matching, refinement, filters and lengths in all 8 "
        "Qu/Te/Di combinations on both sample scenes, against the ground truth; growth over the sample's sessions.",
    )
    p.add_argument("--out", type=Path, default=Path("fishnb-demo"), help="output folder (default %(default)s)")
    p.add_argument("--model", type=Path, default=None, help="ONNX detector or a model folder from fishnb train (default: the shipped one)")
    _add_keypoint_model_option(p)
    p.set_defaults(run=_run_demo)


def _run_demo(args, timer: StageTimer) -> int:
    import time

    from fishnb.demo import run_demo

    start = time.perf_counter()
    with _claim(args, args.out, folder=True):
        results = run_demo(args.out, args.model, timer=timer, keypoint_model=args.keypoint_model)
    print(f"\n== fishnb demo done in {time.perf_counter() - start:.0f} s -> {args.out}/")
    for scene in ("noBG", "wBG"):
        if f"{scene}_rmse_mm" in results:
            print(f"  {scene}, Qu+Di: length RMSE {results[f'{scene}_rmse_mm']:.2f} mm, bad matches {results[f'{scene}_bad_match_pct']:.1f} %, "
                  f"{results[f'{scene}_n_measured']:.0f} fish measured")
    print("  " + _growth_headline(results))
    if results.get("session_median_max_error_mm") is not None:
        print(f"  {results['sessions_fitted']} sessions in the fit, their medians at most {results['session_median_max_error_mm']:.1f} mm "
              "from the true median of the fish high in both images")
    if not args.timings:
        print(timer.report())
    return 0


def _growth_headline(results: dict) -> str:
    """One line on the growth fit of the demo's sessions, whichever model was chosen."""
    used, total = results.get("n_sessions") or 0, results.get("n_sessions_total") or 0
    span = f"{used} of {total} sessions in the fit" + (f", over {results['span_days']:.0f} days" if used > 1 else "")
    if results["model"] == "von_bertalanffy":
        return (f"growth, von Bertalanffy ({span}): L_inf {results['L_inf_mm']:.1f} +- {results['L_inf_mm_sd']:.1f} mm, "
                f"k {results['k_per_day']:.4f} +- {results['k_per_day_sd']:.4f} per day (+- one standard error)")
    if results["model"] == "linear":
        return (f"growth, linear ({span}): {results['linear_slope_mm_per_day']:.3f} +- {results['linear_slope_mm_per_day_sd']:.3f} mm per day"
                " (+- one standard error; too short a span or too few fish for a von Bertalanffy curve)")
    reason = "; ".join(results.get("growth_warnings") or []) or "too few measured fish"
    return f"growth ({span}): no curve fitted: {reason}"


TRAIN_DESCRIPTION = """Fine-tune fishnb's detector and its keypoint stage on your own labelled fish, on a CPU in minutes.

The loop:
  1. label a few hundred images in a tool you know: CVAT (export "COCO Keypoints 1.0"
     or "Ultralytics YOLO Pose"), Label Studio (through a COCO keypoints converter),
     DeepLabCut (labeled-data/*/CollectedData_*.csv); keypoints named mouth, eye,
     dorsal_fin, ventral_fin, caudal_fin, or mapped with --keypoint-map;
  2. fishnb train ANNOTATIONS --out run1            (from the shipped models)
  3. pre-label new images with it:
     fishnb detect --model run1/model new/*.jpg --format coco --out new/prelabels.json
  4. correct the pre-labels in the tool (fix, add, delete; much faster than labelling)
  5. train again on everything, from the model you made:
     fishnb train ANNOTATIONS new/corrected.json --out run2 --init run1/model

Annotations are recognised by content: a COCO keypoints JSON, a YOLO-pose folder
(dataset.yaml, images/, labels/), a DeepLabCut CollectedData CSV or a fishnb dataset
folder. Keypoints a file lacks are missing, not zero; a quality class per fish
(COCO attribute "quality": low, medium, high; YOLO: fishnb's .quality sidecars; COCO
and DeepLabCut: a CSV NAME.quality.csv beside the file or --quality, columns image,
fish, quality) is optional: without it the quality stage is skipped. Images of any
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
Needs the training extra: pip install -r fishnb/train/requirements.txt"""


def _keypoint_map(text: str) -> dict:
    from fishnb.formats import parse_keypoint_map

    try:
        return parse_keypoint_map(text)
    except FishnbInputError as err:
        raise argparse.ArgumentTypeError(str(err).removeprefix("--keypoint-map: ")) from None


def _add_train(sub, common):
    p = sub.add_parser("train", parents=[common], help="fine-tune the detector and keypoint stage on your own annotations (training extra)",
                       description=TRAIN_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("annotations", nargs="+", type=Path, metavar="ANNOTATIONS",
                   help="COCO keypoints JSON, YOLO-pose folder, DeepLabCut CollectedData CSV or fishnb dataset folder")
    p.add_argument("--out", required=True, type=Path, help="run folder; the model goes to OUT/model")
    p.add_argument("--val", nargs="+", type=Path, metavar="ANNOTATIONS", help="held-out annotations (default: --val-share of the training image files)")
    p.add_argument("--val-share", type=number(0, 0.9, low_open=True), default=0.2, help="share of the image files held out without --val (default %(default)s)")
    p.add_argument("--images", type=Path, metavar="DIR", help="folder that holds the images a COCO or DeepLabCut file names (default: found beside it)")
    p.add_argument("--keypoint-map", type=_keypoint_map, default={}, metavar="FISHNB=THEIRS,...",
                   help="keypoints named otherwise in your files, e.g. dorsal_fin=backfin,caudal_fin=tail")
    p.add_argument("--quality", type=Path, metavar="CSV",
                   help="quality sidecar (columns image, fish, quality) of the one COCO or DeepLabCut ANNOTATIONS file "
                        "(default: NAME.quality.csv beside each file, where there is one)")
    p.add_argument("--minutes", type=number(0.5, 100_000), default=15.0, help="wall-clock training budget (default %(default)s)")
    p.add_argument("--init", default="shipped", metavar="shipped|scratch|MODEL",
                   help="start from the shipped models (default), from untrained ones (scratch), or from a model folder an earlier run wrote")
    p.add_argument("--detector-share", type=number(0, 1, low_open=True), default=0.5, help="share of the budget for the detector (default %(default)s)")
    p.add_argument("--imgsz", type=number(64, 4096, integer=True), default=1024, help="detector input size, as at inference (default %(default)s)")
    p.add_argument("--crop", type=number(64, 4096, integer=True), default=320,
                   help="detector training crops of this size, cut around labelled fish at the --imgsz scale (default %(default)s)")
    p.add_argument("--crops-per-image", type=number(1, 64, integer=True), default=4, help="detector training crops per image (default %(default)s)")
    p.add_argument("--freeze", type=number(0, 23, integer=True), default=10,
                   help="fine-tuning keeps the detector's first FREEZE layers as they are (10: its backbone but the last block; 0: all train; default %(default)s)")
    p.add_argument("--batch", type=number(1, 256, integer=True), default=16, help="detector batch (default %(default)s)")
    p.add_argument("--kp-batch", type=number(1, 1024, integer=True), default=32, help="keypoint-stage batch (default %(default)s)")
    p.add_argument("--seed", type=SEED, default=0, help="held-out split and training seed (default %(default)s)")
    p.add_argument("--device", default="cpu", help="cpu, or 0 for the first CUDA GPU (default %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=_run_train)


def _run_train(args, timer: StageTimer) -> int:
    import importlib.util
    import shlex

    from fishnb.formats import read_annotations

    missing = [name for name in ("torch", "ultralytics", "onnx") if importlib.util.find_spec(name) is None]
    if missing:
        raise FishnbInputError(f"training needs the training extra ({', '.join(missing)} missing): "
                               "pip install -r fishnb/train/requirements.txt (from the fishnb repository's root)")
    from fishnb.train.finetune import TrainSettings, starting_models, train_own
    from fishnb.train.summary import own_summary_lines

    starting_models(args.init)  # a wrong --init is refused before any work
    if args.quality is not None and len(args.annotations) > 1:
        raise FishnbInputError(f"--quality {args.quality}: one sidecar is for one ANNOTATIONS file; with {len(args.annotations)}, "
                               "put each file's beside it as NAME.quality.csv")
    with _claim(args, args.out, folder=True):
        with timer.stage("import"):
            train = [read_annotations(path, args.keypoint_map, args.images, args.quality) for path in args.annotations]
            val = [read_annotations(path, args.keypoint_map, args.images) for path in args.val or []]
        for annotations in train + val:
            print(annotations.describe())
        settings = TrainSettings(minutes=args.minutes, init=args.init, val_share=args.val_share, detector_share=args.detector_share,
                                 imgsz=args.imgsz, crop=args.crop, crops_per_image=args.crops_per_image, freeze=args.freeze, batch=args.batch,
                                 kp_batch=args.kp_batch, seed=args.seed, device=args.device)
        with timer.stage("train"):
            summary = train_own(train, args.out, settings, val or None, progress=not args.no_progress,
                                command="fishnb " + shlex.join(args.argv))
    print("\n".join(own_summary_lines(summary)))
    model = summary["model"]
    print(f"model: {model}  (fishnb detect --model {model} ...; fishnb measure --model {model} ...)")
    return 0


def _use_model_folder(args) -> None:
    """``--model DIR`` (a model folder, ``fishnb train``'s ``OUT/model``) brings its keypoint stage, unless ``--keypoint-model`` names one."""
    if getattr(args, "model", None) is not None and args.model.is_dir() and getattr(args, "keypoint_model", False) is None:
        args.keypoint_model = args.model


_COMMANDS = [_add_demo, _add_lengths, _add_detect, _add_calibrate, _add_synth, _add_measure, _add_ablate, _add_growth, _add_train]


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="fishnb", description="Measure fish in an aquarium from stereo pairs taken through the glass.")
    parser.add_argument("--version", action="version", version=f"fishnb {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    common = _common()
    for add in _COMMANDS:
        add(sub, common)
    return parser


def _version() -> str:
    from fishnb import __version__

    return __version__


def _terminate(signum, frame):
    """SIGTERM ends a run as Ctrl-C does: outputs are closed, locks released, finished work kept."""
    raise KeyboardInterrupt


@contextlib.contextmanager
def _terminate_as_interrupt():
    """While a command runs (in the main thread, where Python handles signals), SIGTERM acts as Ctrl-C."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv=None) -> int:
    from fishnb import compilation_cache

    try:
        args = build_parser().parse_args(argv)
    except SystemExit as stop:  # --help, --version, or an option argparse refused (one line printed)
        return stop.code if isinstance(stop.code, int) else 0
    compilation_cache.enable()
    args.argv = list(sys.argv[1:] if argv is None else argv)
    _use_model_folder(args)
    timer = StageTimer()
    try:
        with _terminate_as_interrupt(), _claim(args, args.timings_json) if args.timings_json else contextlib.nullcontext():
            status = args.run(args, timer)
            if args.timings:
                print(timer.report())
            if args.timings_json:
                timer.write_json(args.timings_json)
    except FishnbInputError as err:
        print(f"fishnb {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fishnb {args.command}: interrupted; results written so far are kept", file=sys.stderr)
        return 130
    return status
