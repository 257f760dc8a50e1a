"""Growth-curve fits against curves with known parameters (fishnb.growth.fit)."""

import logging

import jax
import numpy as np
import pytest

from fishnb.growth.fit import (
    Bootstrap, GrowthFit, IdentifiabilityLimits, fit_linear, fit_rows, fit_von_bertalanffy, held_out_linear, von_bertalanffy_mm,
)

TRUTH = (75.0, 0.015, -40.0)  # a cohort hatched 40 days before the first session
DAYS = np.arange(8) * 14.0


def test_exact_curve_is_recovered():
    fit, _ = fit_von_bertalanffy(DAYS, von_bertalanffy_mm(DAYS, *TRUTH), np.ones(8))
    np.testing.assert_allclose(fit.values, TRUTH, rtol=1e-6)
    assert fit.converged and fit.identifiable and fit.chi2 < 1e-10 and fit.dof == 5


def test_parameter_ellipse_and_central_region_are_what_the_figure_draws(rng):
    covariance = np.array([[16.0, -0.01, 0.0], [-0.01, 1e-5, 0.0], [0.0, 0.0, 1.0]])
    fit = GrowthFit(*TRUTH, covariance, 1.0, 5, 1.0, True, 8, 98.0)
    for radius in (1.0, 2.0):
        offsets = fit.ellipse(radius) - np.array(TRUTH[:2])[:, None]
        mahalanobis = np.einsum("in,ij,jn->n", offsets, np.linalg.inv(covariance[:2, :2]), offsets)
        np.testing.assert_allclose(mahalanobis, radius**2, rtol=1e-9)
    assert GrowthFit(*TRUTH, np.full((3, 3), np.nan), 1.0, 5, 1.0, False, 8, 98.0).ellipse() is None
    draws = rng.normal(size=(1000, 3))
    draws[:10, 1] = np.nan
    region = Bootstrap(draws, ("L_inf_mm", "k_per_day", "t0_day"), 1.0).central_region(0.96)
    assert len(region.draws) == 990 and np.isfinite(region.draws).all()
    inside = ((region.draws >= region.low) & (region.draws <= region.high)).all(1)
    assert region.outside == int((~inside).sum()) and 0.05 < region.outside / 990 < 0.1  # 2 % in each tail of each axis


def test_covariance_is_inverse_information_from_finite_differences():
    sd = np.linspace(0.5, 2.0, 8)
    fit, _ = fit_von_bertalanffy(DAYS, von_bertalanffy_mm(DAYS, *TRUTH), sd, absolute_sigma=True)
    step = np.array([1e-4, 1e-8, 1e-4])
    jacobian = np.stack([(von_bertalanffy_mm(DAYS, *(np.array(TRUTH) + dp)) - von_bertalanffy_mm(DAYS, *(np.array(TRUTH) - dp))) / (2 * h)
                         for dp, h in zip(np.diag(step), step)], axis=1)
    expected = np.linalg.inv(jacobian.T @ (jacobian / sd[:, None] ** 2))
    np.testing.assert_allclose(fit.covariance, expected, rtol=1e-5)


def test_gauss_newton_sd_matches_the_scatter_of_repeated_fits(rng):
    """Monte Carlo: 200 noisy copies (sd 1 mm) in one batched call; the spread and 68 % coverage are as reported."""
    sd = np.ones(8)
    noisy = von_bertalanffy_mm(DAYS, *TRUTH) + rng.normal(0, 1, (200, 8))
    natural, converged, _ = fit_rows(DAYS, noisy, sd)
    assert converged.mean() > 0.97
    fit, _ = fit_von_bertalanffy(DAYS, von_bertalanffy_mm(DAYS, *TRUTH), sd, absolute_sigma=True)
    reported = np.sqrt(np.diag(fit.covariance))
    ok = natural[converged]
    np.testing.assert_allclose(ok.std(axis=0), reported, rtol=0.25)
    coverage = (np.abs(ok - TRUTH) < reported).mean(axis=0)
    assert np.all((coverage > 0.58) & (coverage < 0.78)), coverage


def test_linear_fit_exact_and_slope_sd_formula():
    sd = np.array([1.0, 2.0, 1.0, 0.5, 1.0])
    day = np.array([0.0, 7.0, 14.0, 21.0, 35.0])
    line = fit_linear(day, 30.0 + 0.25 * day, sd, absolute_sigma=True)
    assert line.intercept_mm == pytest.approx(30.0) and line.slope_mm_per_day == pytest.approx(0.25)
    w = 1 / sd**2
    centre = (w * day).sum() / w.sum()
    assert line.slope_sd == pytest.approx(1 / np.sqrt((w * (day - centre) ** 2).sum()))


def test_short_span_is_not_identifiable_and_says_why():
    """Four sessions a week apart, late in life: L_inf and k trade off and the fit says so."""
    days = np.arange(4) * 7.0
    fit, _ = fit_von_bertalanffy(days, von_bertalanffy_mm(days, 75.0, 0.015, -97.5) + [0.3, -0.3, 0.2, -0.2], np.ones(4))
    assert not fit.identifiable
    assert any("plateau" in w or "interchangeable" in w or "slowing" in w for w in fit.warnings)
    assert abs(fit.correlation[0, 1]) > 0.95 or not np.isfinite(fit.correlation[0, 1])


def test_limits_are_adjustable():
    days = np.arange(5) * 14.0
    y = von_bertalanffy_mm(days, *TRUTH) + np.array([0.5, -0.5, 0.4, -0.4, 0.3])
    strict, _ = fit_von_bertalanffy(days, y, np.ones(5), limits=IdentifiabilityLimits(max_relative_sd_L_inf=1e-4))
    assert not strict.identifiable and any("L_inf is uncertain" in w for w in strict.warnings)


def test_a_session_with_a_huge_error_does_not_move_the_fit():
    y = von_bertalanffy_mm(DAYS, *TRUTH)
    wild = y.copy()
    wild[3] += 30.0
    sd = np.ones(8)
    sd[3] = 1e4
    fit, _ = fit_von_bertalanffy(DAYS, wild, sd)
    np.testing.assert_allclose(fit.values, TRUTH, rtol=1e-4)


def test_leave_one_out_and_bootstrap_rows_equal_separate_fits(rng):
    y = von_bertalanffy_mm(DAYS, *TRUTH) + rng.normal(0, 0.7, 8)
    sd = np.full(8, 0.7)
    boot = y + rng.normal(0, 0.7, (5, 8))
    fit, leave_one_out = fit_von_bertalanffy(DAYS, y, sd, boot)
    keep = np.arange(8) != 2
    alone, _ = fit_von_bertalanffy(DAYS[keep], y[keep], sd[keep])
    np.testing.assert_allclose(leave_one_out[2], alone.values, rtol=1e-5)
    again, _ = fit_von_bertalanffy(DAYS, boot[4], sd)
    np.testing.assert_allclose(fit.bootstrap.draws[4], again.values, rtol=1e-5)


def test_held_out_line_predicts_the_missing_session():
    day = np.arange(5) * 10.0
    expected, sd = held_out_linear(day, 20 + 0.3 * day, np.ones(5))
    np.testing.assert_allclose(expected, 20 + 0.3 * day)
    assert np.all(sd > 0)


def test_no_recompilation_for_other_session_counts_and_bootstrap_sizes():
    """Sessions are padded to 8 and rows to 256: one compiled solver serves 3-8 sessions with or without a bootstrap."""
    fit_von_bertalanffy(DAYS, von_bertalanffy_mm(DAYS, *TRUTH), np.ones(8))
    messages = []
    handler = logging.Handler()
    handler.emit = lambda record: messages.append(record.getMessage())
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    try:
        with jax.log_compiles(True):
            for n, boot in ((5, 0), (7, 200), (3, 50)):
                days = np.arange(n) * 12.0
                y = von_bertalanffy_mm(days, *TRUTH)
                fit_von_bertalanffy(days, y, np.ones(n), np.tile(y, (boot, 1)) if boot else None)
    finally:
        logger.removeHandler(handler)
    assert not [m for m in messages if "Compiling" in m and "_fit_rows" in m]
