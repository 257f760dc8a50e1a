"""An archive of recordings: folders or recordings.csv, chunks written once, in-process = on Dask, a killed worker loses nothing."""

import os
import signal
import threading
import time

import pandas as pd
import pytest

from fishnb import archive
from fishnb.archive import find_recordings, local_cluster, measure_archive
from fishnb.cli import main
from tests.stereo_cases import small_dataset

TINY = ["--size", "816x684", "--fish", "20,30", "--frames", "6", "--offset-frames", "2", "--no-progress"]
SETTINGS = {"every_s": 0.5, "chunk_frames": 1, "progress": False}  # 2 pairs per video recording, one pair per chunk


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Three recordings over two sessions in two tanks: two pairs of videos and one folder of image pairs."""
    root = tmp_path_factory.mktemp("archive")
    (root / "tankA").mkdir()
    (root / "tankB").mkdir()
    for tank, session, seed in (("tankA", "2025-03-03", 1), ("tankA", "2025-03-17", 2)):
        assert main(["synth", "--video", "--out", str(root / tank / session), "--seed", str(seed), *TINY]) == 0
    small_dataset(root / "tankB" / "2025-03-17_morning", "noBG", seed=3, pairs=2)
    return root


@pytest.fixture(scope="module")
def in_process(recordings, tmp_path_factory):
    out = tmp_path_factory.mktemp("m") / "archive-out"
    return out, measure_archive(recordings, out, **SETTINGS)


def test_recordings_are_found_by_folder_names_or_listed(recordings, tmp_path):
    found = find_recordings(recordings)
    assert [(e.tank, e.session, e.clip) for e in found] == [("tankA", "2025-03-03", 0), ("tankA", "2025-03-17", 0), ("tankB", "2025-03-17", 0)]
    assert found[2].rig == recordings / "tankB" / "2025-03-17_morning" / "rig.json"
    listed = recordings / "recordings.csv"
    listed.write_text("folder,tank,session\ntankA/2025-03-03,north,2025-04-01\n")
    try:
        assert [(e.tank, e.session) for e in find_recordings(recordings)] == [("north", "2025-04-01")]
        listed.write_text("folder,tank,session\ntankA/2025-03-03,north,1 April\n")
        assert main(["measure", "--recordings", str(recordings), "--out", str(tmp_path / "o")]) == 2
    finally:
        listed.unlink()


def test_lanes_are_for_one_process_not_a_cluster(recordings, tmp_path, capsys):
    assert main(["measure", "--recordings", str(recordings), "--workers", "2", "--lanes", "2", "--out", str(tmp_path / "o")]) == 2
    assert "--lanes is for one process" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_the_archive_becomes_one_table_partitioned_by_tank_and_session(recordings, in_process):
    out, rows = in_process
    assert len(rows) and not rows["fish"].duplicated().any()
    assert set(zip(rows["tank"], rows["session"])) == {("tankA", "2025-03-03"), ("tankA", "2025-03-17"), ("tankB", "2025-03-17")}
    assert sorted(p.relative_to(out / "measurements").parts[:2] for p in (out / "measurements").rglob("*.parquet")) == sorted(
        (f"tank={t}", f"session={s}") for t, s in set(zip(rows["tank"], rows["session"])))
    dataset = pd.read_parquet(out / "measurements")
    assert len(dataset) == len(rows)
    assert len(list((out / "chunks").glob("*.parquet"))) == 6


def test_growth_reads_the_partitioned_table_per_tank(in_process, tmp_path):
    out, rows = in_process
    assert main(["growth", str(out / "measurements"), "--group", "tank", "--min-quality", "off", "--min-tracks", "1", "--bootstrap", "20",
                 "--fit-bootstrap", "0", "--out", str(tmp_path / "growth")]) == 0
    assert (tmp_path / "growth" / "sessions.csv").is_file()
    assert set(pd.read_csv(tmp_path / "growth" / "sessions.csv")["group"]) <= {"tankA", "tankB"}


def test_a_resumed_run_recomputes_nothing_and_only_missing_chunks(recordings, in_process, monkeypatch, tmp_path, capsys):
    _, rows = in_process
    copy = tmp_path / "copy"
    argv = ["measure", "--recordings", str(recordings), "--out", str(copy), "--every", "0.5", "--chunk-frames", "1", "--csv"]
    assert main(argv) == 0
    assert "0 done before, 6 to measure" in capsys.readouterr().out
    pd.testing.assert_frame_equal(pd.read_csv(copy / "measurements.csv"), pd.read_csv(_as_csv(rows, tmp_path)))
    chunks = sorted((copy / "chunks").glob("*.parquet"))
    measured = []
    real = archive.measure_chunk
    monkeypatch.setattr(archive, "measure_chunk", lambda chunk, **kw: measured.append(chunk.file) or real(chunk, **kw))
    assert main(argv) == 0 and measured == []
    assert "6 done before, 0 to measure" in capsys.readouterr().out
    chunks[3].unlink()
    assert main(argv) == 0 and measured == [chunks[3].name]
    pd.testing.assert_frame_equal(pd.read_csv(copy / "measurements.csv"), pd.read_csv(_as_csv(rows, tmp_path)))
    # Other settings make another table: refused unless --overwrite.
    assert main(["1.0" if arg == "0.5" else arg for arg in argv]) == 2
    assert "--overwrite" in capsys.readouterr().err


def _as_csv(rows, folder):
    rows.to_csv(folder / "expected.csv", index=False)
    return folder / "expected.csv"


@pytest.fixture(scope="module")
def client():
    """One local cluster of two workers for the module's Dask tests (starting one takes most of their time)."""
    with local_cluster(2, dashboard_address=":0") as client:
        yield client


@pytest.mark.slow
def test_two_dask_workers_give_the_in_process_rows(recordings, in_process, client, tmp_path):
    _, rows = in_process
    on_dask = measure_archive(recordings, tmp_path / "dask", {"threads": 1}, client=client, **SETTINGS)
    pd.testing.assert_frame_equal(on_dask, rows)


@pytest.mark.slow
def test_a_killed_worker_loses_only_its_chunk(recordings, in_process, client, tmp_path):
    _, rows = in_process
    out = tmp_path / "killed"
    pids = client.run(os.getpid)  # worker address -> process id
    result = {}
    run = threading.Thread(target=lambda: result.update(rows=measure_archive(recordings, out, {"threads": 1}, client=client, **SETTINGS)))
    run.start()
    deadline, busy = time.monotonic() + 300, []
    while not (busy and list((out / "chunks").glob("*.parquet"))) and time.monotonic() < deadline:  # a chunk written, or being written
        time.sleep(0.05)
        busy = [address for address, tasks in client.processing().items() if tasks]
    assert busy, "no chunk was being measured when the test meant to kill its worker"
    os.kill(pids[busy[0]], signal.SIGKILL)  # mid-chunk: that chunk's rows are not written, and it runs again (the nanny starts a new worker)
    run.join(300)
    assert not run.is_alive()
    killed = result["rows"]
    assert len(list((out / "chunks").glob("*.parquet"))) == 6  # and no torn file of the killed worker's
    pd.testing.assert_frame_equal(killed, rows)
