"""Figures of growth statistics: session medians with the fitted curves, length distributions, L_inf-k scatter, tracks."""

import matplotlib.pyplot as plt
import numpy as np

from fishnb.plotting.axes import figure_axes


GROUP_COLOURS = plt.cm.tab10.colors


def _growth_band(fit, grid_day):
    """95 % band of a von Bertalanffy fit's curve from its bootstrap refits (None without them)."""
    from fishnb.growth import von_bertalanffy_mm

    if fit.bootstrap is None:
        return None
    draws = fit.bootstrap.draws[np.isfinite(fit.bootstrap.draws).all(1)]
    if len(draws) < 10:
        return None
    curves = von_bertalanffy_mm(grid_day[None], draws[:, :1], draws[:, 1:2], draws[:, 2:3])
    return np.quantile(curves, [0.025, 0.975], axis=0)


def plot_group_growth(growth, ax=None, colour="tab:blue", label: str | None = None, truth=None, extend_days: float = 0.0):
    """Session medians (95 % bootstrap intervals) with the von Bertalanffy curve and the straight line of one group.

    The dark band is the curve's 95 % Gauss-Newton band, the light one the
    band of its bootstrap refits; the line is dashed.  A model that is not
    the group's preferred one is drawn thin.  Flagged sessions are ringed in
    red.  ``truth`` = ``(L_inf_mm, k_per_day, t0_day)`` adds the true curve
    (simulated data).
    """
    from fishnb.growth import von_bertalanffy_mm

    if ax is None:
        fig, ax = plt.subplots(figsize=(8, 4.5))
    fig = ax.figure
    table = growth.sessions
    used = table[table["in_fit"]]
    label = label or growth.group
    grid = np.linspace(table["day"].min(), table["day"].max() + extend_days, 200)
    vb, line = growth.von_bertalanffy, growth.linear
    if vb is not None and np.isfinite(vb.values).all():
        mean, sd = vb.predict(grid)
        preferred = growth.model == "von_bertalanffy"
        band = _growth_band(vb, grid)
        if band is not None:
            ax.fill_between(grid, band[0], band[1], color=colour, alpha=0.12 if preferred else 0.06, lw=0)
        ax.fill_between(grid, mean - 1.96 * sd, mean + 1.96 * sd, color=colour, alpha=0.25 if preferred else 0.1, lw=0)
        ax.plot(grid, mean, color=colour, lw=2 if preferred else 0.8,
                label=f"{label}: von Bertalanffy L_inf {vb.L_inf_mm:.1f}+-{vb.sd['L_inf_mm']:.1f} mm, k {vb.k_per_day:.4f}+-{vb.sd['k_per_day']:.4f}/day")
    if line is not None:
        ax.plot(grid, line.predict(grid)[0], color=colour, ls="--", lw=2 if growth.model == "linear" else 0.8,
                label=f"{label}: linear {line.slope_mm_per_day:.3f}+-{line.slope_sd:.3f} mm/day")
    low, high = used["median_mm"] - used["median_ci_low_mm"], used["median_ci_high_mm"] - used["median_mm"]
    ax.errorbar(used["day"], used["median_mm"], yerr=[low, high], fmt="o", color=colour, capsize=3, ms=5)
    unused = table[~table["in_fit"]]
    ax.plot(unused["day"], unused["median_mm"], "o", mfc="none", color=colour, ms=5)
    for anomaly in growth.anomalies:
        row = table[table["session"] == anomaly.session].iloc[0]
        ax.plot(row["day"], row["median_mm"], "o", ms=14, mfc="none", mec="red", mew=1.5)
        ax.annotate(anomaly.kind.replace("_", " "), (row["day"], row["median_mm"]), xytext=(6, -14), textcoords="offset points", color="red", fontsize=8)
    if truth is not None:
        ax.plot(grid, von_bertalanffy_mm(grid, *truth), color="k", ls=":", lw=1.2, label="truth (simulated)")
    ax.set_xlabel("days since the first session")
    ax.set_ylabel("median fish length (mm)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="lower right")
    return fig


def plot_growth(analysis, ax=None, truth=None):
    """The growth curve of every group of an analysis (:func:`fishnb.growth.analyse_growth`) on one axis.

    Drawn into a given ``ax``, the figure's layout is left to its owner.
    """
    new_figure = ax is None
    if new_figure:
        fig, ax = plt.subplots(figsize=(8, 4.5))
    for (name, growth), colour in zip(analysis.groups.items(), GROUP_COLOURS):
        plot_group_growth(growth, ax=ax, colour=colour, label=name if len(analysis.groups) > 1 else "fit", truth=truth)
        truth = None
    ax.set_title(f"Growth over {analysis.overall.sessions['session'].nunique()} sessions; model: {analysis.overall.model}", fontsize=10)
    if new_figure:
        ax.figure.tight_layout()
    return ax.figure


def plot_session_distributions(analysis, bins_mm: float = 2.5, columns: int = 4, ax=None):
    """Length distribution of each session (tracks): histogram, KDE, median (solid) and the held-out expectation (dotted).

    One panel per session date; groups overlaid in their colours.
    """
    from fishnb.growth import length_kde

    tracks = analysis.tracks
    sessions = sorted(tracks["session"].unique(), key=lambda s: tracks.loc[tracks["session"] == s, "day"].iloc[0])
    rows = int(np.ceil(len(sessions) / columns))
    fig, axes = figure_axes(ax, rows, min(columns, len(sessions)), figsize=(3.1 * min(columns, len(sessions)), 2.4 * rows),
                             sharex=True, squeeze=False)
    low, high = np.nanquantile(tracks["length_mm"], [0.0, 1.0])
    edges = np.arange(np.floor(low / bins_mm) * bins_mm, high + bins_mm, bins_mm)
    grid = np.linspace(edges[0], edges[-1], 300)
    for ax, session in zip(axes.flat, sessions):
        for (name, growth), colour in zip(analysis.groups.items(), GROUP_COLOURS):
            lengths = tracks.loc[(tracks["session"] == session) & (tracks["group"] == name), "length_mm"].to_numpy()
            if len(lengths) == 0:
                continue
            ax.hist(lengths, bins=edges, density=True, color=colour, alpha=0.35)
            if len(lengths) > 1:
                ax.plot(grid, length_kde(lengths, grid), color=colour, lw=1.2)
            row = growth.sessions[growth.sessions["session"] == session].iloc[0]
            ax.axvline(row["median_mm"], color=colour, lw=1.5)
            if np.isfinite(row["expected_mm"]):
                ax.axvline(row["expected_mm"], color=colour, lw=1.2, ls=":")
            flagged = [a.kind for a in growth.anomalies if a.session == session]
            ax.set_title(f"{session} (n={len(lengths)})" + (" !" if flagged else ""), fontsize=8, color="red" if flagged else "k")
    for ax in axes.flat[len(sessions):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("length (mm)")
    for ax in axes[:, 0]:
        ax.set_ylabel("density (1/mm)")
    fig.suptitle("Track lengths per session: histogram, KDE, median (solid), expected from the other sessions (dotted)", fontsize=9)
    fig.tight_layout()
    return fig


def plot_growth_parameters(fit, truth=None, ax=None):
    """Bootstrap refits of ``L_inf`` and ``k`` with the Gauss-Newton 1- and 2-sigma ellipses: the identifiability picture.

    A long thin cloud along a falling diagonal means the sessions do not
    separate a high plateau reached slowly from a low one reached fast.  The
    view holds the central 96 % of the refits (``k >= 0``); the legend counts
    those outside it.
    """
    if ax is None:
        fig, ax = plt.subplots(figsize=(5, 4))
    fig = ax.figure
    if fit.bootstrap is not None:
        draws = fit.bootstrap.draws[np.isfinite(fit.bootstrap.draws[:, :2]).all(1), :2]
        low, high = np.quantile(draws, [0.02, 0.98], axis=0) if len(draws) else (np.full(2, np.nan),) * 2
        outside = int(np.sum(((draws < low) | (draws > high)).any(1)))
        ax.plot(draws[:, 0], draws[:, 1], ".", color="tab:blue", alpha=0.4, ms=4, label=f"bootstrap refits ({len(draws)}, {outside} outside the view)")
    covariance = fit.covariance[:2, :2]
    if np.isfinite(covariance).all():
        values, vectors = np.linalg.eigh(covariance)
        circle = np.stack([np.cos(np.linspace(0, 2 * np.pi, 100)), np.sin(np.linspace(0, 2 * np.pi, 100))])
        for radius, style in ((1.0, "-"), (2.0, "--")):
            ellipse = vectors @ (radius * np.sqrt(np.maximum(values, 0))[:, None] * circle)
            ax.plot(fit.L_inf_mm + ellipse[0], fit.k_per_day + ellipse[1], style, color="k", lw=1, label=f"{radius:.0f} sigma (Gauss-Newton)")
    ax.plot(fit.L_inf_mm, fit.k_per_day, "k+", ms=10)
    if truth is not None:
        ax.plot(truth[0], truth[1], "*", color="tab:red", ms=12, label="truth (simulated)")
    if fit.bootstrap is not None and np.isfinite([*low, *high]).all():
        pad = 0.1 * np.maximum(high - low, 1e-9)
        ax.set_xlim(low[0] - pad[0], high[0] + pad[0])
        ax.set_ylim(max(low[1] - pad[1], 0.0), high[1] + pad[1])
    ax.set_xlabel("L_inf (mm)")
    ax.set_ylabel("k (1/day)")
    ax.set_title(f"correlation {fit.correlation[0, 1]:+.2f}", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_tracks(measurements, session: str | None = None, clip: str | None = None, ax=None):
    """Top view (x across, z away from the camera) of the body centres of one clip, one line per linked track."""
    from fishnb.growth.tracks import body_geometry

    session = session or measurements["session"].iloc[0]
    part = measurements[measurements["session"] == session]
    clip = clip if clip is not None else part["clip"].iloc[0]
    part = part[part["clip"] == clip].sort_values("frame")
    centre, _ = body_geometry(part)
    if ax is None:
        fig, ax = plt.subplots(figsize=(6, 5))
    fig = ax.figure
    labels = part["track"].to_numpy()
    for n, track in enumerate(dict.fromkeys(labels)):
        points = centre[labels == track]
        ax.plot(points[:, 0], points[:, 2], "-o", ms=3, lw=1, color=plt.cm.tab20(n % 20))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("z, distance from the camera (mm)")
    ax.set_title(f"session {session}, clip {clip}: {len(set(labels))} tracks from {len(part)} measurements", fontsize=9)
    ax.set_aspect("equal")
    fig.tight_layout()
    return fig
