"""Length standard errors: Jacobians against finite differences, z-scores on a catalogue of known-truth cases, the tables.

A standard error is right when the errors it predicts scatter as it says:
``z = (measured - true) / length_sd_mm`` must have unit spread and its 95 %
intervals must cover 95 % of the true lengths, for pixel noise of any size
per keypoint and for rigs drawn from their calibration's covariance.
"""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from fishnb.calibration.covariance import PARAMETER_NAMES, rig_covariance, rig_model, rig_parameters, views_at
from fishnb.cli import main
from fishnb.detect.oracle import OracleDetector
from fishnb.evaluate import read_truth
from fishnb.formats.rig_file import load_rig, save_rig
from fishnb.geometry.triangulate import triangulate
from fishnb.keypoints import KEYPOINTS
from fishnb.rig import StereoRig
from fishnb.stereo.config import PipelineConfig
from fishnb.stereo.pipeline import measure_pair
from fishnb.stereo.uncertainty import CHUNK_FISH, detector_keypoint_sd_px, fish_uncertainty, keypoint_sd_px
from fishnb.synth.keypoints import keypoint_table, random_fish_in_view
from fishnb.synth.rig import paper_rig
from tests.geometry_cases import rig_from_seed

SAMPLE = "data/sample/wBG"
# Calibration-like uncertainty: 0.05 deg normal, 0.1 mm glass, 0.02 deg / 0.1 mm stereo pose, 1 px / 0.2 % intrinsics.
SD_THETA = np.array([np.radians(0.05)] * 2 + [0.1] + [np.radians(0.02)] * 3 + [0.1] * 3 + [1.0, 1.0, 1.0, 1.0, 2e-3, 2e-3, 2e-4, 2e-4, 2e-3] * 2)


def with_covariance(rig: StereoRig, covariance: np.ndarray) -> StereoRig:
    """The rig with a calibration report holding ``covariance`` over all 27 parameters."""
    return rig.with_extra(calibration={"uncertainty": {"names": list(PARAMETER_NAMES), "covariance": covariance.tolist()}})


def fish_pixels(rig, seed: int, n: int):
    points, lengths = random_fish_in_view(rig, np.random.default_rng(seed), n, depth_mm=(40.0, 450.0))
    uv_left, uv_right, _, _ = (np.array(a) for a in rig.project(points))
    return uv_left, uv_right, lengths


def lengths_of(rig, uv_left, uv_right) -> np.ndarray:
    p = np.asarray(rig.triangulate(uv_left.reshape(-1, 2), uv_right.reshape(-1, 2)).p_world).reshape(*uv_left.shape[:2], 3)
    return np.linalg.norm(p[:, 0] - p[:, -1], axis=-1)


def assert_standard_normal(z: np.ndarray):
    """Unit spread and 95 % coverage, within the sampling error of ``len(z)`` draws."""
    spread = 3.0 / np.sqrt(2 * len(z))
    assert abs(np.std(z) - 1.0) < spread, np.std(z)
    assert abs(np.mean(np.abs(z) < 1.96) - 0.95) < 3 * np.sqrt(0.05 * 0.95 / len(z)), np.mean(np.abs(z) < 1.96)


@pytest.mark.parametrize("seed", [3, 11])
def test_jacobians_match_finite_differences(seed):
    rig = rig_from_seed(seed)
    uv_left, uv_right, _ = fish_pixels(rig, seed, 4)
    points = fish_uncertainty(with_covariance(rig, np.eye(27)), uv_left, uv_right, np.ones((4, 5)), np.ones((4, 5))).jacobians
    uv_left, uv_right = uv_left.reshape(-1, 2), uv_right.reshape(-1, 2)
    model, theta = rig_model(rig), rig_parameters(rig)
    # Central differences, every perturbation in one batched call.
    point = jax.jit(jax.vmap(lambda th, l, r: triangulate(*views_at(model, th), l, r).p_world))
    h = 1e-4
    pixel_steps = h * np.eye(4)
    for i in (0, 9, 19):
        ahead = np.asarray(point(np.tile(theta, (4, 1)), uv_left[i] + pixel_steps[:, :2], uv_right[i] + pixel_steps[:, 2:]))
        behind = np.asarray(point(np.tile(theta, (4, 1)), uv_left[i] - pixel_steps[:, :2], uv_right[i] - pixel_steps[:, 2:]))
        pixel_fd = ((ahead - behind) / (2 * h)).T
        np.testing.assert_allclose(points.jac_px[i], pixel_fd, atol=1e-7 * np.abs(pixel_fd).max())
        steps = np.where(np.arange(27) >= 9, 1e-6 * np.abs(theta) + 1e-8, 1e-6)
        shifts = np.diag(steps)
        pixels = lambda uv: np.tile(uv, (27, 1))
        rig_fd = ((np.asarray(point(theta + shifts, pixels(uv_left[i]), pixels(uv_right[i]))) - np.asarray(point(theta - shifts, pixels(uv_left[i]), pixels(uv_right[i])))) / (2 * steps[:, None])).T
        # Columns scaled by their parameter's typical uncertainty: what matters for the propagated variance.
        np.testing.assert_allclose(points.jac_theta[i] * SD_THETA, rig_fd * SD_THETA, atol=1e-5 * np.abs(rig_fd * SD_THETA).max())
    assert np.isfinite(points.jac_theta).all() and points.valid.all()


@pytest.mark.parametrize("rig", [paper_rig(), rig_from_seed(5), rig_from_seed(17)], ids=["paper", "random5", "random17"])
def test_pixel_noise_z_scores_are_standard_normal(rig):
    """Pixel noise of 0.3-4 px, drawn per keypoint and image: the z-scores of the lengths are N(0, 1)."""
    rng = np.random.default_rng(1)
    uv_left, uv_right, lengths = fish_pixels(rig, 2, 800)
    sd_left, sd_right = rng.uniform(0.3, 4.0, uv_left.shape[:2]), rng.uniform(0.3, 4.0, uv_left.shape[:2])
    noisy_left = uv_left + rng.normal(size=uv_left.shape) * sd_left[..., None]
    noisy_right = uv_right + rng.normal(size=uv_right.shape) * sd_right[..., None]
    spread = fish_uncertainty(rig, noisy_left, noisy_right, sd_left, sd_right)
    assert_standard_normal((lengths_of(rig, noisy_left, noisy_right) - lengths) / spread.length.sd_mm)
    assert np.all(spread.length.rig_mm2 == 0)  # a rig without a calibration report is exact


def test_rig_covariance_z_scores_are_standard_normal():
    """Rigs drawn from a calibration covariance image the fish; the nominal rig measures them: z ~ N(0, 1)."""
    rig = with_covariance(rig_from_seed(8), np.diag(SD_THETA**2))
    covariance, model, theta = rig_covariance(rig), rig_model(rig), rig_parameters(rig)
    rng = np.random.default_rng(2)
    uv_left, uv_right, lengths = fish_pixels(rig, 4, 400)
    points = np.asarray(rig.triangulate(uv_left.reshape(-1, 2), uv_right.reshape(-1, 2)).p_world).reshape(-1, 5, 3)
    z = []
    for fish in range(len(lengths)):  # each fish seen through its own draw of the rig
        left, port_left, right, port_right = views_at(model, jnp.asarray(rng.multivariate_normal(theta, covariance)))
        true_rig = StereoRig(left, right, port_left, port_right)
        seen_left, seen_right, _, _ = (np.asarray(a)[None] for a in true_rig.project(points[fish]))
        spread = fish_uncertainty(rig, seen_left, seen_right, np.zeros((1, 5)), np.zeros((1, 5)))
        z.append((lengths_of(rig, seen_left, seen_right)[0] - lengths[fish]) / spread.length.sd_mm[0])
    assert_standard_normal(np.array(z))


def test_keypoint_covariance_parts_add_up():
    rig = with_covariance(rig_from_seed(9), np.diag(SD_THETA**2))
    uv_left, uv_right, _ = fish_pixels(rig, 9, 6)
    sd = np.full((6, 5), 1.5)
    both = fish_uncertainty(rig, uv_left, uv_right, sd, sd)
    pixels_only = fish_uncertainty(rig.with_extra(calibration={}), uv_left, uv_right, sd, sd)
    rig_only = fish_uncertainty(rig, uv_left, uv_right, 0 * sd, 0 * sd)
    np.testing.assert_allclose(both.keypoint_cov_mm2, pixels_only.keypoint_cov_mm2 + rig_only.keypoint_cov_mm2, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(both.length.keypoints_mm2, pixels_only.length.keypoints_mm2, rtol=1e-9)
    np.testing.assert_allclose(both.length.rig_mm2, rig_only.length.rig_mm2, rtol=1e-9)
    assert np.all(np.linalg.eigvalsh(both.keypoint_cov_mm2) > 0)


def test_fish_in_several_chunks_get_what_each_gets_alone():
    """Fish go through the compiled function CHUNK_FISH at a time: 2.5 chunks' worth, a missing keypoint among them,
    give each fish what it gets on its own (its chunk, its padding and its neighbours change nothing)."""
    rig = with_covariance(rig_from_seed(9), np.diag(SD_THETA**2))
    n = 2 * CHUNK_FISH + CHUNK_FISH // 2
    uv_left, uv_right, _ = fish_pixels(rig, 4, n)
    uv_left[CHUNK_FISH + 1, 2] = np.nan
    sd = np.random.default_rng(4).uniform(0.5, 3.0, (n, 5))
    together = fish_uncertainty(rig, uv_left, uv_right, sd, sd)
    assert together.keypoint_cov_mm2.shape == (n, 5, 3, 3) and together.jacobians.jac_px.shape[0] == 5 * n
    for i in (0, CHUNK_FISH - 1, CHUNK_FISH, CHUNK_FISH + 1, n - 1):
        alone = fish_uncertainty(rig, uv_left[i : i + 1], uv_right[i : i + 1], sd[i : i + 1], sd[i : i + 1])
        np.testing.assert_allclose(together.keypoint_cov_mm2[i], alone.keypoint_cov_mm2[0], rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose([part[i] for part in together.length], [part[0] for part in alone.length], rtol=1e-9)
        np.testing.assert_allclose(together.jacobians.jac_px[5 * i : 5 * i + 5], alone.jacobians.jac_px, rtol=1e-9, atol=1e-15)
    assert np.isnan(together.keypoint_cov_mm2[CHUNK_FISH + 1, 2]).all() and np.isfinite(together.keypoint_cov_mm2[CHUNK_FISH + 1, 0]).all()


def test_each_rig_gets_its_own_calibration_though_the_last_one_is_kept():
    """The rig's parameters are worked out once per rig object: switching rigs back and forth gives each rig's answer."""
    base = rig_from_seed(10)
    narrow, wide = with_covariance(base, np.diag(SD_THETA**2)), with_covariance(base, np.diag((3 * SD_THETA) ** 2))
    uv_left, uv_right, _ = fish_pixels(base, 10, 4)
    sd = np.ones((4, 5))
    first = fish_uncertainty(narrow, uv_left, uv_right, sd, sd).length.rig_mm2
    other = fish_uncertainty(wide, uv_left, uv_right, sd, sd).length.rig_mm2
    exact = fish_uncertainty(base, uv_left, uv_right, sd, sd).length.rig_mm2
    again = fish_uncertainty(narrow, uv_left, uv_right, sd, sd).length.rig_mm2
    np.testing.assert_allclose(other, 9 * first, rtol=1e-9)
    np.testing.assert_array_equal(again, first)
    assert np.all(exact == 0) and np.all(first > 0)


def test_missing_keypoints_give_nan_not_errors():
    rig = rig_from_seed(10)
    uv_left, uv_right, _ = fish_pixels(rig, 10, 3)
    uv_left[1, 0] = np.nan  # fish 1 has no mouth on the left
    spread = fish_uncertainty(rig, uv_left, uv_right, np.ones((3, 5)), np.ones((3, 5)))
    sd = np.asarray(spread.length.sd_mm)
    assert np.isnan(sd[1]) and np.isfinite(sd[[0, 2]]).all()
    assert np.isnan(spread.keypoint_cov_mm2[1, 0]).all() and np.isfinite(spread.keypoint_cov_mm2[1, 1:]).all()


def test_detector_model_widens_with_box_and_falls_with_confidence():
    boxes = np.array([[0.0, 0.0, 300.0, 100.0], [0.0, 0.0, 600.0, 200.0]])
    sd = detector_keypoint_sd_px(boxes, np.array([[0.6, 0.9, 0.99, 1.0, 0.0]] * 2))
    assert np.all(np.diff(sd[:, :4], axis=1) <= 0) and sd[0, 4] == sd[0].max()
    np.testing.assert_allclose(sd[1], 2 * sd[0])


def test_pipeline_reports_length_sd_from_the_oracle_noise():
    rig = load_rig(f"{SAMPLE}/rig.json")
    truth = read_truth(f"{SAMPLE}/truth.csv")
    pair = truth["pair"].iloc[0]
    left, right = OracleDetector(truth, 1.0, seed=3)(pair)
    np.testing.assert_array_equal(keypoint_sd_px(left), 1.0)
    config = PipelineConfig(keypoint_stage=False)
    one = measure_pair(rig, left, right, config=config, pair=pair)
    doubled = [replace(d, keypoint_sd_px=2 * d.keypoint_sd_px) for d in (left, right)]
    two = measure_pair(rig, *doubled, config=config, pair=pair)
    measured = one["length_raw_mm"].notna()
    assert measured.sum() >= 5
    assert (one.loc[measured, "length_sd_mm"] > 0).all() and one.loc[~measured, "length_sd_mm"].isna().all()
    # Without a calibration report the rig is exact, and the standard error is linear in the pixel noise.
    np.testing.assert_allclose(one["length_sd_rig_mm"].dropna(), 0.0)
    np.testing.assert_allclose(two["length_sd_mm"][measured], 2 * one["length_sd_mm"][measured], rtol=1e-9)
    assert list(one.columns).index("length_sd_mm") == list(one.columns).index("length_mm") + 1
    assert {f"{k}_sd_{a}" for k in KEYPOINTS for a in "xyz"} <= set(one.columns)
    assert (one["mouth_sd_px_left"] == 1.0).all() and (two["caudal_fin_sd_px_right"] == 2.0).all()


def test_lengths_cli_takes_sd_px_and_the_option(tmp_path, capsys):
    rig = rig_from_seed(14)
    points, _ = random_fish_in_view(rig, np.random.default_rng(14), 6)
    save_rig(rig, tmp_path / "rig.json")
    table = keypoint_table(rig, points)
    table.to_csv(tmp_path / "kp.csv", index=False)
    run = lambda *extra: main(["lengths", "--rig", str(tmp_path / "rig.json"), "--keypoints", str(tmp_path / "kp.csv"), "--out", str(tmp_path / "out.csv"), "--overwrite", *extra])
    assert run() == 0
    default = pd.read_csv(tmp_path / "out.csv")
    assert "1 px per keypoint" in capsys.readouterr().out
    assert run("--keypoint-sd-px", "3") == 0
    np.testing.assert_allclose(pd.read_csv(tmp_path / "out.csv")["length_sd_mm"], 3 * default["length_sd_mm"], rtol=1e-9)
    table.assign(sd_px=np.where(table["fish"] == "fish000", 2.0, np.nan)).to_csv(tmp_path / "kp.csv", index=False)
    assert run("--keypoint-sd-px", "0.5") == 0
    out = pd.read_csv(tmp_path / "out.csv")
    np.testing.assert_allclose(out["length_sd_mm"], default["length_sd_mm"] * np.where(out["fish"] == "fish000", 2.0, 0.5), rtol=1e-9)
    assert "sd_px column where given, else 0.5 px" in capsys.readouterr().out
    table.assign(sd_px=-1.0).to_csv(tmp_path / "kp.csv", index=False)
    assert run() == 2
    assert "column sd_px: -1 is negative" in capsys.readouterr().err
