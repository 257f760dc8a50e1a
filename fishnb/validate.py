"""Checks at fishnb's edges: option values, dates, image files and sets of inputs.

Each check refuses nonsense with a message that names the value (or the
file) and what would be accepted: :func:`number` builds the ``type=`` of a
numeric command-line option, :func:`parse_timestamp` reads session dates
strictly, :func:`read_image` decodes an image completely or not at all, and
:func:`check_distinct` catches an input given twice.  Rig files are checked
where they are loaded (:mod:`fishnb.rig`).
"""

import argparse
import contextlib
import math
import os
import re
import sys
import tempfile
import threading
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from fishnb.errors import FishnbInputError

# ---------------------------------------------------------------- numbers


def _interval(low, high, low_open: bool, high_open: bool) -> str:
    def shown(value):
        return str(value) if isinstance(value, int) else f"{value:g}"

    if high is None:
        return f"{'>' if low_open else '>='} {shown(low)}"
    if low is None:
        return f"{'<' if high_open else '<='} {shown(high)}"
    return f"{'(' if low_open else '['}{shown(low)}, {shown(high)}{')' if high_open else ']'}"


def number(low=None, high=None, integer: bool = False, low_open: bool = False, high_open: bool = False):
    """An argparse ``type`` that reads a finite number (an integer when ``integer``) within ``low .. high``.

    ``low_open``/``high_open`` exclude that end.  NaN, infinities, text and
    out-of-range values are refused with the accepted range, so that
    ``--batch 0``, ``--conf 2`` or ``--fps nan`` never reach the work.
    """
    kind = "a whole number" if integer else "a number"
    accepted = f"{kind} {_interval(low, high, low_open, high_open)}"

    def parse(text: str):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {accepted}, not {text!r}") from None
        too_low = low is not None and (value <= low if low_open else value < low)
        too_high = high is not None and (value >= high if high_open else value > high)
        if not math.isfinite(value) or too_low or too_high:
            raise argparse.ArgumentTypeError(f"expected {accepted}, not {text!r}")
        return value

    return parse


# ---------------------------------------------------------------- dates

_DATE = r"\d{4}-\d{2}-\d{2}"
_TIMESTAMP = re.compile(rf"{_DATE}(T\d{{2}}:\d{{2}}(:\d{{2}}(\.\d{{1,6}})?)?(Z|[+-]\d{{2}}:\d{{2}})?)?")


def parse_timestamp(text: str) -> datetime:
    """A session date ``YYYY-MM-DD`` or date-time ``YYYY-MM-DDTHH:MM[:SS[.ffffff]][Z|+HH:MM]``, strictly.

    A time with a zone is converted to UTC, so one instant written in two
    zones is one time; a time without a zone, and a date (its midnight),
    are taken as they are.  Returns a naive :class:`datetime`; raises
    ``ValueError`` for anything else (``2025-3-3``, ``2025-02-30``, ``03/03/2025``).
    """
    if not _TIMESTAMP.fullmatch(text):
        raise ValueError(f"{text!r} is not an ISO date (YYYY-MM-DD) or date-time (YYYY-MM-DDTHH:MM:SS, optionally with Z or +HH:MM)")
    try:
        moment = datetime.fromisoformat(text)
    except ValueError as err:
        raise ValueError(f"{text!r} is not a date that exists ({err})") from None
    return moment.astimezone(timezone.utc).replace(tzinfo=None) if moment.tzinfo else moment


def iso_date(text: str) -> str:
    """An argparse ``type``: a calendar date ``YYYY-MM-DD`` that exists."""
    try:
        if not re.fullmatch(_DATE, text):
            raise ValueError
        parse_timestamp(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an ISO date YYYY-MM-DD that exists, not {text!r}") from None
    return text


def iso_timestamp(text: str) -> str:
    """An argparse ``type``: a session date or date-time as :func:`parse_timestamp` reads it."""
    try:
        parse_timestamp(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    return text


# ---------------------------------------------------------------- images

# What libjpeg and libpng print when a file is damaged; OpenCV may still return (part of) a picture.
_DAMAGE = ("Premature end of JPEG file", "Corrupt JPEG data", "Invalid JPEG file structure", "Bogus ", "libpng error", "JPEG datastream")
_stderr_lock = threading.Lock()


@contextlib.contextmanager
def _native_messages():
    """Collect what native code writes to the process's standard error (file descriptor 2) during the block.

    libjpeg reports a damaged file there and goes on decoding.  Text that
    other threads write meanwhile is passed on afterwards.
    """
    with _stderr_lock, tempfile.TemporaryFile() as sink:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(sink.fileno(), 2)
        lines: list[str] = []
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines += sink.read().decode("utf-8", errors="replace").splitlines()
            passed = [line for line in lines if not line.startswith(_DAMAGE)]
            if passed:
                print("\n".join(passed), file=sys.stderr)


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")  # the image files fishnb reads from a folder


def image_files(folder) -> list[Path]:
    """The image files (:data:`IMAGE_SUFFIXES`, any case) directly in ``folder``, sorted."""
    return sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def image_size(path) -> tuple[int, int]:
    """``(width, height)`` of an image file (greyscale or colour, any depth) as :func:`read_image` decodes it."""
    import cv2

    # Not IMREAD_UNCHANGED: it ignores a JPEG's EXIF orientation, which every other decoding here applies.  The image
    # turned upright is what annotation tools show (browsers, so CVAT, Label Studio and DIVE, turn it) and label in
    # pixels, so sizes and decoded images both follow the orientation.
    image = read_image(path, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR)
    return image.shape[1], image.shape[0]


def read_image(path, flags=None) -> np.ndarray:
    """Decode an image file completely, or refuse it: a truncated or damaged PNG/JPEG is an error, not a partial picture.

    ``flags`` are OpenCV's (default ``IMREAD_COLOR``: BGR, 8 bit).
    """
    import cv2

    path = Path(path)
    try:
        data = np.fromfile(path, np.uint8)
    except OSError as err:
        raise FishnbInputError(f"{path}: cannot read the image ({err.strerror or err})") from None
    with _native_messages() as messages:
        image = cv2.imdecode(data, cv2.IMREAD_COLOR if flags is None else flags) if data.size else None
    damage = [line for line in messages if line.startswith(_DAMAGE)]
    if image is None or damage:
        why = f"damaged or truncated ({damage[0].strip()})" if damage else "not a readable image (corrupt, empty, or not PNG/JPEG/TIFF/BMP)"
        raise FishnbInputError(f"{path}: {why}; use the original file")
    return image


# ---------------------------------------------------------------- sets of inputs


def check_distinct(paths, what: str) -> None:
    """Refuse the same file given twice (the same path, a link to it, or the same bytes): ``what`` names the inputs."""
    from fishnb.output import file_sha256

    seen: dict = {}
    for path in map(Path, paths):
        key = file_sha256(path) if path.is_file() else str(path.resolve())
        if key in seen:
            raise FishnbInputError(f"{path}: the same file as {seen[key]} (given twice as {what}); give each {what} once")
        seen[key] = path
