"""``fishnb calibrate``: both cameras in air, then the glass, the stereo pose and the board poses jointly through the glass."""

from pathlib import Path

from fishnb.cli.common import claim
from fishnb.cli.fields import Flag, add_fields, field_values
from fishnb.rig import INDEX_RANGES, PORT_DEFAULTS
from fishnb.validate import number

PARSER = dict(
    help="calibrate the stereo rig and its glass port from checkerboard shots",
    description="Calibrate both cameras in air (OpenCV), then the glass normal and distance, the stereo pose and "
    "every board pose jointly through the glass (refraction-aware Levenberg-Marquardt). "
    "DIR holds air/left, air/right, water/left, water/right; pairs by sorted file name.",
)
# Fields of fishnb.calibration.refractive.Options.
OPTIONS = {
    "free_intrinsics": Flag("refine focal lengths, principal points and distortion under water too"),
    "loss": Flag("robust loss for stray corners (default %(default)s)", choices=("huber", "cauchy", "linear")),
}


def add_arguments(p) -> None:
    from fishnb.calibration.refractive import Options

    p.add_argument("directory", type=Path, metavar="DIR", help="calibration folder")
    p.add_argument("--board", required=True, metavar="COLSxROWS", help="inner corners of the checkerboard, e.g. 9x6")
    p.add_argument("--square-mm", required=True, type=number(0, 1000, low_open=True), help="side of one square (mm)")
    p.add_argument("--glass-thickness-mm", required=True, type=number(0, 100), help="measured glass thickness (mm; 0 for a bare water surface)")
    p.add_argument("--n-glass", type=number(*INDEX_RANGES["n_glass"]), default=PORT_DEFAULTS["n_glass"],
                   help="refractive index of the glass (default %(default)s)")
    p.add_argument("--n-water", type=number(*INDEX_RANGES["n_water"]), default=PORT_DEFAULTS["n_water"],
                   help="refractive index of the water (default %(default)s: fresh, 20 C)")
    p.add_argument("--glass-distance-mm", type=number(0, 10000, low_open=True), metavar="GUESS", help="rough camera-glass distance; searched for when omitted")
    add_fields(p, Options, OPTIONS)
    p.add_argument("--out", required=True, type=Path, metavar="RIG.json", help="where to write the rig (the report under 'calibration')")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args, timer) -> int:
    from fishnb.calibration.board import Board
    from fishnb.calibration.refractive import Options
    from fishnb.calibration.session import calibrate_folder, summary
    from fishnb.formats.rig_file import save_rig

    board = Board.parse(args.board, args.square_mm)
    # The output is checked before the calibration's minute of work, not after.
    with claim(args, args.out):
        result = calibrate_folder(
            args.directory, board, args.glass_thickness_mm, args.n_glass, args.n_water,
            distance_guess_mm=args.glass_distance_mm, options=Options(**field_values(args, Options, OPTIONS)),
            progress=not args.no_progress, timer=timer,
        )
        with timer.stage("write"):
            save_rig(result.rig, args.out)
    print(summary(result.rig.extra["calibration"]))
    print(f"rig -> {args.out}")
    return 0
