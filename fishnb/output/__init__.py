"""Every file fishnb writes: checked before the work, written atomically, owned, locked, resumable.

The rules (the README's "Output safety"):

- *checked first*: an output that is also an input, that exists and is not
  a regular file (for a folder output: not a folder), or whose folder is
  missing or cannot be written is refused before any work is done;
- *atomic*: each file is written to a temporary file beside it (same folder,
  same suffix) and renamed over the target when complete, so a kill or a
  full disk never leaves a torn file;
- *owned*: beside a file output ``OUT`` its record ``OUT.fishnb.json`` holds
  the command, settings and input fingerprints that made it; a folder output
  records the same and the files fishnb wrote in ``DIR/fishnb-output.json``.
  A file without such a record is never replaced, and ``--overwrite``
  deletes only recorded files;
- *same or other*: an output of the same command, settings and inputs is
  resumed (:class:`ResumableTable`) or made again; anything else needs
  ``--overwrite``;
- *locked*: ``.OUT.fishnb-lock`` beside the output makes a second run on it
  refuse while the first one runs.

One module per part: :mod:`~fishnb.output.records` (provenance and
records), :mod:`~fishnb.output.files` (atomic writes),
:mod:`~fishnb.output.claims` (:func:`claim` applies the rules to one
output) and :mod:`~fishnb.output.tables` (resumable tables).  The
``write_*`` helpers write files; inside a claimed output they are checked
and recorded by its claim, elsewhere (a notebook) they are only atomic.
"""

from fishnb.output.claims import Output, claim
from fishnb.output.files import atomic_path, save_figure, write_error, write_json, write_table, write_text
from fishnb.output.records import MANIFEST_NAME, RECORD_SUFFIX, TEMP_MARK, Provenance, file_sha256, fingerprint, is_bookkeeping
from fishnb.output.tables import ResumableTable, open_table, stat_fingerprint

__all__ = [
    "MANIFEST_NAME", "RECORD_SUFFIX", "TEMP_MARK", "Output", "Provenance", "ResumableTable", "atomic_path", "claim", "file_sha256",
    "fingerprint", "is_bookkeeping", "open_table", "save_figure", "stat_fingerprint", "write_error", "write_json", "write_table", "write_text",
]
