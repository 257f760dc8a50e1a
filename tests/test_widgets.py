"""The widgets keep what a control does not change: what they show equals the figure computed afresh for that setting."""

from dataclasses import replace

import matplotlib.colors
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from fishnb import plotting, widgets
from fishnb.resources import DATA


@pytest.fixture
def shown(monkeypatch):
    """The figures the widgets draw, in order (recorded as each is turned into PNG)."""
    figures, original = [], widgets.canvas_png
    monkeypatch.setattr(widgets, "canvas_png", lambda canvas: figures.append(canvas.figure) or original(canvas))
    yield figures
    plt.close("all")


def figure_data(figure) -> list:
    """What each axes shows: lines and collections (coordinates, colours, colour values), texts (legend included), title."""
    figure.canvas.draw()  # colours are mapped from values when drawn
    data = []
    for ax in figure.axes:
        legend = ax.get_legend()
        data.append({
            "lines": [np.asarray(line.get_xydata(), float) for line in ax.lines],
            "line colours": [np.asarray(matplotlib.colors.to_rgba(line.get_color())) for line in ax.lines],
            "face colours": [np.asarray(c.get_facecolor(), float).reshape(-1, 4) for c in ax.collections],
            "collections": [np.concatenate([np.asarray(c.get_offsets(), float).reshape(-1, 2), *(p.vertices for p in c.get_paths())])
                            for c in ax.collections],
            "colours": [np.append(np.ma.filled(c.get_array(), np.nan).ravel(), c.get_clim()) for c in ax.collections if c.get_array() is not None],
            "texts": [text.get_text() for text in ax.texts] + ([text.get_text() for text in legend.get_texts()] if legend else []),
            "title": ax.get_title(),
        })
    return data


def assert_same_figure(widget_figure, fresh_figure, rtol=1e-9):
    got, expected = figure_data(widget_figure), figure_data(fresh_figure)
    assert len(got) == len(expected)
    for axes_got, axes_expected in zip(got, expected):
        assert axes_got["texts"] == axes_expected["texts"] and axes_got["title"] == axes_expected["title"]
        for kind in ("lines", "line colours", "collections", "face colours", "colours"):
            assert len(axes_got[kind]) == len(axes_expected[kind]), kind
            for a, b in zip(axes_got[kind], axes_expected[kind]):
                np.testing.assert_allclose(a, b, rtol=rtol, atol=1e-9)


def test_refraction_widget_draws_the_moved_curves_over_the_reference_only(shown):
    from fishnb.formats.rig_file import load_rig
    from fishnb.geometry import epipolar_bends

    rig = load_rig(DATA / "sample" / "rig.json")
    width, height = rig.right.size
    uv_left = np.array([[0.5 * width, 0.5 * height], [0.8 * width, 0.9 * height]])
    explorer = widgets.epipolar_explorer(rig, uv_left)
    distance, *_ = explorer.children[0].children
    distance.value = float(rig.port_left.distance) + 20.0
    distance.value = float(rig.port_left.distance) + 40.0
    fresh = plotting.plot_epipolar_curves(epipolar_bends(rig, uv_left), colours=["0.75"] * len(uv_left))
    moved = rig.with_port(distance=distance.value, thickness=float(rig.port_left.thickness), normal=widgets.tilted_normal(0.0, 0.0))
    plotting.plot_epipolar_curves(epipolar_bends(moved, uv_left), ax=fresh.axes[0])
    assert_same_figure(shown[-1], fresh)


@pytest.fixture(scope="module")
def oracle_caches():
    from fishnb.detect.oracle import OracleDetector
    from fishnb.evaluate import detect_dataset, read_truth

    folders = [DATA / "sample" / scene for scene in ("noBG", "wBG")]
    return [detect_dataset(folder, OracleDetector(read_truth(folder / "truth.csv"), 1.0), progress=False) for folder in folders]


def test_ablation_explorer_shows_what_a_full_run_of_the_setting_shows(oracle_caches, shown):
    """Moving a filter re-filters the rows measured once; the figure equals that of measuring with the whole setting."""
    from fishnb.evaluate import run_config, scene_summaries
    from fishnb.stereo.config import PipelineConfig

    explorer = widgets.ablation_explorer(oracle_caches)
    controls = dict(zip(("Qu", "Te", "Di", "aspect", "angle", "cap", "band", "reprojection"), explorer.children[0].children))
    settings = [("angle", 20.0), ("angle", 60.0), ("Qu", False), ("Te", True), ("angle", 35.0), ("angle", 30.0)]
    for name, value in settings:
        controls[name].value = value
    assert len(shown) == 1 + len(settings)
    config = replace(PipelineConfig(), quality_filter=False, template_refinement=True, min_axis_angle_deg=30.0)
    measured = pd.concat([run_config(cache, config) for cache in oracle_caches], ignore_index=True)
    fresh = plotting.plot_measured_vs_true(measured, scene_summaries(measured), f"components: {config.components}")
    assert_same_figure(shown[-1], fresh)
    assert shown[-1].axes[0].collections[0].get_offsets().shape[0] > 0


def test_bias_map_widget_triangulates_the_kept_pixels_as_a_fresh_projection_does(shown):
    from fishnb.calibration import sensitivity
    from fishnb.synth.rig import random_rig

    rig = random_rig(np.random.default_rng(3))
    depths, lateral = np.linspace(50.0, 400.0, 5), np.linspace(-0.3, 0.3, 4)
    explorer = widgets.length_bias_explorer(rig, depths, lateral, fish_length_mm=50.0)
    distance, normal, temperature, salinity = explorer.children[0].children
    for control, value in ((distance, -2.0), (normal, 1.5), (salinity, 35.0)):
        control.value = value
    ends, seen = sensitivity.fish_grid(rig, depths, lateral, 50.0)
    n_water = sensitivity.water_index(20.0, 35.0)
    bias = np.where(seen, sensitivity.length_bias(rig, sensitivity.perturbed_rig(rig, -2.0, 1.5, n_water=n_water), ends), np.nan)
    title = f"50 mm fish measured with n_water = {n_water:.4f} (rig: {float(rig.port.n_water):.4f})"
    fresh = plotting.plot_length_map({"depth_mm": depths, "lateral": lateral, "bias_pct": 100 * bias / 50.0}, "bias_pct", title)
    assert np.isfinite(bias).any()
    assert_same_figure(shown[-1], fresh)


def test_error_budget_explorer_scales_the_budget_it_computed_once(shown):
    """The keypoint noise and the number of shots scale the variances of one propagation; the fish length needs a new one."""
    from fishnb.calibration import sensitivity
    from fishnb.synth.rig import random_rig

    rig = random_rig(np.random.default_rng(3))
    std = np.array([np.radians(0.05)] * 2 + [0.3] + [np.radians(0.01)] * 3 + [0.2] * 3)
    covariance, depths = np.diag(std**2), np.linspace(50.0, 400.0, 6)
    explorer = widgets.error_budget_explorer(rig, covariance, depths, n_shots=10)
    keypoints, shots, length = explorer.children[0].children
    for control, value in ((keypoints, 0.0), (shots, 40), (length, 30.0), (keypoints, 2.5)):
        control.value = value
    budget = sensitivity.error_budget(rig, covariance, depths, keypoint_sd_px=2.5, fish_length_mm=30.0, calibration_scale=10 / 40)
    assert_same_figure(shown[-1], plotting.plot_length_error_budget(budget))


def test_growth_explorer_shows_a_setting_again_without_refitting(monkeypatch, shown):
    """Moving the controls back to a setting shown before draws its kept analysis: the figure of a fresh analysis."""
    import fishnb.growth
    from fishnb.growth import GrowthOptions, SessionOptions, analyse_growth, check_measurements, place_in_time, simulate_sessions

    table, _ = simulate_sessions(sessions=4, fish=40, seed=8)
    table = place_in_time(check_measurements(table, "simulated"))
    options = GrowthOptions(sessions=SessionOptions(n_boot=100))
    fits = []
    monkeypatch.setattr(fishnb.growth, "analyse_growth", lambda *args: fits.append(args) or analyse_growth(*args))
    explorer = widgets.growth_explorer(table, options)
    quality, aspect, angle, link = explorer.children[0].children
    first_quality, first_angle = quality.value, angle.value
    for control, value in ((quality, "off"), (angle, 40.0), (quality, first_quality), (angle, first_angle)):
        control.value = value
    assert len(shown) == 5 and len(fits) == 4  # the last setting is the first one: not analysed again
    figure, ax = plt.subplots()
    widgets._growth_into(ax, analyse_growth(table, options), None)
    assert_same_figure(shown[-1], figure)
