"""Command-line options made from the fields of an options dataclass.

The dataclass (``PipelineConfig``, ``SynthOptions``, ``TrainSettings``, the
growth and calibration options) holds each default; a :class:`Flag` per
field says how the field is written on the command line: its name, the
value type that checks its range, and the help.  :func:`add_fields`
declares the flags and :func:`field_values` reads them back as the fields'
values, so that a default is typed once, in the dataclass.
"""

import argparse
import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

_ALWAYS_ON = object()  # the ``off`` of a field that cannot be switched off


@dataclasses.dataclass(frozen=True)
class Flag:
    """How one field of an options dataclass is given on the command line.

    ``name``: the option without ``--`` (default: the field's name with
    dashes).  A bool field is a switch: ``--NAME`` sets it when it defaults
    to False, ``--no-NAME`` clears it when it defaults to True.  ``off``: the
    value that sets the field to None (``0`` or ``"off"``, for a filter that
    can be switched off).  A tuple default is shown, and parsed by ``type``,
    as its command-line text ``A,B``.
    """

    help: str
    type: Callable[[str], Any] | None = None
    name: str | None = None
    metavar: str | None = None
    choices: Sequence | None = None
    off: Any = _ALWAYS_ON

    def option(self, field: str, default) -> str:
        name = self.name or field.replace("_", "-")
        return f"--no-{name}" if default is True else f"--{name}"


def _default(options_type, field: str):
    spec = {f.name: f for f in dataclasses.fields(options_type)}[field]
    return spec.default if spec.default is not dataclasses.MISSING else spec.default_factory()


def add_fields(parser: argparse.ArgumentParser, options_type, flags: Mapping[str, Flag]) -> None:
    """Declare the flag of each field named in ``flags``, in that order, with the field's default."""
    for field, flag in flags.items():
        default = _default(options_type, field)
        if isinstance(default, bool):
            parser.add_argument(flag.option(field, default), action="store_true", help=flag.help)
            continue
        shown = ",".join(map(str, default)) if isinstance(default, tuple) else default
        parser.add_argument(flag.option(field, default), type=flag.type, default=shown, metavar=flag.metavar, choices=flag.choices, help=flag.help)


def field_values(args: argparse.Namespace, options_type, *flags: Mapping[str, Flag]) -> dict:
    """The values of the fields that ``flags`` declared, from parsed ``args``: keyword arguments of ``options_type``."""
    values = {}
    for field, flag in (item for mapping in flags for item in mapping.items()):
        default = _default(options_type, field)
        value = getattr(args, flag.option(field, default).removeprefix("--").replace("-", "_"))
        if default is True:
            value = not value
        values[field] = None if flag.off is not _ALWAYS_ON and value == flag.off else value
    return values
