"""Figures of a calibration: the shots, per-view and per-corner errors, the distance search, uncertainty and length error maps."""

import matplotlib.pyplot as plt
import numpy as np

from fishnb.plotting.axes import figure_axes


def plot_calibration_shots(images, corners=None, titles=None, columns: int = 2, ax=None):
    """Calibration shots side by side, with detected corners (``(k, 2)`` or None per image) drawn over them."""
    rows = -(-len(images) // columns)
    fig, axes = figure_axes(ax, rows, columns, figsize=(5 * columns, 4.2 * rows), squeeze=False)
    for i, ax in enumerate(axes.flat):
        ax.axis("off")
        if i >= len(images):
            continue
        ax.imshow(images[i], cmap="gray", vmin=0, vmax=255)
        uv = None if corners is None else corners[i]
        if uv is not None:
            ax.plot(uv[:, 0], uv[:, 1], "-", color="#ff7f0e", lw=0.6)
            ax.plot(uv[0, 0], uv[0, 1], "o", color="#d62728", ms=5, label="corner 0")
        if titles is not None:
            ax.set_title(titles[i] + ("" if uv is not None else " (board not found)"), fontsize=9)
    fig.tight_layout()
    return fig


def plot_calibration_view_rms(air_views, water_views, ax=None):
    """RMS reprojection error of every view and camera, in air and through the glass (px): the ``views`` of
    :class:`fishnb.calibration.pinhole.InAirCalibration` and :class:`fishnb.calibration.session.WaterCalibration`."""
    fig, axes = figure_axes(ax, 1, 2, figsize=(11, 3.5), sharey=True)
    for ax, views, title in ((axes[0], air_views, "in air (OpenCV)"), (axes[1], water_views, "through the glass (joint fit)")):
        x = np.arange(len(views))
        for offset, side, colour in ((-0.2, "left", "#1f77b4"), (0.2, "right", "#ff7f0e")):
            values = [np.nan if getattr(v, f"rms_{side}_px") is None else getattr(v, f"rms_{side}_px") for v in views]
            ax.bar(x + offset, values, width=0.4, color=colour, label=side)
        ax.set_xlabel("view")
        ax.set_title(title)
    axes[0].set_ylabel("RMS error (px)")
    axes[0].legend()
    fig.tight_layout()
    return fig


def plot_calibration_residuals(errors_before, errors_after, seen, rms_px, ax=None):
    """Corner residuals (px) before and after the joint refinement, both cameras (``(v, 2, k, 2)`` each), with
    their RMS ``(before, after)`` over both cameras (:attr:`fishnb.calibration.session.WaterCalibration.corner_rms_px`)."""
    fig, axes = figure_axes(ax, 1, 2, figsize=(10, 4.5))
    for ax, errors, rms, title in ((axes[0], errors_before, rms_px[0], "start (grid search + PnP)"), (axes[1], errors_after, rms_px[1], "after joint refinement")):
        for c, colour in ((0, "#1f77b4"), (1, "#ff7f0e")):
            e = np.asarray(errors)[np.asarray(seen)[:, c], c].reshape(-1, 2)
            ax.plot(e[:, 0], e[:, 1], ".", ms=2, color=colour, alpha=0.5, label=("left", "right")[c])
        ax.set_title(f"{title}: RMS {rms:.3f} px")
        ax.set_xlabel("u error (px)")
        ax.set_aspect("equal", "datalim")
    axes[0].set_ylabel("v error (px)")
    axes[1].legend(markerscale=5)
    fig.tight_layout()
    return fig


def plot_distance_search(start, refined_distance_mm: float, true_distance_mm: float | None = None, ax=None):
    """Cost of the refraction-aware PnP over the candidate glass distances of the initial grid search
    (``start``: a :class:`fishnb.calibration.session.Start`), the start it chose and the refined distance."""
    search = start.search
    fig, ax = figure_axes(ax, figsize=(6, 3.5))
    if search is not None:
        ax.semilogy(search.candidates_mm, search.cost, "o-", label="total PnP cost")
    ax.axvline(start.distance_mm, color="#2ca02c", ls="--", label="start")
    ax.axvline(refined_distance_mm, color="#d62728", label="refined")
    if true_distance_mm is not None:
        ax.axvline(true_distance_mm, color="k", ls=":", label="truth")
    ax.set_xscale("log")
    ax.set_xlabel("camera-glass distance (mm)")
    ax.set_ylabel("sum of squared residuals (px²)")
    ax.legend()
    fig.tight_layout()
    return fig


def plot_calibration_uncertainty(uncertainty, ax=None):
    """Standard deviation of each parameter and their correlations (a :class:`fishnb.calibration.report.Uncertainty`)."""
    names = list(uncertainty.names)
    std = np.array(list(uncertainty.std.values()))  # in the order of names
    angular = np.array([n.startswith(("normal", "r")) and not n.startswith("rms") for n in names])
    shown = np.where(angular, np.degrees(std), std)
    fig, axes = figure_axes(ax, 1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [1, 1.1]})
    axes[0].barh(names, shown, color=np.where(angular, "#9467bd", "#1f77b4"))
    axes[0].set_xscale("log")
    axes[0].xaxis.set_minor_formatter(plt.NullFormatter())
    axes[0].set_xlabel("standard deviation (deg for angles, mm for lengths, px for intrinsics)")
    axes[0].invert_yaxis()
    image = axes[1].imshow(np.asarray(uncertainty.correlation), cmap="RdBu_r", vmin=-1, vmax=1)
    axes[1].set_xticks(range(len(names)), names, rotation=90, fontsize=7)
    axes[1].set_yticks(range(len(names)), names, fontsize=7)
    axes[1].set_title("correlation")
    fig.colorbar(image, ax=axes[1], shrink=0.8)
    fig.tight_layout()
    return fig


def plot_length_map(result: dict, key: str = "bias_pct", title: str = "", limit: float | None = None, ax=None):
    """A :func:`fishnb.calibration.sensitivity.bias_map` or ``standard_error_map`` as depth × position image."""
    values = result[key]
    lateral, depth = result["lateral"], result["depth_mm"]
    diverging = key.startswith("bias")
    limit = limit if limit is not None else float(np.nanmax(np.abs(values))) if np.isfinite(values).any() else 1.0
    fig, ax = figure_axes(ax, figsize=(6.5, 4.2))
    image = ax.pcolormesh(lateral, depth, values, shading="nearest", cmap="RdBu_r" if diverging else "viridis",
                          vmin=-limit if diverging else 0.0, vmax=limit or 1.0)
    ax.invert_yaxis()
    ax.set_xlabel("lateral position (fraction of the distance from the cameras)")
    ax.set_ylabel("depth behind the glass (mm)")
    label = {"bias_pct": "length bias (%)", "bias_mm": "length bias (mm)", "std_mm": "length std (mm)", "std_pct": "length std (%)"}[key]
    fig.colorbar(image, ax=ax, label=label)
    ax.set_title(title)
    fig.tight_layout()
    return fig


ERROR_SOURCE_STYLES = {
    "total": dict(color="k", lw=2.2),
    "keypoints": dict(color="tab:blue", lw=1.8),
    "calibration": dict(color="tab:orange", lw=1.8),
    "glass (normal, distance)": dict(color="tab:orange", lw=1.0, ls="--"),
    "stereo pose": dict(color="tab:orange", lw=1.0, ls=":"),
    "intrinsics": dict(color="tab:orange", lw=1.0, ls="-."),
}


def plot_length_error_budget(budget: dict, ax=None):
    """Where a length's error comes from (:func:`fishnb.calibration.sensitivity.error_budget`): standard error against depth.

    Keypoints and calibration add in quadrature to the total; the thin
    orange lines are each calibration parameter group alone (they add up to
    the calibration line only where the groups are uncorrelated).  Drawn into
    a given ``ax``, the figure's layout is left to its owner.
    """
    new_figure = ax is None
    fig, ax = plt.subplots(figsize=(7.5, 4.2)) if new_figure else (ax.figure, ax)
    depth = budget["depth_mm"]
    for name, style in ERROR_SOURCE_STYLES.items():
        label = {"keypoints": f"keypoints ({budget['keypoint_sd_px']:g} px)", "calibration": "calibration (all parameters)"}.get(name, name)
        ax.plot(depth, budget["std_mm"][name], label=label if name in ("total", "keypoints", "calibration") else f"  calibration: {name} alone", **style)
    ax.set_xlabel("depth behind the glass (mm)")
    ax.set_ylabel(f"standard error of a {budget['fish_length_mm']:.0f} mm length (mm)")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    ax.set_title("where a length's error comes from")
    if new_figure:
        fig.tight_layout()
    return fig


def plot_bias_vs_depth(curves: dict, depths_mm, ax=None):
    """Length bias (%) against depth, one line per named error (centre of the field of view)."""
    fig, ax = figure_axes(ax, figsize=(7, 4))
    for name, bias_pct in curves.items():
        ax.plot(depths_mm, bias_pct, label=name)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("depth behind the glass (mm)")
    ax.set_ylabel("length bias (%)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
