"""Matplotlib figures for the notebooks and reports: each function returns a Figure.

One section per pipeline stage, in data-flow order.
"""

import matplotlib.pyplot as plt
import numpy as np

from fishnb.keypoints import KEYPOINTS

QUALITY_COLOURS = {"low": "#d62728", "medium": "#ff7f0e", "high": "#2ca02c"}

# ---------------------------------------------------------------- geometry


def refraction_diagram(port, camera_glass_mm: float = 40.0, water_mm: float = 120.0, angles_deg=(-40, -25, -10, 0, 15, 30, 45)):
    """Side view of rays from a camera through air, glass and water (Snell's law at both surfaces).

    Each ray bends towards the normal entering glass and bends back a little
    entering water; the dashed lines continue the water rays backwards: they
    cross the camera's axis at different points, which is why a flat port is
    not a pinhole.
    """
    import jax.numpy as jnp

    from fishnb.geometry.port import refract

    t = float(port.thickness)
    normal = jnp.array([0.0, 0.0, 1.0])
    fig, ax = plt.subplots(figsize=(8, 5))
    ax.axvspan(camera_glass_mm, camera_glass_mm + t, color="#9ecae1", alpha=0.6, label=f"glass (n={float(port.n_glass):.2f})")
    ax.axvspan(camera_glass_mm + t, camera_glass_mm + t + water_mm, color="#deebf7", alpha=0.6, label=f"water (n={float(port.n_water):.3f})")
    for angle in np.deg2rad(angles_deg):
        d_air = jnp.array([np.sin(angle), 0.0, np.cos(angle)])
        d_glass, _ = refract(d_air, normal, port.n_air / port.n_glass)
        d_water, _ = refract(d_glass, normal, port.n_glass / port.n_water)
        p1 = np.asarray(d_air) * camera_glass_mm / float(d_air[2])
        p2 = p1 + np.asarray(d_glass) * t / float(d_glass[2])
        p3 = p2 + np.asarray(d_water) * water_mm / float(d_water[2])
        ax.plot([0, p1[2], p2[2], p3[2]], [0, p1[0], p2[0], p3[0]], color="k", lw=1)
        if abs(angle) > 1e-9:
            back = p2 - np.asarray(d_water) * (p2[0] / float(d_water[0]))  # where the water ray meets the axis
            ax.plot([back[2], p2[2]], [0.0, p2[0]], "--", color="tab:red", lw=0.8)
            ax.plot(back[2], 0.0, "o", color="tab:red", ms=3)
    ax.plot(0, 0, "ks", ms=8, label="camera centre")
    ax.axhline(0, color="grey", lw=0.5)
    ax.set_xlabel("distance along the glass normal (mm)")
    ax.set_ylabel("offset (mm)")
    ax.set_title("Snell's law at air-glass and glass-water; dashed: water rays continued backwards")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_xlim(-5, camera_glass_mm + t + water_mm)
    fig.tight_layout()
    return fig


def axial_crossings(rig, side: str = "left", n_pixels: int = 60):
    """Where each pixel's ray in water, continued backwards, crosses the camera's normal line.

    A pinhole camera would give one point (the centre, at 0).  Through a flat
    port the crossing slides along the axis with the viewing angle: the
    camera is *axial* (Agrawal et al. 2012), with no single viewpoint.
    """
    import jax.numpy as jnp

    from fishnb.geometry.port import backproject, camera_glass_distance

    camera, port = rig.view(side)
    width, height = camera.size
    centre = np.asarray(camera.centre_world)
    normal = np.asarray(port.normal)
    # Pixels along the image diagonal from the principal point to a corner.
    cx, cy = float(camera.K[0, 2]), float(camera.K[1, 2])
    s = np.linspace(0.02, 1.0, n_pixels)[:, None]
    uv = np.array([cx, cy]) + s * (np.array([width - 1.0, height - 1.0]) - np.array([cx, cy]))
    ray = backproject(camera, port, jnp.asarray(uv))
    origin, direction = np.asarray(ray.origin) - centre, np.asarray(ray.direction)
    along_o = origin @ normal
    radial_o = np.linalg.norm(origin - along_o[:, None] * normal, axis=1)
    along_d = direction @ normal
    radial_d = np.linalg.norm(direction - along_d[:, None] * normal, axis=1)
    crossing = along_o - radial_o * along_d / radial_d
    angle = np.degrees(np.arctan2(radial_d, along_d))
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(angle, crossing, color="tab:red", label="flat port: crossing of the water ray")
    ax.axhline(0.0, color="k", lw=1, ls=":", label="pinhole: every ray through the centre")
    ax.axhline(float(camera_glass_distance(camera, port)), color="tab:blue", lw=0.8, ls="--", label="air-side glass surface")
    ax.set_xlabel("angle of the ray in water from the normal (deg)")
    ax.set_ylabel("crossing along the normal from the camera (mm)")
    ax.set_title("An axial camera: the rays do not meet at one point")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def epipolar_curves(rig, uv_left, depth_range_mm=(20.0, 1000.0), ax=None, colours=None):
    """Epipolar curves in the right image of left pixels, with the straight chords for comparison.

    Through glass the "line" bends; the inset numbers give the largest
    distance (px) between each curve and its chord.  Curves drawn into a
    given ``ax`` leave its frame, limits, labels and layout to its owner.
    """
    curve = rig.epipolar_curve(np.asarray(uv_left, float), depth_range_mm=depth_range_mm)
    points, valid = np.asarray(curve.points_px), np.asarray(curve.valid)
    new_figure = ax is None
    if new_figure:
        fig, ax = plt.subplots(figsize=(8, 8 * rig.right.size[1] / rig.right.size[0]))
    fig = ax.figure
    width, height = rig.right.size
    colours = colours or plt.cm.viridis(np.linspace(0, 0.9, len(points)))
    for curve_px, ok, colour in zip(points, valid, colours):
        curve_px = curve_px[ok]
        inside = (curve_px[:, 0] > -width) & (curve_px[:, 0] < 2 * width)
        curve_px = curve_px[inside]
        if len(curve_px) < 2:
            continue
        chord = curve_px[-1] - curve_px[0]
        unit = np.array([-chord[1], chord[0]]) / np.linalg.norm(chord)
        sagitta = np.abs((curve_px - curve_px[0]) @ unit).max()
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
        ax.set_title(f"Refractive epipolar curves ({depth_range_mm[0]:.0f}-{depth_range_mm[1]:.0f} mm behind the glass); dashed: chords")
        fig.tight_layout()
    return fig


def length_error_by_depth(errors: dict, ax=None):
    """Length error (mm and %) against depth for several models, from :func:`fishnb.lengths.length_errors_by_depth`.

    ``errors`` maps a model name to its table; lines are medians, bands the
    10-90 % range over fish positions and orientations.
    """
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for (name, table), colour in zip(errors.items(), plt.cm.tab10.colors):
        grouped = table.groupby("depth_mm")
        for ax, column, unit in ((axes[0], "error_mm", "mm"), (axes[1], "error_pct", "%")):
            q = grouped[column].quantile([0.1, 0.5, 0.9]).unstack()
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


def projection_solver_comparison(results: dict):
    """Bar charts of speed and accuracy of Newton vs the 12th-degree polynomial (from ``compare_forward_projection``)."""
    names = ["newton", "polynomial"]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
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


# ---------------------------------------------------------------- calibration


def calibration_shots(images, corners=None, titles=None, columns: int = 2):
    """Calibration shots side by side, with detected corners (``(k, 2)`` or None per image) drawn over them."""
    rows = -(-len(images) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(5 * columns, 4.2 * rows), squeeze=False)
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


def calibration_view_rms(air_views: list, water_views: list):
    """RMS reprojection error of every view and camera, in air and through the glass (px)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.5), sharey=True)
    for ax, views, title in ((axes[0], air_views, "in air (OpenCV)"), (axes[1], water_views, "through the glass (joint fit)")):
        x = np.arange(len(views))
        for offset, side, colour in ((-0.2, "left", "#1f77b4"), (0.2, "right", "#ff7f0e")):
            values = [np.nan if v[f"rms_{side}_px"] is None else v[f"rms_{side}_px"] for v in views]
            ax.bar(x + offset, values, width=0.4, color=colour, label=side)
        ax.set_xlabel("view")
        ax.set_title(title)
    axes[0].set_ylabel("RMS error (px)")
    axes[0].legend()
    fig.tight_layout()
    return fig


def calibration_residuals(errors_before, errors_after, seen):
    """Corner residuals (px) before and after the joint refinement, both cameras (``(v, 2, k, 2)`` each)."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
    for ax, errors, title in ((axes[0], errors_before, "start (grid search + PnP)"), (axes[1], errors_after, "after joint refinement")):
        for c, colour in ((0, "#1f77b4"), (1, "#ff7f0e")):
            e = np.asarray(errors)[np.asarray(seen)[:, c], c].reshape(-1, 2)
            ax.plot(e[:, 0], e[:, 1], ".", ms=2, color=colour, alpha=0.5, label=("left", "right")[c])
        rms = np.sqrt(np.mean(np.sum(np.asarray(errors)[np.asarray(seen)] ** 2, -1)))
        ax.set_title(f"{title}: RMS {rms:.3f} px")
        ax.set_xlabel("u error (px)")
        ax.set_aspect("equal", "datalim")
    axes[0].set_ylabel("v error (px)")
    axes[1].legend(markerscale=5)
    fig.tight_layout()
    return fig


def distance_search(report: dict, true_distance_mm: float | None = None):
    """Cost of the refraction-aware PnP over the candidate glass distances of the initial grid search."""
    search = report["initial"]["search"]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if search is not None:
        ax.semilogy(search["candidates_mm"], search["cost"], "o-", label="total PnP cost")
    ax.axvline(report["initial"]["distance_mm"], color="#2ca02c", ls="--", label="start")
    ax.axvline(report["port"]["distance_mm"], color="#d62728", label="refined")
    if true_distance_mm is not None:
        ax.axvline(true_distance_mm, color="k", ls=":", label="truth")
    ax.set_xscale("log")
    ax.set_xlabel("camera-glass distance (mm)")
    ax.set_ylabel("sum of squared residuals (px²)")
    ax.legend()
    fig.tight_layout()
    return fig


def calibration_uncertainty(report: dict):
    """Standard deviation of each shared parameter and their correlations (Gauss-Newton covariance)."""
    u = report["uncertainty"]
    names = u["names"]
    std = np.array([u["std"][n] for n in names])
    angular = np.array([n.startswith(("normal", "r")) and not n.startswith("rms") for n in names])
    shown = np.where(angular, np.degrees(std), std)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [1, 1.1]})
    axes[0].barh(names, shown, color=np.where(angular, "#9467bd", "#1f77b4"))
    axes[0].set_xscale("log")
    axes[0].xaxis.set_minor_formatter(plt.NullFormatter())
    axes[0].set_xlabel("standard deviation (deg for angles, mm for lengths, px for intrinsics)")
    axes[0].invert_yaxis()
    image = axes[1].imshow(np.asarray(u["correlation"]), cmap="RdBu_r", vmin=-1, vmax=1)
    axes[1].set_xticks(range(len(names)), names, rotation=90, fontsize=7)
    axes[1].set_yticks(range(len(names)), names, fontsize=7)
    axes[1].set_title("correlation")
    fig.colorbar(image, ax=axes[1], shrink=0.8)
    fig.tight_layout()
    return fig


def length_map(result: dict, key: str = "bias_pct", title: str = "", limit: float | None = None):
    """A :func:`fishnb.calibration.sensitivity.bias_map` or ``standard_error_map`` as depth × position image."""
    values = result[key]
    lateral, depth = result["lateral"], result["depth_mm"]
    diverging = key.startswith("bias")
    limit = limit if limit is not None else float(np.nanmax(np.abs(values))) if np.isfinite(values).any() else 1.0
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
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


def length_error_budget(budget: dict, ax=None):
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


def bias_vs_depth(curves: dict, depths_mm):
    """Length bias (%) against depth, one line per named error (centre of the field of view)."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, bias_pct in curves.items():
        ax.plot(depths_mm, bias_pct, label=name)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("depth behind the glass (mm)")
    ax.set_ylabel("length bias (%)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig

# ---------------------------------------------------------------- detection

UNKNOWN_QUALITY_COLOUR = "#7f7f7f"
KEYPOINT_MARKERS = {"mouth": "o", "eye": "*", "dorsal_fin": "^", "ventral_fin": "v", "caudal_fin": "s"}


def plot_detections(image, detections, ax=None, title: str | None = None, min_keypoint_conf: float = 0.5):
    """One image with its detections: boxes coloured by predicted quality, keypoints, scores.

    ``image`` is a path or an ``(h, w, 3)`` uint8 BGR array (as OpenCV reads
    it); ``detections`` the rows of :func:`fishnb.detect.detect` for this
    image.  Keypoints with confidence below ``min_keypoint_conf`` are hollow.
    """
    from fishnb.detect import read_image

    bgr = read_image(image) if not hasattr(image, "shape") else image
    if ax is None:
        fig, ax = plt.subplots(figsize=(9, 9 * bgr.shape[0] / bgr.shape[1]))
    fig = ax.figure
    ax.imshow(bgr[..., ::-1], extent=(-0.5, bgr.shape[1] - 0.5, bgr.shape[0] - 0.5, -0.5))
    for _, row in detections.iterrows():
        colour = QUALITY_COLOURS.get(row["quality"], UNKNOWN_QUALITY_COLOUR)
        ax.add_patch(plt.Rectangle((row["x1"], row["y1"]), row["x2"] - row["x1"], row["y2"] - row["y1"], fill=False, lw=1.2, ec=colour))
        ax.text(row["x1"], row["y1"] - 4, f"{row['quality']} {row['score']:.2f}", color=colour, fontsize=6, va="bottom")
        for name, marker in KEYPOINT_MARKERS.items():
            if f"{name}_u" in row:
                solid = row[f"{name}_conf"] >= min_keypoint_conf
                ax.plot(row[f"{name}_u"], row[f"{name}_v"], marker, ms=3.5, mec=colour, mfc=colour if solid else "none", mew=0.8)
    handles = [plt.Line2D([], [], color=c, lw=2, label=q) for q, c in QUALITY_COLOURS.items()]
    handles += [plt.Line2D([], [], ls="", marker=m, color="k", label=k) for k, m in KEYPOINT_MARKERS.items()]
    ax.legend(handles=handles, fontsize=6, loc="lower right", ncol=2, framealpha=0.7)
    ax.set_axis_off()
    ax.set_title(title or f"{len(detections)} detections", fontsize=9)
    return fig


def plot_keypoints_zoom(image, before, after, truth=None, n: int = 6, columns: int = 3):
    """Close-ups of ``n`` fish: the detector's keypoints (hollow), the keypoint stage's (filled), the labels (crosses).

    ``before``/``after``: rows of :func:`fishnb.detect.detect` without and with
    the keypoint stage for the same detections (same order); ``truth``
    ``(n, 5, 2)`` labelled keypoints or None.  Each panel is the box grown by
    a quarter.
    """
    from fishnb.detect import read_image

    bgr = read_image(image) if not hasattr(image, "shape") else image
    n = min(n, len(after))
    rows = -(-n // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3.6 * columns, 2.6 * rows), squeeze=False)
    for k, ax in enumerate(axes.ravel()):
        ax.set_axis_off()
        if k >= n:
            continue
        box = after.iloc[k][["x1", "y1", "x2", "y2"]].to_numpy(float)
        grow = 0.25 * (box[2:] - box[:2])
        low = np.maximum(np.floor(box[:2] - grow), 0).astype(int)
        high = np.minimum(np.ceil(box[2:] + grow), [bgr.shape[1] - 1, bgr.shape[0] - 1]).astype(int)
        ax.imshow(bgr[low[1] : high[1] + 1, low[0] : high[0] + 1, ::-1], extent=(low[0] - 0.5, high[0] + 0.5, high[1] + 0.5, low[1] - 0.5))
        for (name, marker), colour in zip(KEYPOINT_MARKERS.items(), plt.cm.tab10.colors):
            ax.plot(before.iloc[k][f"{name}_u"], before.iloc[k][f"{name}_v"], marker, ms=6, mec=colour, mfc="none", mew=1.2)
            ax.plot(after.iloc[k][f"{name}_u"], after.iloc[k][f"{name}_v"], marker, ms=5, mec="k", mfc=colour, mew=0.5)
            if truth is not None and np.isfinite(truth[k, KEYPOINTS.index(name)]).all():
                ax.plot(*truth[k, KEYPOINTS.index(name)], "x", ms=6, color=colour, mew=1.2)
        ax.set_xlim(low[0] - 0.5, high[0] + 0.5)
        ax.set_ylim(high[1] + 0.5, low[1] - 0.5)
    handles = [plt.Line2D([], [], ls="", marker=m, mec=c, mfc=c, label=k) for (k, m), c in zip(KEYPOINT_MARKERS.items(), plt.cm.tab10.colors)]
    handles += [plt.Line2D([], [], ls="", marker="o", mec="k", mfc="none", label="detector"), plt.Line2D([], [], ls="", marker="o", mec="k", mfc="k", label="keypoint stage")]
    if truth is not None:
        handles.append(plt.Line2D([], [], ls="", marker="x", color="k", label="label"))
    fig.legend(handles=handles, fontsize=7, loc="lower center", ncol=len(handles))
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    return fig


def plot_quality_distribution(detections, by: str = "image", ax=None):
    """Stacked bars: how many detections of each predicted quality, per value of column ``by``."""
    if ax is None:
        fig, ax = plt.subplots(figsize=(7, 3.2))
    fig = ax.figure
    counts = detections.groupby([by, "quality"]).size().unstack(fill_value=0)
    bottom = np.zeros(len(counts))
    labels = [str(v) for v in counts.index]
    for quality in [q for q in (*QUALITY_COLOURS, "unknown") if q in counts.columns]:
        values = counts[quality].to_numpy()
        ax.bar(labels, values, bottom=bottom, color=QUALITY_COLOURS.get(quality, UNKNOWN_QUALITY_COLOUR), label=quality)
        bottom += values
    ax.set_ylabel("detections")
    ax.tick_params(axis="x", labelrotation=30, labelsize=7)
    if len(counts):
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_quality_confusion(matrix, title: str = "normalised per predicted class", ax=None):
    """A 3x3 quality confusion matrix (rows labelled, columns predicted) as in the paper's Table 1."""
    from fishnb.keypoints import QUALITY_CLASSES

    if ax is None:
        fig, ax = plt.subplots(figsize=(3.6, 3.2))
    fig = ax.figure
    matrix = np.asarray(matrix, dtype=float)
    ax.imshow(matrix, cmap="Blues", vmin=0, vmax=max(matrix.max(), 1e-9))
    for (r, c), value in np.ndenumerate(matrix):
        ax.text(c, r, f"{value:.2f}" if value % 1 else f"{value:.0f}", ha="center", va="center",
                color="white" if value > 0.6 * matrix.max() else "black", fontsize=8)
    ax.set_xticks(range(3), QUALITY_CLASSES)
    ax.set_yticks(range(3), QUALITY_CLASSES)
    ax.set_xlabel("predicted quality")
    ax.set_ylabel("labelled quality")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def plot_learning_curves(detector=None, keypoints=None, group: str | None = None):
    """Held-out curves per epoch: the detector's recall and mAP50 on validation crops (ultralytics' ``results.csv``)
    and the keypoint stage's median error and head-tail order (its ``history.json``) of the fish of ``group``
    (``high`` or ``all``; default: ``high`` where the history has them)."""
    panels = [p for p in (detector, keypoints) if p is not None]
    fig, axes = plt.subplots(1, max(len(panels), 1), figsize=(5.0 * max(len(panels), 1), 3.4), squeeze=False)
    axes = list(axes[0])
    if detector is not None:
        ax = axes.pop(0)
        for column, label in (("metrics/recall(B)", "box recall"), ("metrics/mAP50(B)", "box mAP50"), ("metrics/mAP50(P)", "pose mAP50")):
            if column in detector:
                ax.plot(detector["epoch"], detector[column], marker=".", label=label)
        ax.set_xlabel("epoch")
        ax.set_ylim(0, 1)
        ax.set_title("detector, held-out crops", fontsize=9)
        ax.legend(fontsize=8)
    if keypoints is not None:
        ax = axes.pop(0)
        # fish labelled high where there are any (the recipe's sets), else all (annotations without quality classes)
        group = group or ("high" if "median_error_px_high" in keypoints and keypoints["median_error_px_high"].notna().any() else "all")
        # a run with a time budget (fishnb train) has rounds of time, not passes: its axis is the training time
        timed = "elapsed_seconds" in keypoints
        x = keypoints["elapsed_seconds"] / 60 if timed else keypoints["epoch"]
        ax.plot(x, keypoints[f"median_error_px_{group}"], marker=".", color="tab:red", label=f"median error, {group} fish")
        ax.set_xlabel("training time (min)" if timed else "epoch")
        ax.set_ylabel("px (full resolution)")
        ax.set_yscale("log")
        twin = ax.twinx()
        twin.plot(x, 100 * keypoints[f"head_tail_right_{group}"].astype(float), marker=".", color="tab:green", label="head-tail right")
        twin.set_ylabel("head-tail order right (%)")
        ax.set_title("keypoint stage, held-out fish", fontsize=9)
        ax.legend(handles=ax.get_lines() + twin.get_lines(), fontsize=8)
    fig.tight_layout()
    return fig

def keypoint_error_bars(results: dict, ax=None):
    """Median keypoint error per keypoint (px, full resolution) of several models on the same labelled images.

    ``results``: ``{model name: metrics}`` of :func:`fishnb.train.evaluate.evaluate_detector` (its ``_all`` keys).
    """
    if ax is None:
        fig, ax = plt.subplots(figsize=(7, 3.2))
    width = 0.8 / max(len(results), 1)
    for i, (name, metrics) in enumerate(results.items()):
        errors = [metrics.get(f"keypoint_error_median_px_all_{k}") for k in KEYPOINTS]
        ax.bar(np.arange(len(KEYPOINTS)) + (i - (len(results) - 1) / 2) * width, [np.nan if e is None else e for e in errors], width,
               label=f"{name}: {metrics.get('recall50_all') or 0:.0%} of the fish found")
    ax.set_xticks(np.arange(len(KEYPOINTS)), [k.replace("_", " ") for k in KEYPOINTS])
    ax.set_ylabel("median error (px)")
    ax.set_title("held-out fish found by each model", fontsize=9)
    ax.legend(fontsize=8)
    return ax.figure


# ---------------------------------------------------------------- stereo


def _factors(ablation) -> list[str]:
    """The on/off factors an ablation table has, in display order."""
    return [c for c in ("Kp", "Qu", "Te", "Di") if c in ablation]


def ablation_table(ablation, value: str = "rmse_mm"):
    """The paper's Tables 2/3 as a figure: one row per Kp/Qu/Te/Di combination, one column per scene, best in bold."""
    label = {"rmse_mm": "length RMSE (mm)", "bad_match_pct": "bad matches (%)", "n_measured": "fish measured"}.get(value, value)
    scenes = list(dict.fromkeys(ablation["scene"]))
    factors = _factors(ablation)
    combos = ablation.drop_duplicates(factors)[factors].to_numpy()
    cells, bold = [], []
    for combo in combos:
        row = ["X" if on else "" for on in combo]
        same = np.all(ablation[factors].to_numpy() == combo, axis=1)
        for scene in scenes:
            hit = ablation[same & (ablation.scene == scene).to_numpy()]
            number = hit[value].iloc[0] if len(hit) else np.nan
            row.append("-" if not np.isfinite(number) else f"{number:.2f}")
        cells.append(row)
    for k, scene in enumerate(scenes):
        values = ablation[ablation.scene == scene][value].to_numpy(float)
        best = np.nanargmin(values) if value != "n_measured" and np.isfinite(values).any() else None
        bold.append(best)
    fig, ax = plt.subplots(figsize=(1.0 + 0.6 * len(factors) + 1.4 * len(scenes), 0.45 * len(cells) + 1.0))
    ax.axis("off")
    table = ax.table(cellText=cells, colLabels=[*factors, *scenes], loc="center", cellLoc="center")
    table.scale(1, 1.3)
    for k, best in enumerate(bold):
        if best is not None:
            table[best + 1, len(factors) + k].set_text_props(fontweight="bold")
    ax.set_title(label)
    fig.tight_layout()
    return fig


def ablation_bars(ablation, values=("bad_match_pct", "rmse_mm", "n_measured")):
    """Grouped bars of the ablation per scene, one panel per number."""
    factors = _factors(ablation)
    names = ["+".join(c for c, on in zip(factors, flags) if on) or "none" for flags in ablation[factors].to_numpy()]
    ablation = ablation.assign(config=names)
    scenes = list(dict.fromkeys(ablation["scene"]))
    configs = list(dict.fromkeys(names))
    fig, axes = plt.subplots(1, len(values), figsize=(4.5 * len(values), 3.6))
    width = 0.8 / len(scenes)
    for ax, value in zip(np.atleast_1d(axes), values):
        for s, scene in enumerate(scenes):
            part = ablation[ablation.scene == scene].set_index("config").reindex(configs)
            ax.bar(np.arange(len(configs)) + s * width, part[value], width, label=scene)
        ax.set_xticks(np.arange(len(configs)) + 0.4 - width / 2, configs, rotation=45, ha="right")
        ax.set_title(value)
    np.atleast_1d(axes)[0].legend()
    fig.tight_layout()
    return fig


def _show(ax, image_bgr, title=""):
    ax.imshow(image_bgr[..., ::-1] if image_bgr.ndim == 3 else image_bgr, cmap="gray")
    ax.set_title(title)
    ax.set_axis_off()


def epipolar_over_detections(rig, image_left, image_right, left, right, pick=None, depth_range_mm=(10.0, 1500.0)):
    """Left detections (boxes) and, in the right image, the epipolar curves of their box centres over the right boxes."""
    from fishnb.stereo.matching import box_centres

    pick = np.arange(min(len(left), 8)) if pick is None else np.asarray(pick)
    centres = box_centres(left.boxes_px[pick])
    curve = rig.epipolar_curve(centres, depth_range_mm=depth_range_mm)
    fig, axes = plt.subplots(1, 2, figsize=(14, 6))
    _show(axes[0], image_left, "left: detections (coloured: curves shown)")
    _show(axes[1], image_right, "right: epipolar curves of the coloured left box centres")
    colours = plt.cm.tab10(np.arange(len(pick)) % 10)
    for ax, det in ((axes[0], left), (axes[1], right)):
        for box in det.boxes_px:
            ax.add_patch(plt.Rectangle(box[:2], box[2] - box[0], box[3] - box[1], fill=False, ec="w", lw=0.6))
    for c, (k, colour) in enumerate(zip(pick, colours)):
        box = left.boxes_px[k]
        axes[0].add_patch(plt.Rectangle(box[:2], box[2] - box[0], box[3] - box[1], fill=False, ec=colour, lw=1.5))
        points = np.asarray(curve.points_px[c])[np.asarray(curve.valid[c])]
        axes[1].plot(points[:, 0], points[:, 1], color=colour, lw=1.2)
    width, height = rig.right.size
    axes[1].set_xlim(0, width)
    axes[1].set_ylim(height, 0)
    fig.tight_layout()
    return fig


def matching_costs_figure(costs, matches=None):
    """Heat maps of the three cost terms and their mean; assigned pairs circled."""
    terms = (("position", "Lp: epipolar distance / cap"), ("size", "Ls: box size"), ("keypoints", "Lk: keypoint pattern"), ("total", "L = mean(Lp, Ls, Lk)"))
    fig, axes = plt.subplots(1, 4, figsize=(16, 4))
    for ax, (name, title) in zip(axes, terms):
        values = np.asarray(getattr(costs, name), float)
        shown = np.where(np.isfinite(values), values, np.nan)
        image = ax.imshow(shown, cmap="viridis_r", vmin=0, vmax=np.nanpercentile(shown, 95) if np.isfinite(shown).any() else 1)
        ax.set_title(title)
        ax.set_xlabel("right detection")
        ax.set_ylabel("left detection")
        fig.colorbar(image, ax=ax, shrink=0.7)
        if matches is not None:
            ax.scatter(matches.right, matches.left, s=18, facecolors="none", edgecolors="r", lw=0.8)
    fig.suptitle("Matching costs (white: infinite, beyond the cap); red circles: the assignment")
    fig.tight_layout()
    return fig


def refinement_before_after(image_left, image_right, uv_left, uv_before, uv_after, uv_true=None, curves=None, n: int = 6, half_px: int = 40):
    """Crops around keypoints: the left template, and the right search area with the prediction, the refined point and the curve."""
    n = min(n, len(uv_left))
    fig, axes = plt.subplots(2, n, figsize=(2.4 * n, 5), squeeze=False)
    for k in range(n):
        for row, (image, centre) in enumerate(((image_left, uv_left[k]), (image_right, uv_before[k]))):
            c = np.rint(centre).astype(int)
            crop = image[max(c[1] - half_px, 0) : c[1] + half_px + 1, max(c[0] - half_px, 0) : c[0] + half_px + 1]
            offset = np.array([max(c[0] - half_px, 0), max(c[1] - half_px, 0)])
            ax = axes[row, k]
            _show(ax, crop)
            if row == 0:
                ax.add_patch(plt.Rectangle(uv_left[k] - offset - 10.5, 21, 21, fill=False, ec="y", lw=1))
                ax.set_title("template", fontsize=8)
                continue
            if curves is not None:
                points = curves[k] - offset
                ax.plot(points[:, 0], points[:, 1], color="c", lw=0.8)
            ax.plot(*(uv_before[k] - offset), "o", mfc="none", mec="orange", label="detector")
            ax.plot(*(uv_after[k] - offset), "x", color="lime", label="refined")
            if uv_true is not None:
                ax.plot(*(uv_true[k] - offset), "+", color="r", label="truth")
            ax.set_xlim(0, crop.shape[1])
            ax.set_ylim(crop.shape[0], 0)
    axes[1, 0].legend(fontsize=6, loc="lower left")
    fig.suptitle("Template refinement: left template (top), right search area with the epipolar curve (bottom)")
    fig.tight_layout()
    return fig


def measured_vs_true(annotated, title: str = "", ax=None):
    """Measured against true length of the kept fish, per scene, with RMSE and bad matches in the legend.

    Drawn into a given ``ax``, the figure's layout is left to its owner.
    """
    from fishnb.evaluate import summary

    new_figure = ax is None
    fig, ax = plt.subplots(figsize=(5.5, 5)) if new_figure else (ax.figure, ax)
    for scene, rows in annotated.groupby("scene", sort=False):
        numbers = summary(rows)
        kept = rows[(rows["status"] == "measured") & rows["good_match"]]
        ax.scatter(kept["true_length_mm"], kept["length_mm"], s=12, label=f"{scene}: RMSE {numbers['rmse_mm']:.2f} mm, bad {numbers['bad_match_pct']:.1f} %, n={numbers['n_measured']}")
    ax.plot([10, 85], [10, 85], color="k", lw=0.7)
    ax.set_xlabel("true length (mm)")
    ax.set_ylabel("measured length (mm)")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="upper left")
    if new_figure:
        fig.tight_layout()
    return fig


# ---------------------------------------------------------------- growth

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


def plot_session_distributions(analysis, bins_mm: float = 2.5, columns: int = 4):
    """Length distribution of each session (tracks): histogram, KDE, median (solid) and the held-out expectation (dotted).

    One panel per session date; groups overlaid in their colours.
    """
    from fishnb.growth import length_kde

    tracks = analysis.tracks
    sessions = sorted(tracks["session"].unique(), key=lambda s: tracks.loc[tracks["session"] == s, "day"].iloc[0])
    rows = int(np.ceil(len(sessions) / columns))
    fig, axes = plt.subplots(rows, min(columns, len(sessions)), figsize=(3.1 * min(columns, len(sessions)), 2.4 * rows),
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
    fig.suptitle("Track lengths per session: histogram, KDE, median (solid), expected from the other sessions (dotted)", fontsize=9)
    fig.tight_layout()
    return fig


def plot_growth_parameters(fit, truth=None, ax=None):
    """Bootstrap refits of ``L_inf`` and ``k`` with the Gauss-Newton 1- and 2-sigma ellipses: the identifiability picture.

    A long thin cloud along a falling diagonal means the sessions do not
    separate a high plateau reached slowly from a low one reached fast.
    """
    if ax is None:
        fig, ax = plt.subplots(figsize=(5, 4))
    fig = ax.figure
    if fit.bootstrap is not None:
        draws = fit.bootstrap.draws
        ax.plot(draws[:, 0], draws[:, 1], ".", color="tab:blue", alpha=0.4, ms=4, label=f"bootstrap refits ({len(draws)})")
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
