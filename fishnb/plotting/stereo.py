"""Figures of stereo matching and measuring: the ablation tables, epipolar curves over detections, costs, refinement, measured vs true."""

import matplotlib.pyplot as plt
import numpy as np

from fishnb.plotting.axes import figure_axes


ABLATION_LABELS = {"rmse_mm": "length RMSE (mm)", "bad_match_pct": "bad matches (%)", "n_measured": "fish measured",
                   "mean_error_mm": "mean length error (mm)", "median_abs_error_mm": "median |length error| (mm)"}


def _factors(ablation) -> list[str]:
    """The on/off factors an ablation table has, in display order."""
    return [c for c in ("Kp", "Qu", "Te", "Di") if c in ablation]


def plot_ablation_table(ablation, value: str = "rmse_mm", ax=None):
    """The paper's Tables 2/3 as a figure: one row per Kp/Qu/Te/Di combination, one column per scene, the best in bold.

    Each rate or error is shown with the number of fish it is over (``n``,
    the kept fish); values tied for the best are all bold.
    """
    label = ABLATION_LABELS.get(value, value)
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
            count = f" (n={int(hit['n_measured'].iloc[0])})" if value != "n_measured" and "n_measured" in hit and len(hit) else ""
            row.append("-" if not np.isfinite(number) else f"{number:.0f}" if value == "n_measured" else f"{number:.2f}{count}")
        cells.append(row)
    for k, scene in enumerate(scenes):
        values = np.round(ablation[ablation.scene == scene][value].to_numpy(float), 2)  # as shown
        best = np.flatnonzero(values == np.nanmin(values)) if value != "n_measured" and np.isfinite(values).any() else []
        bold.append(best)
    fig, ax = figure_axes(ax, figsize=(1.0 + 0.6 * len(factors) + 1.4 * len(scenes), 0.45 * len(cells) + 1.0))
    ax.axis("off")
    table = ax.table(cellText=cells, colLabels=[*factors, *scenes], loc="center", cellLoc="center")
    table.scale(1, 1.3)
    for k, best in enumerate(bold):
        for row in best:
            table[row + 1, len(factors) + k].set_text_props(fontweight="bold")
    ax.set_title(label)
    fig.tight_layout()
    return fig


def plot_ablation_bars(ablation, values=("bad_match_pct", "rmse_mm", "n_measured"), ax=None):
    """Grouped bars of the ablation per scene, one panel per number."""
    factors = _factors(ablation)
    names = ["+".join(c for c, on in zip(factors, flags) if on) or "none" for flags in ablation[factors].to_numpy()]
    ablation = ablation.assign(config=names)
    scenes = list(dict.fromkeys(ablation["scene"]))
    configs = list(dict.fromkeys(names))
    fig, axes = figure_axes(ax, 1, len(values), figsize=(4.5 * len(values), 3.6))
    width = 0.8 / len(scenes)
    for ax, value in zip(np.atleast_1d(axes), values):
        for s, scene in enumerate(scenes):
            part = ablation[ablation.scene == scene].set_index("config").reindex(configs)
            ax.bar(np.arange(len(configs)) + s * width, part[value], width, label=scene)
        ax.set_xticks(np.arange(len(configs)) + 0.4 - width / 2, configs, rotation=45, ha="right")
        ax.set_xlabel("components switched on")
        ax.set_ylabel(ABLATION_LABELS.get(value, value))
    np.atleast_1d(axes)[0].legend()
    fig.tight_layout()
    return fig


def _show(ax, image_bgr, title=""):
    ax.imshow(image_bgr[..., ::-1] if image_bgr.ndim == 3 else image_bgr, cmap="gray")
    ax.set_title(title)
    ax.set_axis_off()


def plot_epipolar_over_detections(image_left, image_right, left, right, curve, pick, ax=None):
    """Left detections (boxes) and, in the right image, the epipolar curves of their box centres over the right boxes.

    ``curve``: the curves of the left boxes ``pick`` (:func:`fishnb.stereo.centre_curves`), drawn in their colours.
    """
    pick = np.asarray(pick)
    fig, axes = figure_axes(ax, 1, 2, figsize=(14, 6))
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
    height, width = image_right.shape[:2]
    axes[1].set_xlim(0, width)
    axes[1].set_ylim(height, 0)
    fig.tight_layout()
    return fig


def plot_matching_costs(costs, matches=None, ax=None):
    """Heat maps of the three cost terms and their mean; assigned pairs circled.

    The terms are ratios of pixels to pixels (:mod:`fishnb.stereo.matching`): their colour bars have no unit.
    """
    terms = (("position", "Lp: epipolar distance / cap", "Lp, epipolar distance / cap (no unit)"),
             ("size", "Ls: box size", "Ls, relative box size difference (no unit)"),
             ("keypoints", "Lk: keypoint pattern", "Lk, keypoint offsets / box size (no unit)"),
             ("total", "L = mean(Lp, Ls, Lk)", "L, matching cost (no unit)"))
    fig, axes = figure_axes(ax, 1, 4, figsize=(16, 4))
    for ax, (name, title, bar_label) in zip(axes, terms):
        values = np.asarray(getattr(costs, name), float)
        shown = np.where(np.isfinite(values), values, np.nan)
        image = ax.imshow(shown, cmap="viridis_r", vmin=0, vmax=np.nanpercentile(shown, 95) if np.isfinite(shown).any() else 1)
        ax.set_title(title)
        ax.set_xlabel("right detection")
        ax.set_ylabel("left detection")
        fig.colorbar(image, ax=ax, shrink=0.7, label=bar_label)
        if matches is not None:
            ax.scatter(matches.right, matches.left, s=18, facecolors="none", edgecolors="r", lw=0.8)
    fig.suptitle("Matching costs (white: infinite, beyond the cap); red circles: the assignment")
    fig.tight_layout()
    return fig


def plot_refinement(image_left, image_right, uv_left, uv_before, uv_after, uv_true=None, curves=None, n: int = 6, half_px: int = 40, ax=None):
    """Crops around keypoints: the left template, and the right search area with the prediction, the refined point and the curve."""
    n = min(n, len(uv_left))
    fig, axes = figure_axes(ax, 2, n, figsize=(2.4 * n, 5), squeeze=False)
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


def plot_measured_vs_true(annotated, numbers: dict, title: str = "", ax=None):
    """Measured against true length of the kept fish, per scene, with RMSE and bad matches in the legend.

    ``numbers``: each scene's :func:`fishnb.evaluate.summary` (:func:`fishnb.evaluate.scene_summaries`
    of ``annotated``).  Drawn into a given ``ax``, the figure's layout is left to its owner.
    """
    new_figure = ax is None
    fig, ax = figure_axes(ax, figsize=(5.5, 5))
    for scene, rows in annotated.groupby("scene", sort=False):
        kept = rows[(rows["status"] == "measured") & rows["good_match"]]
        ax.scatter(kept["true_length_mm"], kept["length_mm"], s=12, label=f"{scene}: RMSE {numbers[scene]['rmse_mm']:.2f} mm, bad {numbers[scene]['bad_match_pct']:.1f} %, n={numbers[scene]['n_measured']}")
    ax.plot([10, 85], [10, 85], color="k", lw=0.7)
    ax.set_xlabel("true length (mm)")
    ax.set_ylabel("measured length (mm)")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="upper left")
    if new_figure:
        fig.tight_layout()
    return fig
