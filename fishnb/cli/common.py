"""What every command shares: one-line argparse errors, the common options, value types and output claims.

Every output is claimed first (:func:`claim`, :func:`fishnb.output.claim`):
checked, locked, written atomically and recorded with the options and
inputs that made it (:func:`provenance`).
"""

import argparse
import sys
from pathlib import Path

from fishnb.validate import number

PROBABILITY = number(0, 1, low_open=True)
SEED = number(0, 2**32 - 1, integer=True)
PIXELS = number(0, 100)
# Options that do not change what a command writes: they stay out of its outputs' records.
_NOT_SETTINGS = frozenset({"command", "argv", "run", "out", "viame", "timings", "timings_json", "overwrite", "no_resume", "no_progress", "workers",
                           "scheduler", "chunk_frames", "csv", "lanes"})


class Parser(argparse.ArgumentParser):
    """argparse with a one-line error message (and exit status 2), like every other fishnb error."""

    def error(self, message):
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def common_options() -> argparse.ArgumentParser:
    """The options of every command (a parent parser)."""
    common = Parser(add_help=False)
    common.add_argument("--timings", action="store_true", help="print the time each stage took")
    common.add_argument("--timings-json", type=Path, metavar="FILE", help="write the stage timings as JSON")
    common.add_argument("--overwrite", action="store_true",
                        help="replace an output made with other options or inputs (only files fishnb wrote are deleted)")
    return common


def provenance(args, reads=()):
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


def claim(args, path: Path, folder: bool = False):
    """Claim an output of this command (:func:`fishnb.output.claim`), replaceable with ``--overwrite``."""
    from fishnb.output import claim as claim_output

    return claim_output(path, provenance(args), folder=folder, overwrite=args.overwrite)
