import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given

from fishnb.geometry.port import Ray, project
from fishnb.geometry.triangulate import closest_point, triangulate
from fishnb.synth.keypoints import random_fish_in_view
from tests.geometry_cases import RIG_CASES, rig_from_seed, rig_of_family

triangulate_jit = eqx.filter_jit(triangulate)


def _points_in_view(rig, seed, n=40):
    points, _ = random_fish_in_view(rig, np.random.default_rng(seed), n)
    return points.reshape(-1, 3)


@given(RIG_CASES)
def test_noise_free_pixels_triangulate_exactly(case):
    family, seed = case
    rig = rig_of_family(family, seed)
    p_world = _points_in_view(rig, seed)
    uv_left, uv_right, _, _ = rig.project(p_world)
    result = triangulate_jit(rig.left, rig.port_left, rig.right, rig.port_right, uv_left, uv_right)
    assert bool(result.valid.all())
    assert np.abs(np.asarray(result.p_world) - p_world).max() < 1e-6
    assert float(result.reprojection_px.max()) < 1e-6
    assert float(result.ray_gap_mm.max()) < 1e-6


def test_refinement_lowers_the_reprojection_error_of_noisy_pixels():
    rig = rig_from_seed(7)
    p_world = _points_in_view(rig, 7)
    uv_left, uv_right, _, _ = rig.project(p_world)
    noise = np.random.default_rng(0).normal(0.0, 1.0, (2, *uv_left.shape))
    args = (rig.left, rig.port_left, rig.right, rig.port_right, uv_left + noise[0], uv_right + noise[1])
    midpoint = triangulate_jit(*args)
    refined = triangulate_jit(*args, refine=True)
    assert bool(refined.valid.all())
    before = np.sum(np.asarray(midpoint.reprojection_px) ** 2, -1)
    after = np.sum(np.asarray(refined.reprojection_px) ** 2, -1)
    assert np.all(after <= before + 1e-9) and after.mean() < before.mean()
    # The refined points are minima: the gradient of the squared reprojection error vanishes.
    gradient = _error_gradient(rig, refined.p_world, *args[4:])
    assert float(jnp.abs(gradient).max()) < 1e-4


@eqx.filter_jit
def _error_gradient(rig, p_world, uv_left, uv_right):
    return jax.vmap(jax.grad(lambda p, a, b: _squared_error(rig, p, a, b)))(p_world, uv_left, uv_right)


def _squared_error(rig, p, uv_left, uv_right):
    a, _ = project(rig.left, rig.port_left, p)
    b, _ = project(rig.right, rig.port_right, p)
    return jnp.sum((a - uv_left) ** 2) + jnp.sum((b - uv_right) ** 2)


def test_parallel_rays_are_invalid():
    ray_a = Ray(jnp.zeros((1, 3)), jnp.array([[0.0, 0.0, 1.0]]), jnp.array([True]))
    ray_b = Ray(jnp.array([[10.0, 0.0, 0.0]]), jnp.array([[0.0, 0.0, 1.0]]), jnp.array([True]))
    point, _, valid = closest_point(ray_a, ray_b)
    assert not bool(valid[0]) and np.isnan(np.asarray(point)).all()


def test_rays_that_meet_behind_the_cameras_are_invalid():
    # Diverging rays: their closest points lie behind both origins.
    ray_a = Ray(jnp.zeros((1, 3)), jnp.array([[-0.1, 0.0, 1.0]]) / np.hypot(0.1, 1.0), jnp.array([True]))
    ray_b = Ray(jnp.array([[10.0, 0.0, 0.0]]), jnp.array([[0.1, 0.0, 1.0]]) / np.hypot(0.1, 1.0), jnp.array([True]))
    _, _, valid = closest_point(ray_a, ray_b)
    assert not bool(valid[0])


def test_in_air_triangulation_ignores_the_glass():
    rig = rig_from_seed(3).in_air()
    p_world = np.array([[10.0, -5.0, 300.0], [-40.0, 20.0, 150.0]])
    uv_left, uv_right, _, _ = rig.project(p_world)
    result = rig.triangulate(uv_left, uv_right)
    np.testing.assert_allclose(np.asarray(result.p_world), p_world, atol=1e-8)


def test_batch_shapes_are_kept():
    rig = rig_from_seed(5)
    p_world = _points_in_view(rig, 5, n=6).reshape(2, 15, 3)
    uv_left, uv_right, _, _ = rig.project(p_world)
    result = rig.triangulate(uv_left, uv_right)
    assert result.p_world.shape == (2, 15, 3)
    assert result.reprojection_px.shape == (2, 15, 2)
    assert result.valid.shape == (2, 15)
