"""``fishnb measure``: detect, match, refine, filter and triangulate the fish of stereo pairs, videos or an archive."""

import contextlib
from pathlib import Path

from fishnb.cli.common import provenance
from fishnb.cli.detector import add_detector_options, detector, pipeline_config
from fishnb.errors import FishnbInputError
from fishnb.validate import iso_timestamp, number

PARSER = dict(
    help="measure fish lengths in stereo pairs (detect, match, refine, filter, triangulate)",
    description="Detect fish in stereo pairs, match them along refractive epipolar curves, optionally refine the "
    "keypoints, filter, and triangulate through the glass. One row per matched fish, kept or dropped with the reason.",
)


def add_arguments(p) -> None:
    from fishnb.archive import CHUNK_FRAMES
    from fishnb.stereo.config import PipelineConfig

    p.add_argument("--rig", type=Path, help="calibration, recognised by content as for fishnb lengths: rig.json, OpenCV YAML/XML, "
                   "StereoMorph calibration (DLT, as pinhole cameras in air), MATLAB .mat/.json (default: DIR/rig.json with --pairs)")
    add_detector_options(p)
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
    p.add_argument("--chunk-frames", type=number(1, 100_000, integer=True), default=CHUNK_FRAMES, help="--recordings: pairs per unit of work (default %(default)s)")
    p.add_argument("--csv", action="store_true", help="--recordings: also write OUT/measurements.csv beside the Parquet dataset")
    p.add_argument("--out", required=True, type=Path, help="output CSV (rows appended pair by pair; .parquet written at the end)")
    # The filters on by default, without the keypoint stage (switched with --keypoint-model).
    p.add_argument("--filters", default=PipelineConfig().components.removeprefix("Kp,"),
                   help="components to use, any of Qu,Te,Di or none (default %(default)s)")
    p.add_argument("--session", type=iso_timestamp, default=None, help="session date (ISO) for these pairs, if the folder's meta.json has none")
    p.add_argument("--no-resume", action="store_true", help="start again instead of skipping the pairs already in --out (replaces only a table fishnb wrote)")


def run(args, timer) -> int:
    from dataclasses import replace

    from fishnb.formats.detect import load_calibration
    from fishnb.stereo.run import StereoPair, find_pairs, measure_pairs, model_files
    from fishnb.validate import check_distinct

    sources = [args.pairs, args.left or args.right, args.video_left or args.video_right, args.video, args.recordings]
    if sum(source is not None for source in sources) != 1:
        raise FishnbInputError("give one of --left L.png --right R.png, --pairs DIR, --video-left L --video-right R, --video V --side-by-side, --recordings DIR")
    if args.pairs is None and (args.left is None) != (args.right is None):
        raise FishnbInputError("--left and --right go together")
    if (args.workers or args.scheduler) and args.recordings is None:
        raise FishnbInputError("--workers and --scheduler measure archives: use them with --recordings DIR")
    config = pipeline_config(args, args.filters)
    if args.recordings is not None:
        return _run_archive(args, config)
    with timer.stage("setup"):
        if args.pairs is not None:
            pairs = find_pairs(args.pairs)
            rig = load_calibration(args.rig or args.pairs / "rig.json", dlt=False)
        elif args.left is None:
            pairs, rig = _video_pairs(args)
        else:
            if args.rig is None:
                raise FishnbInputError("--rig RIG.json is needed with --left/--right")
            check_distinct((args.left, args.right), "stereo image (--left, --right)")
            pairs = [StereoPair(args.left.stem, args.left, args.right)]
            rig = load_calibration(args.rig, dlt=False)
        if args.session:
            pairs = [p if p.session else replace(p, session=args.session) for p in pairs]
        pair_detector = detector(args, args.pairs)
    record = provenance(args, reads=("pairs", "left", "right", "video_left", "video_right", "video"))
    if args.oracle_noise_px is None:  # the networks' files, the shipped ones too: a table of other models is not resumed
        record = replace(record, inputs={**record.inputs, **{f"{name}_file": path for name, path in model_files(args.model, args.keypoint_model).items()}})
    rows = measure_pairs(rig, pairs, pair_detector, args.out, config, timer, progress=True, resume=not args.no_resume, provenance=record,
                         overwrite=args.overwrite, lanes=args.lanes)
    measured = rows[rows["status"] == "measured"] if len(rows) else rows
    print(f"{len(pairs)} pair(s), {len(rows)} matched fish, {len(measured)} measured with {config.components} -> {args.out}")
    if len(measured):
        print(f"length: median {measured['length_mm'].median():.1f} mm, range {measured['length_mm'].min():.1f}-{measured['length_mm'].max():.1f} mm")
    if not args.timings:
        print(timer.report())
    return 0


def _video_pairs(args):
    """The sampled pairs of ``--video-left/--video-right`` or ``--video --side-by-side``, and the rig; prints the camera offset."""
    from fishnb.formats.detect import load_calibration
    from fishnb.video import open_recording

    if args.rig is None:
        raise FishnbInputError("--rig RIG.json is needed with videos")
    if args.video is not None and not args.side_by_side:
        raise FishnbInputError("--video takes one side-by-side stereo video: add --side-by-side (or give --video-left L --video-right R)")
    if args.video is None and (args.video_left is None or args.video_right is None):
        raise FishnbInputError("--video-left and --video-right go together")
    rig = load_calibration(args.rig, dlt=False)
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
    archive_detector = {"model_path": args.model, "conf": args.conf, "keypoint_model": args.keypoint_model}
    if args.lanes and (args.workers or args.scheduler):
        raise FishnbInputError("--lanes is for one process: on a Dask cluster each worker measures one pair at a time (more pairs at once: more workers)")
    if args.lanes:
        archive_detector["lanes"] = args.lanes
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
            archive_detector["threads"] = 1
            print(f"Dask: {len(client.scheduler_info()['workers'])} worker(s); dashboard {client.dashboard_link}", flush=True)
        rows = measure_archive(args.recordings, args.out, archive_detector, config, args.every, args.offset_frames, args.chunk_frames, client,
                               args.csv, provenance=provenance(args, reads=("recordings",)), overwrite=args.overwrite)
    measured = rows[rows["status"] == "measured"] if len(rows) else rows
    print(f"{len(rows)} matched fish, {len(measured)} measured -> {args.out}/measurements/ (Parquet, by tank and session)"
          f"{'; measurements.csv' if args.csv else ''}")
    print(f"growth per tank: fishnb growth {args.out}/measurements --group tank --out GROWTH")
    return 0
