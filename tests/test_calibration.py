"""Refractive stereo calibration: rendered shots, corners, in air, through the glass, the CLI.

Everything is checked against the known truth of synthetic sessions.  The
rendered session is small (a third of the sensor width, 8 + 8 pairs) to
keep the file at a couple of minutes on two cores; every refinement here
pads to the same 8 views, so the solver compiles once.
"""

import json
import shutil
from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fishnb.calibration import covariance, refractive
from fishnb.calibration.board import Board
from fishnb.calibration.corners import Detection, canonical_order, detect_corners
from fishnb.calibration.pinhole import calibrate_in_air
from fishnb.calibration.session import calibrate_folder, calibrate_water, summary
from fishnb.cli import main
from fishnb.errors import FishnbInputError
from fishnb.formats.rig_file import load_rig
from fishnb.geometry.port import project
from fishnb.synth.checkerboard import ShotStyle, pixel_rays, random_board_poses, render_board, write_calibration_folder
from fishnb.synth.rig import random_rig, scaled_rig

BOARD = Board(9, 6, 20.0)
SCALE = 1 / 3
N_VIEWS = 8


def angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(np.asarray(a), np.asarray(b)), -1.0, 1.0))))


@pytest.fixture(scope="module")
def small_rig():
    return scaled_rig(random_rig(np.random.default_rng(7)), SCALE)


@pytest.fixture(scope="module")
def session(small_rig, tmp_path_factory):
    directory = tmp_path_factory.mktemp("calibration")
    # More in-air views than water views: at this image size OpenCV's
    # intrinsics need them, and the glass distance inherits their errors.
    return write_calibration_folder(directory, small_rig, BOARD, np.random.default_rng(8), 2 * N_VIEWS, N_VIEWS)


@pytest.fixture(scope="module")
def calibrated(session):
    return calibrate_folder(session.directory, BOARD, float(session.rig.port.thickness), progress=False)


def exact_corners(rig, board, poses, noise_px, rng):
    """Projected corners ``(v, 2, k, 2)`` with Gaussian noise, and which camera sees each board."""
    p_world = board.object_points() @ np.swapaxes(poses.R_world_board, 1, 2) + poses.t_world_board[:, None]
    uv_left, uv_right, _, _ = (np.asarray(a) for a in rig.project(p_world))
    uv = np.stack([uv_left, uv_right], axis=1)
    return uv + rng.normal(0.0, noise_px, uv.shape), poses.seen


# ---------------------------------------------------------------- board and rendering


def test_board_parse_and_order():
    board = Board.parse("9x6", 25.0)
    points = board.object_points()
    assert points.shape == (54, 3)
    np.testing.assert_allclose(points[1] - points[0], [25.0, 0.0, 0.0])
    np.testing.assert_allclose(points[9] - points[0], [0.0, 25.0, 0.0])
    assert board.oriented and not Board(8, 6, 1.0).oriented
    for bad in ("9", "9x", "ax6", "2x6"):
        with pytest.raises(FishnbInputError, match="--board"):
            Board.parse(bad, 25.0)


def test_scaled_rig_keeps_rays(small_rig):
    full = random_rig(np.random.default_rng(7))
    p = jnp.array([[30.0, -20.0, 300.0], [-60.0, 40.0, 150.0]])
    uv_full, _ = project(full.left, full.port, p)
    uv_small, _ = project(small_rig.left, small_rig.port, p)
    np.testing.assert_allclose(np.asarray(uv_small), (np.asarray(uv_full) + 0.5) * SCALE - 0.5, atol=1e-9)


@pytest.mark.parametrize("in_water", [False, True])
def test_rendered_corners_are_detected_where_projected(small_rig, in_water):
    rng = np.random.default_rng(3)
    poses = random_board_poses(small_rig, BOARD, rng, 3, in_water, (200.0, 450.0) if in_water else (350.0, 700.0))
    camera, port = small_rig.left, (small_rig.port if in_water else None)
    rays = pixel_rays(camera, port)
    errors = []
    for R, t, seen in zip(poses.R_world_board, poses.t_world_board, poses.seen):
        if not seen[0]:
            continue
        image = render_board(rays, BOARD, R, t, ShotStyle(noise=0.005), rng)
        assert image.shape == (camera.size[1], camera.size[0])
        uv = detect_corners(image, BOARD)
        assert uv is not None
        truth, _ = project(camera, port, jnp.asarray(BOARD.object_points() @ R.T + t))
        errors.append(np.linalg.norm(uv - np.asarray(truth), axis=1))
    errors = np.concatenate(errors)
    # Detection noise only: the rendering itself is exact (same order, no offset).
    assert np.sqrt(np.mean(errors**2)) < 0.15
    assert errors.max() < 0.5


def test_canonical_order_undoes_any_grid_start(small_rig):
    rng = np.random.default_rng(4)
    poses = random_board_poses(small_rig, BOARD, rng, 1, False, (400.0, 400.0), max_tilt_deg=20.0)
    image = render_board(pixel_rays(small_rig.left, None), BOARD, poses.R_world_board[0], poses.t_world_board[0], ShotStyle(noise=0.0))
    uv = detect_corners(image, BOARD)
    grid = uv.reshape(BOARD.rows, BOARD.cols, 2)
    for shuffled in (grid[::-1, ::-1], grid[:, ::-1], grid[::-1, :]):
        np.testing.assert_allclose(canonical_order(image, shuffled.reshape(-1, 2), BOARD), uv)


def test_antialiasing_gives_partial_coverage(small_rig):
    poses = random_board_poses(small_rig, BOARD, np.random.default_rng(5), 1, False, (400.0, 400.0), max_tilt_deg=0.0)
    image = render_board(pixel_rays(small_rig.left, None), BOARD, poses.R_world_board[0], poses.t_world_board[0], ShotStyle(blur_px=0.0, noise=0.0, vignetting=0.0))
    levels = np.unique(image)
    # Besides black, white and background, edge pixels take values in between.
    assert len(levels) > 10
    assert image.min() < 40 and image.max() > 220


# ---------------------------------------------------------------- refractive model


@pytest.mark.slow
def test_block_jacobian_matches_plain_autodiff(small_rig):
    rng = np.random.default_rng(6)
    poses = random_board_poses(small_rig, BOARD, rng, 3, True, (200.0, 400.0))
    uv, seen = exact_corners(small_rig, BOARD, poses, 0.5, rng)
    pose_vectors = np.stack([refractive.pose_to_vector(R, t) for R, t in zip(poses.R_world_board, poses.t_world_board)])
    views = refractive.pad_views(uv, seen, pose_vectors)
    options = refractive.Options(loss="cauchy", loss_scale_px=0.3)
    port = small_rig.port
    model = refractive.Model(small_rig.left, small_rig.right, port.normal, port.thickness, port.n_air, port.n_glass, port.n_water, jnp.asarray(BOARD.object_points()))
    shared = jnp.asarray(refractive.pack(options, small_rig.left, small_rig.right, float(port.distance)) + 0.01)
    y = (shared, views.anchor)
    custom = jax.jacfwd(lambda y: refractive.residuals(options, model, y[0], y[1], views))(y)

    def plain(y):
        one = lambda pose, *view: refractive.view_residuals(options, model, y[0], pose, *view)
        return jax.vmap(one)(y[1], *views)

    reference = jax.jacfwd(plain)(y)
    for a, b in zip(custom, reference):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("free_intrinsics", [False, True])
def test_shared_parameters_flatten_in_the_order_of_their_names(free_intrinsics):
    options = refractive.Options(free_intrinsics=free_intrinsics)
    names = options.shared_names()
    flat = np.arange(len(names), dtype=float)
    shared = refractive.Shared.unflatten(options, flat)
    assert float(shared.distance) == names.index("distance")
    np.testing.assert_array_equal(np.asarray(shared.normal), [names.index("normal_a"), names.index("normal_b")])
    np.testing.assert_array_equal(np.asarray(shared.right_translation), [names.index(f"t{axis}_right") for axis in "xyz"])
    if free_intrinsics:
        assert float(shared.intrinsics[1, 0]) == names.index("fx_right") and float(shared.intrinsics[0, 8]) == names.index("k3_left")
    else:
        assert shared.intrinsics is None
    np.testing.assert_array_equal(np.asarray(shared.flat()), flat)
    for block, where in zip(shared, refractive.Shared.slices(options)):
        if block is not None:
            np.testing.assert_array_equal(flat[where], np.ravel(block))


@pytest.fixture(scope="module")
def exact_problem(small_rig):
    rng = np.random.default_rng(9)
    poses = random_board_poses(small_rig, BOARD, rng, N_VIEWS, True, (150.0, 500.0))
    return poses, rng


@pytest.mark.slow
@pytest.mark.parametrize("guess_factor", [None, 0.5, 1.5])
def test_refractive_fit_recovers_truth(small_rig, exact_problem, guess_factor):
    poses, _ = exact_problem
    uv, seen = exact_corners(small_rig, BOARD, poses, 0.1, np.random.default_rng(10))
    true_distance = float(small_rig.port.distance)
    guess = None if guess_factor is None else guess_factor * true_distance
    fit = calibrate_water(small_rig.in_air(), BOARD, uv, seen, float(small_rig.port.thickness), distance_guess_mm=guess)
    assert fit.status == "converged"
    u = fit.uncertainty.total
    distance_error = abs(float(fit.rig.port.distance) - true_distance)
    normal_error = angle_deg(fit.rig.port.normal, small_rig.port.normal)
    assert distance_error < 4 * u.distance_std_mm + 0.02, (distance_error, u.distance_std_mm)
    assert normal_error < 4 * u.normal_std_deg + 0.005, (normal_error, u.normal_std_deg)
    assert distance_error < 0.5 and normal_error < 0.1
    np.testing.assert_allclose(np.asarray(fit.rig.right.t_cam_world), np.asarray(small_rig.right.t_cam_world), atol=0.5)
    assert 0.07 < fit.sigma_px < 0.13  # the noise put in, estimated from the residuals
    assert fit.rms_px.before_refinement > fit.rms_px.left


@pytest.mark.slow
def test_covariance_predicts_the_scatter(small_rig, exact_problem):
    """Refits over independent noise draws scatter as the Gauss-Newton covariance says."""
    poses, _ = exact_problem
    rng = np.random.default_rng(11)
    distances, predicted = [], []
    for _ in range(8):
        uv, seen = exact_corners(small_rig, BOARD, poses, 0.2, rng)
        fit = calibrate_water(small_rig.in_air(), BOARD, uv, seen, float(small_rig.port.thickness), distance_guess_mm=float(small_rig.port.distance))
        distances.append(float(fit.rig.port.distance))
        predicted.append(fit.uncertainty.total.distance_std_mm)
    ratio = np.std(distances, ddof=1) / np.mean(predicted)
    # 8 draws: the sample std is within a factor 2 of the truth with > 99 % probability.
    assert 0.45 < ratio < 2.0, ratio


def in_air_detections(rig, poses, noise_px, rng):
    """Noisy projected in-air corners of both cameras as the corner detector would return them."""
    uv, seen = exact_corners(rig.in_air(), BOARD, poses, noise_px, rng)
    return [[Detection(Path(f"air/{side}/{i:02d}.png"), rig.left.size, uv[i, c] if seen[i, c] else None) for i in range(len(uv))]
            for c, side in enumerate(("left", "right"))]


def test_in_air_covariance_is_opencvs(small_rig):
    """The JAX Gauss-Newton covariance of the in-air problem gives OpenCV's own intrinsics standard deviations."""
    rng = np.random.default_rng(16)
    poses = random_board_poses(small_rig, BOARD, rng, 2 * N_VIEWS, False, (350.0, 800.0), max_tilt_deg=40.0)
    air = calibrate_in_air(*in_air_detections(small_rig, poses, 0.1, rng), BOARD)
    joint, sigma_px = covariance.intrinsics_covariance(air, BOARD.object_points())
    for c, side in enumerate(("left", "right")):
        opencv = [air.intrinsics_std[side][name] for name in refractive.INTRINSIC_NAMES]
        np.testing.assert_allclose(np.sqrt(np.diag(joint))[9 * c : 9 * c + 9], opencv, rtol=1e-3)
        assert 0.07 < sigma_px[side] < 0.13
    assert np.all(joint[:9, 9:] == 0)  # the cameras are calibrated apart


@pytest.mark.slow
def test_joint_covariance_counts_the_in_air_intrinsics(small_rig, exact_problem):
    """Refits over independent in-air and water noise scatter as the stacked covariance says; corner noise
    under water alone predicts several times too little."""
    water_poses, _ = exact_problem
    rng = np.random.default_rng(17)
    air_poses = random_board_poses(small_rig, BOARD, rng, 2 * N_VIEWS, False, (350.0, 800.0), max_tilt_deg=40.0)
    true_distance = float(small_rig.port.distance)
    errors, predicted, water_only = [], [], []
    for _ in range(8):
        air = calibrate_in_air(*in_air_detections(small_rig, air_poses, 0.15, rng), BOARD)
        intrinsics, _ = covariance.intrinsics_covariance(air, BOARD.object_points())
        uv, seen = exact_corners(small_rig, BOARD, water_poses, 0.15, rng)
        fit = calibrate_water(air.rig, BOARD, uv, seen, float(small_rig.port.thickness), distance_guess_mm=true_distance, intrinsics_covariance=intrinsics)
        u = fit.uncertainty
        errors.append(float(fit.rig.port.distance) - true_distance)
        predicted.append(u.total.distance_std_mm)
        water_only.append(u.water_corners.distance_std_mm)
        assert u.intrinsics_counted and fit.covariance.shape == (27, 27)
        assert u.total.distance_std_mm ** 2 == pytest.approx(water_only[-1] ** 2 + u.in_air_intrinsics.distance_std_mm ** 2, rel=1e-9)
    rms = lambda values: float(np.sqrt(np.mean(np.square(values))))
    # 8 draws: the RMS is within a factor 2 of the truth with > 99 % probability.
    assert 0.5 < rms(errors) / rms(predicted) < 2.0, (errors, predicted)
    assert rms(errors) / rms(water_only) > 2.5


@pytest.mark.slow
def test_robust_loss_ignores_stray_corners(small_rig, exact_problem):
    poses, _ = exact_problem
    uv, seen = exact_corners(small_rig, BOARD, poses, 0.1, np.random.default_rng(12))
    guess = float(small_rig.port.distance)
    fit = lambda uv, loss: calibrate_water(small_rig.in_air(), BOARD, uv, seen, float(small_rig.port.thickness), distance_guess_mm=guess, options=refractive.Options(loss=loss))
    clean = float(fit(uv, "huber").rig.port.distance)
    uv[0, 0, :3] += 15.0  # three stray corners in one view, one in another
    uv[3, 1, 10] -= 25.0
    shift = {loss: abs(float(fit(uv, loss).rig.port.distance) - clean) for loss in ("huber", "linear")}
    assert shift["linear"] > 0.1
    assert shift["huber"] < 0.5 * shift["linear"]


@pytest.mark.slow
def test_free_intrinsics_fit_converges(small_rig, exact_problem):
    poses, _ = exact_problem
    uv, seen = exact_corners(small_rig, BOARD, poses, 0.1, np.random.default_rng(15))
    air = small_rig.in_air()
    # Start from intrinsics off by 0.3 % in focal length.
    K = np.asarray(air.left.K) * [[1.003], [1.003], [1.0]]
    air = type(air)(type(air.left)(jnp.asarray(K), air.left.dist, air.left.R_cam_world, air.left.t_cam_world, air.left.size, air.left.n_dist), air.right, None, None)
    options = refractive.Options(free_intrinsics=True)
    fit = calibrate_water(air, BOARD, uv, seen, float(small_rig.port.thickness), distance_guess_mm=float(small_rig.port.distance), options=options)
    assert fit.status == "converged"
    assert len(fit.uncertainty.names) == 27
    fx = float(fit.rig.left.K[0, 0])
    assert abs(fx - float(small_rig.left.K[0, 0])) < abs(K[0, 0] - float(small_rig.left.K[0, 0]))
    assert fit.rms_px.left < 0.15
    assert "intrinsics re-fitted under water" in summary(fit.as_dict())


def test_single_depth_is_flagged(small_rig):
    rng = np.random.default_rng(13)
    poses = random_board_poses(small_rig, BOARD, rng, N_VIEWS, True, (300.0, 310.0), max_tilt_deg=5.0)
    uv, seen = exact_corners(small_rig, BOARD, poses, 0.1, rng)
    fit = calibrate_water(small_rig.in_air(), BOARD, uv, seen, float(small_rig.port.thickness), distance_guess_mm=float(small_rig.port.distance))
    assert any("same depth" in w for w in fit.warnings)


# ---------------------------------------------------------------- whole folder and CLI


@pytest.mark.slow
def test_folder_calibration_recovers_rendered_truth(session, calibrated):
    truth = session.rig
    rig = calibrated.rig
    report = rig.extra["calibration"]
    assert report["status"] == "converged"
    assert abs(float(rig.port.distance - truth.port.distance)) < 1.5
    assert angle_deg(rig.port.normal, truth.port.normal) < 0.3
    # The reported uncertainty (in-air intrinsics counted) covers the actual errors.
    u = report["uncertainty"]
    assert abs(float(rig.port.distance - truth.port.distance)) < 3 * u["distance_std_mm"]
    assert angle_deg(rig.port.normal, truth.port.normal) < 3 * u["normal_std_deg"]
    assert report["rms_px"]["left"] < 0.1 and report["rms_px"]["right"] < 0.1
    assert report["air"]["rms_px"]["stereo"] < 0.1
    # Fish measured with the calibrated rig: lengths within 1 % of the truth at this small image size.
    from fishnb.synth.keypoints import random_fish_in_view

    points, lengths = random_fish_in_view(truth, np.random.default_rng(14), 30, depth_mm=(50.0, 400.0))
    ends = points[:, [0, 4]]
    uv_left, uv_right, _, _ = truth.project(ends)
    measured = np.asarray(rig.triangulate(uv_left, uv_right).p_world)
    length = np.linalg.norm(measured[:, 0] - measured[:, 1], axis=1)
    assert np.max(np.abs(length / lengths - 1)) < 0.01


def test_cli_writes_rig_with_report(session, tmp_path, capsys):
    out = tmp_path / "rig.json"
    args = [
        "calibrate", str(session.directory), "--board", "9x6", "--square-mm", "20",
        "--glass-thickness-mm", str(float(session.rig.port.thickness)), "--out", str(out), "--no-progress",
    ]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "glass distance" in printed and "converged" in printed
    rig = load_rig(out)
    assert "calibration" in rig.extra and rig.extra["calibration"]["status"] == "converged"
    assert abs(float(rig.port.distance - session.rig.port.distance)) < 1.5
    assert json.loads(out.read_text())["calibration"]["uncertainty"]["distance_std_mm"] > 0


def _copy(session, tmp_path):
    target = tmp_path / "session"
    shutil.copytree(session.directory, target)
    return target


def _fails(directory, capsys, board="9x6"):
    code = main(["calibrate", str(directory), "--board", board, "--square-mm", "20", "--glass-thickness-mm", "8", "--out", str(directory / "rig.json"), "--no-progress"])
    assert code == 2
    return capsys.readouterr().err


def test_pair_of_different_sizes_is_named(session, tmp_path, capsys):
    directory = _copy(session, tmp_path)
    path = directory / "air" / "right" / "03.png"
    cv2.imwrite(str(path), cv2.resize(cv2.imread(str(path)), (200, 150)))
    message = _fails(directory, capsys)
    assert "03.png" in message and "200x150" in message


def test_wrong_board_size_suggests_the_right_one(session, tmp_path, capsys):
    message = _fails(_copy(session, tmp_path), capsys, board="10x6")
    assert "found in none" in message and "--board 9x6" in message


def test_too_few_views_and_missing_boards_are_named(session, tmp_path, capsys):
    directory = _copy(session, tmp_path)
    blank = np.full((session.rig.left.size[1], session.rig.left.size[0]), 90, np.uint8)
    for i in range(2 * N_VIEWS - 2):
        cv2.imwrite(str(directory / "air" / "left" / f"{i:02d}.png"), blank)
    message = _fails(directory, capsys)
    assert "4 are needed" in message and "00.png" in message


def test_swapped_folders_are_detected(session, tmp_path, capsys):
    directory = _copy(session, tmp_path)
    air = directory / "air"
    (air / "left").rename(air / "tmp")
    (air / "right").rename(air / "left")
    (air / "tmp").rename(air / "right")
    assert "swapped" in _fails(directory, capsys)


def test_mixed_up_pair_is_left_out_and_named(session, tmp_path):
    directory = _copy(session, tmp_path)
    right = directory / "air" / "right"
    (right / "01.png").rename(right / "tmp.png")
    (right / "02.png").rename(right / "01.png")
    (right / "tmp.png").rename(right / "02.png")
    result = calibrate_folder(directory, BOARD, float(session.rig.port.thickness), progress=False)
    named = [w for w in result.rig.extra["calibration"]["warnings"] if "true pair" in w]
    assert len(named) == 2 and any("01.png" in w for w in named) and any("02.png" in w for w in named)
    assert abs(float(result.rig.port.distance - session.rig.port.distance)) < 1.5
