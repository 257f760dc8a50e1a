"""``measure_pairs`` and ``detect_dataset`` in lanes (several pairs at once, :mod:`fishnb.lanes`) give the rows of the run in order."""

import shutil
import threading
import time

import numpy as np
import pandas as pd
import pytest

from fishnb.detect.oracle import OracleDetector
from fishnb.errors import FishnbInputError
from fishnb.evaluate import detect_dataset, read_truth
from fishnb import lanes as lanes_module
from fishnb.lanes import in_order, plan
from fishnb.formats.rig_file import load_rig
from fishnb.resources import SAMPLE
from fishnb.stereo.config import PipelineConfig
from fishnb.stereo.run import OnnxDetector, find_pairs, measure_pairs
from fishnb.timing import StageTimer


@pytest.fixture(scope="module")
def onnx_detector():
    return OnnxDetector(lanes=3)  # single-thread networks on two cores, three pairs at once


@pytest.mark.parametrize("folder", ["noBG", "wBG"])
def test_lanes_give_the_rows_of_the_run_in_order_on_the_sample(onnx_detector, folder):
    rig, pairs = load_rig(SAMPLE / folder / "rig.json"), find_pairs(SAMPLE / folder)
    one_by_one = measure_pairs(rig, pairs, onnx_detector, progress=False, lanes=1)
    timer = StageTimer()
    in_lanes = measure_pairs(rig, pairs, onnx_detector, timer=timer, progress=False)
    assert len(one_by_one) > 0 and one_by_one["length_mm"].notna().any()
    pd.testing.assert_frame_equal(in_lanes, one_by_one, check_exact=True)
    assert {"read", "preprocess", "network", "keypoints network", "match", "uncertainty"} <= set(timer.seconds)


def test_lanes_of_single_thread_networks_give_the_rows_of_networks_on_all_cores():
    """``--lanes 1`` (one pair at a time, the networks on all cores, whole batches) and the default (single-thread
    networks in small batches) measure the same fish: the lane count is not a setting of a table."""
    folder = SAMPLE / "wBG"
    rig, pairs = load_rig(folder / "rig.json"), find_pairs(folder)
    one_by_one = measure_pairs(rig, pairs, OnnxDetector(lanes=1), progress=False)
    in_lanes = measure_pairs(rig, pairs, OnnxDetector(lanes=2, threads=1), progress=False)
    assert one_by_one["length_mm"].notna().sum() >= 3
    pd.testing.assert_frame_equal(in_lanes, one_by_one, check_exact=False, rtol=1e-6, atol=1e-6)  # float sums of other thread counts


def test_detect_dataset_in_lanes_gives_the_detections_in_order(onnx_detector):
    folder = SAMPLE / "noBG"
    first, second = detect_dataset(folder, onnx_detector, progress=False, lanes=1), detect_dataset(folder, onnx_detector, progress=False)
    assert [p.name for p in second.pairs] == [p.name for p in find_pairs(folder)] == [p.name for p in first.pairs]
    for a, b in zip(first.pairs, second.pairs):
        np.testing.assert_array_equal(b.left_kp.keypoints_px, a.left_kp.keypoints_px)
        np.testing.assert_array_equal(b.right.boxes_px, a.right.boxes_px)
    assert OnnxDetector(lanes=1).lanes == 1 and onnx_detector.lanes == 3


def test_lanes_with_template_refinement_match_the_run_in_order():
    folder = SAMPLE / "sessions"
    rig, pairs = load_rig(folder / "rig.json"), find_pairs(folder)[:3]
    detector = OracleDetector(read_truth(folder / "truth.csv"), 1.5)
    config = PipelineConfig().with_components("Qu,Te,Di")
    one_by_one = measure_pairs(rig, pairs, detector, config=config, progress=False)
    in_lanes = measure_pairs(rig, pairs, detector, config=config, progress=False, lanes=3)
    assert one_by_one["n_refined"].sum() > 0
    pd.testing.assert_frame_equal(in_lanes, one_by_one, check_exact=True)


def test_in_order_yields_in_order_and_stops_at_an_error():
    started, ahead = [], []

    def slow_first(item):
        started.append(item)
        time.sleep(0.05 if item == 0 else 0.001)
        if item == 5:
            raise ValueError("five")
        return item

    def items():
        for item in range(100):
            ahead.append(item - len(results))  # items handed out beyond those yielded
            yield item

    results = []
    with pytest.raises(ValueError, match="five"):
        for value in in_order(slow_first, items(), lanes=2):
            results.append(value)
    assert results == [0, 1, 2, 3, 4]
    assert max(ahead) <= 2 * 2 and max(started) <= 5 + 2 * 2  # bounded ahead; after the error nothing new starts
    assert list(in_order(str, range(7), lanes=3)) == [str(i) for i in range(7)]


def test_networks_on_one_thread_run_in_chunks_with_the_outputs_of_one_call():
    from fishnb.detect.model import open_session, run_in_chunks, run_session, single_threaded
    from fishnb.detect import SHIPPED_KEYPOINT_MODEL

    session = open_session(SHIPPED_KEYPOINT_MODEL, ["CPUExecutionProvider"], threads=1)
    assert single_threaded(session) and not single_threaded(open_session(SHIPPED_KEYPOINT_MODEL, ["CPUExecutionProvider"]))
    crops = np.random.default_rng(0).random((37, 3, 80, 192), dtype=np.float32)
    name = session.get_inputs()[0].name
    whole, chunked = run_session(session, {name: crops}), run_in_chunks(session, name, crops, 16)
    assert [a.shape for a in chunked] == [a.shape for a in whole]
    for a, b in zip(chunked, whole):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


def test_the_lane_plan_shares_the_cores(monkeypatch):
    for count, expected in ((1, (1, 1)), (2, (2, 1)), (4, (4, 1)), (6, (4, 2)), (16, (4, 4))):
        monkeypatch.setattr(lanes_module, "cores", lambda count=count: count)
        assert plan() == expected
        assert plan(lanes=1) == (1, count) and plan(threads=count) == (1, count) and plan(threads=1) == (min(count, 4), 1)
    assert plan("CUDAExecutionProvider") == (2, None) and plan("CUDAExecutionProvider", lanes=3, threads=4) == (3, 4)
    assert plan("DmlExecutionProvider") == (1, None)


@pytest.mark.parametrize("lanes", [1, 2])
def test_an_unreadable_pair_stops_the_run_after_the_pairs_before_it_are_written(tmp_path, lanes):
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
        measure_pairs(rig, pairs, counting, out, progress=False, lanes=lanes)
    assert set(calls) >= {p.name for p in pairs[:2]} and pairs[2].name not in calls  # the fourth may have run in another lane
    shutil.copy(source / "images" / "right" / broken.name, broken)
    calls.clear()
    measure_pairs(rig, pairs, counting, out, progress=False, lanes=lanes)
    assert sorted(calls) == [p.name for p in pairs[2:]]  # the first two were written before the error (in lanes the rest in any order)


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
