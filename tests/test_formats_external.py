"""fishnb against real third-party data in ../shared/external (read in place; skipped when absent).

* StereoMorph / CheckEM (37 reef fish): fishnb's DLT path must give StereoMorph's
  own 3D landmarks and the published lengths.
* AAU aquarium (Bengtson & Pedersen): fishnb's refractive triangulation of the
  same detections, cameras and water surfaces as their Snell's-law code.
"""

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fishnb.cli import main
from fishnb.formats.stereomorph import load_stereomorph_calibration, load_stereomorph_shape, read_stereomorph_shapes
from fishnb.geometry.camera import Camera
from fishnb.geometry.port import FlatPort
from fishnb.lengths import check_keypoints, measure_lengths
from fishnb.rig import StereoRig

EXTERNAL = Path(__file__).resolve().parents[2] / "shared" / "external"
CHECKEM = EXTERNAL / "stereomorph-checkem-example"
AAU = EXTERNAL / "aau-aquarium-snell"


def _need(path: Path):
    if not path.is_dir():
        pytest.skip(f"{path} is not here")


# ---------------------------------------------------------------- StereoMorph / CheckEM


@pytest.fixture(scope="module")
def checkem():
    _need(CHECKEM)
    rig = load_stereomorph_calibration(CHECKEM / "stereomorph" / "H7_cal.txt")
    keypoints = check_keypoints(read_stereomorph_shapes(CHECKEM / "stereomorph" / "H7_Shapes_2D"), "H7_Shapes_2D")
    return rig, keypoints, measure_lengths(rig, keypoints).set_index("fish")


def test_dlt_points_are_stereomorphs_3d_landmarks(checkem):
    _, _, lengths = checkem
    differences = []
    for path in sorted((CHECKEM / "stereomorph" / "H7_Shapes_3D").glob("*.txt")):
        for name, point in load_stereomorph_shape(path).items():
            prefix, n = name.split("_")
            keypoint = {"HT": "mouth", "CFP": "caudal_fin"}[prefix]
            ours = lengths.loc[f"{path.stem}:{n}", [f"{keypoint}_{axis}" for axis in "xyz"]].to_numpy(float)
            differences.append(np.abs(ours - point).max())
    assert len(differences) == 74  # 37 fish, two landmarks each
    assert max(differences) < 1e-6  # mm; measured 5e-12 mm


def test_lengths_are_the_published_ones(checkem):
    _, _, lengths = checkem
    assert lengths["length_mm"].notna().sum() == 37
    published = pd.read_csv(CHECKEM / "lengths_published.csv", dtype={"image": str}).drop_duplicates()
    for row in published.itertuples():
        ours = lengths.loc[lengths.index.str.startswith(f"{row.image}:"), "length_mm"]
        assert np.abs(ours - row.length_mm).min() < 1e-6  # mm; measured 3e-14 mm


def test_lengths_command_on_the_checkem_files(tmp_path):
    _need(CHECKEM)
    out = tmp_path / "lengths.csv"
    args = ["lengths", "--rig", str(CHECKEM / "stereomorph" / "H7_cal.txt"), "--keypoints", str(CHECKEM / "stereomorph" / "H7_Shapes_2D")]
    assert main([*args, "--out", str(out)]) == 0
    lengths = pd.read_csv(out).set_index("fish")
    assert lengths.loc["008600:1", "length_mm"] == pytest.approx(100.01266703138917, abs=1e-9)


def test_refinement_moves_lengths_by_little(checkem):
    rig, keypoints, lengths = checkem
    refined = measure_lengths(rig, keypoints, refine=True).set_index("fish")
    change = np.abs(refined["length_mm"] - lengths["length_mm"])
    assert change.max() < 2.0  # mm, for fish of 70-185 mm
    assert (refined["reprojection_px"] <= lengths["reprojection_px"] + 1e-9).all()


# ---------------------------------------------------------------- AAU aquarium


def _references(path: Path):
    data = json.loads(re.sub(r"/\*.*?\*/", " ", path.read_text(), flags=re.S))
    uv = np.array([[entry["camera"]["x"], entry["camera"]["y"]] for entry in data], float)
    world = np.array([[entry["world"][axis] for axis in "xyz"] for entry in data], float)
    return uv, world


@pytest.fixture(scope="module")
def aquarium():
    """fishnb's rig of the AAU set-up, as their code builds it: solvePnP poses and water planes."""
    import cv2

    _need(AAU)
    intrinsics = json.loads((AAU / "intrinsics.json").read_text())
    cameras = {}
    for name in ("cam1", "cam2"):
        K, dist = np.array(intrinsics[name]["K"]), np.array(intrinsics[name]["dist"])
        uv, world = _references(AAU / f"{name}_references.json")
        _, rvec, tvec = cv2.solvePnP(world, uv.reshape(4, 1, 2), K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        R, t = cv2.Rodrigues(rvec)[0], tvec.ravel()
        centroid = world.mean(0)
        normal = np.linalg.svd(world - centroid)[2][-1]
        if normal @ (-R.T @ t - centroid) > 0:  # fishnb's normal points from the camera into the water
            normal = -normal
        cameras[name] = (K, dist, R, t, normal, centroid)
    # fishnb's world frame is the left camera (cam1), in mm; the aquarium frame is in cm.
    K1, d1, R1, t1, _, _ = cameras["cam1"]
    K2, d2, R2, t2, _, _ = cameras["cam2"]
    R_rel = R2 @ R1.T
    left = Camera.create(K1, d1, np.eye(3), np.zeros(3), (2688, 1520))
    right = Camera.create(K2, d2, R_rel, 10.0 * (t2 - R_rel @ t1), (2688, 1520))

    def water(name):  # a single air -> water interface, n = 1.33
        normal, point = R1 @ cameras[name][4], 10.0 * (R1 @ cameras[name][5] + t1)
        return FlatPort.create(normal, normal @ point, 0.0, 1.0, 1.33, 1.33)

    rig = StereoRig(left, right, water("cam1"), water("cam2"))
    to_aquarium = lambda p_mm: (R1.T @ (np.asarray(p_mm) / 10.0 - t1).T).T
    to_cam1 = lambda p_cm: 10.0 * ((R1 @ p_cm.T).T + t1)
    reference = pd.read_csv(AAU / "detections_triangulated.csv")
    return rig, to_aquarium, to_cam1, reference, cameras


def test_exact_projection_matches_theirs(aquarium):
    rig, _, to_cam1, reference, _ = aquarium
    theirs = reference[["3d_x", "3d_y", "3d_z"]].to_numpy()
    uv_left, uv_right, ok_left, ok_right = rig.project(to_cam1(theirs))
    ok = np.asarray(ok_left) & np.asarray(ok_right)
    assert _outside_water(theirs[~ok]).all() and ok.mean() > 0.999  # points on the air side do not project
    error_left = np.linalg.norm(np.asarray(uv_left)[ok] - reference.loc[ok, ["cam1_proj_x", "cam1_proj_y"]].to_numpy(), axis=1)
    error_right = np.linalg.norm(np.asarray(uv_right)[ok] - reference.loc[ok, ["cam2_proj_x", "cam2_proj_y"]].to_numpy(), axis=1)
    assert max(error_left.max(), error_right.max()) < 1e-3  # px; measured 4e-5 px


def _outside_water(p_cm):
    """Above the water surface (z < 0) or in front of the front pane (y > 20.8 - z / 39, the pane leans), aquarium frame."""
    return (p_cm[:, 2] < 0) | (p_cm[:, 1] > 20.8 - p_cm[:, 2] * 0.5 / 19.5)


def _undistort_like_opencv_default(camera, dist, uv):
    """The pixel a lens-free reading of cv2.undistortPoints (default iterations) would have come from."""
    import cv2

    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2).astype(float), camera, dist).reshape(-1, 2)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], 1)
    return cv2.projectPoints(rays, np.zeros(3), np.zeros(3), camera, dist)[0].reshape(-1, 2)


def test_refractive_triangulation_matches_theirs(aquarium):
    rig, to_aquarium, _, reference, cameras = aquarium
    uv_left = reference[["cam1_x", "cam1_y"]].to_numpy(float)
    uv_right = reference[["cam2_x", "cam2_y"]].to_numpy(float)
    theirs = reference[["3d_x", "3d_y", "3d_z"]].to_numpy()
    result = rig.triangulate(uv_left, uv_right)
    valid = np.asarray(result.valid)
    # The few pairs fishnb rejects meet outside the water (mismatched detections).
    assert valid.mean() > 0.999
    assert _outside_water(theirs[~valid]).all()
    distance_cm = np.linalg.norm(to_aquarium(result.p_world)[valid] - theirs[valid], axis=1)
    assert np.median(distance_cm) < 1e-5 and np.percentile(distance_cm, 99) < 0.01 and distance_cm.max() < 0.05
    errors = np.asarray(result.reprojection_px)[valid]
    np.testing.assert_allclose(np.median(errors, 0), reference.loc[valid, ["err1", "err2"]].median(), atol=0.01)
    # The residual differences are their undistortion's: with OpenCV's default iterations both agree to 1e-5 cm.
    emulated = rig.triangulate(
        _undistort_like_opencv_default(cameras["cam1"][0], cameras["cam1"][1], uv_left),
        _undistort_like_opencv_default(cameras["cam2"][0], cameras["cam2"][1], uv_right),
    )
    distance_cm = np.linalg.norm(to_aquarium(emulated.p_world)[valid] - theirs[valid], axis=1)
    assert distance_cm.max() < 1e-5
