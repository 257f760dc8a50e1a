import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from fishnb.geometry.axial import axial_crossings, side_view
from fishnb.geometry.camera import Camera
from fishnb.geometry.port import FlatPort, backproject, project, refract
from fishnb.geometry.polynomial import project_polynomial
from tests.geometry_cases import RIG_CASES, SEEDS, pixel_grid, rig_from_seed, rig_of_family

from fishnb.geometry.camera import pixel_to_direction

project_jit = eqx.filter_jit(project)
backproject_jit = eqx.filter_jit(backproject)
project_polynomial_jit = eqx.filter_jit(project_polynomial)


@eqx.filter_jit
def _refracted_directions(camera, port, uv):
    d_air, _ = pixel_to_direction(camera, uv)
    d_glass, _ = refract(d_air, port.normal, port.n_air / port.n_glass)
    d_water, _ = refract(d_glass, port.normal, port.n_glass / port.n_water)
    return d_air, d_glass, d_water


def _uv_of(camera, port, p, distance, thickness, n_water):
    moved = FlatPort(port.normal, distance, thickness, port.n_air, port.n_glass, n_water)
    return project(camera, moved, p)[0]


_uv_of_jit = eqx.filter_jit(_uv_of)


@eqx.filter_jit
def _jacobians(camera, port, args):
    f = lambda *a: _uv_of(camera, port, *a)
    forward = [jax.jacfwd(f, argnums=i)(*args) for i in range(len(args))]
    reverse = [jax.jacrev(f, argnums=i)(*args) for i in range(len(args))]
    return forward, reverse


def _angle_sines(d, normal):
    return np.linalg.norm(np.cross(d, normal), axis=-1)


@given(RIG_CASES)
def test_snell_law_holds_at_each_interface(case):
    family, seed = case
    rig = rig_of_family(family, seed)
    camera, port = rig.view("right")
    d_air, d_glass, d_water = _refracted_directions(camera, port, jnp.asarray(pixel_grid(camera, (9, 7))))
    n = np.asarray(port.normal)
    s_air, s_glass, s_water = (_angle_sines(np.asarray(d), n) for d in (d_air, d_glass, d_water))
    np.testing.assert_allclose(float(port.n_air) * s_air, float(port.n_glass) * s_glass, atol=1e-12)
    np.testing.assert_allclose(float(port.n_glass) * s_glass, float(port.n_water) * s_water, atol=1e-12)
    # Each refracted ray stays in the plane of the incident ray and the normal.
    coplanar = np.einsum("ij,ij->i", np.cross(np.asarray(d_air), n), np.asarray(d_water))
    np.testing.assert_allclose(coplanar, 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(d_water), axis=-1), 1.0, atol=1e-12)


def test_normal_incidence_passes_straight():
    port = FlatPort.create((0.0, 0.0, 1.0), 40.0, 10.0)
    d, valid = refract(jnp.array([0.0, 0.0, 1.0]), port.normal, 1.0 / 1.5)
    assert bool(valid)
    np.testing.assert_allclose(np.asarray(d), [0.0, 0.0, 1.0], atol=1e-15)
    camera = Camera.create([[1000.0, 0, 500], [0, 1000.0, 400], [0, 0, 1]], size=(1001, 801))
    uv, ok = project(camera, port, jnp.array([0.0, 0.0, 300.0]))
    np.testing.assert_allclose(np.asarray(uv), [500.0, 400.0], atol=1e-12)


def test_total_internal_reflection_is_nan_and_masked():
    grazing = jnp.array([np.sin(1.2), 0.0, np.cos(1.2)])
    d, valid = refract(grazing, jnp.array([0.0, 0.0, 1.0]), 1.5)  # glass -> air beyond the critical angle
    assert not bool(valid) and np.isnan(np.asarray(d)).all()


@given(RIG_CASES, st.sampled_from([1.0, 40.0, 400.0, 2000.0]), st.sampled_from(["left", "right"]))
def test_project_backproject_round_trip_over_the_whole_image(case, depth_mm, side):
    family, seed = case
    rig = rig_of_family(family, seed)
    camera, port = rig.view(side)
    uv = pixel_grid(camera)
    ray = backproject_jit(camera, port, jnp.asarray(uv))
    assert bool(ray.valid.all())
    p_world = ray.origin + (depth_mm / (ray.direction @ port.normal))[:, None] * ray.direction
    # Fewer Newton steps than the default, to keep a margin.
    back, valid = project_jit(camera, port, p_world, 5)
    assert bool(valid.all())
    assert np.abs(np.asarray(back) - uv).max() < 1e-6


@given(SEEDS)
def test_polynomial_reference_agrees_with_newton(seed):
    rig = rig_from_seed(seed)
    camera, port = rig.view("left")
    ray = backproject_jit(camera, port, jnp.asarray(pixel_grid(camera, (7, 6))))
    p_world = ray.origin + 250.0 * ray.direction
    newton, _ = project_jit(camera, port, p_world)
    reference, valid = project_polynomial_jit(camera, port, p_world)
    assert bool(valid.all())
    assert np.abs(np.asarray(newton) - np.asarray(reference)).max() < 1e-5


@given(RIG_CASES)
def test_projection_gradients_match_finite_differences(case):
    family, seed = case
    rig = rig_of_family(family, seed)
    camera, port = rig.view("right")
    args = (jnp.array([30.0, -20.0, 250.0]), port.distance, port.thickness, port.n_water)
    forward, reverse = _jacobians(camera, port, args)
    for i, h in enumerate([1e-4, 1e-5, 1e-5, 1e-7]):
        np.testing.assert_allclose(np.asarray(forward[i]), np.asarray(reverse[i]), rtol=1e-9, atol=1e-9)
        directions = np.eye(3) if i == 0 else np.ones((1,))
        for k, e in enumerate(directions):
            plus, minus = list(args), list(args)
            plus[i], minus[i] = args[i] + h * e, args[i] - h * e
            numeric = (_uv_of_jit(camera, port, *plus) - _uv_of_jit(camera, port, *minus)) / (2 * h)
            analytic = forward[i][:, k] if i == 0 else forward[i]
            np.testing.assert_allclose(np.asarray(analytic), np.asarray(numeric), rtol=1e-5, atol=1e-5)


def test_batch_shapes():
    rig = rig_from_seed(1)
    camera, port = rig.view("left")
    for shape in [(), (5,), (2, 3)]:
        p = jnp.broadcast_to(jnp.array([10.0, 5.0, 300.0]), (*shape, 3))
        uv, valid = project_jit(camera, port, p)
        assert uv.shape == (*shape, 2) and valid.shape == shape
        ray = backproject_jit(camera, port, uv)
        assert ray.origin.shape == (*shape, 3) and ray.valid.shape == shape
    assert jax.vmap(lambda p: project(camera, port, p)[0])(jnp.ones((4, 3)) * 300).shape == (4, 2)


def test_invalid_inputs_are_values_not_exceptions():
    port = FlatPort.create((0.0, 0.0, 1.0), 40.0, 10.0)
    camera = Camera.create([[1000.0, 0, 500], [0, 1000.0, 400], [0, 0, 1]], size=(1001, 801))
    points = jnp.array([[0.0, 0.0, 45.0], [0.0, 0.0, 20.0], [0.0, 0.0, 300.0]])  # in glass, in air, in water
    uv, valid = project(camera, port, points)
    assert valid.tolist() == [False, False, True]
    assert np.isnan(np.asarray(uv[:2])).all()
    # A camera on the water side of the glass: nothing projects, nothing back-projects.
    wet = FlatPort.create((0.0, 0.0, 1.0), -5.0, 10.0)
    assert not bool(project(camera, wet, points)[1].any())
    assert not bool(backproject(camera, wet, jnp.array([500.0, 400.0])).valid)
    # A camera looking along the glass: its rays never reach it.
    sideways = FlatPort.create((1.0, 0.0, 0.0), 40.0, 10.0)
    ray = backproject(camera, sideways, jnp.array([[500.0, 400.0]]))
    assert not bool(ray.valid[0]) and np.isnan(np.asarray(ray.origin)).all()


def test_gradients_are_finite_next_to_invalid_points():
    port = FlatPort.create((0.0, 0.0, 1.0), 40.0, 10.0)
    camera = Camera.create([[1000.0, 0, 500], [0, 1000.0, 400], [0, 0, 1]], size=(1001, 801))
    points = jnp.array([[0.0, 0.0, 20.0], [10.0, 0.0, 300.0], [0.0, 0.0, 300.0]])

    def total(distance):
        moved = FlatPort(port.normal, distance, port.thickness, port.n_air, port.n_glass, port.n_water)
        uv, valid = project(camera, moved, points)
        return jnp.sum(jnp.where(valid[:, None], uv, 0.0))

    assert np.isfinite(float(jax.grad(total)(port.distance)))


def test_a_port_of_air_is_a_pinhole_and_glass_makes_the_camera_axial():
    angles_deg = np.array([-40, -25, -10, 0, 15, 30, 45])
    air, water = (side_view(FlatPort.create(**indices), angles_deg=angles_deg) for indices in ({"n_glass": 1.0, "n_water": 1.0}, {}))
    assert np.isnan(air.crossing_mm[3]) and np.allclose(np.delete(air.crossing_mm, 3), 0.0, atol=1e-6)
    steeper = np.argsort(np.abs(angles_deg))[1:]  # the ray on the axis has no crossing
    assert (np.diff(water.crossing_mm[steeper]) < 0).all()  # steeper rays cross further behind the centre
    camera = rig_from_seed(0).left
    assert np.allclose(axial_crossings(camera, FlatPort(camera.optical_axis_world, 40.0, 10.0, 1.0, 1.0, 1.0)).crossing_mm, 0.0, atol=1e-6)
