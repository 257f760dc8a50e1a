"""``fishnb growth``: tracks, session distributions, growth curves with uncertainties, anomalies and groups."""

from pathlib import Path

from fishnb.cli.common import SEED, claim
from fishnb.cli.fields import Flag, add_fields, field_values
from fishnb.keypoints import QUALITY_CLASSES
from fishnb.validate import number

PARSER = dict(
    help="growth statistics and curves from measurement tables",
    description="Link measurements into tracks, summarise each session's lengths, fit von Bertalanffy and linear growth "
    "with uncertainties, flag anomalies and compare groups. Tables need session (ISO date) and length_mm; "
    "fishnb measure's columns (fish, frame, 3D keypoints, quality, ...) are used when present.",
)
# The fields of MeasurementFilters, TrackOptions, SessionOptions and GrowthOptions, in the order of --help.
FILTERS = {
    "min_quality": Flag("quality class both views need (default %(default)s)", choices=(*QUALITY_CLASSES, "off"), off="off"),
    "min_box_aspect": Flag("minimum box aspect w/h in both views; 0 = off (default %(default)s)", number(0, 100), "min-aspect", off=0),
    "min_direction_angle_deg": Flag("minimum angle (deg) of the fish's axis to the optical axis; 0 = off (default %(default)s)", number(0, 90),
                                    "min-angle", off=0),
    "max_reprojection_px": Flag("drop measurements with a larger reprojection error (default: off)", number(0, 10_000, low_open=True),
                                "max-reprojection", "PX"),
}
TRACKS = {
    "link": Flag("do not link frames into tracks (each measurement counts alone)"),
    "max_step_mm": Flag("track linking: body-centre move per frame (default %(default)s, for ~4 fps)", number(0, 10_000, low_open=True)),
    "max_turn_deg": Flag("track linking: turn of the fish's axis per frame (default %(default)s)", number(0, 180, low_open=True)),
    "max_gap_frames": Flag("track linking: frames a fish may be missed inside a track (default %(default)s)", number(0, 1000, integer=True), "max-gap"),
}
SESSIONS = {
    "min_tracks": Flag("tracks a session needs to enter the fit (default %(default)s)", number(1, 100_000, integer=True)),
    "n_boot": Flag("bootstrap resamples per session, at least 20 (default %(default)s)", number(20, 100_000, integer=True), "bootstrap"),
}
FIT = {
    "fit_bootstrap": Flag("bootstrap refits of the growth curve (default %(default)s)", number(0, 100_000, integer=True)),
    "anomaly_z": Flag("z-score beyond which a session is flagged (default %(default)s)", number(0, 100, low_open=True)),
    "absolute_sigma": Flag("trust the session errors (never scale them by chi2/dof)"),
}
SESSION_SEED = {"seed": Flag("bootstrap seed (default %(default)s)", SEED)}


def add_arguments(p) -> None:
    from fishnb.growth import GrowthOptions, MeasurementFilters, SessionOptions, TrackOptions

    p.add_argument("tables", nargs="+", type=Path, metavar="LENGTHS", help="measurement tables (.csv or .parquet)")
    p.add_argument("--out", required=True, type=Path, help="folder for growth_fit.json, sessions.csv, tracks.csv, figures, report.md")
    p.add_argument("--group", default=None, metavar="COLUMN|file", help="compare groups: a column naming the tank/group, or 'file' for one group per table")
    add_fields(p, MeasurementFilters, FILTERS)
    add_fields(p, TrackOptions, TRACKS)
    add_fields(p, SessionOptions, SESSIONS)
    add_fields(p, GrowthOptions, FIT)
    add_fields(p, SessionOptions, SESSION_SEED)


def run(args, timer) -> int:
    from fishnb.growth import GrowthOptions, MeasurementFilters, SessionOptions, TrackOptions, analyse_growth, read_measurements
    from fishnb.growth.report import OUTPUT_FILES, summary_lines
    from fishnb.results import write_growth_outputs

    options = GrowthOptions(
        filters=MeasurementFilters(**field_values(args, MeasurementFilters, FILTERS)),
        tracks=TrackOptions(**field_values(args, TrackOptions, TRACKS)),
        sessions=SessionOptions(**field_values(args, SessionOptions, SESSIONS, SESSION_SEED)),
        **field_values(args, GrowthOptions, FIT),
    )
    with claim(args, args.out, folder=True) as target:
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
