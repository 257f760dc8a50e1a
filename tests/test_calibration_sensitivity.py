"""Calibration sensitivity: length uncertainty and bias against physics and Monte Carlo."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fishnb.calibration import sensitivity
from fishnb.calibration.covariance import point_at, rig_model, rig_parameters
from fishnb.synth.rig import paper_rig
from tests.geometry_cases import rig_of_family


@pytest.fixture(scope="module")
def rig():
    return paper_rig()


def test_water_index_matches_tabulated_values():
    # Fresh water at 20 C and 589 nm is 1.3330; sea water (35 permille) about 1.3394.
    assert sensitivity.water_index(20.0, 0.0) == pytest.approx(1.3330, abs=3e-4)
    assert sensitivity.water_index(20.0, 35.0) == pytest.approx(1.3394, abs=5e-4)
    assert sensitivity.water_index(30.0) < sensitivity.water_index(20.0) < sensitivity.water_index(5.0)


def test_no_error_no_bias(rig):
    result = sensitivity.bias_map(rig, [100.0, 300.0], [-0.2, 0.0, 0.2], 60.0)
    assert np.isfinite(result["bias_mm"]).any()
    np.testing.assert_allclose(np.nan_to_num(result["bias_mm"]), 0.0, atol=1e-6)


def test_water_index_scales_depth_not_width(rig):
    """To first order a flat port compresses depth by n_water: a wrong index scales
    the depth extent of a fish by n'/n and leaves its side-on extent alone."""
    n_used = 1.36
    depth_wise = sensitivity.bias_vs_depth(rig, [400.0], {"n": dict(n_water=n_used)}, 40.0, direction=(0.0, 0.0, 1.0))["n"]
    side_on = sensitivity.bias_vs_depth(rig, [400.0], {"n": dict(n_water=n_used)}, 40.0, direction=(1.0, 0.0, 0.0))["n"]
    expected = 100 * (n_used / float(rig.port.n_water) - 1)
    assert depth_wise[0] == pytest.approx(expected, rel=0.1)
    assert abs(side_on[0]) < 0.1 * expected


def test_a_right_camera_with_its_own_port_keeps_it():
    """A rig whose right camera looks through another pane (another distance and thickness): the propagation
    triangulates through both panes, the errors move both, and drawn rigs keep both."""
    rig = rig_of_family("own_right_port", 4)
    assert float(rig.port_right.thickness) != float(rig.port_left.thickness)
    ends, seen = sensitivity.fish_grid(rig, [150.0, 300.0], [-0.2, 0.0, 0.2], 60.0)
    assert seen.any()
    uv_left, uv_right, _, _ = rig.project(ends[seen])
    model, theta = rig_model(rig), jnp.asarray(rig_parameters(rig))
    points, valid = jax.vmap(lambda left, right: point_at(model, theta, left, right))(np.reshape(uv_left, (-1, 2)), np.reshape(uv_right, (-1, 2)))
    assert np.asarray(valid).all()
    np.testing.assert_allclose(np.asarray(points), ends[seen].reshape(-1, 3), atol=1e-6)
    np.testing.assert_allclose(np.nan_to_num(sensitivity.bias_map(rig, [150.0, 300.0], [-0.2, 0.0, 0.2], 60.0)["bias_mm"]), 0.0, atol=1e-6)
    moved = sensitivity.perturbed_rig(rig, distance_error_mm=1.5, normal_error_deg=0.5)
    for side in ("port_left", "port_right"):
        before, after = getattr(rig, side), getattr(moved, side)
        assert float(after.distance - before.distance) == pytest.approx(1.5)
        assert float(after.thickness) == float(before.thickness)
        assert np.degrees(np.arccos(np.clip(float(after.normal @ before.normal), -1, 1))) == pytest.approx(0.5, rel=1e-6)
    covariance = np.zeros((27, 27))
    covariance[2, 2] = 1.0  # the glass distance alone
    for drawn in sensitivity.sample_rigs(rig, covariance, 3, np.random.default_rng(5)):
        shift = float(drawn.port_left.distance - rig.port_left.distance)
        assert shift != 0.0
        assert float(drawn.port_right.distance - rig.port_right.distance) == pytest.approx(shift, abs=1e-9)
        assert float(drawn.port_right.thickness) == float(rig.port_right.thickness)


@pytest.mark.slow
@pytest.mark.parametrize("family", ["paper", "own_right_port"])
def test_standard_error_matches_monte_carlo(family):
    rig = rig_of_family(family, 3)
    std = np.array([np.radians(0.05)] * 2 + [0.3] + [np.radians(0.01)] * 3 + [0.2] * 3)
    covariance = np.diag(std**2)
    ends, seen = sensitivity.fish_grid(rig, [150.0, 400.0], [0.0, 0.2], 60.0, direction=(1.0, 0.0, 0.5))
    assert seen.all()
    linear = sensitivity.length_standard_error(rig, covariance, ends)
    samples = np.stack([
        np.linalg.norm(np.diff(np.asarray(r.triangulate(*rig.project(ends)[:2]).p_world), axis=-2)[..., 0, :], axis=-1)
        for r in sensitivity.sample_rigs(rig, covariance, 300, np.random.default_rng(4))
    ])
    np.testing.assert_allclose(samples.std(axis=0), linear, rtol=0.15)
    assert (linear > 0).all()


@pytest.mark.parametrize("n", [0, 1, sensitivity.JACOBIAN_CHUNK, sensitivity.JACOBIAN_CHUNK + 45])
def test_end_jacobians_run_in_chunks_of_one_shape(monkeypatch, n):
    """Every call of the compiled Jacobians gets JACOBIAN_CHUNK fish, and the rows come back in order, n of them."""
    from fishnb.geometry.uncertainty import PointJacobians

    shapes = []

    def fake(model, theta, uv_left, uv_right):  # each row's Jacobians carry its own pixels, so the order shows
        shapes.append(uv_left.shape)
        return tuple(PointJacobians(uv_left[:, end, :1].repeat(3, 1), uv_right[:, end, None, :].repeat(3, 1), np.zeros((len(uv_left), 3, 1)),
                                    np.ones(len(uv_left), bool)) for end in (0, 1))

    monkeypatch.setattr(sensitivity, "_chunk_jacobians", fake)
    uv_left = np.arange(n * 4, dtype=float).reshape(n, 2, 2)
    a, b = sensitivity._end_jacobians(None, None, uv_left, uv_left + 0.5)
    assert set(shapes) == {(sensitivity.JACOBIAN_CHUNK, 2, 2)} and len(shapes) == max(-(-n // sensitivity.JACOBIAN_CHUNK), 1)
    assert len(a.p_world) == len(b.valid) == n
    np.testing.assert_array_equal(a.p_world[:, 0], uv_left[:, 0, 0])
    np.testing.assert_array_equal(b.jac_px[:, 0], uv_left[:, 1] + 0.5)
