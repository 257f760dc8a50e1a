import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fishnb.geometry.camera import (
    Camera,
    distort,
    fold_radius,
    pixel_to_direction,
    project_in_air,
    undistort,
)
from tests.geometry_cases import pixel_grid

K = np.array([[1740.0, 0.0, 1224.0], [0.0, 1745.0, 1020.0], [0.0, 0.0, 1.0]])
DIST14 = np.array([-0.12, 0.08, 0.001, -0.0005, -0.02, 0.01, 0.002, 0.001, 0.001, -0.0002, 0.0005, 0.0001, 0.01, -0.02])


@pytest.mark.parametrize("n", [4, 5, 8, 12, 14])
def test_projection_matches_opencv(n, rng):
    camera = Camera.create(K, DIST14[:n], size=(2448, 2048))
    p_cam = rng.uniform([-200, -160, 300], [200, 160, 600], (500, 3))
    uv, valid = project_in_air(camera, jnp.asarray(p_cam))
    expected, _ = cv2.projectPoints(p_cam, np.zeros(3), np.zeros(3), K, DIST14[:n])
    assert valid.all()
    np.testing.assert_allclose(np.asarray(uv), expected[:, 0], atol=1e-8)


def test_pose_convention_matches_opencv(rng):
    rvec = np.array([0.05, -0.2, 0.1])
    t = np.array([-100.0, 3.0, 5.0])
    camera = Camera.create(K, DIST14[:5], cv2.Rodrigues(rvec)[0], t)
    p_world = rng.uniform([-100, -80, 300], [100, 80, 500], (50, 3))
    uv, _ = project_in_air(camera, jnp.asarray(p_world))
    expected, _ = cv2.projectPoints(p_world, rvec, t, K, DIST14[:5])
    np.testing.assert_allclose(np.asarray(uv), expected[:, 0], atol=1e-8)


@pytest.mark.parametrize("dist", [DIST14[:5], DIST14, np.array([-0.3, 0.1, 0.0, 0.0, 0.0])])
def test_undistortion_is_exact_over_the_whole_image(dist):
    camera = Camera.create(K, dist, size=(2448, 2048))
    uv = pixel_grid(camera, (49, 41))
    d_world, valid = pixel_to_direction(camera, jnp.asarray(uv))
    back, ok = project_in_air(camera, 500.0 * d_world)
    assert valid.all() and ok.all()
    assert np.abs(np.asarray(back) - uv).max() < 1e-9


def test_opencv_default_undistortion_is_not_exact_at_the_corners():
    """The reason for Newton: OpenCV's default fixed-point iterations leave a visible residual at strong distortion."""
    dist = np.array([-0.3, 0.1, 0.0, 0.0, 0.0])
    camera = Camera.create(K, dist, size=(2448, 2048))
    corner = np.array([[0.0, 0.0], [2447.0, 2047.0]])
    xy_cv = cv2.undistortPoints(corner[:, None], K, dist)[:, 0]
    back_cv = np.asarray(project_in_air(camera, jnp.asarray(np.c_[xy_cv, np.ones(2)]))[0])
    d, _ = pixel_to_direction(camera, jnp.asarray(corner))
    back = np.asarray(project_in_air(camera, d)[0])
    assert np.abs(back_cv - corner).max() > 1e-3
    assert np.abs(back - corner).max() < 1e-9


def test_batch_shapes():
    camera = Camera.create(K, DIST14[:5])
    for shape in [(), (7,), (3, 4)]:
        uv = jnp.full((*shape, 2), 500.0)
        d, valid = pixel_to_direction(camera, uv)
        assert d.shape == (*shape, 3) and valid.shape == shape
        xy, ok = undistort(camera.dist, jnp.zeros((*shape, 2)))
        assert xy.shape == (*shape, 2) and ok.shape == shape


def test_points_behind_the_camera_are_invalid():
    camera = Camera.create(K, DIST14[:5])
    uv, valid = project_in_air(camera, jnp.array([[0.0, 0.0, -100.0], [0.0, 0.0, 100.0]]))
    assert valid.tolist() == [False, True]
    assert np.isnan(uv[0]).all() and np.isfinite(uv[1]).all()


def test_points_beyond_the_distortion_fold_are_invalid():
    """Far outside the field of view the radial polynomial folds back into the image."""
    dist = np.array([-0.3, 0.0, 0.0, 0.0, 0.0])  # r (1 - 0.3 r^2) peaks at r = 1/sqrt(0.9)
    camera = Camera.create(K, dist)
    np.testing.assert_allclose(float(fold_radius(camera.dist)), 1 / np.sqrt(0.9), atol=5e-3)
    uv, valid = project_in_air(camera, jnp.array([[0.5, 0.0, 1.0], [1.5, 0.0, 1.0]]))
    assert valid.tolist() == [True, False]


def test_distortion_gradient_matches_finite_differences():
    xy = jnp.array([0.3, -0.2])
    jac = jax.jacfwd(lambda p: distort(jnp.asarray(np.r_[DIST14]), p))(xy)
    eps = 1e-6
    numeric = np.stack(
        [(distort(jnp.asarray(DIST14), xy + eps * e) - distort(jnp.asarray(DIST14), xy - eps * e)) / (2 * eps) for e in np.eye(2)],
        axis=1,
    )
    np.testing.assert_allclose(np.asarray(jac), numeric, rtol=1e-7, atol=1e-9)


def test_the_shapes_in_the_annotations_are_checked_in_the_tests():
    """conftest's import hook is on: a rotation vector of 4 numbers is refused by the annotation ``*batch 3``."""
    from jaxtyping import TypeCheckError

    from fishnb.geometry.rotation import rotvec_to_matrix

    assert rotvec_to_matrix(jnp.zeros(3)).shape == (3, 3)
    with pytest.raises(TypeCheckError):
        rotvec_to_matrix(jnp.zeros(4))
