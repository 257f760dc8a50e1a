"""Figures of the refraction geometry: rays through the port, axial crossings, epipolar curves, projection solvers."""

import matplotlib.pyplot as plt
import numpy as np

from fishnb.plotting.axes import figure_axes


def plot_refraction(port, view, ax=None):
    """Side view of rays from a camera through air, glass and water (:func:`fishnb.geometry.side_view`: Snell's law at both surfaces).

    Each ray bends towards the normal entering glass and bends back a little
    entering water; the dashed lines continue the water rays backwards: they
    cross the camera's axis at different points, which is why a flat port is
    not a pinhole.
    """
    t, camera_glass_mm, water_mm = float(port.thickness), view.camera_glass_mm, view.water_mm
    fig, ax = figure_axes(ax, figsize=(8, 5))
    ax.axvspan(camera_glass_mm, camera_glass_mm + t, color="#9ecae1", alpha=0.6, label=f"glass (n={float(port.n_glass):.2f})")
    ax.axvspan(camera_glass_mm + t, camera_glass_mm + t + water_mm, color="#deebf7", alpha=0.6, label=f"water (n={float(port.n_water):.3f})")
    for along, offset, crossing in zip(view.along_mm, view.offset_mm, view.crossing_mm):
        ax.plot(along, offset, color="k", lw=1)
        if np.isfinite(crossing):
            ax.plot([crossing, along[2]], [0.0, offset[2]], "--", color="tab:red", lw=0.8)
            ax.plot(crossing, 0.0, "o", color="tab:red", ms=3)
    ax.plot(0, 0, "ks", ms=8, label="camera centre")
    ax.axhline(0, color="grey", lw=0.5)
    ax.set_xlabel("distance along the glass normal (mm)")
    ax.set_ylabel("offset (mm)")
    ax.set_title("Snell's law at air-glass and glass-water; dashed: water rays continued backwards")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_xlim(-5, camera_glass_mm + t + water_mm)
    fig.tight_layout()
    return fig


def plot_axial_crossings(crossings, ax=None):
    """Where each pixel's ray in water, continued backwards, crosses the camera's normal line (:func:`fishnb.geometry.axial_crossings`).

    A pinhole camera would give one point (the centre, at 0).  Through a flat
    port the crossing slides along the axis with the viewing angle: the
    camera is *axial* (Agrawal et al. 2012), with no single viewpoint.
    """
    fig, ax = figure_axes(ax, figsize=(7, 4))
    ax.plot(crossings.angle_deg, crossings.crossing_mm, color="tab:red", label="flat port: crossing of the water ray")
    ax.axhline(0.0, color="k", lw=1, ls=":", label="pinhole: every ray through the centre")
    ax.axhline(crossings.glass_mm, color="tab:blue", lw=0.8, ls="--", label="air-side glass surface")
    ax.set_xlabel("angle of the ray in water from the normal (deg)")
    ax.set_ylabel("crossing along the normal from the camera (mm)")
    ax.set_title("An axial camera: the rays do not meet at one point")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_epipolar_curves(bends, ax=None, colours=None):
    """Epipolar curves in the right image (:func:`fishnb.geometry.epipolar_bends`), with the straight chords for comparison.

    Through glass the "line" bends; the inset numbers give the largest
    distance (px) between each curve and its chord.  Curves drawn into a
    given ``ax`` leave its frame, limits, labels and layout to its owner.
    """
    width, height = bends.size_px
    new_figure = ax is None
    if new_figure:
        fig, ax = plt.subplots(figsize=(8, 8 * height / width))
    fig = ax.figure
    colours = colours or plt.cm.viridis(np.linspace(0, 0.9, len(bends.points_px)))
    for curve_px, sagitta, colour in zip(bends.points_px, bends.sagitta_px, colours):
        if len(curve_px) < 2:
            continue
        ax.plot(curve_px[:, 0], curve_px[:, 1], color=colour, lw=1.5)
        ax.plot(curve_px[[0, -1], 0], curve_px[[0, -1], 1], color=colour, lw=0.7, ls="--")
        ax.text(curve_px[-1, 0], curve_px[-1, 1], f" {sagitta:.1f} px", color=colour, fontsize=8)
    if new_figure:
        ax.add_patch(plt.Rectangle((-0.5, -0.5), width, height, fill=False, ec="k"))
        ax.set_xlim(-0.1 * width, 1.1 * width)
        ax.set_ylim(1.1 * height, -0.1 * height)
        ax.set_aspect("equal")
        ax.set_xlabel("u right (px)")
        ax.set_ylabel("v right (px)")
        near_mm, far_mm = bends.depth_range_mm
        ax.set_title(f"Refractive epipolar curves ({near_mm:.0f}-{far_mm:.0f} mm behind the glass); dashed: chords")
        fig.tight_layout()
    return fig


def plot_length_error_by_depth(quantiles: dict, ax=None):
    """Length error (mm and %) against depth for several models, from :func:`fishnb.lengths.length_error_quantiles`.

    ``quantiles`` maps a model name to its table; lines are medians, bands the
    10-90 % range over fish positions and orientations.
    """
    fig, axes = figure_axes(ax, 1, 2, figsize=(11, 4))
    for (name, table), colour in zip(quantiles.items(), plt.cm.tab10.colors):
        for ax, column, unit in ((axes[0], "error_mm", "mm"), (axes[1], "error_pct", "%")):
            q = table[column]
            ax.plot(q.index, q[0.5], color=colour, label=name)
            ax.fill_between(q.index, q[0.1], q[0.9], color=colour, alpha=0.2)
            ax.set_ylabel(f"length error ({unit})")
    for ax in axes:
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xlabel("depth behind the glass (mm)")
    axes[0].legend(fontsize=8)
    fig.suptitle("Length error of refraction-ignorant models (median, 10-90 %)")
    fig.tight_layout()
    return fig


def plot_projection_solvers(results: dict, ax=None):
    """Bar charts of speed and accuracy of Newton vs the 12th-degree polynomial (from ``compare_forward_projection``)."""
    names = ["newton", "polynomial"]
    fig, axes = figure_axes(ax, 1, 2, figsize=(9, 3.5))
    axes[0].bar(names, [results[f"{n}_points_per_s"] for n in names], color=["tab:green", "tab:grey"])
    axes[0].set_yscale("log")
    axes[0].set_ylabel("points per second")
    axes[0].set_title(f"speed: Newton {results['newton_vs_polynomial_speedup']:.0f}x faster")
    axes[1].bar(names, [max(results[f"{n}_max_error_px"], 1e-16) for n in names], color=["tab:green", "tab:grey"])
    axes[1].set_yscale("log")
    axes[1].set_ylabel("max round-trip error (px)")
    axes[1].set_title(f"accuracy over {results['n_points']:,} points")
    fig.tight_layout()
    return fig
