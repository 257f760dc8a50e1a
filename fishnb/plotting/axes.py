"""Where a figure function draws: the caller's axes, or a new figure."""

import matplotlib.pyplot as plt
import numpy as np


def figure_axes(ax, rows: int = 1, columns: int = 1, squeeze: bool = True, **figure):
    """``(figure, axes)`` like ``plt.subplots(rows, columns, squeeze=squeeze, **figure)``, or of the given ``ax``.

    ``ax`` is one Axes, or ``rows * columns`` of them (any nesting) for a
    figure of several panels; ``None`` makes a new figure.
    """
    if ax is None:
        return plt.subplots(rows, columns, squeeze=squeeze, **figure)
    axes = np.asarray(ax, dtype=object).reshape(rows, columns)
    first = axes.flat[0]
    if squeeze:
        axes = first if axes.size == 1 else axes.reshape(-1) if 1 in (rows, columns) else axes
    return first.figure, axes
