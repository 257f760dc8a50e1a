"""ipywidgets built by the library, so that a notebook cell makes one call.

Each function returns a widget (a ``VBox`` of controls and an output area)
whose figure is redrawn by a ``fishnb.plotting`` function when a control moves.
A widget keeps what a control does not change (tables, fits, the figure's
frame) and recomputes and redraws only the rest (:class:`Redrawn`).
"""

import io
from dataclasses import replace
from functools import lru_cache

import ipywidgets as widgets
import matplotlib.pyplot as plt
from matplotlib.container import Container

from fishnb.geometry.epipolar import DISPLAY_DEPTH_RANGE_MM, epipolar_bends

# The depths (mm: first, last, count) the calibration explorers evaluate a rig's errors at.
CALIBRATION_DEPTHS_MM = (20.0, 500.0, 25)


def _agg_canvas(figure):
    """The figure's Agg canvas (the inline backend's already; any other backend's figure gets one)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    return figure.canvas if isinstance(figure.canvas, FigureCanvasAgg) else FigureCanvasAgg(figure)


def canvas_png(canvas) -> bytes:
    """What an Agg canvas drew last, as PNG (fast compression: the bytes travel once, to the page)."""
    import numpy as np
    from matplotlib.image import imsave

    buffer = io.BytesIO()
    imsave(buffer, np.asarray(canvas.buffer_rgba()), format="png", pil_kwargs={"compress_level": 1})
    return buffer.getvalue()


def figure_png(figure) -> bytes:
    """The figure as PNG at its own resolution, drawn once.

    The inline backend's ``bbox_inches="tight"`` draws every figure twice;
    fishnb's figures are laid out tight already, so one draw shows the same.
    """
    canvas = _agg_canvas(figure)
    canvas.draw()
    return canvas_png(canvas)


def interactive_figure(draw, controls: dict) -> widgets.VBox:
    """Controls plus an output area that shows ``draw(**values)``'s figure, redrawn on every change.

    ``draw`` returns a figure (closed to pyplot once shown, so that the
    notebook does not show it again) or the PNG bytes of one.
    """
    from IPython.display import Image, display

    output = widgets.Output()

    def redraw(_=None):
        values = {name: control.value for name, control in controls.items()}
        with output:
            output.clear_output(wait=True)
            shown = draw(**values)
            display(Image(shown if isinstance(shown, bytes) else figure_png(shown), format="png"))
            if not isinstance(shown, bytes):
                plt.close(shown)

    for control in controls.values():
        control.observe(redraw, names="value")
    redraw()
    row = widgets.HBox(list(controls.values()), layout=widgets.Layout(flex_flow="row wrap"))
    return widgets.VBox([row, output])


def _contents(figure) -> list:
    """Every artist and container in the figure's axes."""
    return [item for ax in figure.axes for item in (*ax.containers, *ax.get_children())]


def _frame(figure) -> list:
    """What of a figure an update may change besides the artists it adds: each axes' limits, labels and titles."""
    return [(ax.get_xlim(), ax.get_ylim(), ax.get_xlabel(), ax.get_ylabel(), *(ax.get_title(loc) for loc in ("left", "center", "right")))
            for ax in figure.axes]


class Redrawn:
    """One figure that a widget draws into again on every change, laid out once.

    :meth:`update` removes the artists the previous update added, calls
    ``draw_into()`` to add the new ones and returns the figure as PNG.  While
    every axes keeps its limits, labels and titles, the rest of the figure is
    the picture kept from the last full drawing and only the new artists are
    drawn over it (blitting, as in matplotlib's guide "Faster rendering by
    using blitting"); otherwise the figure is drawn in full once more.  Artists
    already in the figure when it is handed over stay in that picture, and
    each update starts from the axes' autoscaling as it was then and from
    the start of the colour cycle; limits found by autoscaling are rounded
    out to ticks.
    """

    def __init__(self, figure, layout: bool = False):
        plt.close(figure)  # shown by the widget only
        self.figure, self.canvas = figure, _agg_canvas(figure)
        self.layout = layout  # tight layout once, after the first update has drawn its labels
        self.autoscale = [(ax.get_autoscalex_on(), ax.get_autoscaley_on()) for ax in figure.axes]
        self.added, self.shown_frame, self.background = [], None, None

    def update(self, draw_into) -> bytes:
        # Limits rounded out to ticks move less often than limits that follow the data: more updates find the frame as it was.
        with plt.rc_context({"axes.autolimit_mode": "round_numbers"}):
            return self._update(draw_into)

    def _update(self, draw_into) -> bytes:
        for item in self.added:
            if isinstance(item, Container) or item.axes is not None:  # a container took its artists with it
                item.remove()
        for ax, (x, y) in zip(self.figure.axes, self.autoscale):
            ax.relim()  # the data limits of what stays, before the new artists add theirs
            ax.set_autoscalex_on(x)  # as handed over: a limit an update fixed is found afresh
            ax.set_autoscaley_on(y)
            ax.set_prop_cycle(None)  # each update's artists take the same colours
        before = set(map(id, _contents(self.figure)))
        draw_into()
        self.added = [item for item in _contents(self.figure) if id(item) not in before]
        if self.layout:
            self.figure.tight_layout()
            self.layout = False
        artists = sorted((item for item in self.added if not isinstance(item, Container)), key=lambda artist: artist.get_zorder())
        frame = _frame(self.figure)
        if frame != self.shown_frame:
            visible = [artist.get_visible() for artist in artists]
            for artist in artists:
                artist.set_visible(False)
            self.canvas.draw()
            self.background, self.shown_frame = self.canvas.copy_from_bbox(self.figure.bbox), frame
            for artist, shown in zip(artists, visible):
                artist.set_visible(shown)
        self.canvas.restore_region(self.background)
        for artist in artists:
            artist.axes.draw_artist(artist)
        return canvas_png(self.canvas)

# ---------------------------------------------------------------- geometry


def tilted_normal(tilt_x_deg: float, tilt_y_deg: float):
    """Unit glass normal tilted from the optical axis by rotations about x, then y."""
    import numpy as np

    ax, ay = np.deg2rad(tilt_x_deg), np.deg2rad(tilt_y_deg)
    n = np.array([0.0, -np.sin(ax), np.cos(ax)])
    return np.array([n[0] * np.cos(ay) + n[2] * np.sin(ay), n[1], -n[0] * np.sin(ay) + n[2] * np.cos(ay)])


def epipolar_explorer(rig, uv_left, depth_range_mm=DISPLAY_DEPTH_RANGE_MM) -> widgets.VBox:
    """Sliders for glass distance, thickness and tilt; the epipolar curves of ``uv_left`` are redrawn.

    The curves of the rig as given stay in grey for comparison: they, the
    frame and the layout are drawn once, and a change draws only the moved
    curves over that picture.
    """
    from fishnb import plotting

    port = rig.port_left
    controls = {
        "distance_mm": widgets.FloatSlider(value=float(port.distance), min=5.0, max=150.0, step=1.0, description="glass mm"),
        "thickness_mm": widgets.FloatSlider(value=float(port.thickness), min=0.0, max=25.0, step=0.5, description="thick mm"),
        "tilt_x_deg": widgets.FloatSlider(value=0.0, min=-20.0, max=20.0, step=0.5, description="tilt x deg"),
        "tilt_y_deg": widgets.FloatSlider(value=0.0, min=-20.0, max=20.0, step=0.5, description="tilt y deg"),
    }
    reference = plotting.plot_epipolar_curves(epipolar_bends(rig, uv_left, depth_range_mm), colours=["0.75"] * len(uv_left))
    shown = Redrawn(reference)

    def draw(distance_mm, thickness_mm, tilt_x_deg, tilt_y_deg):
        moved = rig.with_port(distance=distance_mm, thickness=thickness_mm, normal=tilted_normal(tilt_x_deg, tilt_y_deg))
        return shown.update(lambda: plotting.plot_epipolar_curves(epipolar_bends(moved, uv_left, depth_range_mm), ax=reference.axes[0]))

    return interactive_figure(draw, controls)


# ---------------------------------------------------------------- calibration


def length_bias_explorer(rig, depths_mm=None, lateral=None, fish_length_mm: float = 60.0) -> widgets.VBox:
    """Sliders for calibration errors (glass distance, normal tilt, water temperature and salinity);
    the map of the length bias they cause over the tank is redrawn.

    The water index follows :func:`fishnb.calibration.sensitivity.water_index`;
    the rig's own index is taken as the truth, so the sliders show what
    measuring in water of another temperature or salinity does.  The fish are
    projected through the rig once (:class:`fishnb.calibration.sensitivity.BiasGrid`);
    a change triangulates their pixels with the erroneous rig and recolours
    the map, whose layout and colour bar stay.
    """
    import numpy as np

    from fishnb import plotting
    from fishnb.calibration import sensitivity

    depths_mm = np.linspace(*CALIBRATION_DEPTHS_MM) if depths_mm is None else depths_mm
    lateral = np.linspace(-0.4, 0.4, 21) if lateral is None else lateral
    controls = {
        "distance_error_mm": widgets.FloatSlider(value=1.0, min=-5.0, max=5.0, step=0.25, description="distance mm"),
        "normal_error_deg": widgets.FloatSlider(value=0.0, min=0.0, max=3.0, step=0.1, description="normal deg"),
        "temperature_c": widgets.FloatSlider(value=20.0, min=0.0, max=30.0, step=1.0, description="water °C"),
        "salinity_psu": widgets.FloatSlider(value=0.0, min=0.0, max=35.0, step=1.0, description="salinity ‰"),
    }

    grid = sensitivity.BiasGrid(rig, depths_mm, lateral, fish_length_mm)
    figure = None  # laid out once; a change recolours its map

    def draw(distance_error_mm, normal_error_deg, temperature_c, salinity_psu):
        nonlocal figure
        n_water = sensitivity.water_index(temperature_c, salinity_psu)
        result = grid.bias_map(distance_error_mm=distance_error_mm, normal_error_deg=normal_error_deg, n_water=n_water)
        title = f"{fish_length_mm:.0f} mm fish measured with n_water = {n_water:.4f} (rig: {float(rig.port.n_water):.4f})"
        if figure is None:
            figure = plotting.plot_length_map(result, "bias_pct", title)
            plt.close(figure)  # shown by the widget only
        else:
            _recoloured(figure, result["bias_pct"], title)
        return figure_png(figure)

    return interactive_figure(draw, controls)


def _recoloured(figure, values, title: str) -> None:
    """A :func:`fishnb.plotting.plot_length_map` figure of a bias showing ``values`` of the same grid, on their symmetric colour scale."""
    import numpy as np

    mesh, ax = figure.axes[0].collections[0], figure.axes[0]
    limit = float(np.nanmax(np.abs(values))) if np.isfinite(values).any() else 1.0
    mesh.set_array(values)
    mesh.set_clim(-limit, limit or 1.0)
    ax.set_title(title)


def error_budget_explorer(rig, covariance, depths_mm=None, n_shots: int = 15, fish_length_mm: float = 60.0) -> widgets.VBox:
    """Sliders for the keypoint noise (px), the number of calibration shots and the fish length; the error budget
    of :func:`fishnb.calibration.sensitivity.error_budget` over depth is redrawn.

    ``covariance`` is the calibration's, from ``n_shots`` shots per problem;
    other numbers of shots scale it by ``n_shots / n`` (information adds up shot by shot).
    The propagation runs once per fish length; the keypoint noise and the shots
    only scale its variances (:func:`fishnb.calibration.sensitivity.rescaled_error_budget`).
    """
    import numpy as np

    from fishnb import plotting
    from fishnb.calibration import sensitivity

    depths_mm = np.linspace(*CALIBRATION_DEPTHS_MM) if depths_mm is None else depths_mm
    controls = {
        "keypoint_sd_px": widgets.FloatSlider(value=1.0, min=0.0, max=6.0, step=0.25, description="keypoints px"),
        "shots": widgets.IntSlider(value=n_shots, min=4, max=60, step=1, description="calib. shots"),
        "length_mm": widgets.FloatSlider(value=fish_length_mm, min=15.0, max=80.0, step=5.0, description="fish mm"),
    }

    # One propagation per fish length, at 1 px and the covariance as given; noise and shots only scale it.
    at_unit = lru_cache(maxsize=16)(lambda length_mm: sensitivity.error_budget(rig, covariance, depths_mm, 1.0, length_mm))
    figure, ax = plt.subplots(figsize=(7.5, 4.2))
    shown = Redrawn(figure, layout=True)

    def draw(keypoint_sd_px, shots, length_mm):
        budget = sensitivity.rescaled_error_budget(at_unit(length_mm), keypoint_sd_px, n_shots / shots)
        return shown.update(lambda: plotting.plot_length_error_budget(budget, ax=ax))

    return interactive_figure(draw, controls)

# ---------------------------------------------------------------- stereo

def ablation_explorer(caches) -> widgets.VBox:
    """Toggle Qu/Te/Di and move the thresholds; the measured-vs-true plot, RMSE and bad matches update.

    ``caches`` are detected datasets (:func:`fishnb.evaluate.detect_dataset`):
    the detector does not run again.  Matching, refinement, triangulation and
    standard errors run once per setting of what they depend on (:func:`_unfiltered`);
    a control that only moves a filter applies the filters to those rows again.
    """
    import pandas as pd

    from fishnb.evaluate import run_config
    from fishnb.stereo.config import PipelineConfig

    base = PipelineConfig()
    controls = {
        "Qu": widgets.Checkbox(value=base.quality_filter, description="Qu (quality)"),
        "Te": widgets.Checkbox(value=base.template_refinement, description="Te (template)"),
        "Di": widgets.Checkbox(value=base.direction_filter, description="Di (direction)"),
        "min_aspect": widgets.FloatSlider(value=base.min_aspect, min=0.5, max=3.0, step=0.1, description="aspect w/h"),
        "min_axis_angle_deg": widgets.FloatSlider(value=base.min_axis_angle_deg, min=0.0, max=80.0, step=5.0, description="angle deg"),
        "epipolar_cap_px": widgets.FloatSlider(value=base.epipolar_cap_px, min=10.0, max=400.0, step=10.0, description="cap px"),
        "band_px": widgets.FloatSlider(value=base.band_px, min=1.0, max=15.0, step=1.0, description="band px"),
        # Starts at the limit the keypoint model carries (fishnb measure's default) where every dataset has one, 0: off.
        "max_reprojection_px": widgets.FloatSlider(value=_common_limit(caches), min=0.0, max=50.0, step=0.1, description="max reproj (0: off)"),
    }

    measured = {}
    figure, ax = plt.subplots(figsize=(5.5, 5))
    shown = Redrawn(figure, layout=True)

    def draw(Qu, Te, Di, max_reprojection_px, **thresholds):
        config = replace(base, quality_filter=Qu, template_refinement=Te, direction_filter=Di, max_reprojection_px=max_reprojection_px or None,
                         keypoint_limit=False, **thresholds)
        unfiltered = _unfiltered(config)
        if unfiltered not in measured:
            measured[unfiltered] = pd.concat([run_config(cache, unfiltered) for cache in caches], ignore_index=True)
        return shown.update(lambda: _measured_into(ax, measured[unfiltered], config))

    return interactive_figure(draw, controls)


def _common_limit(caches) -> float:
    """The reprojection limit the keypoint model of every cache carries, 0.0 where one has none or they differ."""
    limits = {cache.keypoint_max_reprojection_px for cache in caches}
    return limits.pop() if len(limits) == 1 and None not in limits else 0.0


def _measured_into(ax, rows, config) -> None:
    """:func:`fishnb.plotting.plot_measured_vs_true` of ``rows`` (of :func:`_unfiltered` ``config``) with ``config``'s filters,
    framed to hold every fish a filter may keep: moving a filter leaves the frame, and points come and go in it."""
    from fishnb import plotting
    from fishnb.evaluate import scene_summaries

    kept = _filtered(rows, config)
    plotting.plot_measured_vs_true(kept, scene_summaries(kept), f"components: {config.components}", ax=ax)
    candidates = rows[rows["good_match"] & rows["length_raw_mm"].notna()]
    ax.update_datalim(candidates[["true_length_mm", "length_raw_mm"]].to_numpy(float))


def _unfiltered(config):
    """``config`` with the filters that act only on finished measurements switched off.

    Without [Te] no filter changes a measurement, only whether it is kept.
    With [Te] the fish that [Qu] or the box test of [Di] drop are not refined,
    so those stay; the axis-angle and reprojection tests still act last.
    """
    if config.template_refinement:
        return replace(config, min_axis_angle_deg=0.0, max_reprojection_px=None)
    return replace(config, quality_filter=False, direction_filter=False, max_reprojection_px=None, min_aspect=0.0, min_axis_angle_deg=0.0)


def _filtered(rows, config):
    """Measurement rows of :func:`_unfiltered` ``config`` with ``config``'s filters applied: status, reason, length."""
    import numpy as np

    from fishnb.stereo.filters import drop_reasons

    measurable = rows["length_raw_mm"].notna().to_numpy()
    reasons = drop_reasons(rows["quality_left"].to_numpy(), rows["quality_right"].to_numpy(), rows["box_aspect_left"].to_numpy(),
                           rows["box_aspect_right"].to_numpy(), rows["direction_angle_deg"].to_numpy(), measurable, config.filters,
                           rows["reprojection_px"].to_numpy())
    kept = np.array([reason == "" for reason in reasons], bool)
    return rows.assign(status=np.where(kept, "measured", "dropped"), reason=reasons, components=config.components,
                       length_mm=np.where(kept, rows["length_raw_mm"], np.nan))


# ---------------------------------------------------------------- growth


def growth_explorer(table, options=None, truth=None) -> widgets.VBox:
    """Filter and tracking controls over a measurement table; the growth curve and its estimates are redrawn.

    ``table`` comes from :func:`fishnb.growth.read_measurements` (or
    ``check_measurements`` + ``place_in_time``); ``options`` is the starting
    :class:`fishnb.growth.GrowthOptions`; ``truth = (L_inf_mm, k_per_day,
    t0_day)`` draws the true curve of simulated data.  The analysis of every
    setting shown is kept (the last 64), so a control moved back to an earlier
    setting refits nothing.
    """
    from fishnb.errors import FishnbInputError
    from fishnb.growth import GrowthOptions, analyse_growth

    options = options or GrowthOptions()
    filters, tracks = options.filters, options.tracks
    controls = {
        "min_quality": widgets.Dropdown(options=["off", "low", "medium", "high"], value=filters.min_quality or "off", description="quality >="),
        "min_aspect": widgets.FloatSlider(value=filters.min_box_aspect or 0.0, min=0.0, max=3.0, step=0.1, description="aspect >="),
        "min_angle_deg": widgets.FloatSlider(value=filters.min_direction_angle_deg or 0.0, min=0.0, max=80.0, step=5.0, description="angle >="),
        "link": widgets.Checkbox(value=tracks.link, description="link tracks"),
    }

    @lru_cache(maxsize=64)
    def analysed(min_quality, min_aspect, min_angle_deg, link):
        """The analysis at one setting of the controls, or why there is none; kept, so that a setting shown before needs no refit."""
        changed = options.with_changes(
            filters={"min_quality": None if min_quality == "off" else min_quality, "min_box_aspect": min_aspect or None,
                     "min_direction_angle_deg": min_angle_deg or None},
            tracks={"link": link},
        )
        try:
            return analyse_growth(table, changed)
        except FishnbInputError as err:
            return err

    figure, ax = plt.subplots(figsize=(8, 4.5))
    shown = Redrawn(figure, layout=True)

    def draw(min_quality, min_aspect, min_angle_deg, link):
        analysis = analysed(min_quality, min_aspect, min_angle_deg, link)
        if isinstance(analysis, FishnbInputError):
            message, ax_message = plt.subplots(figsize=(8, 1.5))
            ax_message.text(0.5, 0.5, str(analysis), ha="center", va="center", wrap=True)
            ax_message.set_axis_off()
            return message
        return shown.update(lambda: _growth_into(ax, analysis, truth))

    return interactive_figure(draw, controls)


def _growth_into(ax, analysis, truth) -> None:
    """:func:`fishnb.plotting.plot_growth` of ``analysis`` with its estimate and model in the title."""
    from fishnb import plotting
    from fishnb.growth import growth_curves

    plotting.plot_growth(analysis, growth_curves(analysis, truth), ax=ax)
    overall = analysis.overall
    estimate = f"{len(analysis.measurements)} measurements, {len(analysis.tracks)} tracks; "
    if overall.linear is not None:
        estimate += f"growth {overall.linear.slope_mm_per_day:.3f} +- {overall.linear.slope_sd:.3f} mm/day"
    # In the title's place but no title: a new estimate leaves the frame as it was (:class:`Redrawn`).
    ax.set_title("")
    ax.text(0.5, 1.01, f"{estimate}; model: {overall.model}", transform=ax.transAxes, ha="center", va="bottom", fontsize=9)
