"""Calibration sensitivity: length uncertainty and bias against physics and Monte Carlo."""

import numpy as np
import pytest

from fishnb.calibration import sensitivity
from fishnb.synth.rig import paper_rig, random_rig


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


@pytest.mark.slow
def test_standard_error_matches_monte_carlo():
    rig = random_rig(np.random.default_rng(3))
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
