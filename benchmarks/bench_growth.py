"""Growth statistics: speed of the batched fit against a per-refit loop, and recovery of known growth.

Baseline (same run): the bootstrap refits done the usual way, one
``scipy.optimize.curve_fit`` per resample in a Python loop, against fishnb's
single vmapped, jitted optimistix call over all refits.  Accuracy: simulated
cohort tanks (``fishnb.growth.simulate_sessions``, 8 sessions 14 days apart,
60 fish) over several seeds - errors in units of the reported sigma and the
share of 1-sigma intervals that cover the truth.
"""

import time

import numpy as np
from scipy.optimize import curve_fit

import fishnb  # noqa: F401  (float64)
from fishnb.growth import GrowthOptions, SessionOptions, analyse_growth, check_measurements, place_in_time, simulate_sessions
from fishnb.growth.fit import fit_von_bertalanffy, von_bertalanffy_mm
from fishnb.synth.population import GrowthModel

COHORT = GrowthModel(t0_day=-40.0, t0_spread_days=30.0)


def _loop_refits(day, rows, sd_mm, start):
    values = []
    for y in rows:
        try:
            values.append(curve_fit(von_bertalanffy_mm, day, y, p0=start, sigma=sd_mm, absolute_sigma=True, maxfev=2000)[0])
        except RuntimeError:
            values.append(np.full(3, np.nan))
    return np.array(values)


def run(quick: bool = False) -> dict:
    rng = np.random.default_rng(0)
    day = np.arange(8) * 14.0
    sd = np.full(8, 1.5)
    truth = (COHORT.L_inf_mm, COHORT.k_per_day, COHORT.t0_day)
    rows = von_bertalanffy_mm(day, *truth) + rng.normal(0, 1.5, (200, 8))
    start = time.perf_counter()
    fit_von_bertalanffy(day, rows[0], sd, rows)
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    fit, _ = fit_von_bertalanffy(day, rows[0], sd, rows)
    batched_s = time.perf_counter() - start
    start = time.perf_counter()
    looped = _loop_refits(day, rows, sd, truth)
    loop_s = time.perf_counter() - start
    agreement = np.nanmax(np.abs(fit.bootstrap.draws - looped) / np.abs(np.asarray(truth)))

    options = GrowthOptions(sessions=SessionOptions(n_boot=300 if quick else 1000))
    z, analyse_s = [], []
    for seed in range(4 if quick else 16):
        table, _ = simulate_sessions(COHORT, sessions=8, fish=60, seed=1000 + seed)
        table = place_in_time(check_measurements(table, "simulated"))
        start = time.perf_counter()
        vb = analyse_growth(table, options).overall.von_bertalanffy
        analyse_s.append(time.perf_counter() - start)
        z.append([(getattr(vb, name) - value) / vb.sd[name] for name, value in zip(("L_inf_mm", "k_per_day", "t0_day"), truth)])
    z = np.abs(np.array(z))
    return {
        "growth_fit_compile_s": compile_s,
        "growth_bootstrap_refits": len(rows),
        "growth_bootstrap_batched_s": batched_s,
        "growth_bootstrap_scipy_loop_s": loop_s,
        "growth_bootstrap_speedup": loop_s / batched_s,
        "growth_bootstrap_max_relative_difference": float(agreement),
        "growth_analyse_s_median": float(np.median(analyse_s[1:] if len(analyse_s) > 1 else analyse_s)),
        "growth_seeds": len(z),
        "growth_L_inf_median_abs_z": float(np.median(z[:, 0])),
        "growth_k_median_abs_z": float(np.median(z[:, 1])),
        "growth_1sigma_coverage_L_inf": float(np.mean(z[:, 0] < 1)),
        "growth_1sigma_coverage_k": float(np.mean(z[:, 1] < 1)),
        "growth_1sigma_coverage_t0": float(np.mean(z[:, 2] < 1)),
    }
