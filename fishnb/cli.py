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
    p.add_argument("--rig", required=True, type=Path, help="rig.json (or an OpenCV stereo calibration YAML/XML)")
    p.add_argument("--keypoints", required=True, type=Path, help="CSV: fish,keypoint,u_left,v_left,u_right,v_right")
    p.add_argument("--out", required=True, type=Path, help="output CSV, one row per fish")
    p.add_argument("--refine", action="store_true", help="refine each 3D point on its reprojection error")
    p.set_defaults(run=_run_lengths)


def _run_lengths(args, timer: StageTimer) -> int:
    from fishnb.lengths import measure_lengths, read_keypoints
    from fishnb.rig import load_rig

    with timer.stage("read"):
        rig = load_rig(args.rig)
        keypoints = read_keypoints(args.keypoints)
    with timer.stage("triangulate"):
        lengths = measure_lengths(rig, keypoints, refine=args.refine)
    with timer.stage("write"):
        _write_table(lengths, args.out)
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


_COMMANDS = [_add_lengths]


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
