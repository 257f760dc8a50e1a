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


def tilted_normal(tilt_x_deg: float, tilt_y_deg: float):
    """Unit glass normal tilted from the optical axis by rotations about x, then y."""
    import numpy as np

    ax, ay = np.deg2rad(tilt_x_deg), np.deg2rad(tilt_y_deg)
    n = np.array([0.0, -np.sin(ax), np.cos(ax)])
    return np.array([n[0] * np.cos(ay) + n[2] * np.sin(ay), n[1], -n[0] * np.sin(ay) + n[2] * np.cos(ay)])


def epipolar_explorer(rig, uv_left, depth_range_mm=(20.0, 1000.0)) -> widgets.VBox:
    """Sliders for glass distance, thickness and tilt; the epipolar curves of ``uv_left`` are redrawn.

    The curves of the rig as given stay in grey for comparison.
    """
    from fishnb import plotting

    port = rig.port_left
    controls = {
        "distance_mm": widgets.FloatSlider(value=float(port.distance), min=5.0, max=150.0, step=1.0, description="glass mm"),
        "thickness_mm": widgets.FloatSlider(value=float(port.thickness), min=0.0, max=25.0, step=0.5, description="thick mm"),
        "tilt_x_deg": widgets.FloatSlider(value=0.0, min=-20.0, max=20.0, step=0.5, description="tilt x deg"),
        "tilt_y_deg": widgets.FloatSlider(value=0.0, min=-20.0, max=20.0, step=0.5, description="tilt y deg"),
    }

    def draw(distance_mm, thickness_mm, tilt_x_deg, tilt_y_deg):
        moved = rig.with_port(distance=distance_mm, thickness=thickness_mm, normal=tilted_normal(tilt_x_deg, tilt_y_deg))
        figure = plotting.epipolar_curves(rig, uv_left, depth_range_mm, colours=["0.75"] * len(uv_left))
        return plotting.epipolar_curves(moved, uv_left, depth_range_mm, ax=figure.axes[0])

    return interactive_figure(draw, controls)


# ---------------------------------------------------------------- calibration

# ---------------------------------------------------------------- stereo

# ---------------------------------------------------------------- growth
