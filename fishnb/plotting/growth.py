"""Figures of growth statistics: session medians with the fitted curves, length distributions, L_inf-k scatter, tracks."""

import matplotlib.pyplot as plt
import numpy as np

from fishnb.plotting.axes import figure_axes


GROUP_COLOURS = plt.cm.tab10.colors


def _colour(groups, group: str):
    return GROUP_COLOURS[list(groups).index(group) % len(GROUP_COLOURS)]


def plot_group_growth(growth, curves, ci: float, ax=None, colour="tab:blue", label: str | None = None):
    """Session medians (``ci`` bootstrap intervals) of one group with its curves (:func:`fishnb.growth.group_curves`).

    The von Bertalanffy curve's dark band is its Gauss-Newton band, the light
    one the band of its bootstrap refits, both of level
    :data:`fishnb.growth.curves.BAND_LEVEL`; the straight line is dashed.  A
    model that is not the group's preferred one is drawn thin.  Sessions left
    out of the fit are open circles, flagged ones are ringed in red; the true
    curve (simulated data) is dotted.  ``ci``: the level of the session
    medians' intervals (``analysis.options.sessions.ci``).
    """
    from fishnb.growth.curves import BAND_LEVEL, BAND_Z

    if ax is None:
        fig, ax = plt.subplots(figsize=(8, 4.5))
    fig = ax.figure
    table = growth.sessions
    used = table[table["in_fit"]]
    label = label or growth.group
    vb, line, day = growth.von_bertalanffy, growth.linear, curves.day
    if curves.von_bertalanffy_mm is not None:
        mean, sd = curves.von_bertalanffy_mm, curves.von_bertalanffy_sd_mm
        preferred = growth.model == "von_bertalanffy"
        if curves.bootstrap_band_mm is not None:
            ax.fill_between(day, *curves.bootstrap_band_mm, color=colour, alpha=0.12 if preferred else 0.06, lw=0,
                            label=f"{label}: {100 * BAND_LEVEL:g} % band of the bootstrap refits' curves")
        ax.fill_between(day, mean - BAND_Z * sd, mean + BAND_Z * sd, color=colour, alpha=0.25 if preferred else 0.1, lw=0,
                        label=f"{label}: {100 * BAND_LEVEL:g} % Gauss-Newton band of the curve")
        ax.plot(day, mean, color=colour, lw=2 if preferred else 0.8,
                label=f"{label}: von Bertalanffy L_inf {vb.L_inf_mm:.1f}+-{vb.sd['L_inf_mm']:.1f} mm, k {vb.k_per_day:.4f}+-{vb.sd['k_per_day']:.4f}/day")
    if curves.linear_mm is not None:
        ax.plot(day, curves.linear_mm, color=colour, ls="--", lw=2 if growth.model == "linear" else 0.8,
                label=f"{label}: linear {line.slope_mm_per_day:.3f}+-{line.slope_sd:.3f} mm/day")
    low, high = used["median_mm"] - used["median_ci_low_mm"], used["median_ci_high_mm"] - used["median_mm"]
    ax.errorbar(used["day"], used["median_mm"], yerr=[low, high], fmt="o", color=colour, capsize=3, ms=5,
                label=f"{label}: session medians, {100 * ci:g} % bootstrap intervals")
    unused = table[~table["in_fit"]]
    ax.plot(unused["day"], unused["median_mm"], "o", mfc="none", color=colour, ms=5,
            label=f"{label}: session medians left out of the fit" if len(unused) else None)
    for anomaly in growth.anomalies:
        row = table[table["session"] == anomaly.session].iloc[0]
        ax.plot(row["day"], row["median_mm"], "o", ms=14, mfc="none", mec="red", mew=1.5)
        ax.annotate(anomaly.kind.replace("_", " "), (row["day"], row["median_mm"]), xytext=(6, -14), textcoords="offset points", color="red", fontsize=8)
    if curves.truth_mm is not None:
        ax.plot(day, curves.truth_mm, color="k", ls=":", lw=1.2, label="truth (simulated)")
    ax.set_xlabel("days since the first session")
    ax.set_ylabel("median fish length (mm)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="lower right")
    return fig


def plot_growth(analysis, curves, ax=None):
    """The growth of every group of an analysis (:func:`fishnb.growth.analyse_growth`) with its curves (:func:`fishnb.growth.growth_curves`), on one axis.

    Drawn into a given ``ax``, the figure's layout is left to its owner.
    """
    new_figure = ax is None
    if new_figure:
        fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, growth in analysis.groups.items():
        plot_group_growth(growth, curves[name], analysis.options.sessions.ci, ax=ax, colour=_colour(analysis.groups, name), label=name if len(analysis.groups) > 1 else "fit")
    ax.set_title(f"Growth over {analysis.overall.sessions['session'].nunique()} sessions; model: {analysis.overall.model}", fontsize=10)
    if new_figure:
        ax.figure.tight_layout()
    return ax.figure


def plot_session_distributions(distributions, columns: int = 4, ax=None):
    """Length distribution of each session (:func:`fishnb.growth.length_distributions`): histogram, KDE, median (solid), held-out expectation (dotted).

    One panel per session date; groups overlaid in their colours.
    """
    sessions = distributions.sessions
    rows = int(np.ceil(len(sessions) / columns))
    fig, axes = figure_axes(ax, rows, min(columns, len(sessions)), figsize=(3.1 * min(columns, len(sessions)), 2.4 * rows),
                             sharex=True, squeeze=False)
    panel = dict(zip(sessions, axes.flat))
    for entry in distributions.panels:
        ax, colour = panel[entry.session], _colour(distributions.groups, entry.group)
        ax.hist(entry.lengths_mm, bins=distributions.edges_mm, density=True, color=colour, alpha=0.35)
        if entry.density_per_mm is not None:
            ax.plot(distributions.grid_mm, entry.density_per_mm, color=colour, lw=1.2)
        ax.axvline(entry.median_mm, color=colour, lw=1.5)
        if np.isfinite(entry.expected_mm):
            ax.axvline(entry.expected_mm, color=colour, lw=1.2, ls=":")
        ax.set_title(f"{entry.session} (n={len(entry.lengths_mm)})" + (" !" if entry.flagged else ""), fontsize=8, color="red" if entry.flagged else "k")
    for ax in axes.flat[len(sessions):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("length (mm)")
    for ax in axes[:, 0]:
        ax.set_ylabel("density (1/mm)")
    fig.suptitle("Track lengths per session: histogram, KDE, median (solid), expected from the other sessions (dotted)", fontsize=9)
    fig.tight_layout()
    return fig


def plot_growth_parameters(cloud, truth=None, ax=None):
    """Bootstrap refits of ``L_inf`` and ``k`` with the Gauss-Newton ellipses (:func:`fishnb.growth.parameter_cloud`): the identifiability picture.

    A long thin cloud along a falling diagonal means the sessions do not
    separate a high plateau reached slowly from a low one reached fast.  The
    view holds the refits' central region (96 % by default; ``k >= 0``); the legend counts
    those outside it.
    """
    if ax is None:
        fig, ax = plt.subplots(figsize=(5, 4))
    fig = ax.figure
    region = cloud.region
    if region is not None:
        ax.plot(region.draws[:, 0], region.draws[:, 1], ".", color="tab:blue", alpha=0.4, ms=4,
                label=f"bootstrap refits ({len(region.draws)}, {region.outside} outside the view)")
    for (radius, ellipse), style in zip(cloud.ellipses.items(), ("-", "--", ":")):
        if ellipse is not None:
            ax.plot(ellipse[0], ellipse[1], style, color="k", lw=1, label=f"{radius:.0f} sigma (Gauss-Newton)")
    ax.plot(cloud.L_inf_mm, cloud.k_per_day, "k+", ms=10)
    if truth is not None:
        ax.plot(truth[0], truth[1], "*", color="tab:red", ms=12, label="truth (simulated)")
    if region is not None and np.isfinite([*region.low, *region.high]).all():
        pad = 0.1 * np.maximum(region.high - region.low, 1e-9)
        ax.set_xlim(region.low[0] - pad[0], region.high[0] + pad[0])
        ax.set_ylim(max(region.low[1] - pad[1], 0.0), region.high[1] + pad[1])
    ax.set_xlabel("L_inf (mm)")
    ax.set_ylabel("k (1/day)")
    ax.set_title(f"correlation {cloud.correlation:+.2f}", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_tracks(centres, ax=None):
    """Top view (x across, z away from the camera) of the body centres of one clip (:func:`fishnb.growth.clip_centres`), one line per track."""
    if ax is None:
        fig, ax = plt.subplots(figsize=(6, 5))
    fig = ax.figure
    labels = centres["track"].to_numpy()
    for n, track in enumerate(dict.fromkeys(labels)):
        points = centres[labels == track]
        ax.plot(points["x_mm"], points["z_mm"], "-o", ms=3, lw=1, color=plt.cm.tab20(n % 20))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("z, distance from the camera (mm)")
    ax.set_title(f"session {centres['session'].iloc[0]}, clip {centres['clip'].iloc[0]}: {len(set(labels))} tracks from {len(centres)} measurements",
                 fontsize=9)
    ax.set_aspect("equal")
    fig.tight_layout()
    return fig
