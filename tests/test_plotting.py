"""Figures draw into the axes they are given, and the ablation tables show counts and every tied best."""

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from fishnb import plotting
from fishnb.plotting.axes import figure_axes


def test_figure_axes_are_the_callers_or_new():
    fig, ax = figure_axes(None, figsize=(2, 2))
    assert ax.figure is fig
    owner, panels = plt.subplots(2, 3)
    same, axes = figure_axes(panels, 2, 3)
    assert same is owner and axes.shape == (2, 3) and axes[1, 2] is panels[1, 2]
    _, row = figure_axes(list(panels[0]), 1, 3)
    assert row.shape == (3,) and row[0] is panels[0, 0]
    plt.close("all")


def _ablation():
    return pd.DataFrame({"scene": ["noBG"] * 3, "Kp": False, "Qu": [False, True, True], "Te": False, "Di": [False, False, True],
                         "bad_match_pct": [4.0, 2.0, 2.0], "rmse_mm": [9.0, 7.5, 6.1], "n_measured": [40, 25, 20]})


def test_ablation_table_counts_fish_and_bolds_every_tied_best():
    fig = plotting.plot_ablation_table(_ablation(), "bad_match_pct")
    cells = fig.axes[0].tables[0].get_celld()
    column = len(["Kp", "Qu", "Te", "Di"])
    assert [cells[row, column].get_text().get_text() for row in (1, 2, 3)] == ["4.00 (n=40)", "2.00 (n=25)", "2.00 (n=20)"]
    bold = [cells[row, column].get_text().get_fontweight() == "bold" for row in (1, 2, 3)]
    assert bold == [False, True, True]
    plt.close(fig)


def test_ablation_bars_draw_into_given_axes_with_labelled_values():
    fig, axes = plt.subplots(1, 2)
    assert plotting.plot_ablation_bars(_ablation(), ("rmse_mm", "n_measured"), ax=axes) is fig
    assert [ax.get_ylabel() for ax in axes] == ["length RMSE (mm)", "fish measured"]
    assert all(np.isfinite([p.get_height() for p in ax.patches]).all() for ax in axes)
    plt.close(fig)


def test_quality_confusion_writes_each_rate_over_its_fish():
    from fishnb.detect.compare import QualityConfusion

    confusion = QualityConfusion(pd.DataFrame([[3, 0, 1], [0, 0, 0], [1, 0, 4]], index=["low", "medium", "high"], columns=["low", "medium", "high"]))
    fig = plotting.plot_quality_confusion(confusion.per_predicted, counts=confusion.counts)
    texts = {(round(t.get_position()[1]), round(t.get_position()[0])): t.get_text() for t in fig.axes[0].texts}
    assert texts[0, 0] == "0.75\n(n=3)" and texts[2, 2] == "0.80\n(n=4)" and texts[1, 1] == "nan\n(n=0)"
    plt.close(fig)


def test_matching_cost_colour_bars_name_their_cost():
    from fishnb.stereo.matching import MatchCosts

    table = np.array([[0.1, np.inf], [0.5, 0.2]])
    fig = plotting.plot_matching_costs(MatchCosts(table, table, table, table, table, table))
    bars = [ax.get_ylabel() for ax in fig.axes[4:]]
    assert bars[0] == "Lp, epipolar distance / cap (no unit)" and bars[3] == "L, matching cost (no unit)"
    plt.close(fig)
