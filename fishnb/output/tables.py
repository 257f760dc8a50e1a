"""Resumable tables: a CSV that grows unit by unit (stereo pairs) and resumes where a run stopped."""

import contextlib
from pathlib import Path

from fishnb.output.claims import Output, claim
from fishnb.output.files import owners, write_error, write_table
from fishnb.output.records import PARTIAL_MARK, Provenance, refuse


def stat_fingerprint(*paths) -> list:
    """A cheap identity of files: resolved path, size and modification time of each."""
    return [[str(Path(p).resolve()), Path(p).stat().st_size, Path(p).stat().st_mtime_ns] for p in paths]


class ResumableTable:
    """A CSV table that grows unit by unit (stereo pairs) and resumes where a run stopped.

    The output's record lists each finished unit with its identity (its
    input files' :func:`stat_fingerprint` and metadata) and the table's size
    in bytes after it.  Opened again with the same provenance, the table is
    cut back to that size (a torn last row and the rows of an unfinished
    unit go) and finished units are skipped; a unit recorded with another
    identity, or one this run does not have, is refused with the fix.  A
    ``.parquet`` output grows as a hidden CSV beside it and is written at
    the end.  ``resume=False`` starts again from an empty table, and so
    does ``overwrite`` where the recorded units do not match.
    """

    def __init__(self, output: Output, units: dict, resume: bool = True, overwrite: bool = False):
        self.output, self.units = output, units
        self.csv = output.path if output.path.suffix != ".parquet" else output.path.with_name(f".{output.path.name}{PARTIAL_MARK}.csv")
        previous = (output.previous or {}) if resume else {}
        self.finished = _matching_units(output.path, previous.get("units", {}), units, overwrite)
        self.bytes = int(previous.get("bytes", 0)) if self.finished else 0
        for owner in owners(self.csv):
            if owner is not output:
                owner.check_target(self.csv)
                owner.add(self.csv)
        self._cut_back()
        output.record.update(table=self.csv.name if self.csv != output.path else None, units=self.finished, bytes=self.bytes)

    def _cut_back(self) -> None:
        size = self.csv.stat().st_size if self.csv.exists() else 0
        if size < self.bytes:
            raise refuse(self.output.path, f"is shorter than its record says ({size} < {self.bytes} bytes): it was changed outside fishnb; "
                                            "pass --overwrite to measure again, or choose another output path")
        try:
            if size > self.bytes or (self.bytes == 0 and self.csv.exists()):
                with self.csv.open("r+b") as handle:
                    handle.truncate(self.bytes)
        except OSError as err:
            raise write_error(self.csv, err) from None

    def done(self, name: str) -> bool:
        return name in self.finished

    def append(self, name: str, table) -> None:
        """Append one unit's rows, then record the unit as finished (the record is written before the table grows)."""
        if not self.bytes:
            self.output.save()
        try:
            with self.csv.open("a", newline="") as handle:
                table.to_csv(handle, header=self.bytes == 0, index=False)
            self.bytes = self.csv.stat().st_size
        except OSError as err:
            raise write_error(self.csv, err) from None
        self.finished[name] = self.units[name]
        self.output.record.update(units=self.finished, bytes=self.bytes)
        self.output.save()

    def rows(self):
        """Every row written so far (an empty table when none)."""
        import pandas as pd

        return pd.read_csv(self.csv, keep_default_na=True) if self.bytes else pd.DataFrame()

    def finish(self):
        """The complete table; a Parquet output is written now and its CSV removed.  Returns the rows."""
        rows = self.rows()
        if self.csv != self.output.path:
            write_table(rows, self.output.path)
            self.csv.unlink(missing_ok=True)
            self.output.record.update(units={}, bytes=0)
        return rows


def _matching_units(path: Path, recorded: dict, units: dict, overwrite: bool) -> dict:
    """The recorded units, if each is one of ``units`` with the same identity; else none (``overwrite``) or a refusal that says which is not."""
    if overwrite and any(units.get(name) != identity for name, identity in recorded.items()):
        return {}
    for name, identity in recorded.items():
        if name not in units:
            raise refuse(path, f"holds pair {name!r}, which this run does not measure (it was made from other inputs); "
                                "pass --overwrite to start again, or choose another output path")
        if units[name] != identity:
            raise refuse(path, f"holds pair {name!r} measured from other or changed images than this run's; "
                                "pass --overwrite to measure again, or choose another output path")
    return dict(recorded)


@contextlib.contextmanager
def open_table(path, provenance: Provenance, units: dict, overwrite: bool = False, resume: bool = True):
    """Claim ``path`` as a :class:`ResumableTable` of ``units`` (name -> identity); see :func:`claim`."""
    with claim(path, provenance, overwrite=overwrite) as output:
        yield ResumableTable(output, units, resume, overwrite)

