"""What the growth figures draw: curves on a day grid, length distributions, one clip's tracks; the figures draw exactly that."""

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from fishnb import plotting
from fishnb.growth import (
    GrowthOptions, SessionOptions, analyse_growth, check_measurements, clip_centres, growth_curves, length_distributions, place_in_time,
    simulate_sessions, von_bertalanffy_mm,
)
from fishnb.synth import GrowthModel

TRUTH = (GrowthModel().L_inf_mm, GrowthModel().k_per_day, GrowthModel().t0_day)


@pytest.fixture(scope="module")
def tanks():
    a, _ = simulate_sessions(sessions=5, fish=30, seed=8)
    b, _ = simulate_sessions(GrowthModel(L_inf_mm=60.0), sessions=5, fish=30, seed=3)
    table = pd.concat([a.assign(tank="A"), b.assign(tank="B")], ignore_index=True)
    table = place_in_time(check_measurements(table, "simulated", "tank"))
    return analyse_growth(table, GrowthOptions(sessions=SessionOptions(n_boot=100), fit_bootstrap=50))


def test_curves_evaluate_each_groups_fits_with_the_truth_on_the_first(tanks):
    curves = growth_curves(tanks, TRUTH)
    assert list(curves) == list(tanks.groups) == ["A", "B"]
    for name, growth in tanks.groups.items():
        drawn = curves[name]
        assert drawn.day[0] == growth.sessions["day"].min() and drawn.day[-1] == growth.sessions["day"].max()
        np.testing.assert_allclose(drawn.linear_mm, growth.linear.predict(drawn.day)[0])
        if drawn.bootstrap_band_mm is not None:
            assert (drawn.bootstrap_band_mm[0] <= drawn.bootstrap_band_mm[1]).all()
    np.testing.assert_allclose(curves["A"].truth_mm, von_bertalanffy_mm(curves["A"].day, *TRUTH))
    assert curves["B"].truth_mm is None


def test_distributions_are_by_day_and_group_with_densities_of_unit_area(tanks):
    drawn = length_distributions(tanks, bins_mm=2.0)
    days = [tanks.tracks.loc[tanks.tracks["session"] == s, "day"].iloc[0] for s in drawn.sessions]
    assert days == sorted(days) and drawn.groups == ("A", "B")
    assert np.allclose(np.diff(drawn.edges_mm), 2.0) and drawn.edges_mm[0] <= tanks.tracks["length_mm"].min()
    assert [(p.session, p.group) for p in drawn.panels] == sorted(((p.session, p.group) for p in drawn.panels), key=lambda k: (drawn.sessions.index(k[0]), k[1]))
    for panel in drawn.panels:
        lengths = tanks.tracks.loc[(tanks.tracks["session"] == panel.session) & (tanks.tracks["group"] == panel.group), "length_mm"]
        assert sorted(panel.lengths_mm) == sorted(lengths)
        if len(lengths) > 1:
            assert np.trapezoid(panel.density_per_mm, drawn.grid_mm) == pytest.approx(1.0, abs=0.05)
        else:
            assert panel.density_per_mm is None


def test_clip_centres_are_the_mid_points_of_mouth_and_tail(tanks):
    centres = clip_centres(tanks.measurements)
    first = tanks.measurements.iloc[0]
    part = tanks.measurements[(tanks.measurements["session"] == first["session"]) & (tanks.measurements["clip"] == first["clip"])].sort_values("frame")
    assert len(centres) == len(part) and (centres["session"] == first["session"]).all() and list(centres["track"]) == list(part["track"])
    np.testing.assert_allclose(centres["x_mm"], (part["mouth_x"] + part["caudal_fin_x"]).to_numpy() / 2)
    np.testing.assert_allclose(centres["z_mm"], (part["mouth_z"] + part["caudal_fin_z"]).to_numpy() / 2)


def test_the_figures_draw_the_values_they_are_given(tanks):
    curves = growth_curves(tanks)
    fig = plotting.plot_growth(tanks, curves)
    lines = [line for line in fig.axes[0].lines if len(line.get_xdata()) == len(curves["A"].day)]
    assert any(np.array_equal(line.get_ydata(), curves["B"].linear_mm) for line in lines)
    drawn = length_distributions(tanks)
    fig = plotting.plot_session_distributions(drawn)
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(visible) == len(drawn.sessions)
    assert any(np.array_equal(line.get_ydata(), drawn.panels[0].density_per_mm) for line in visible[0].lines)
    centres = clip_centres(tanks.measurements)
    fig = plotting.plot_tracks(centres)
    points = np.concatenate([line.get_xdata() for line in fig.axes[0].lines])
    assert sorted(points) == sorted(centres["x_mm"])
    plt.close("all")


def test_the_growth_legend_names_the_bands_and_the_level_of_the_session_intervals(tanks):
    from dataclasses import replace

    at_80 = replace(tanks, options=replace(tanks.options, sessions=replace(tanks.options.sessions, ci=0.8)))
    labels = plotting.plot_growth(at_80, growth_curves(at_80)).axes[0].get_legend_handles_labels()[1]
    for group in ("A", "B"):
        assert f"{group}: session medians, 80 % bootstrap intervals" in labels
        assert f"{group}: 95 % Gauss-Newton band of the curve" in labels and f"{group}: 95 % band of the bootstrap refits' curves" in labels
    plt.close("all")
