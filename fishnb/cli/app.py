"""The ``fishnb`` parser, assembled from the command modules, and :func:`main` with the errors every command shares."""

import argparse
import contextlib
import signal
import sys
import threading

from fishnb.cli import ablate, calibrate, demo, detect, growth, lengths, measure, synth, train
from fishnb.cli.common import Parser, claim, common_options
from fishnb.cli.detector import use_model_folder
from fishnb.errors import FishnbInputError
from fishnb.timing import StageTimer

# Command name -> its module (PARSER, add_arguments, run), in the order of fishnb --help.
COMMANDS = {"demo": demo, "lengths": lengths, "detect": detect, "calibrate": calibrate, "synth": synth, "measure": measure, "ablate": ablate,
            "growth": growth, "train": train}


def build_parser(with_options=tuple(COMMANDS)) -> argparse.ArgumentParser:
    """The ``fishnb`` parser; the commands named in ``with_options`` (all by default) get their options.

    Declaring a command's options imports its options dataclasses, and with
    them its stage's modules; :func:`main` declares only the command it
    runs, so that ``fishnb --help`` stays quick.
    """
    parser = Parser(prog="fishnb", description="Measure fish in an aquarium from stereo pairs taken through the glass.")
    parser.add_argument("--version", action="version", version=f"fishnb {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    common = common_options()
    for name, command in COMMANDS.items():
        p = sub.add_parser(name, parents=[common], **command.PARSER)
        if name in with_options:
            command.add_arguments(p)
        p.set_defaults(run=command.run)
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

    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        # The command is the first word: fishnb itself has no option that takes a value.
        args = build_parser(argv[:1]).parse_args(argv)
    except SystemExit as stop:  # --help, --version, or an option argparse refused (one line printed)
        return stop.code if isinstance(stop.code, int) else 0
    compilation_cache.enable()
    args.argv = argv
    use_model_folder(args)
    timer = StageTimer()
    try:
        with _terminate_as_interrupt(), claim(args, args.timings_json) if args.timings_json else contextlib.nullcontext():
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
