"""DLT cameras: projection, StereoMorph's linear triangulation, refinement, fitting."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fishnb.geometry.camera import Camera, project_in_air
from fishnb.geometry.dlt import DLTCamera, DLTRig, dlt_linear_point, dlt_project, dlt_triangulate, fit_dlt_to_view
from fishnb.geometry.port import backproject, project
from fishnb.keypoints import KEYPOINTS
from fishnb.lengths import measure_lengths
from fishnb.rig import StereoRig
from fishnb.synth.keypoints import fish_keypoints
from fishnb.synth.rig import paper_rig, random_rig

# Two cameras with f = 1000 px, principal point (960, 540), centres
# (0, 0, -1000) and (200, 0, -1000) of the board frame (tests/data/formats/README.md).
LEFT = [1, 0, 0.96, 960, 0, 1, 0.54, 540, 0, 0, 0.001]
RIGHT = [1, 0, 0.96, 760, 0, 1, 0.54, 540, 0, 0, 0.001]


@pytest.fixture
def hand_rig():
    return DLTRig(DLTCamera.create(LEFT, (1920, 1080)), DLTCamera.create(RIGHT, (1920, 1080)))


def _air_dlt_rig(rig, origin=(0.0, 0.0, 300.0)):
    return DLTRig(DLTCamera.from_camera(rig.left, origin), DLTCamera.from_camera(rig.right, origin))


def test_hand_example_projects_and_triangulates(hand_rig):
    points = np.array([[0.0, 0.0, 0.0], [-100.0, 0.0, 0.0], [0.0, 100.0, 1000.0], [150.0, 100.0, 1000.0]])
    uv_left, uv_right, ok_left, ok_right = hand_rig.project(points)
    np.testing.assert_allclose(uv_left, [[960, 540], [860, 540], [960, 590], [1035, 590]], atol=1e-12)
    np.testing.assert_allclose(uv_right, [[760, 540], [660, 540], [860, 590], [935, 590]], atol=1e-12)
    assert np.all(ok_left) and np.all(ok_right)
    result = hand_rig.triangulate(uv_left, uv_right)
    np.testing.assert_allclose(result.p_world, points, atol=1e-9)
    np.testing.assert_allclose(result.reprojection_px, 0.0, atol=1e-9)
    np.testing.assert_allclose(result.ray_gap_mm, 0.0, atol=1e-9)
    np.testing.assert_allclose(hand_rig.left.centre_world, [0, 0, -1000], atol=1e-9)
    np.testing.assert_allclose(hand_rig.right.centre_world, [200, 0, -1000], atol=1e-9)


def test_linear_point_is_the_least_squares_solution_of_the_dlt_equations(hand_rig, rng):
    # Written out independently: A p = b with rows (u L9 - L1, u L10 - L2, u L11 - L3) | L4 - u.
    uv = rng.uniform([800, 500], [1100, 650], (20, 2, 2))
    A = np.zeros((20, 4, 3))
    b = np.zeros((20, 4))
    for view, L in enumerate((LEFT, RIGHT)):
        L = np.asarray(L)
        u, v = uv[:, view, 0:1], uv[:, view, 1:2]
        A[:, 2 * view] = u * L[8:11] - L[0:3]
        A[:, 2 * view + 1] = v * L[8:11] - L[4:7]
        b[:, 2 * view] = L[3] - uv[:, view, 0]
        b[:, 2 * view + 1] = L[7] - uv[:, view, 1]
    expected = np.stack([np.linalg.lstsq(A[i], b[i], rcond=None)[0] for i in range(20)])
    point, ok = dlt_linear_point((hand_rig.left, hand_rig.right), (uv[:, 0], uv[:, 1]))
    assert np.all(ok)
    np.testing.assert_allclose(point, expected, rtol=1e-10, atol=1e-8)


def test_dlt_of_a_pinhole_camera_projects_like_it(rng):
    rig = random_rig(rng, distortion=False).in_air()
    dlt = _air_dlt_rig(rig)
    p_world = rng.uniform([-150, -100, 200], [150, 100, 600], (50, 3))
    for camera, dlt_camera in ((rig.left, dlt.left), (rig.right, dlt.right)):
        expected, ok = eqx.filter_jit(project_in_air)(camera, p_world)
        got, ok_dlt = dlt_project(dlt_camera, p_world - np.array([0.0, 0.0, 300.0]))
        np.testing.assert_allclose(got, expected, atol=1e-8)
        assert np.all(ok) and np.all(ok_dlt)


@settings(max_examples=10)
@given(seed=st.integers(0, 2**31 - 1))
def test_triangulation_inverts_projection_on_random_rigs(seed):
    rng = np.random.default_rng(seed)
    dlt = _air_dlt_rig(random_rig(rng, distortion=False).in_air())
    p_world = rng.uniform([-150, -100, -100], [150, 100, 300], (8, 3))
    uv_left, uv_right, _, _ = dlt.project(p_world)
    for refine in (False, True):
        result = dlt.triangulate(uv_left, uv_right, refine)
        np.testing.assert_allclose(result.p_world, p_world, atol=1e-7)
        assert np.all(result.valid)


def test_refinement_reaches_the_reprojection_minimum(hand_rig, rng):
    points = rng.uniform([-200, -100, 0], [200, 100, 1000], (30, 3))
    uv_left, uv_right, _, _ = hand_rig.project(points)
    uv_left = uv_left + rng.normal(0, 2.0, uv_left.shape)
    uv_right = uv_right + rng.normal(0, 2.0, uv_right.shape)
    linear = hand_rig.triangulate(uv_left, uv_right)
    refined = hand_rig.triangulate(uv_left, uv_right, refine=True)
    assert np.all(refined.valid)
    sse = lambda t: np.sum(np.asarray(t.reprojection_px) ** 2, -1)
    assert np.all(sse(refined) <= sse(linear) + 1e-12)
    assert np.mean(sse(refined) < sse(linear) - 1e-9) > 0.9

    # A minimum: the gradient of the summed squared residuals vanishes.
    def cost(p, uv_l, uv_r):
        a, _ = dlt_project(hand_rig.left, p)
        b, _ = dlt_project(hand_rig.right, p)
        return jnp.sum((a - uv_l) ** 2) + jnp.sum((b - uv_r) ** 2)

    gradient = jax.jit(jax.vmap(jax.grad(cost)))(refined.p_world, jnp.asarray(uv_left), jnp.asarray(uv_right))
    assert np.abs(gradient).max() < 1e-6


def test_ray_gap_measures_the_mismatch(hand_rig):
    uv_left, uv_right, _, _ = hand_rig.project(np.array([[0.0, 0.0, 1000.0]]))
    shifted = uv_right + np.array([[0.0, 10.0]])  # 10 px off the epipolar line
    gap = float(hand_rig.triangulate(uv_left, shifted).ray_gap_mm[0])
    # At 2000 mm from both cameras, f = 1000 px: 10 px is 20 mm between the rays.
    assert gap == pytest.approx(20.0, rel=0.02)


def test_invalid_inputs_give_nan_and_mask(hand_rig):
    uv = np.array([[960.0, 540.0], [np.nan, 540.0], [960.0, 540.0]])
    uv_right = np.array([[760.0, 540.0], [760.0, 540.0], [960.0, 540.0]])
    result = hand_rig.triangulate(uv, uv_right)
    assert result.valid.tolist() == [True, False, False]  # third: the rays meet behind the cameras
    assert np.all(np.isnan(result.p_world[1:]))
    same = DLTRig(hand_rig.left, hand_rig.left)
    assert not bool(same.triangulate(uv[:1], uv[:1]).valid[0])  # one camera twice: parallel rays
    _, ok = dlt_project(hand_rig.left, np.array([0.0, 0.0, -1500.0]))
    assert not bool(ok)


def test_batch_shapes(hand_rig, rng):
    uv_left = rng.uniform(900, 1000, (3, 4, 2))
    uv_right = uv_left - np.array([150.0, 0.0])
    result = hand_rig.triangulate(uv_left, uv_right, refine=True)
    assert result.p_world.shape == (3, 4, 3)
    assert result.reprojection_px.shape == (3, 4, 2)
    assert result.ray_gap_mm.shape == result.valid.shape == (3, 4)


def test_triangulation_is_differentiable(hand_rig):
    @jax.jit
    def depth(uv_left):
        return dlt_triangulate(hand_rig.left, hand_rig.right, uv_left, jnp.array([860.0, 590.0])).p_world[2]

    uv = jnp.array([960.0, 590.0])
    gradient = jax.grad(depth)(uv)
    step = 1e-4
    numeric = [(depth(uv.at[i].add(step)) - depth(uv.at[i].add(-step))) / (2 * step) for i in range(2)]
    np.testing.assert_allclose(gradient, numeric, rtol=1e-5, atol=1e-8)


def test_fit_dlt_recovers_a_pinhole_and_approximates_a_port(rng):
    rig = paper_rig()
    lens_free = Camera.create(rig.left.K, (), rig.left.R_cam_world, rig.left.t_cam_world, rig.left.size)
    origin = np.array([0.0, 0.0, 300.0])
    exact = fit_dlt_to_view(lens_free, None, origin)
    np.testing.assert_allclose(exact.coefficients, DLTCamera.from_camera(lens_free, origin).coefficients, rtol=1e-7, atol=1e-8)
    # Through the glass a DLT is only an approximation: pixels of residual remain.
    through_port = fit_dlt_to_view(lens_free, rig.port_left, origin)
    ray = eqx.filter_jit(backproject)(lens_free, rig.port_left, rng.uniform([0, 0], lens_free.size, (200, 2)))
    p_world = ray.origin + rng.uniform(100, 600, (200, 1)) * ray.direction
    exact_uv, _ = eqx.filter_jit(project)(lens_free, rig.port_left, p_world)
    dlt_uv, _ = dlt_project(through_port, p_world - origin)
    rms = float(np.sqrt(np.mean(np.sum((np.asarray(dlt_uv) - np.asarray(exact_uv)) ** 2, -1))))
    assert 0.5 < rms < 50.0, rms


def test_measure_lengths_accepts_a_dlt_rig(rng):
    rig = random_rig(rng, distortion=False).in_air()
    dlt = _air_dlt_rig(rig)
    forward = np.array([1.0, 0.0, 0.0])
    points = fish_keypoints([[0.0, 0.0, 0.0], [40.0, 20.0, 50.0]], forward, [0.0, -1.0, 0.0], [30.0, 55.0])
    uv_left, uv_right, _, _ = dlt.project(points)
    rows = [
        {"fish": f"f{i}", "keypoint": name, "u_left": uv_left[i, k, 0], "v_left": uv_left[i, k, 1],
         "u_right": uv_right[i, k, 0], "v_right": uv_right[i, k, 1]}
        for i in range(2) for k, name in enumerate(KEYPOINTS)
    ]
    lengths = measure_lengths(dlt, pd.DataFrame(rows))
    np.testing.assert_allclose(lengths["length_mm"], [30.0, 55.0], atol=1e-7)


@settings(max_examples=10)
@given(seed=st.integers(0, 2**31 - 1))
def test_as_pinhole_inverts_from_camera(seed):
    rng = np.random.default_rng(seed)
    rig = random_rig(rng, distortion=False).in_air()
    origin = np.array([0.0, 0.0, 300.0])
    for camera in (rig.left, rig.right):
        K, R, t = DLTCamera.from_camera(camera, origin).as_pinhole()
        # The DLT's world frame is the rig's moved to origin: p_cam = R (p - origin) + t.
        np.testing.assert_allclose(K, camera.K, rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(R, camera.R_cam_world, atol=1e-10)
        np.testing.assert_allclose(t - R @ origin, camera.t_cam_world, atol=1e-7)


def test_a_dlt_rig_as_pinhole_cameras_projects_and_measures_as_the_dlts(hand_rig, rng):
    skewed = DLTRig(DLTCamera.create(np.asarray(LEFT) + [0, 0.02, 0, 0, 0.01, 0, 0, 0, 0, 1e-5, 0], (1920, 1080)), hand_rig.right)
    for dlt in (hand_rig, skewed):
        rig = StereoRig.from_dlt(dlt)
        assert rig.port_left is None and rig.port_right is None and np.allclose(rig.left.R_cam_world, np.eye(3))
        # The same points in the left camera's frame: p_left = R_left p_board + t_left.
        _, R_left, t_left = dlt.left.as_pinhole()
        p_board = rng.uniform([-200, -100, 0], [200, 100, 800], (40, 3))
        expected = dlt.project(p_board)
        got = rig.project(p_board @ np.asarray(R_left).T + np.asarray(t_left))
        np.testing.assert_allclose(got[0], expected[0], atol=1e-7)
        np.testing.assert_allclose(got[1], expected[1], atol=1e-7)
        # Distances between triangulated points are the DLT's.
        a, b = rig.triangulate(expected[0], expected[1]).p_world, dlt.triangulate(expected[0], expected[1]).p_world
        np.testing.assert_allclose(np.linalg.norm(a[1:] - a[:-1], axis=-1), np.linalg.norm(b[1:] - b[:-1], axis=-1), rtol=1e-9)
