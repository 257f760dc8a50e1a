"""Archives on Dask: stereo pairs per second of ``fishnb measure --recordings`` on 1 and on 2 local workers, against the in-process default.

A synthetic archive (recordings of the synthetic aquarium, 816x684 px,
chunks of 4 pairs) is measured three ways, each after a warm-up on a small
recording on the same process(es), so that loading the networks and
compiling the geometry stay out of the rate: in this process with onnxruntime's default threads
(``archive_inprocess_pairs_per_s``), and on a local cluster of 1 and of 2
worker processes with one thread each for onnxruntime, XLA and OpenMP
(``dask_pairs_per_s_1_worker``, ``dask_pairs_per_s_2_workers``), so the
ratio ``dask_speedup_2_workers`` compares workers, not threads.
``dask_worker_peak_rss_mb`` is the largest peak resident memory of a worker
process.  ``archive_worker_hours`` is the cost model of the README: 20 tanks
x 52 weekly sessions x 5 min at 4 fps, measured at the 1-worker rate.
"""

import os
import resource
import tempfile
import time
from pathlib import Path

from fishnb.archive import local_cluster, measure_archive
from fishnb.cli import main

ARCHIVE_PAIRS = 20 * 52 * 5 * 60 * 4  # tanks x weeks x seconds x fps


def _archive(root: Path, recordings: int, frames: int) -> Path:
    for index in range(recordings):
        out = root / f"tank{index % 2}" / f"2025-03-{3 + 7 * (index // 2):02d}"
        out.parent.mkdir(parents=True, exist_ok=True)
        assert main(["synth", "--video", "--out", str(out), "--seed", str(index), "--size", "816x684", "--frames", str(frames),
                     "--offset-frames", "1", "--fish", "10,20", "--no-progress"]) == 0
    return root


def _warm_up(warm: Path, work: Path, detector: dict) -> None:
    """Measure ``warm`` here: the networks loaded, the geometry compiled (on a cluster, :meth:`Client.run` calls it on every worker)."""
    measure_archive(warm, work / f"warm-{os.getpid()}", detector, chunk_frames=1, progress=False, log=lambda line: None)


def _rate(root: Path, warm: Path, work: Path, detector: dict, client) -> tuple[float, int]:
    """Seconds to measure ``root`` (chunks of 4 pairs) after a warm-up on ``warm`` in every process that measures."""
    work.mkdir()
    if client is None:
        _warm_up(warm, work, detector)
    else:
        client.run(_warm_up, warm, work, detector)
    start = time.perf_counter()
    rows = measure_archive(root, work / "timed", detector, client=client, chunk_frames=4, progress=False, log=lambda line: None)
    return time.perf_counter() - start, len(rows)


def _worker_peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run(quick: bool = False) -> dict:
    recordings, frames = (2, 5) if quick else (4, 9)
    pairs = recordings * (frames - 1)  # offset 1: every left frame but the last has a partner
    results = {"archive_pairs": pairs}
    with tempfile.TemporaryDirectory(prefix="fishnb-bench-archive-") as tmp:
        root = _archive(Path(tmp) / "archive", recordings, frames)
        warm = _archive(Path(tmp) / "warm", 1, 5)
        seconds, rows = _rate(root, warm, Path(tmp) / "inprocess", {}, None)
        results["archive_inprocess_pairs_per_s"] = round(pairs / seconds, 3)
        peaks = []
        for workers in (1, 2):
            with local_cluster(workers, dashboard_address=":0") as client:
                seconds, dask_rows = _rate(root, warm, Path(tmp) / f"dask{workers}", {"threads": 1}, client)
                peaks += list(client.run(_worker_peak_mb).values())
            assert dask_rows == rows
            key = "dask_pairs_per_s_1_worker" if workers == 1 else "dask_pairs_per_s_2_workers"
            results[key] = round(pairs / seconds, 3)
    results["dask_speedup_2_workers"] = round(results["dask_pairs_per_s_2_workers"] / results["dask_pairs_per_s_1_worker"], 3)
    results["dask_worker_peak_rss_mb"] = round(max(peaks), 1)
    results["archive_worker_hours"] = round(ARCHIVE_PAIRS / results["dask_pairs_per_s_1_worker"] / 3600, 1)
    return results
