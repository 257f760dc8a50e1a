"""Growth statistics recover known growth from simulated sessions, with honest uncertainty."""

import json

import numpy as np
import pandas as pd
import pytest

from fishnb.growth import (
    GrowthOptions, MeasurementFilters, MeasurementSimulation, SessionOptions, analyse_growth, check_measurements, measurements_from_truth,
    median_fish_curve, place_in_time, read_measurements, simulate_sessions,
)
from fishnb.synth.population import GrowthModel, draw_population, session_days, von_bertalanffy

COHORT = GrowthModel(t0_day=-40.0, t0_spread_days=30.0)  # one hatch: the median fish follows the median parameters
TRUE = (COHORT.L_inf_mm, COHORT.k_per_day, COHORT.t0_day)
QUICK = GrowthOptions(sessions=SessionOptions(n_boot=300))


def _analyse(model=COHORT, sessions=8, seed=0, fish=60, edit=None, options=QUICK, group=None, **simulation):
    table, population = simulate_sessions(model, sessions=sessions, fish=fish, seed=seed, simulation=MeasurementSimulation(**simulation))
    if edit is not None:
        table = edit(table)
    if group is not None:
        table["tank"] = group
    return place_in_time(check_measurements(table, "simulated")), population


def test_cohort_growth_is_recovered_within_its_reported_uncertainty():
    table, _ = _analyse(seed=2)
    growth = analyse_growth(table, QUICK).overall
    fit = growth.von_bertalanffy
    assert growth.model == "von_bertalanffy" and fit.identifiable and not growth.anomalies
    for name, truth in zip(("L_inf_mm", "k_per_day", "t0_day"), TRUE):
        assert abs(getattr(fit, name) - truth) < 2 * fit.sd[name], name
        boot_sd = fit.bootstrap.summary()[name]["sd"]
        assert 0.6 < boot_sd / fit.sd[name] < 1.6, name  # Gauss-Newton and bootstrap agree
    days = session_days(8, 14.0)
    true_slope = np.polyfit(days, von_bertalanffy(days, *TRUE), 1)[0]
    assert abs(growth.linear.slope_mm_per_day - true_slope) < 0.1 * true_slope


@pytest.mark.slow
def test_reported_sigmas_cover_the_truth_about_68_percent_of_the_time():
    """Calibration over 12 simulated tanks: 1-sigma intervals of L_inf and k (24 in all) and 2-sigma intervals."""
    z = []
    for seed in range(100, 112):
        table, _ = _analyse(seed=seed)
        fit = analyse_growth(table, QUICK).overall.von_bertalanffy
        z += [(fit.L_inf_mm - TRUE[0]) / fit.sd["L_inf_mm"], (fit.k_per_day - TRUE[1]) / fit.sd["k_per_day"]]
    z = np.abs(np.array(z))
    assert 0.45 <= np.mean(z < 1) <= 0.92, z
    assert np.mean(z < 2) >= 0.83, z


def test_mixed_age_tank_over_a_short_span_falls_back_to_the_line_honestly():
    """The default tank (ages spread over 165 days) over 6 sessions: L_inf and k are not separable; the slope is right."""
    model = GrowthModel()
    table, _ = _analyse(model, sessions=6, seed=1)
    growth = analyse_growth(table, QUICK).overall
    assert growth.model == "linear" and not growth.von_bertalanffy.identifiable
    assert any("not identifiable" in w for w in growth.warnings)
    days = session_days(6, 14.0)
    population = draw_population(np.random.default_rng(0), 50_000, model, days)
    median = np.median(von_bertalanffy(days[None], *(population[c].to_numpy()[:, None] for c in ("L_inf_mm", "k_per_day", "t0_day"))), axis=0)
    true_slope = np.polyfit(days, median, 1)[0]
    # Four tanks: each slope within 3 of its standard errors, and all together within 2 (RMS).
    z = [(growth.linear.slope_mm_per_day - true_slope) / growth.linear.slope_sd]
    for seed in (2, 3, 4):
        line = analyse_growth(_analyse(model, sessions=6, seed=seed)[0], QUICK).overall.linear
        z.append((line.slope_mm_per_day - true_slope) / line.slope_sd)
    assert np.all(np.abs(z) < 3) and np.sqrt(np.mean(np.square(z))) < 2, z


def test_mixed_age_tank_with_many_fish_matches_the_median_fish_curve():
    model = GrowthModel()
    table, _ = _analyse(model, sessions=8, seed=4, fish=150, in_view=0.8)
    fit = analyse_growth(table, QUICK).overall.von_bertalanffy
    target = median_fish_curve(model, session_days(8, 14.0), n=50_000)
    for name, value in zip(("L_inf_mm", "k_per_day"), target):
        assert abs(getattr(fit, name) - value) < 2 * fit.sd[name], name


def _scale_session(session_index, factor):
    def edit(table):
        sessions = sorted(table["session"].unique())
        rows = table["session"] == sessions[session_index]
        table.loc[rows, "length_mm"] *= factor
        return table
    return edit


def _spread_session(session_index, sd_mm):
    def edit(table):
        sessions = sorted(table["session"].unique())
        rows = table["session"] == sessions[session_index]
        fish = table.loc[rows, "true_fish"].unique()
        shift = dict(zip(fish, np.random.default_rng(9).normal(0, sd_mm, len(fish))))  # per fish, so tracks keep it
        table.loc[rows, "length_mm"] += table.loc[rows, "true_fish"].map(shift)
        return table
    return edit


def test_anomalies_are_flagged_with_reasons():
    table, _ = _analyse(seed=2, edit=_scale_session(5, 0.85))
    growth = analyse_growth(table, QUICK).overall
    flagged = {(a.session, a.kind) for a in growth.anomalies}
    session = growth.sessions["session"].iloc[5]
    assert (session, "below_curve") in flagged and (session, "shrinking") in flagged
    assert all(len(a.reason) > 40 for a in growth.anomalies)
    table, _ = _analyse(seed=2, edit=_spread_session(6, 15.0))  # IQR 7 -> ~17 mm: ~40 tracks detect no less
    kinds = {(a.session, a.kind) for a in analyse_growth(table, QUICK).overall.anomalies}
    assert (growth.sessions["session"].iloc[6], "widening_spread") in kinds


def test_two_tanks_differ_where_their_truth_differs():
    poor = GrowthModel(L_inf_mm=60.0, t0_day=-40.0, t0_spread_days=30.0)  # poorer feeding: lower plateau
    a, _ = _analyse(sessions=6, seed=21, group="A")
    b, _ = _analyse(poor, sessions=6, seed=22, group="B")
    same, _ = _analyse(sessions=6, seed=23, group="A2")
    table = pd.concat([a, b, same], ignore_index=True)
    table["group"] = table["tank"]
    analysis = analyse_growth(place_in_time(table), QUICK)
    rows = analysis.comparison.set_index(["group_b", "quantity"])
    days = session_days(6, 14.0)
    curves = [von_bertalanffy(days, m.L_inf_mm, m.k_per_day, m.t0_day) for m in (COHORT, poor)]
    true_rate = [np.polyfit(days, curve, 1)[0] for curve in curves]
    length = rows.loc[("B", f"length at day {days[-1]:.0f} (mm)")]
    assert length["ci95_high"] < 0 and length["p_value"] < 1e-3
    assert length["ci95_low"] < curves[1][-1] - curves[0][-1] < length["ci95_high"]
    rate = rows.loc[("B", "growth rate (mm/day)")]
    assert rate["ci95_low"] < true_rate[1] - true_rate[0] < rate["ci95_high"]
    for quantity in ("growth rate (mm/day)", f"length at day {days[-1]:.0f} (mm)"):
        assert rows.loc[("A2", quantity), "p_value"] > 0.01


def test_sessions_rendered_by_the_synthetic_aquarium(tmp_path):
    """``fishnb synth --sessions`` truth -> simulated measurements -> tracks that follow the rendered fish."""
    from fishnb.synth.dataset import SynthOptions, synthesize

    synthesize(tmp_path / "ds", SynthOptions(pairs=6, sessions=2, frames=3, fish=(10, 14), image_format="jpg"), size=(320, 268), progress=False)
    truth = pd.read_csv(tmp_path / "ds" / "truth.csv", keep_default_na=False, na_values=[""])
    measurements = measurements_from_truth(truth, np.random.default_rng(0), MeasurementSimulation(miss_rate=0.0, outlier_rate=0.0))
    measurements.to_csv(tmp_path / "m.csv", index=False)
    table = read_measurements([tmp_path / "m.csv"])
    unfiltered = MeasurementFilters(min_quality=None, min_box_aspect=None, min_direction_angle_deg=None)
    analysis = analyse_growth(table, GrowthOptions(filters=unfiltered, sessions=SessionOptions(n_boot=100, min_tracks=2)))
    tracks = analysis.tracks
    assert (tracks["purity"] * tracks["n_measurements"]).sum() / tracks["n_measurements"].sum() > 0.95
    assert (tracks["n_measurements"] > 1).mean() > 0.3
    meta = json.loads((tmp_path / "ds" / "meta.json").read_text())
    assert [s["session"] for s in meta["sessions"]] == list(analysis.overall.sessions["session"])
    true_length = truth.drop_duplicates(["session", "fish"]).set_index(["session", "fish"])["length_mm"]
    error = tracks["length_mm"].to_numpy() - true_length.loc[list(zip(tracks["session"], tracks["true_fish"]))].to_numpy()
    assert np.median(np.abs(error)) < 3.0
