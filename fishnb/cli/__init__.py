"""The ``fishnb`` command (also ``python -m fishnb``): one module per subcommand.

Each command module (``demo``, ``lengths``, ``detect``, ``calibrate``,
``synth``, ``measure``, ``ablate``, ``growth``, ``train``) holds its parser's
help (``PARSER``), its options (``add_arguments``) and ``run(args, timer)``,
which does the work with the library's functions (imported inside, so that
``fishnb --help`` is quick).  Options that set a field of an options
dataclass are made from that field (:mod:`fishnb.cli.fields`), so the
default is the dataclass's.  :mod:`fishnb.cli.app` assembles the parser;
its ``main`` prints the message of bad input
(:class:`fishnb.errors.FishnbInputError`) without a traceback and returns 2,
as it does for an option that argparse refuses (every numeric option has a
range, :func:`fishnb.validate.number`).  Every output is claimed first
(:mod:`fishnb.cli.common`).  ``--timings`` on any subcommand prints how long
each stage took (``--timings-json FILE`` writes it).
"""

from fishnb.cli.app import build_parser, main

__all__ = ["build_parser", "main"]
