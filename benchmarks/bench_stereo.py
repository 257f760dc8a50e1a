"""Stereo pipeline speed on the embedded sample: refinement vs its naive reference, pairs per second end to end
(in lanes, against the same pairs one at a time on all cores), the share of a pair's time spent outside the two networks, and
the share that the standard errors of the lengths take."""

import copy
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import fishnb  # noqa: F401  (float64)
from fishnb.calibration.covariance import PARAMETER_NAMES
from fishnb.detect.oracle import OracleDetector
from fishnb.evaluate import read_truth
from fishnb.formats.rig_file import load_rig
from fishnb.lanes import in_order
from fishnb.stereo.config import PipelineConfig
from fishnb.stereo.matching import match
from fishnb.stereo.pipeline import keypoint_curves
from fishnb.stereo.refine import band_mask, band_mask_naive, refine_keypoints, to_gray
from fishnb.stereo.run import OnnxDetector, find_pairs, measure_pairs, read_pair_images
from fishnb.timing import StageTimer

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample"


def sample_datasets() -> list[Path]:
    return sorted(p for p in SAMPLE.iterdir() if (p / "truth.csv").is_file() and (p / "images").is_dir())


def refinement_speedup(folder: Path, n_fish: int) -> dict:
    """Naive (every candidate against every curve segment) vs the windowed band mask, same keypoints."""
    rig = load_rig(folder / "rig.json")
    pair = find_pairs(folder)[0]
    gray = tuple(to_gray(image) for image in read_pair_images(pair, rig))
    left, right = OracleDetector(read_truth(folder / "truth.csv"), 2.0)(pair.name)
    config = PipelineConfig(template_refinement=True, curve_search=False)  # the paper's band search
    matches = match(rig, left, right, config)
    uv_left, uv_right = left.keypoints_px[matches.left][:n_fish], right.keypoints_px[matches.right][:n_fish]
    curves, valid = keypoint_curves(rig, uv_left, config)
    seconds = {}
    for name, mask in (("fast", band_mask), ("naive", band_mask_naive)):
        start = time.perf_counter()
        result = refine_keypoints(*gray, uv_left, uv_right, curves, valid, config, mask)
        seconds[name] = time.perf_counter() - start
        seconds[f"{name}_result"] = result
    identical = bool(np.array_equal(seconds["fast_result"].uv_right, seconds["naive_result"].uv_right))
    n_keypoints = uv_left.shape[0] * uv_left.shape[1]
    return {
        "refine_keypoints": int(n_keypoints),
        "refine_fast_ms_per_keypoint": 1e3 * seconds["fast"] / n_keypoints,
        "refine_naive_ms_per_keypoint": 1e3 * seconds["naive"] / n_keypoints,
        "refine_speedup_vs_naive": seconds["naive"] / seconds["fast"],
        "refine_identical_to_naive": identical,
    }


NETWORK_STAGES = ("network", "keypoints network")
# Standard deviations of a 30-pair calibration's parameters (normal, distance, stereo pose, intrinsics of both cameras),
# so that the sample's exact rig gets the whole 27-parameter propagation that a calibrated rig costs.
CALIBRATION_SD = np.array([np.radians(0.05)] * 2 + [0.1] + [np.radians(0.02)] * 3 + [0.1] * 3 + [1.0, 1.0, 1.0, 1.0, 2e-3, 2e-3, 2e-4, 2e-4, 2e-3] * 2)


def calibrated(rig):
    """The rig with a calibration report whose covariance is ``diag(CALIBRATION_SD²)``."""
    return rig.with_extra(calibration={"uncertainty": {"names": list(PARAMETER_NAMES), "covariance": np.diag(CALIBRATION_SD**2).tolist()}})


class _Recorded:
    """An onnxruntime session that keeps every call's inputs (``calls``), to run the networks again alone."""

    def __init__(self, session, calls: list):
        self.session, self.calls = session, calls

    def run(self, names, feeds):
        self.calls.append((self.session, feeds))
        return self.session.run(names, feeds)

    def __getattr__(self, name):
        return getattr(self.session, name)


def networks_alone(detector: OnnxDetector, rig, pairs, config: PipelineConfig) -> float:
    """Seconds the two networks alone take for ``pairs`` in the detector's lanes: their calls of a pipeline run, recorded, run again.

    Each pair's calls (the same inputs, the same sessions) run on a lane of
    their own with nothing beside them: what the pairs would cost if
    decoding, crops, matching and tables took no time.
    """
    calls: list = []
    recording = copy.copy(detector)
    recording.model = replace(detector.model, session=_Recorded(detector.model.session, calls))
    if detector.keypoint_model is not None:
        recording.keypoint_model = replace(detector.keypoint_model, session=_Recorded(detector.keypoint_model.session, calls))
    per_pair = []
    for pair in pairs:
        measure_pairs(rig, [pair], recording, config=config, progress=False, lanes=1)
        per_pair.append(calls.copy())
        calls.clear()
    begin = time.perf_counter()
    for _ in in_order(lambda pair_calls: [session.run(None, feeds) for session, feeds in pair_calls], per_pair, detector.lanes):
        pass
    return time.perf_counter() - begin


def pipeline_speed(folders: list[Path], components: str, keypoint_stage: bool = True, quick: bool = False) -> dict:
    """Pairs per second with the shipped models in lanes (the default, :mod:`fishnb.lanes`) and one pair at a time, with a calibrated rig.

    The baseline is the pipeline one pair at a time on this thread with
    networks on all cores (``OnnxDetector(lanes=1)``: the previous release's
    way); the default runs pairs in lanes with single-thread networks.
    After a warm-up pass over each folder (JAX compiles one function per
    padded shape: compilation excluded), each folder runs first one pair at
    a time, then in lanes, so that a busy moment of a shared machine hits
    both alike (and each run ends with one lane alone on its last pair, as
    a run of ``fishnb measure`` does).

    The non-network share is what a pair costs beyond its two networks
    (the detector's and, with [Kp], the keypoint stage's onnxruntime calls),
    each way against the networks alone arranged the same way: in lanes,
    one minus the time of the same network calls run again alone in the
    same lanes (:func:`networks_alone`) over the wall time; one pair at a
    time (``sequential``), one minus the networks' own stages over the wall
    time.  The split per stage is that of the baseline (in lanes the stages
    overlap).  The uncertainty share is the ``uncertainty`` stage (standard
    errors of every length and 3D keypoint) over the baseline's time.
    """
    kp = None if keypoint_stage else False
    cpu = ["CPUExecutionProvider"]  # the networks' calls are recorded as run() calls: the CPU's (benchmarks/gpu.py times a GPU)
    detectors = {"sequential": OnnxDetector(keypoint_model=kp, lanes=1, providers=cpu), "lanes": OnnxDetector(keypoint_model=kp, providers=cpu)}
    config = replace(PipelineConfig().with_components(components), keypoint_stage=keypoint_stage)
    timers, wall, n_pairs, alone = {mode: StageTimer() for mode in detectors}, dict.fromkeys(detectors, 0.0), 0, 0.0
    for folder in folders:
        rig = calibrated(load_rig(folder / "rig.json"))
        pairs = find_pairs(folder)[: 4 if quick else None]
        measure_pairs(rig, pairs, detectors["sequential"], config=config, progress=False)  # every padded shape compiled
        alone += networks_alone(detectors["lanes"], rig, pairs, config)  # its recording run warms the lanes' sessions up
        for mode, detector in detectors.items():
            begin = time.perf_counter()
            measure_pairs(rig, pairs, detector, config=config, timer=timers[mode], progress=False)
            wall[mode] += time.perf_counter() - begin
        n_pairs += len(pairs)
    one_by_one = timers["sequential"]
    network = sum(one_by_one.seconds.get(stage, 0.0) for stage in NETWORK_STAGES)
    key = config.components.replace(",", "_")
    results = {
        f"pipeline_{key}_pairs_per_s": n_pairs / wall["lanes"],
        f"pipeline_{key}_sequential_pairs_per_s": n_pairs / wall["sequential"],
        f"pipeline_{key}_lanes": detectors["lanes"].lanes,
        f"pipeline_{key}_non_network_share": 1.0 - alone / wall["lanes"],
        f"pipeline_{key}_networks_alone_in_lanes_s_per_pair": alone / n_pairs,
        f"pipeline_{key}_sequential_non_network_share": 1.0 - network / wall["sequential"],
        f"pipeline_{key}_uncertainty_share": one_by_one.seconds.get("uncertainty", 0.0) / wall["sequential"],
        f"pipeline_{key}_networks_s_per_pair": network / n_pairs,
    }
    results.update({f"pipeline_{key}_{name.replace(' ', '_')}_s_per_pair": s / n_pairs for name, s in one_by_one.seconds.items() if name != "keypoints fish"})
    if keypoint_stage and one_by_one.calls.get("keypoints network"):
        fish = one_by_one.calls.get("keypoints fish", 0)
        results[f"pipeline_{key}_keypoints_fish_per_pair"] = fish / n_pairs
        results[f"pipeline_{key}_keypoints_ms_per_fish"] = 1e3 * (one_by_one.seconds["keypoints crop"] + one_by_one.seconds["keypoints network"]) / max(fish, 1)
    return results


def run(quick: bool = False) -> dict:
    folders = sample_datasets()
    results = refinement_speedup(folders[0], n_fish=4 if quick else 20)
    default = pipeline_speed(folders, "Qu,Di", quick=quick)
    without = pipeline_speed(folders, "Qu,Di", keypoint_stage=False, quick=quick)
    results.update(default)
    results.update(without)
    results["pipeline_pairs_per_s"] = default["pipeline_Kp_Qu_Di_pairs_per_s"]
    results["pipeline_sequential_pairs_per_s"] = default["pipeline_Kp_Qu_Di_sequential_pairs_per_s"]
    results["pipeline_non_network_share"] = default["pipeline_Kp_Qu_Di_non_network_share"]
    results["uncertainty_share_of_measure"] = default["pipeline_Kp_Qu_Di_uncertainty_share"]
    results["pipeline_pairs_per_s_without_kp"] = without["pipeline_Qu_Di_pairs_per_s"]
    results["keypoints_fish_per_pair"] = default["pipeline_Kp_Qu_Di_keypoints_fish_per_pair"]
    results["keypoints_ms_per_fish"] = default["pipeline_Kp_Qu_Di_keypoints_ms_per_fish"]
    if not quick:
        results.update(pipeline_speed(folders, "Qu,Te,Di"))
    return results
