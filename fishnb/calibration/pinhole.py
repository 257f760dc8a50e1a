"""In-air stereo calibration with OpenCV: intrinsics, distortion, extrinsics, per-view RMS.

Each camera is calibrated on its own (``cv2.calibrateCameraExtended``, five
distortion terms ``k1 k2 p1 p2 k3``), then the pose of the right camera is
fitted on the pairs where both found the board
(``cv2.stereoCalibrateExtended`` with the intrinsics fixed).  Before that,
every pair's own relative pose (from the two per-camera board poses) is
compared with the others: a pair that disagrees by more than
``PAIR_ANGLE_DEG`` or ``PAIR_OFFSET`` of the baseline is a mix-up of files
(wrong pairing), and is named and left out; a right camera that ends up on
the left means the two folders are swapped.
"""

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from fishnb.calibration.board import Board
from fishnb.calibration.corners import Detection
from fishnb.errors import FishnbInputError
from fishnb.geometry.camera import Camera
from fishnb.rig import StereoRig

MIN_VIEWS = 4  # per camera, for focal length, principal point and 5 distortion terms
MIN_PAIRS = 2
PAIR_ANGLE_DEG = 2.0
PAIR_OFFSET = 0.1  # of the baseline


@dataclass(frozen=True)
class PairRms:
    """RMS reprojection error (px) of one pair of files in each camera (None where the board was not found)."""

    left: str
    right: str
    rms_left_px: float | None
    rms_right_px: float | None


@dataclass(frozen=True)
class InAirRms:
    """Calibration RMS (px) of each camera alone, and of the stereo pose."""

    left: float
    right: float
    stereo: float


@dataclass(frozen=True)
class InAirCalibration:
    """An in-air rig (no port) and how well each view fits."""

    rig: StereoRig
    rms_px: InAirRms
    views: tuple[PairRms, ...]
    warnings: tuple[str, ...]
    intrinsics_std: dict  # per camera: fx, fy, cx, cy, k1, k2, p1, p2, k3 (OpenCV's)
    board_views: dict  # per camera: BoardViews of the views it found the board in
    sigma_px: dict | None = None  # per camera: residual std of the in-air problem (fishnb.calibration.covariance), once computed

    def as_dict(self) -> dict:
        """The report's ``air`` (``rig.json``'s ``calibration.air``)."""
        out = {"rms_px": asdict(self.rms_px), "views": [asdict(v) for v in self.views], "warnings": list(self.warnings), "intrinsics_std": self.intrinsics_std}
        return out if self.sigma_px is None else {**out, "sigma_px": self.sigma_px}


@dataclass(frozen=True)
class BoardViews:
    """One camera's in-air views as OpenCV fitted them: corners ``(v, k, 2)`` and board poses ``(v, 6)`` (rotation vector, translation; board -> camera)."""

    uv_px: np.ndarray
    poses: np.ndarray


def check_pairs(left: list[Detection], right: list[Detection], where: str) -> None:
    """Same number of files on both sides, and equal image sizes within each pair and each camera."""
    if len(left) != len(right):
        names = lambda ds: ", ".join(d.path.name for d in ds[:8]) + (" ..." if len(ds) > 8 else "")
        raise FishnbInputError(
            f"{where}: {len(left)} left images but {len(right)} right images; pairs are made by sorted file name "
            f"(left: {names(left)}; right: {names(right)})"
        )
    for a, b in zip(left, right):
        if a.size != b.size:
            raise FishnbInputError(f"{where}: {a.path} is {a.size[0]}x{a.size[1]} px but its pair {b.path} is {b.size[0]}x{b.size[1]} px")
    for side in (left, right):
        for d in side[1:]:
            if d.size != side[0].size:
                raise FishnbInputError(f"{where}: {d.path} is {d.size[0]}x{d.size[1]} px, unlike {side[0].path} ({side[0].size[0]}x{side[0].size[1]} px)")


def _not_found_message(detections: list[Detection], board: Board) -> str:
    missing = [str(d.path) for d in detections if not d.found]
    shown = ", ".join(missing[:10]) + (f" and {len(missing) - 10} more" if len(missing) > 10 else "")
    return f"the {board.cols}x{board.rows} board was not found in {len(missing)} of {len(detections)} images: {shown}"


def _calibrate_camera(detections: list[Detection], board: Board, side: str):
    found = [d for d in detections if d.found]
    if len(found) < MIN_VIEWS:
        raise FishnbInputError(
            f"in-air {side} camera: the board was found in {len(found)} images, {MIN_VIEWS} are needed; " + _not_found_message(detections, board)
        )
    objects = [board.object_points().astype(np.float32)] * len(found)
    images = [d.uv_px.astype(np.float32).reshape(-1, 1, 2) for d in found]
    rms, K, dist, rvecs, tvecs, std_intrinsics, _, per_view = cv2.calibrateCameraExtended(
        objects, images, found[0].size, None, None
    )
    names = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    std = dict(zip(names, np.asarray(std_intrinsics).ravel()[:9].tolist()))
    poses = {d.path: (cv2.Rodrigues(r)[0], t.ravel()) for d, r, t in zip(found, rvecs, tvecs)}
    errors = {d.path: float(e) for d, e in zip(found, np.asarray(per_view).ravel())}
    views = BoardViews(np.stack([d.uv_px for d in found]), np.concatenate([np.ravel(rvecs).reshape(-1, 3), np.ravel(tvecs).reshape(-1, 3)], axis=1))
    return float(rms), K, dist.ravel()[:5], poses, errors, std, views


def _relative_pose(pose_left, pose_right):
    R_l, t_l = pose_left
    R_r, t_r = pose_right
    R = R_r @ R_l.T
    return R, t_r - R @ t_l


def _angle_deg(R_a, R_b) -> float:
    cos = (np.trace(R_a @ R_b.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def calibrate_in_air(left: list[Detection], right: list[Detection], board: Board) -> InAirCalibration:
    """Calibrate both cameras and their relative pose from in-air shots (pairs by position in the lists)."""
    check_pairs(left, right, "air")
    rms_l, K_l, dist_l, poses_l, err_l, std_l, views_l = _calibrate_camera(left, board, "left")
    rms_r, K_r, dist_r, poses_r, err_r, std_r, views_r = _calibrate_camera(right, board, "right")
    pairs = [(a, b) for a, b in zip(left, right) if a.found and b.found]
    if len(pairs) < MIN_PAIRS:
        raise FishnbInputError(
            f"air: the board was found in both images of {len(pairs)} pairs, {MIN_PAIRS} are needed for the stereo pose"
        )
    relative = [_relative_pose(poses_l[a.path], poses_r[b.path]) for a, b in pairs]
    # The pair closest to all others is the reference for the consistency test.
    angles = np.array([[_angle_deg(Ra, Rb) for Rb, _ in relative] for Ra, _ in relative])
    offsets = np.array([[np.linalg.norm(ta - tb) for _, tb in relative] for _, ta in relative])
    reference = int(np.argmin(np.median(angles, axis=1) + np.median(offsets, axis=1)))
    baseline = np.linalg.norm(relative[reference][1])
    bad = (angles[reference] > PAIR_ANGLE_DEG) | (offsets[reference] > PAIR_OFFSET * baseline)
    warnings = []
    if bad.sum() * 2 > len(pairs):
        raise FishnbInputError(
            "air: the left and right files do not pair up consistently (the relative camera pose differs from pair to pair); "
            "check that air/left and air/right hold the same shots in the same name order"
        )
    for (a, b), is_bad, angle, offset in zip(pairs, bad, angles[reference], offsets[reference]):
        if is_bad:
            warnings.append(
                f"air: {a.path.name} / {b.path.name} left out of the stereo pose: their relative pose differs from the other pairs "
                f"by {angle:.1f} deg and {offset:.0f} mm; are these files a true pair?"
            )
    pairs = [pair for pair, is_bad in zip(pairs, bad) if not is_bad]
    objects = [board.object_points().astype(np.float32)] * len(pairs)
    stereo = cv2.stereoCalibrateExtended(
        objects,
        [a.uv_px.astype(np.float32).reshape(-1, 1, 2) for a, _ in pairs],
        [b.uv_px.astype(np.float32).reshape(-1, 1, 2) for _, b in pairs],
        K_l, dist_l, K_r, dist_r, left[0].size, None, None, flags=cv2.CALIB_FIX_INTRINSIC,
    )
    rms_stereo, R, T = float(stereo[0]), stereo[5], stereo[6].ravel()
    centre_right = -R.T @ T
    if centre_right[0] < 0:
        raise FishnbInputError(
            f"air: the right camera comes out {-centre_right[0]:.0f} mm to the LEFT of the left camera; "
            "are air/left and air/right (and water/left, water/right) swapped?"
        )
    rig = StereoRig(Camera.create(K_l, dist_l, size=left[0].size), Camera.create(K_r, dist_r, R, T, size=right[0].size), None, None)
    views = tuple(PairRms(str(a.path), str(b.path), err_l.get(a.path), err_r.get(b.path)) for a, b in zip(left, right))
    for d in (*left, *right):
        if not d.found:
            warnings.append(f"air: board not found in {d.path}")
    rms = InAirRms(rms_l, rms_r, rms_stereo)
    return InAirCalibration(rig, rms, views, tuple(warnings), {"left": std_l, "right": std_r}, {"left": views_l, "right": views_r})
