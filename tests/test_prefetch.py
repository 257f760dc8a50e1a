"""The pipelined ``measure_pairs`` (reader and measuring threads around the networks) gives the rows of the run in order."""

import shutil
import threading

import pandas as pd
import pytest

from fishnb.detect.oracle import OracleDetector
from fishnb.errors import FishnbInputError
from fishnb.evaluate import read_truth
from fishnb.formats.rig_file import load_rig
from fishnb.resources import SAMPLE
from fishnb.stereo.config import PipelineConfig
from fishnb.stereo.run import OnnxDetector, find_pairs, measure_pairs
from fishnb.timing import StageTimer


@pytest.fixture(scope="module")
def onnx_detector():
    return OnnxDetector()


@pytest.mark.parametrize("folder", ["noBG", "wBG"])
def test_prefetch_gives_the_rows_of_the_sequential_run_on_the_sample(onnx_detector, folder):
    rig, pairs = load_rig(SAMPLE / folder / "rig.json"), find_pairs(SAMPLE / folder)
    in_order = measure_pairs(rig, pairs, onnx_detector, progress=False, prefetch=0)
    timer = StageTimer()
    pipelined = measure_pairs(rig, pairs, onnx_detector, timer=timer, progress=False, prefetch=2, workers=2)
    assert len(in_order) > 0 and in_order["length_mm"].notna().any()
    pd.testing.assert_frame_equal(pipelined, in_order, check_exact=True)
    assert {"read", "preprocess", "network", "keypoints network", "match", "uncertainty"} <= set(timer.seconds)


def test_prefetch_with_template_refinement_matches_the_sequential_run():
    folder = SAMPLE / "sessions"
    rig, pairs = load_rig(folder / "rig.json"), find_pairs(folder)[:3]
    detector = OracleDetector(read_truth(folder / "truth.csv"), 1.5)
    config = PipelineConfig().with_components("Qu,Te,Di")
    in_order = measure_pairs(rig, pairs, detector, config=config, progress=False, prefetch=0)
    pipelined = measure_pairs(rig, pairs, detector, config=config, progress=False, prefetch=3, workers=2)
    assert in_order["n_refined"].sum() > 0
    pd.testing.assert_frame_equal(pipelined, in_order, check_exact=True)


@pytest.mark.parametrize("prefetch", [0, 2])
def test_an_unreadable_pair_stops_the_run_after_the_pairs_before_it_are_written(tmp_path, prefetch):
    source = SAMPLE / "sessions"
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        for path in sorted((source / "images" / side).glob("*"))[:4]:
            shutil.copy(path, tmp_path / side / path.name)
    broken = sorted((tmp_path / "right").glob("*"))[2]
    broken.write_bytes(b"not an image")
    rig, pairs = load_rig(source / "rig.json"), find_pairs(tmp_path)
    oracle = OracleDetector(read_truth(source / "truth.csv"), 1.0)
    calls = []
    counting = lambda name, *images, **options: calls.append(name) or oracle(name, *images, **options)
    out = tmp_path / "rows.csv"
    with pytest.raises(FishnbInputError, match=broken.name):
        measure_pairs(rig, pairs, counting, out, progress=False, prefetch=prefetch)
    assert calls == [p.name for p in pairs[:2]]
    shutil.copy(source / "images" / "right" / broken.name, broken)
    calls.clear()
    measure_pairs(rig, pairs, counting, out, progress=False, prefetch=prefetch)
    assert calls == [p.name for p in pairs[2:]]  # the first two were written before the error


def test_the_stage_timer_adds_up_across_threads():
    timer = StageTimer()

    def work():
        for _ in range(2000):
            timer.add("stage", 0.5)

    threads = [threading.Thread(target=work) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert timer.calls["stage"] == 8000 and timer.seconds["stage"] == 4000.0
