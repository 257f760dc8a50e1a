"""Figures of the detector: boxes and keypoints over an image, close-ups, the quality distribution and confusion, learning curves."""

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import FuncFormatter, LogFormatter, MaxNLocator

from fishnb.keypoints import KEYPOINTS
from fishnb.plotting.axes import figure_axes


QUALITY_COLOURS = {"low": "#d62728", "medium": "#ff7f0e", "high": "#2ca02c"}
UNKNOWN_QUALITY_COLOUR = "#7f7f7f"
KEYPOINT_MARKERS = {"mouth": "o", "eye": "*", "dorsal_fin": "^", "ventral_fin": "v", "caudal_fin": "s"}
PLAIN = FuncFormatter(lambda value, _: f"{value:g}")  # tick labels of a log axis as plain numbers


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


def plot_keypoints_zoom(image, before, after, truth=None, n: int = 6, columns: int = 3, ax=None):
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
    fig, axes = figure_axes(ax, rows, columns, figsize=(3.6 * columns, 2.6 * rows), squeeze=False)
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


def plot_quality_distribution(counts, ax=None):
    """Stacked bars of :func:`fishnb.detect.compare.quality_counts`: detections of each predicted quality per group."""
    if ax is None:
        fig, ax = plt.subplots(figsize=(7, 3.2))
    fig = ax.figure
    bottom = np.zeros(len(counts))
    labels = [str(v) for v in counts.index]
    for quality in counts.columns:
        values = counts[quality].to_numpy()
        ax.bar(labels, values, bottom=bottom, color=QUALITY_COLOURS.get(quality, UNKNOWN_QUALITY_COLOUR), label=quality)
        bottom += values
    ax.set_xlabel(str(counts.index.name).replace("_", " "))
    ax.set_ylabel("detections")
    ax.tick_params(axis="x", labelrotation=30, labelsize=7)
    if len(counts):
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_quality_confusion(matrix, title: str = "normalised per predicted class", ax=None, counts=None):
    """A 3x3 quality confusion matrix (rows labelled, columns predicted) as in the paper's Table 1.

    ``counts`` (the fish in each cell, :attr:`fishnb.detect.compare.QualityConfusion.counts`)
    are written in brackets under the rates, so that a rate over a few fish reads as such.
    """
    from fishnb.keypoints import QUALITY_CLASSES

    if ax is None:
        fig, ax = plt.subplots(figsize=(3.6, 3.2))
    fig = ax.figure
    matrix = np.asarray(matrix, dtype=float)
    ax.imshow(matrix, cmap="Blues", vmin=0, vmax=max(matrix.max(), 1e-9))
    for (r, c), value in np.ndenumerate(matrix):
        text = f"{value:.2f}" if value % 1 else f"{value:.0f}"
        text += "" if counts is None else f"\n(n={np.asarray(counts)[r, c]})"
        ax.text(c, r, text, ha="center", va="center", color="white" if value > 0.6 * matrix.max() else "black", fontsize=8)
    ax.set_xticks(range(3), QUALITY_CLASSES)
    ax.set_yticks(range(3), QUALITY_CLASSES)
    ax.set_xlabel("predicted quality")
    ax.set_ylabel("labelled quality")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def plot_learning_curves(detector=None, keypoints=None, group: str | None = None, ax=None):
    """Held-out curves per epoch: the detector's recall and mAP50 on validation crops (ultralytics' ``results.csv``)
    and the keypoint stage's median error and head-tail order (its ``history.json``) of the fish of ``group``
    (``high`` or ``all``; default: ``high`` where the history has them)."""
    panels = [p for p in (detector, keypoints) if p is not None]
    fig, axes = figure_axes(ax, 1, max(len(panels), 1), figsize=(5.0 * max(len(panels), 1), 3.4), squeeze=False)
    axes = list(axes[0])
    if detector is not None:
        ax = axes.pop(0)
        for column, label in (("metrics/recall(B)", "box recall"), ("metrics/mAP50(B)", "box mAP50"), ("metrics/mAP50(P)", "pose mAP50")):
            if column in detector:
                ax.plot(detector["epoch"], detector[column], marker=".", label=label)
        ax.set_xlabel("epoch")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
        ax.set_xlim(detector["epoch"].min() - 0.5, detector["epoch"].max() + 0.5)  # whole epochs, also for one
        ax.set_ylabel("recall, mAP50 (0-1)")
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
        if not timed:
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylabel("median error (px, full size)")
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(PLAIN)  # 5, 6, 10 px rather than 5x10^0
        ax.yaxis.set_minor_formatter(LogFormatter(labelOnlyBase=False, minor_thresholds=(2, 0.5)))  # labelled within 2 decades
        twin = ax.twinx()
        twin.plot(x, 100 * keypoints[f"head_tail_right_{group}"].astype(float), marker=".", color="tab:green", label="head-tail right")
        twin.set_ylabel("head-tail order right (%)")
        ax.set_title("keypoint stage, held-out fish", fontsize=9)
        # below the panel: the falling error and the rising order fill its corners
        ax.legend(handles=ax.get_lines() + twin.get_lines(), fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2)
    fig.tight_layout()
    return fig

def plot_keypoint_errors(results: dict, ax=None):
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
