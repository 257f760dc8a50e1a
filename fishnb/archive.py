"""A lab's archive of recordings measured into one table, in chunks, in this process or on a Dask cluster.

Layout of an archive (README, "Recordings and archives")::

    ARCHIVE/recordings.csv        optional: folder,tank,session[,offset_frames] (folder relative to ARCHIVE)
    ARCHIVE/TANK/SESSION[_NAME]/  without recordings.csv: SESSION is an ISO date; _NAME tells recordings of a day apart
        left.mp4 + right.mp4      two cameras (any of VIDEO_SUFFIXES), or
        stereo.mp4                one side-by-side video, or
        left/ + right/            image pairs (or images/left + images/right)
        rig.json                  here, or in TANK/, or in ARCHIVE/ (the nearest one counts)

The unit of work is a :class:`Chunk`: up to ``chunk_frames`` sampled pairs
of one recording.  Each chunk's rows are written atomically to
``OUT/chunks/NAME-KEY.parquet``, ``KEY`` a hash of everything the rows
depend on (the pairs' files and frames, the rig, the settings): a rerun
skips the chunks whose file is there and measures only the others, and a
worker killed mid-chunk leaves nothing behind but that chunk, which the
scheduler runs again.  At the end the chunks are gathered, in the archive's
order, into the Parquet dataset ``OUT/measurements/`` partitioned by tank
and session (and ``OUT/measurements.csv`` on request).

:func:`measure_archive` takes ``client``: ``None`` measures here, or a
``distributed.Client`` (:func:`local_cluster` starts one) spreads chunks
over its workers; each worker process loads the networks once.
"""

import contextlib
import csv
import hashlib
import json
import os
import shutil
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from fishnb import output
from fishnb.errors import FishnbInputError
from fishnb.stereo.config import PipelineConfig
from fishnb.stereo.run import StereoPair, find_pairs, measure_pairs, model_files
from fishnb.validate import parse_timestamp
from fishnb.video import THREADS_VARIABLE, VIDEO_SUFFIXES, open_recording

CHUNK_FRAMES = 32
PARTITIONS = ("tank", "session")
# Worker processes are the parallelism: one thread each for XLA, OpenMP, video decoding and (through the detector spec) onnxruntime.
WORKER_ENV = {"XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1", "OMP_NUM_THREADS": "1", THREADS_VARIABLE: "1"}


@dataclass(frozen=True)
class RecordingEntry:
    """One recording of an archive: where it is, its tank, session and clip (its place among the tank's recordings of that session)."""

    name: str
    folder: Path
    tank: str
    session: str
    clip: int
    rig: Path
    offset_frames: int | None = None


@dataclass(frozen=True)
class Chunk:
    """Up to ``CHUNK_FRAMES`` pairs of one recording, with the key of everything their rows depend on."""

    recording: str
    tank: str
    index: int
    rig: Path
    pairs: tuple
    key: str

    @property
    def file(self) -> str:
        return f"{self.recording.replace('/', '_')}-{self.index:05d}-{self.key[:16]}.parquet"


def _nearest_rig(root: Path, folder: Path) -> Path:
    for place in (folder, *folder.parents):
        if (place / "rig.json").is_file():
            return place / "rig.json"
        if place == root:
            break
    raise FishnbInputError(f"{folder}: no rig.json here, in its tank folder or in {root}; put the rig the recording was calibrated with there")


def _session_of(text: str, where: str) -> str:
    try:
        parse_timestamp(text)
    except ValueError as err:
        raise FishnbInputError(f"{where}: {err}; name session folders YYYY-MM-DD[_NAME] or list them in recordings.csv") from None
    return text


def find_recordings(root) -> list[RecordingEntry]:
    """The recordings of an archive (layout in the module docstring), in order of tank, session and name."""
    root = Path(root)
    if not root.is_dir():
        raise FishnbInputError(f"{root}: no such archive folder")
    listed = root / "recordings.csv"
    rows = _listed(root, listed) if listed.is_file() else _by_folders(root)
    if not rows:
        raise FishnbInputError(f"{root}: no recordings (expected TANK/YYYY-MM-DD/ folders or a recordings.csv)")
    rows.sort(key=lambda row: (row[1], row[2], str(row[0])))
    entries, clips = [], {}
    for folder, tank, session, offset in rows:
        clip = clips.get((tank, session), 0)
        clips[(tank, session)] = clip + 1
        entries.append(RecordingEntry(folder.relative_to(root).as_posix(), folder, tank, session, clip, _nearest_rig(root, folder), offset))
    return entries


def _by_folders(root: Path) -> list:
    rows = []
    for tank in sorted(p for p in root.iterdir() if p.is_dir() and not output.is_bookkeeping(p)):
        for folder in sorted(p for p in tank.iterdir() if p.is_dir()):
            rows.append((folder, tank.name, _session_of(folder.name.split("_")[0], str(folder)), None))
    return rows


def _listed(root: Path, path: Path) -> list:
    rows = []
    with path.open(newline="") as handle:
        for line, row in enumerate(csv.DictReader(handle), start=2):
            where = f"{path}, line {line}"
            try:
                folder, tank, session = root / row["folder"], row["tank"].strip(), row["session"].strip()
                offset = int(row["offset_frames"]) if (row.get("offset_frames") or "").strip() else None
            except (KeyError, TypeError, AttributeError):
                raise FishnbInputError(f"{where}: needs the columns folder,tank,session (offset_frames optional)") from None
            except ValueError:
                raise FishnbInputError(f"{where}: offset_frames must be a whole number, not {row['offset_frames']!r}") from None
            if not folder.is_dir() or not tank:
                raise FishnbInputError(f"{where}: {folder} is not a folder, or the tank is empty; fix the row")
            rows.append((folder, tank, _session_of(session, where), offset))
    return rows


def _videos(folder: Path) -> dict:
    return {p.stem: p for p in sorted(folder.iterdir()) if p.suffix.lower() in VIDEO_SUFFIXES}


def recording_pairs(entry: RecordingEntry, rig, every_s: float | None, offset_frames: int | None = None) -> tuple[list[StereoPair], str]:
    """The sampled pairs of one recording, with a line saying what it is (and the camera offset of videos)."""
    videos = _videos(entry.folder)
    offset = entry.offset_frames if entry.offset_frames is not None else offset_frames
    if "left" in videos and "right" in videos:
        recording = open_recording(videos["left"], videos["right"], rig, offset, entry.name, entry.session, float(entry.clip))
        how = "estimated" if np.isfinite(recording.offset_score) else "given"
        line = f"{entry.name}: videos, {recording.fps:g} fps, offset {recording.offset_frames} frames ({how})"
        return recording.pairs(every_s), line
    if "stereo" in videos:
        recording = open_recording(videos["stereo"], None, rig, name=entry.name, session=entry.session, clip=float(entry.clip))
        return recording.pairs(every_s), f"{entry.name}: side-by-side video, {recording.fps:g} fps"
    # The archive's folders (or recordings.csv) say which session a recording belongs to, whatever a meta.json inside says.
    pairs = [replace(pair, name=f"{entry.name}/{pair.name}", session=entry.session, clip=float(entry.clip)) for pair in find_pairs(entry.folder)]
    return pairs, f"{entry.name}: {len(pairs)} image pairs"


def chunk_key(settings: dict, rig_json: dict, tank: str, pairs) -> str:
    identity = {"settings": settings, "rig": rig_json, "tank": tank, "pairs": [[p.name, p.identity()] for p in pairs]}
    return hashlib.sha256(json.dumps(identity, sort_keys=True, default=str).encode()).hexdigest()


def plan_recording(entry: RecordingEntry, settings: dict, chunk_frames: int = CHUNK_FRAMES) -> tuple[str, list[Chunk], str]:
    """The recording's name, its chunks and a line on it (it is opened and checked, a video offset estimated, here: on a worker when on a cluster)."""
    from fishnb.formats.detect import load_calibration
    from fishnb.rig import rig_to_dict

    rig = load_calibration(entry.rig, dlt=False)
    pairs, line = recording_pairs(entry, rig, settings.get("every_s"), settings.get("offset_frames"))
    rig_json = rig_to_dict(rig)
    chunks = []
    for index, start in enumerate(range(0, len(pairs), chunk_frames)):
        part = tuple(pairs[start:start + chunk_frames])
        chunks.append(Chunk(entry.name, entry.tank, index, entry.rig, part, chunk_key(settings, rig_json, entry.tank, part)))
    return entry.name, chunks, line


_MODELS: dict = {}


def _models(detector: dict, rig_path: Path):
    """This process's detector (loaded once per spec) and rig."""
    from fishnb import compilation_cache
    from fishnb.formats.detect import load_calibration
    from fishnb.stereo.run import OnnxDetector

    key = json.dumps(detector, sort_keys=True, default=str)
    if key not in _MODELS:
        compilation_cache.enable()  # a worker process loads the geometry compiled before, as the command line does
        _MODELS[key] = OnnxDetector(**detector)
    rig_key = ("rig", str(rig_path), Path(rig_path).stat().st_mtime_ns)
    if rig_key not in _MODELS:
        _MODELS[rig_key] = load_calibration(rig_path, dlt=False)
    return _MODELS[key], _MODELS[rig_key]


def measure_chunk(chunk: Chunk, detector: dict, config: PipelineConfig, folder: Path, lanes: int | None = 1) -> tuple[str, int]:
    """Measure one chunk and write its rows atomically to ``folder / chunk.file``; returns the file name and the number of rows.

    ``lanes`` as in :func:`fishnb.stereo.measure_pairs`: one (this thread) on a cluster's workers, the detector's in a process of its own.
    """
    model, rig = _models(detector, chunk.rig)
    rows = measure_pairs(rig, list(chunk.pairs), model, None, config, progress=False, lanes=lanes)
    rows.insert(0, "tank", chunk.tank)
    rows.insert(1, "recording", chunk.recording)
    output.write_table(rows, Path(folder) / chunk.file)
    return chunk.file, len(rows)


@contextlib.contextmanager
def local_cluster(workers: int, dashboard_address: str = ":8787"):
    """A ``distributed.Client`` of a new local cluster: ``workers`` processes of one thread (and one thread per network) each."""
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=dashboard_address, env=WORKER_ENV) as cluster:
        with Client(cluster) as client:
            yield client


def _run(function, items, client, bar, **shared):
    """``function(item, **shared)`` for every item, here in order, or on the client's workers as they finish; yields the results."""
    if client is None:
        for item in items:
            yield function(item, **shared)
            bar.update(1)
        return
    from distributed import as_completed

    futures = client.map(function, items, pure=False, **shared)
    for future in as_completed(futures):
        yield future.result()
        bar.update(1)


def measure_archive(archive, out, detector: dict | None = None, config: PipelineConfig = PipelineConfig(), every_s: float | None = None,
                    offset_frames: int | None = None, chunk_frames: int = CHUNK_FRAMES, client=None, csv_table: bool = False,
                    progress: bool = True, provenance: output.Provenance | None = None, overwrite: bool = False, log=print) -> pd.DataFrame:
    """Measure every recording of ``archive`` into the folder ``out``; returns all rows, in the archive's order.

    ``detector``: the keyword arguments of :class:`fishnb.stereo.run.OnnxDetector`
    (default the shipped models; on a cluster give ``threads=1``).
    ``client``: a ``distributed.Client``, or ``None`` to measure in this
    process.  Chunks already in ``out/chunks`` from the same inputs and
    settings are reused, not measured again.  ``log`` receives one line per
    recording and the summary.
    """
    import importlib.util

    from tqdm.auto import tqdm

    if importlib.util.find_spec("pyarrow") is None:
        raise FishnbInputError("an archive's table is a Parquet dataset: pip install pyarrow (fishnb's extra: pip install -e '.[parquet]')")
    detector = dict(detector or {})
    files = model_files(detector.get("model_path"), detector.get("keypoint_model"))
    settings = {"pipeline": asdict(config), "every_s": every_s, "offset_frames": offset_frames,
                "detector": {k: v for k, v in detector.items() if k not in ("threads", "providers", "lanes")},
                "models": {name: output.fingerprint(path) for name, path in files.items()}}  # a chunk of other networks is measured again
    provenance = provenance or output.Provenance("fishnb.archive.measure_archive", settings)
    entries = find_recordings(archive)
    with output.claim(out, provenance, folder=True, overwrite=overwrite) as target:
        chunk_dir = target.path / "chunks"
        chunk_dir.mkdir(exist_ok=True)
        with tqdm(total=len(entries), desc="open recordings", unit="recording", disable=not progress) as bar:
            planned = {name: (chunks, line) for name, chunks, line in _run(plan_recording, entries, client, bar, settings=settings, chunk_frames=chunk_frames)}
        chunks = [chunk for entry in entries for chunk in planned[entry.name][0]]
        for entry in entries:
            log(planned[entry.name][1])
        todo = [chunk for chunk in chunks if not (chunk_dir / chunk.file).is_file()]
        target.plan([f"chunks/{chunk.file}" for chunk in chunks])
        log(f"{len(chunks)} chunk(s) of {sum(len(c.pairs) for c in chunks)} pairs; {len(chunks) - len(todo)} done before, {len(todo)} to measure")
        with tqdm(total=len(chunks), initial=len(chunks) - len(todo), desc="measure", unit="chunk", disable=not progress) as bar:
            for name, _ in _run(measure_chunk, todo, client, bar, detector=detector, config=config, folder=chunk_dir, lanes=1 if client else None):
                target.add(chunk_dir / name)
        for torn in chunk_dir.glob(f".*{output.TEMP_MARK}*"):  # left by a worker killed while writing; its chunk was written again
            torn.unlink(missing_ok=True)
        rows = _gather(chunk_dir, chunks)
        write_dataset(rows, target, "measurements")
        if csv_table:
            output.write_table(rows, target.path / "measurements.csv")
    return rows


def _gather(chunk_dir: Path, chunks: list[Chunk]) -> pd.DataFrame:
    tables = [pd.read_parquet(chunk_dir / chunk.file) for chunk in chunks]
    tables = [table for table in tables if len(table)]
    return pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=["tank", "recording", "pair", "session"])


def write_dataset(rows: pd.DataFrame, target: output.Output, name: str) -> Path:
    """``rows`` as the Parquet dataset ``target/name/tank=.../session=.../*.parquet``, replacing the folder at once when complete."""
    final = target.path / name
    temp = target.path / f".{name}{output.TEMP_MARK}"
    shutil.rmtree(temp, ignore_errors=True)
    if len(rows):
        rows.to_parquet(temp, partition_cols=list(PARTITIONS), index=False)
    else:
        temp.mkdir()
    old = target.path / f".{name}.old{output.TEMP_MARK}"
    if final.exists():
        os.replace(final, old)
    os.replace(temp, final)
    shutil.rmtree(old, ignore_errors=True)
    for path in final.rglob("*"):
        if path.is_file():
            target.add(path)
    return final


__all__ = ["CHUNK_FRAMES", "PARTITIONS", "Chunk", "RecordingEntry", "find_recordings", "local_cluster", "measure_archive", "measure_chunk",
           "plan_recording", "recording_pairs"]
