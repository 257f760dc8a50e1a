"""ipywidgets built by the library, so that a notebook cell makes one call.

Each function returns a widget (a ``VBox`` of controls and an output area)
whose figure is redrawn by a ``fishnb.plotting`` function when a control moves.
"""

import ipywidgets as widgets
import matplotlib.pyplot as plt


def interactive_figure(draw, controls: dict) -> widgets.VBox:
    """Controls plus an output area that shows ``draw(**values)``'s figure, redrawn on every change."""
    output = widgets.Output()

    def redraw(_=None):
        values = {name: control.value for name, control in controls.items()}
        with output:
            output.clear_output(wait=True)
            figure = draw(**values)
            plt.show(figure)
            plt.close(figure)

    for control in controls.values():
        control.observe(redraw, names="value")
    redraw()
    return widgets.VBox([widgets.HBox(list(controls.values())), output])

# ---------------------------------------------------------------- geometry

# ---------------------------------------------------------------- calibration

# ---------------------------------------------------------------- stereo

# ---------------------------------------------------------------- growth
