"""Refractive calibration: accuracy against rendered truth, and the time of a whole run.

A random rig of the paper's family (2448×2048, camera-glass 20-60 mm,
glass 4-12 mm, tilt up to 5°) is rendered with 15 in-air and 15 underwater
pairs of a 9×6 board with 20 mm squares, boards 150-500 mm behind the glass.
``calibrate_folder`` (what ``fishnb calibrate`` runs) is timed twice in this
process: the first run includes JAX compilation, the second does not.

Baseline, same shots: OpenCV's pinhole stereo calibration of the underwater
views (intrinsics re-fitted, the refraction absorbed into them), which is
what a refraction-ignorant workflow measures lengths with.
"""

import tempfile
import time

import cv2
import numpy as np

from fishnb.calibration.board import Board
from fishnb.calibration.session import calibrate_folder, calibrate_water, stack_corners
from fishnb.geometry.camera import Camera
from fishnb.rig import StereoRig
from fishnb.synth.checkerboard import write_calibration_folder
from fishnb.synth.keypoints import random_fish_in_view
from fishnb.synth.rig import random_rig, scaled_rig
from fishnb.timing import StageTimer


def _length_errors_pct(rig_true, rig_used, n=200, seed=5):
    points, lengths = random_fish_in_view(rig_true, np.random.default_rng(seed), n, depth_mm=(50.0, 450.0))
    uv_left, uv_right, _, _ = rig_true.project(points[:, [0, 4]])
    p = np.asarray(rig_used.triangulate(uv_left, uv_right).p_world)
    return 100 * (np.linalg.norm(p[:, 0] - p[:, 1], axis=1) / lengths - 1)


def _pinhole_underwater(detections, board, rig_air):
    """OpenCV stereo calibration of the water shots as if the glass were not there."""
    pairs = [(a, b) for a, b in zip(*detections["water"]) if a.found and b.found]
    objects = [board.object_points().astype(np.float32)] * len(pairs)
    K1, D1 = np.asarray(rig_air.left.K), np.asarray(rig_air.left.dist_coefficients())
    K2, D2 = np.asarray(rig_air.right.K), np.asarray(rig_air.right.dist_coefficients())
    result = cv2.stereoCalibrate(
        objects, [a.uv_px.astype(np.float32) for a, _ in pairs], [b.uv_px.astype(np.float32) for _, b in pairs],
        K1 * 1.0, D1 * 1.0, K2 * 1.0, D2 * 1.0, rig_air.left.size, flags=cv2.CALIB_USE_INTRINSIC_GUESS,
    )
    _, K1, D1, K2, D2, R, T = result[:7]
    return StereoRig(Camera.create(K1, D1.ravel(), size=rig_air.left.size), Camera.create(K2, D2.ravel(), R, T.ravel(), size=rig_air.left.size), None, None)


def run(quick: bool) -> dict:
    rng = np.random.default_rng(21)
    rig = random_rig(rng)
    n_air, n_water = (16, 8) if quick else (15, 15)
    if quick:
        rig = scaled_rig(rig, 1 / 3)
    board = Board(9, 6, 20.0)
    out = {"calibration_image_width_px": rig.left.size[0], "calibration_pairs": n_air + n_water}
    with tempfile.TemporaryDirectory() as directory:
        start = time.perf_counter()
        session = write_calibration_folder(directory, rig, board, rng, n_air, n_water)
        out["calibration_render_s"] = round(time.perf_counter() - start, 2)
        runs = []
        for _ in range(2):
            timer = StageTimer()
            start = time.perf_counter()
            result = calibrate_folder(directory, board, float(rig.port.thickness), progress=False, timer=timer)
            runs.append((time.perf_counter() - start, timer))
        guesses = {}
        uv, seen, names = stack_corners(*result.detections["water"], board)
        for factor in (0.5, 1.5):
            fit = calibrate_water(result.air.rig, board, uv, seen, float(rig.port.thickness), distance_guess_mm=factor * float(rig.port.distance))
            guesses[factor] = float(fit.rig.port.distance - result.rig.port.distance)
        pinhole = _pinhole_underwater(result.detections, board, result.air.rig)
    (first, timer_first), (second, timer_second) = runs
    key = "calibrate_30_pairs_s" if not quick else "calibrate_quick_s"
    out[key] = round(first, 2)
    out[key.replace("_s", "_warm_s")] = round(second, 2)
    out["calibrate_compile_s"] = round(first - second, 2)
    for label, timer in (("stage", timer_first), ("warm_stage", timer_second)):
        for name, stage in timer.as_dict().items():
            out[f"calibrate_{label}_{name.replace(' ', '_').replace('-', '_')}_s"] = round(stage["seconds"], 2)
    report = result.rig.extra["calibration"]
    u = report["uncertainty"]
    true_port, port = session.rig.port, result.rig.port
    out["calibrate_distance_error_mm"] = round(float(port.distance - true_port.distance), 4)
    out["calibrate_distance_std_mm"] = round(u["distance_std_mm"], 4)
    out["calibrate_normal_error_deg"] = round(float(np.degrees(np.arccos(np.clip(port.normal @ true_port.normal, -1, 1)))), 4)
    out["calibrate_normal_std_deg"] = round(u["normal_std_deg"], 4)
    out["calibrate_baseline_error_mm"] = round(result.rig.baseline_mm - session.rig.baseline_mm, 4)
    out["calibrate_rms_px"] = round(max(report["rms_px"]["left"], report["rms_px"]["right"]), 4)
    out["calibrate_status"] = report["status"]
    out["calibrate_from_half_guess_vs_no_guess_mm"] = round(guesses[0.5], 6)
    out["calibrate_from_1_5x_guess_vs_no_guess_mm"] = round(guesses[1.5], 6)
    lengths = _length_errors_pct(session.rig, result.rig)
    baseline = _length_errors_pct(session.rig, pinhole)
    out["calibrate_length_error_max_pct"] = round(float(np.max(np.abs(lengths))), 4)
    out["calibrate_length_error_rms_pct"] = round(float(np.sqrt(np.mean(lengths**2))), 4)
    out["baseline_pinhole_underwater_length_error_max_pct"] = round(float(np.max(np.abs(baseline))), 3)
    out["baseline_pinhole_underwater_length_error_rms_pct"] = round(float(np.sqrt(np.mean(baseline**2))), 3)
    return out
