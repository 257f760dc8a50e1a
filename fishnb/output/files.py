"""Writing files atomically: a temporary file beside the target, renamed over it when complete.

Renaming within one folder is atomic, so a kill or a full disk leaves the
target as it was or complete, never torn.  While an output is claimed
(:func:`fishnb.output.claims.claim`), the claims that hold a path check it
before it is written and record it after.
"""

import contextlib
import errno
import json
import os
import secrets
import threading
from pathlib import Path

from fishnb.errors import FishnbInputError
from fishnb.output.records import TEMP_MARK

_claims: list = []  # the outputs claimed now, innermost last
_claims_lock = threading.Lock()


def register(claim, active: bool) -> None:
    """Add (``active``) or remove a claim from those that check and record the files written."""
    with _claims_lock:
        if active:
            _claims.append(claim)
        else:
            _claims.remove(claim)


def owners(path: Path) -> list:
    """The claims whose output holds ``path``."""
    with _claims_lock:
        return [claim for claim in _claims if claim.contains(path)]


def write_error(path: Path, err: OSError) -> FishnbInputError:
    """A one-line error for a failed write: the file, the system's reason and what to do."""
    fixes = {errno.ENOSPC: "free some space", errno.EDQUOT: "free some space", errno.EROFS: "choose a place you may write",
             errno.EACCES: "choose a place you may write", errno.EPERM: "choose a place you may write",
             errno.ENOENT: "create its folder first", errno.EISDIR: "give a file name, not a folder"}
    fix = fixes.get(err.errno, "choose another output path")
    return FishnbInputError(f"{path}: cannot write it ({err.strerror or err}); nothing there was replaced: {fix}")


@contextlib.contextmanager
def atomic_path(path):
    """A temporary path beside ``path`` (same folder and suffix) to write to; it replaces ``path`` when the block ends.

    Renaming within one folder is atomic, so ``path`` is either the old file
    or the complete new one.  An error inside the block leaves ``path``
    untouched; a write error (full disk, read-only place) becomes a one-line
    :class:`FishnbInputError`.  The claims holding ``path`` check it before
    and record it after.
    """
    with replace_atomically(Path(path), owners(Path(path))) as temp:
        yield temp


@contextlib.contextmanager
def replace_atomically(path: Path, owners: list):
    """:func:`atomic_path` with the claims that check and record ``path`` given (a claim's own record is written without itself)."""
    for owner in owners:
        owner.check_target(path)
    temp = path.with_name(f".{path.name}.{secrets.token_hex(4)}{TEMP_MARK}{path.suffix}")
    try:
        yield temp
        os.replace(temp, path)
    except OSError as err:
        raise write_error(path, err) from None
    finally:
        with contextlib.suppress(OSError):
            temp.unlink()
    for owner in owners:
        owner.add(path)


def write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as temp:
        temp.write_text(text)
    return Path(path)


def write_json(path, data, indent: int = 2) -> Path:
    """Write ``data`` as indented JSON, atomically."""
    return write_text(path, json.dumps(data, indent=indent) + "\n")


def write_table(table, path, **options) -> Path:
    """Write a DataFrame atomically: Parquet when the name ends in ``.parquet``, else CSV (``index=False`` unless given)."""
    options.setdefault("index", False)
    with atomic_path(path) as temp:
        if Path(path).suffix == ".parquet":
            table.to_parquet(temp, **options)
        else:
            table.to_csv(temp, **options)
    return Path(path)


def save_figure(figure, path, **options) -> Path:
    """Save a matplotlib figure atomically (format from the suffix)."""
    with atomic_path(path) as temp:
        figure.savefig(temp, **options)
    return Path(path)

