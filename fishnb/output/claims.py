"""Claiming an output for one run: checked before the work, locked, settled with what is there, recorded.

:func:`claim` refuses an output that is also an input, that is not of its
kind (a file, a folder), or whose place cannot be written; takes the lock
``.NAME.fishnb-lock`` beside it; then keeps an output of the same
provenance, deletes (with ``overwrite``) only the recorded files of one of
other settings, and never replaces a file fishnb did not write.
"""

import contextlib
import fcntl
import json
import os
import secrets
import threading
import time
from pathlib import Path

from fishnb.errors import FishnbInputError
from fishnb.output.files import owners, register, replace_atomically
from fishnb.output.records import LOCK_SUFFIX, TEMP_MARK, Provenance, changes, identity, is_bookkeeping, read_record, record_path, refuse

SAVE_EVERY_S = 2.0  # a folder's manifest is rewritten at most this often while files are added


def same_file(a: Path, b: Path) -> bool:
    if a.resolve() == b.resolve():
        return True
    return a.exists() and b.exists() and os.path.samefile(a, b)


def inside(child: Path, parent: Path) -> bool:
    return child.resolve().is_relative_to(parent.resolve())


class Output:
    """One claimed output (a file or a folder): its new record and the files fishnb may replace there.

    ``owned`` holds the names (relative to a folder output) that fishnb
    wrote there or plans to write; a file of another name that exists is
    never replaced.  ``previous`` is the record found there, if it matched.
    """

    def __init__(self, path: Path, folder: bool, record: dict, inputs: list[Path], owned: set[str], previous: dict | None):
        self.path, self.folder, self.record, self.inputs = path, folder, record, inputs
        self.owned, self.previous = owned, previous
        self._saved_at = 0.0
        self._lock = threading.Lock()  # image writer threads add files while the main thread saves

    def contains(self, path: Path) -> bool:
        return inside(path, self.path) if self.folder else same_file(path, self.path)

    def _name(self, path: Path) -> str:
        return str(path.resolve().relative_to(self.path.resolve())) if self.folder else self.path.name

    def check_target(self, path: Path) -> None:
        """Refuse to write ``path`` when it is an input, or exists and fishnb did not write it."""
        if any(same_file(path, source) for source in self.inputs if source.exists()):
            raise refuse(path, "is also an input of this run; writing it would destroy that input: choose another output path")
        if self.folder and path.exists() and self._name(path) not in self.owned:
            raise refuse(path, "exists and fishnb did not write it; fishnb never replaces such a file: move it away or choose another output path")

    def plan(self, names) -> None:
        """Declare files about to be written (relative names): checked now, recorded as fishnb's before they exist."""
        for name in names:
            self.check_target(self.path / name)
        with self._lock:
            self.owned |= set(names)
        self.save()

    def add(self, path: Path) -> None:
        """Record a written file (a folder's manifest is saved now and then, and at the end)."""
        with self._lock:
            self.owned.add(self._name(path))
            due = self.folder and time.monotonic() - self._saved_at > SAVE_EVERY_S
        if due:
            self.save()

    def save(self, complete: bool = False) -> None:
        """Write the record (atomically), with the files of a folder output."""
        with self._lock:
            record = {**self.record, "complete": complete}
            if self.folder:
                record["files"] = sorted(self.owned)
            self._saved_at = time.monotonic()
        where = record_path(self.path, self.folder)
        with replace_atomically(where, [owner for owner in owners(where) if owner is not self]) as temp:
            temp.write_text(json.dumps(record, indent=2) + "\n")


def _check_place(path: Path, folder: bool) -> None:
    """The output's kind, its folder and that fishnb may write there; before any work."""
    if path.exists():
        if folder and not path.is_dir():
            raise refuse(path, "exists and is not a folder; give a folder name")
        if not folder and not path.is_file():
            raise refuse(path, "exists and is not a regular file (a folder or a device); give a file name")
    parent = path.parent
    if parent.exists() and not parent.is_dir():
        raise refuse(path, f"{parent} is a file, not a folder; choose another output path")
    if not parent.is_dir():
        raise refuse(path, f"the folder {parent} does not exist; create it first (mkdir -p {parent})")
    where = path if folder and path.is_dir() else parent
    probe = where / f".{path.name}.{secrets.token_hex(4)}{TEMP_MARK}"
    try:
        os.close(os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
        probe.unlink()
    except OSError as err:
        raise refuse(path, f"cannot write in {where} ({err.strerror or err}); choose a place you may write") from None


def _check_collisions(path: Path, folder: bool, inputs: list[Path]) -> None:
    for source in inputs:
        if same_file(path, source):
            raise refuse(path, "is also an input of this run; writing it would destroy that input: choose another output path")
        if not folder and source.is_dir() and inside(path, source) and path.exists() and not is_bookkeeping(path):
            raise refuse(path, f"is part of the input {source}; writing it would change that input: choose another output path")


@contextlib.contextmanager
def _locked(path: Path):
    """Hold ``.NAME.fishnb-lock`` beside ``path`` (``flock``); a second run on the same output refuses at once."""
    lock = path.with_name(f".{path.name}{LOCK_SUFFIX}")
    for _ in range(3):  # the previous holder may remove the file between our open and our lock
        descriptor = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(descriptor)
            raise refuse(path, f"another fishnb run is writing it now (lock {lock.name}); wait for it to end or choose another output path") from None
        if lock.exists() and os.stat(lock).st_ino == os.fstat(descriptor).st_ino:
            break
        os.close(descriptor)
    else:
        raise refuse(path, f"cannot take the lock {lock.name}; another fishnb run keeps replacing it")
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            lock.unlink()
        os.close(descriptor)


def _delete(path: Path, folder: bool, record: dict) -> None:
    """Remove an earlier output: only the files its record names (and folders they leave empty)."""
    doomed = _recorded_files(path, folder, record)
    for item in doomed:
        with contextlib.suppress(FileNotFoundError):
            item.unlink()
    for item in doomed:
        for parent in item.parents:
            if not folder or parent == path or not parent.is_relative_to(path):
                break
            with contextlib.suppress(OSError):
                parent.rmdir()
    record_path(path, folder).unlink(missing_ok=True)


def _recorded_files(path: Path, folder: bool, record: dict) -> list[Path]:
    if not folder:
        table = record.get("table")
        return [path] + ([path.with_name(table)] if table else [])
    return [path / name for name in record.get("files", []) if inside(path / name, path) and not same_file(path / name, path)]


def _sweep_temporaries(path: Path, folder: bool, names) -> None:
    """Temporary files that a killed run left beside the output's files ``names`` (they carry :data:`TEMP_MARK`)."""
    targets = [path / name for name in names] if folder else [path]
    for target in targets:
        for item in target.parent.glob(f".{target.name}.*{TEMP_MARK}*"):
            with contextlib.suppress(OSError):
                item.unlink()


def _settle(path: Path, folder: bool, previous: dict | None, record: dict, overwrite: bool, inputs: list[Path]) -> tuple[set, dict | None]:
    """Decide about an output already there: keep it (same provenance), delete it (``overwrite``) or refuse.

    Returns the names fishnb may replace and the matching earlier record.
    """
    there = path.exists() if folder else any(item.exists() for item in _recorded_files(path, folder, previous or {}))
    if not there:
        return set(), None
    if previous is None:
        if folder:  # a folder of other files: fishnb adds its own and replaces none
            return set(), None
        raise refuse(path, f"exists and fishnb did not write it (no {record_path(path, folder).name} beside it); "
                            "fishnb never replaces such a file: move it away or choose another output path")
    if identity(previous) == identity(record):
        return set(previous.get("files", [])), previous
    why = changes(previous, record)
    hit = [item for item in _recorded_files(path, folder, previous) if any(same_file(item, source) or inside(source, item) for source in inputs)]
    if hit:
        raise refuse(path, f"holds an output made {why}; replacing it would delete {hit[0]}, an input of this run: choose another output path")
    if not overwrite:
        raise refuse(path, f"exists, made {why}; pass --overwrite to replace it (fishnb deletes only the files it wrote) or choose another output path")
    _delete(path, folder, previous)
    return set(), None


@contextlib.contextmanager
def claim(path, provenance: Provenance, folder: bool = False, overwrite: bool = False):
    """Claim an output for one run: check it, lock it, settle what is there, and record what is written.

    ``folder``: the output is a folder of files (else one file).
    ``overwrite``: an output of other settings or inputs may be replaced
    (its recorded files are deleted first); without it such an output is
    refused.  Yields the :class:`Output`; its record is written when the
    block ends without error (a :class:`ResumableTable` writes it as it
    grows).
    """
    path = Path(path)
    _check_place(path, folder)
    inputs = provenance.paths()
    _check_collisions(path, folder, inputs)
    with _locked(path):
        record = provenance.record()
        owned, previous = _settle(path, folder, read_record(path, folder), record, overwrite, inputs)
        _sweep_temporaries(path, folder, owned)
        created = folder and not path.exists()
        if folder:
            path.mkdir(exist_ok=True)
        output = Output(path, folder, record, inputs, owned, previous)
        register(output, active=True)
        try:
            yield output
            output.save(complete=True)
        except BaseException:
            _abandon(output, created)
            raise
        finally:
            register(output, active=False)


def _abandon(output: Output, created: bool) -> None:
    """After an error: a folder that holds files of fishnb keeps a record of them; else its record, and the folder if this run made it, go."""
    if not output.folder:
        return
    if any((output.path / name).exists() for name in output.owned):
        with contextlib.suppress(FishnbInputError):
            output.save()
        return
    record_path(output.path, True).unlink(missing_ok=True)
    if created:
        with contextlib.suppress(OSError):
            output.path.rmdir()

