"""What made an output: its provenance (command, settings, input fingerprints) and the record that holds it.

A file output ``OUT`` has its record beside it, ``OUT.fishnb.json``; a folder
output has ``DIR/fishnb-output.json``, which also lists the files fishnb
wrote there.  Two records describe the same output when their
:func:`identity` is equal; :func:`changes` says in words how they differ.
"""

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from fishnb.errors import FishnbInputError

RECORD_SUFFIX = ".fishnb.json"
MANIFEST_NAME = "fishnb-output.json"
FORMAT_VERSION = 1
TEMP_MARK = ".fishnb-tmp"
PARTIAL_MARK = ".fishnb-partial"
LOCK_SUFFIX = ".fishnb-lock"
_HASH_CHUNK = 1 << 20


@dataclass(frozen=True)
class Provenance:
    """What makes an output: the command, its settings and its inputs.

    ``inputs`` maps a name to a path or a list of paths; their contents are
    fingerprinted (:func:`fingerprint`) and checked against the output.
    ``reads`` are further paths the command reads whose contents are tracked
    elsewhere (the images of a resumable table); they are only checked
    against the output path.
    """

    command: str
    settings: dict = field(default_factory=dict)
    inputs: dict = field(default_factory=dict)
    reads: tuple = ()

    def paths(self) -> list[Path]:
        """Every path the command reads."""
        listed = [value if isinstance(value, (list, tuple)) else [value] for value in self.inputs.values()]
        return [Path(p) for group in listed for p in group] + [Path(p) for p in self.reads]

    def record(self) -> dict:
        """The JSON record of this provenance (fingerprints computed now)."""
        from fishnb import __version__

        inputs = {}
        for name, value in self.inputs.items():
            inputs[name] = [fingerprint(p) for p in value] if isinstance(value, (list, tuple)) else fingerprint(value)
        return {"fishnb_output": FORMAT_VERSION, "fishnb_version": __version__, "command": self.command,
                "settings": _jsonable(self.settings), "inputs": inputs}


def _jsonable(value):
    """``value`` as plain JSON types (paths and other objects as strings, tuples as lists)."""
    return json.loads(json.dumps(value, default=str))


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with Path(path).open("rb") as handle:
        while chunk := handle.read(_HASH_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def fingerprint(path) -> dict:
    """What identifies an input's content: a file's SHA-256, or a folder's listing (names, sizes, modification times).

    A folder's listing leaves out fishnb's bookkeeping (:func:`is_bookkeeping`)
    and the fishnb output folders inside it, so that writing an output into
    an input folder does not change that input.
    """
    path = Path(path)
    if path.is_file():
        return {"name": path.name, "id": file_sha256(path)}
    if not path.is_dir():
        return {"name": path.name, "id": "missing"}
    listing = []
    for item in sorted(path.rglob("*")):
        if item.is_file() and not is_bookkeeping(item) and not _in_output_folder(item, path):
            stat = item.stat()
            listing.append((str(item.relative_to(path)), stat.st_size, stat.st_mtime_ns))
    return {"name": path.name, "id": hashlib.sha256(json.dumps(listing).encode()).hexdigest()}


def is_bookkeeping(path: Path) -> bool:
    """True for a record, manifest, lock, temporary or partial file of fishnb, or a file output that has a record."""
    name = path.name
    marks = (TEMP_MARK, PARTIAL_MARK, LOCK_SUFFIX)
    return name.endswith(RECORD_SUFFIX) or name == MANIFEST_NAME or any(m in name for m in marks) or path.with_name(name + RECORD_SUFFIX).exists()


def _in_output_folder(item: Path, root: Path) -> bool:
    return any((folder / MANIFEST_NAME).is_file() for folder in item.parents if folder != root and folder.is_relative_to(root))


def identity(record: dict) -> str:
    inputs = {k: [f["id"] for f in v] if isinstance(v, list) else v["id"] for k, v in record.get("inputs", {}).items()}
    keys = (record.get("fishnb_version"), record.get("command"), record.get("settings"), inputs)
    return json.dumps(keys, sort_keys=True)


def _flat(settings, prefix: str = "") -> dict:
    """Nested settings as ``{"a.b": leaf}``, so that a difference names the field that differs."""
    if not isinstance(settings, dict) or not settings:
        return {prefix: settings} if prefix else {}
    return {key: value for name, item in settings.items() for key, value in _flat(item, f"{prefix}.{name}" if prefix else name).items()}


def _shown(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def changes(old: dict, new: dict) -> str:
    """In words, how the record ``old`` differs from ``new`` (the first few differences)."""
    found = []
    if old.get("command") != new.get("command"):
        found.append(f"by `{old.get('command')}`, not `{new.get('command')}`")
    if old.get("fishnb_version") != new.get("fishnb_version"):
        found.append(f"by fishnb {old.get('fishnb_version')}, not {new.get('fishnb_version')}")
    old_settings, new_settings = _flat(old.get("settings", {})), _flat(new.get("settings", {}))
    for key in sorted(set(old_settings) | set(new_settings)):
        if old_settings.get(key) != new_settings.get(key):
            found.append(f"{key} {_shown(old_settings.get(key))} -> {_shown(new_settings.get(key))}")
    old_inputs, new_inputs = old.get("inputs", {}), new.get("inputs", {})
    for key in sorted(set(old_inputs) | set(new_inputs)):
        if json.dumps(old_inputs.get(key), sort_keys=True) != json.dumps(new_inputs.get(key), sort_keys=True):
            found.append(f"input {key} changed")
    shown = "; ".join(found[:4]) + ("; ..." if len(found) > 4 else "")
    return f"with other settings or inputs ({shown})" if found else "by an interrupted run"


def refuse(path: Path, why: str) -> FishnbInputError:
    return FishnbInputError(f"{path}: {why}")


def record_path(path: Path, folder: bool) -> Path:
    """Where the record of an output lies: ``DIR/fishnb-output.json`` or ``OUT.fishnb.json``."""
    return path / MANIFEST_NAME if folder else path.with_name(path.name + RECORD_SUFFIX)


def read_record(path: Path, folder: bool) -> dict | None:
    where = record_path(path, folder)
    if not where.is_file():
        return None
    try:
        record = json.loads(where.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        record = None
    if not isinstance(record, dict) or record.get("fishnb_output") != FORMAT_VERSION:
        raise refuse(path, f"its record {where.name} is not one fishnb can read; delete the output and {where.name} yourself, or choose another output path")
    return record

