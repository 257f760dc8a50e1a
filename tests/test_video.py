"""Stereo video input: synthetic recordings with a known camera offset, checks at the edge, video = the same frames as image pairs."""

import json

import cv2
import numpy as np
import pandas as pd
import pytest

from fishnb.cli import main
from fishnb.formats.rig_file import load_rig
from fishnb.stereo.run import OnnxDetector, find_pairs, measure_pairs
from fishnb.synth.recording import write_video
from fishnb.video import best_lag, estimate_offset, open_recording

TINY = ["--size", "816x684", "--fish", "20,30", "--frames", "8", "--no-progress"]
LOCATION = ["session", "clip", "frame", "time_s", "pair"]


def synth_recording(folder, offset: int, seed: int, *extra) -> dict:
    assert main(["synth", "--video", "--out", str(folder), "--offset-frames", str(offset), "--seed", str(seed), *TINY, *extra]) == 0
    return json.loads((folder / "recording.json").read_text())


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    folder = tmp_path_factory.mktemp("recording")
    synth_recording(folder, 3, seed=5)
    return folder


@pytest.fixture(scope="module")
def early_left(tmp_path_factory):
    folder = tmp_path_factory.mktemp("early")
    synth_recording(folder, -2, seed=6)
    return folder


def test_best_lag_finds_a_known_shift_of_a_random_signal():
    energy = np.random.default_rng(0).random(60)
    for lag in (-7, 0, 4):
        right = np.roll(energy, lag)  # right[i + lag] = left[i]
        found, score = best_lag(energy[10:50], right[10:50], 8)
        assert found == lag and score > 0.7


@pytest.mark.parametrize("which, offset", [("recording", 3), ("early_left", -2)])
def test_the_estimated_offset_is_the_true_one(which, offset, request):
    folder = request.getfixturevalue(which)
    assert json.loads((folder / "recording.json").read_text())["offset_frames"] == offset
    found, score = estimate_offset(folder / "left.mkv", folder / "right.mkv", max_lag=6)
    assert found == offset and score > 0.5
    recording = open_recording(folder / "left.mkv", folder / "right.mkv", load_rig(folder / "rig.json"))
    assert recording.offset_frames == offset
    assert [(p.left_index, p.right_index) for p in recording.pairs()][:2] == [(max(0, -offset), max(0, -offset) + offset), (max(0, -offset) + 1, max(0, -offset) + 1 + offset)]


def test_video_measure_equals_the_same_frames_measured_as_image_pairs(recording, tmp_path, capsys):
    out = tmp_path / "video.csv"
    args = ["measure", "--rig", str(recording / "rig.json"), "--video-left", str(recording / "left.mkv"), "--video-right", str(recording / "right.mkv"),
            "--every", "0.5", "--session", "2025-03-03", "--out", str(out)]
    assert main(args) == 0
    assert "offset 3 frames (estimated" in capsys.readouterr().out
    video = pd.read_csv(out)
    # The same frames, decoded and written as a folder of image pairs.
    rig = load_rig(recording / "rig.json")
    pairs = open_recording(recording / "left.mkv", recording / "right.mkv", rig).pairs(every_s=0.5)
    assert [p.left_index for p in pairs] == [0, 2, 4]
    for side in ("left", "right"):
        (tmp_path / "frames" / side).mkdir(parents=True)
    for pair in pairs:
        for side, image in zip(("left", "right"), pair.read_images(rig)):
            cv2.imwrite(str(tmp_path / "frames" / side / f"{pair.name}.png"), image)
    images = measure_pairs(rig, find_pairs(tmp_path / "frames"), OnnxDetector(), tmp_path / "images.csv", progress=False)
    assert len(video) == len(images) > 0
    assert video["frame"].tolist() == [p.frame for p in pairs for _ in range((images["pair"] == p.name).sum())]
    assert np.allclose(video["time_s"], video["frame"] / 4.0)
    pd.testing.assert_frame_equal(video.drop(columns=LOCATION), images.drop(columns=LOCATION), check_dtype=False)
    # A rerun resumes: every frame is done.
    assert main(args) == 0
    assert pd.read_csv(out).equals(video)


def test_a_side_by_side_video_is_split_into_its_two_cameras(tmp_path):
    made = synth_recording(tmp_path / "sbs", 0, 7, "--side-by-side")
    assert made["side_by_side"] and (tmp_path / "sbs" / "stereo.mkv").is_file()
    rig = load_rig(tmp_path / "sbs" / "rig.json")
    recording = open_recording(tmp_path / "sbs" / "stereo.mkv", None, rig)
    left, right = recording.pairs()[0].read_images(rig)
    assert (left.shape[1], left.shape[0]) == tuple(rig.left.size) and (right.shape[1], right.shape[0]) == tuple(rig.right.size)
    assert not np.array_equal(left, right)
    out = tmp_path / "sbs.csv"
    assert main(["measure", "--rig", str(tmp_path / "sbs" / "rig.json"), "--video", str(tmp_path / "sbs" / "stereo.mkv"), "--side-by-side",
                 "--every", "2", "--out", str(out)]) == 0
    rows = pd.read_csv(out)
    assert len(rows) and set(rows["frame"]) == {0}  # one frame every 2 s of 8 frames at 4 fps


def _measure(recording, tmp_path, left, right, *extra):
    return main(["measure", "--rig", str(recording / "rig.json"), "--video-left", str(left), "--video-right", str(right),
                 "--out", str(tmp_path / "m.csv"), *extra])


def test_bad_videos_get_one_line_naming_the_file_and_the_fix(recording, tmp_path, capsys):
    left, right = recording / "left.mkv", recording / "right.mkv"
    assert _measure(recording, tmp_path, left, tmp_path / "missing.mkv") == 2
    assert "missing.mkv: no such video file" in capsys.readouterr().err
    junk = tmp_path / "junk.mkv"
    junk.write_bytes(b"not a video" * 100)
    assert _measure(recording, tmp_path, left, junk) == 2
    assert "junk.mkv: not a video OpenCV can decode" in capsys.readouterr().err
    frames = []
    capture = cv2.VideoCapture(str(right))
    while (read := capture.read())[0]:
        frames.append(read[1])
    write_video(tmp_path / "fast.mkv", frames, 8.0)
    assert _measure(recording, tmp_path, left, tmp_path / "fast.mkv") == 2
    assert "8 fps but the left video" in capsys.readouterr().err
    write_video(tmp_path / "short.mkv", frames[:2], 4.0)
    assert _measure(recording, tmp_path, left, tmp_path / "short.mkv", "--offset-frames", "0") == 2
    assert "not one recording" in capsys.readouterr().err
    write_video(tmp_path / "small.mkv", [cv2.resize(frame, (204, 172)) for frame in frames], 4.0)
    assert _measure(recording, tmp_path, left, tmp_path / "small.mkv") == 2
    assert "frames are 204x172 px but the rig's right camera is 816x684" in capsys.readouterr().err
    assert main(["measure", "--rig", str(recording / "rig.json"), "--video", str(left), "--out", str(tmp_path / "x.csv")]) == 2
    assert "--side-by-side" in capsys.readouterr().err
    assert not (tmp_path / "m.csv").exists()


def test_the_decoding_threads_follow_fishnb_video_threads(recording, monkeypatch):
    """An archive's Dask workers decode with one thread each (``WORKER_ENV``); unset, FFmpeg takes one per core."""
    from fishnb.archive import WORKER_ENV
    from fishnb.video import THREADS_VARIABLE, _capture

    monkeypatch.setenv(THREADS_VARIABLE, WORKER_ENV[THREADS_VARIABLE])
    capture = _capture(recording / "left.mkv")
    assert capture.isOpened() and capture.get(cv2.CAP_PROP_N_THREADS) == 1
    capture.release()
