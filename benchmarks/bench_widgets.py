"""Responsiveness of the notebooks' widgets, measured in JupyterLab in headless Chromium.

``widget_update_ms_NAME`` is the median time from the input event (a key on
a slider's handle, a dropdown choice) until the redrawn figure is decoded in
the page, for each widget of the notebooks (run with ``FISHNB_FAST=1``, as
the tests run them); ``widget_update_ms`` is the larger of the refraction
widget's (01) and the ablation explorer's (05).  The median is over moves to
and fro, between settings a widget has shown before (what it keeps from an
earlier setting counts); ``widget_first_update_ms_NAME`` is the first move, to
a setting not shown before (one sample, it may include compiling).  Baseline (same run, same
browser and kernel machinery): ``widget_update_floor_ms``, a widget built by
the same ``fishnb.widgets.interactive_figure`` that draws a figure of the
same size with nothing to compute, measured first and again last
(``widget_update_floor_end_ms``).  ``widget_load_1min_NAME`` is the load
average when each was measured.  Needs Debian's chromium.
"""

import os
import statistics
import sys
import tempfile
from pathlib import Path

import nbformat

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.browser_lab import CHROMIUM, WIDGET_CONTROLS, Control, chromium, jupyter_lab, open_notebook, widget_cells  # noqa: E402

HEADLINE = ("epipolar_explorer", "ablation_explorer")
FLOOR_CELL = """import ipywidgets
import matplotlib.pyplot as plt

from fishnb import widgets


def draw(n):
    figure, ax = plt.subplots(figsize=(5.5, 5))
    ax.plot(range(n))
    return figure"""
FLOOR_WIDGET = 'widgets.interactive_figure(draw, {"n": ipywidgets.IntSlider(value=10, min=1, max=50, description="points")})'
FLOOR_CONTROL = Control("points", "PageUp", "PageDown")


def _write_floor_notebook(folder: Path) -> Path:
    template = nbformat.read(next(iter(sorted(folder.glob("*.ipynb")))), as_version=4)
    notebook = nbformat.v4.new_notebook(metadata=template.metadata)
    notebook.cells = [nbformat.v4.new_code_cell(FLOOR_CELL), nbformat.v4.new_code_cell(FLOOR_WIDGET)]
    path = folder / "widget_floor.ipynb"
    nbformat.write(notebook, path)
    return path


def _update_times(browser, lab, path: Path, controls: dict, repeats: int) -> dict:
    """Per widget of a notebook: the first move's time, the median of the moves to and fro after it, the load average then."""
    times = {}
    with open_notebook(browser, lab, path) as notebook:
        if not notebook.run_all(timeout_s=1200):
            raise RuntimeError(f"{path.name} failed in JupyterLab:\n" + "\n".join(notebook.errors()))
        for cell in widget_cells(path):
            shown = notebook.wait_for_widget(cell)
            if shown is not None:
                raise RuntimeError(f"{path.name} cell {cell.index}: no widget view:\n{shown}")
            control = controls[cell.name]
            first = notebook.move(cell, control, control.action)
            samples = [notebook.move(cell, control, action) for _ in range(repeats) for action in (control.back, control.action)]
            if errors := notebook.errors():
                raise RuntimeError(f"{path.name}: " + "\n".join(errors))
            times[cell.name] = first, statistics.median(samples), os.getloadavg()[0]
    return times


def run(quick: bool = False, notebooks=tuple(WIDGET_CONTROLS)) -> dict:
    """The keys of the module docstring; ``notebooks``: the stems of those to measure (the floor is always measured)."""
    if not CHROMIUM.exists():
        return {"widget_update_skipped": f"{CHROMIUM} is not installed (apt-get install chromium)"}
    repeats = 2 if quick else 5
    results = {"widget_load_average_1min": round(os.getloadavg()[0], 2)}
    with tempfile.TemporaryDirectory() as folder, jupyter_lab(Path(folder) / "lab", Path(folder) / "out") as lab, chromium() as browser:
        floor = _write_floor_notebook(lab.root / "notebooks")
        times = _update_times(browser, lab, floor, {"interactive_figure": FLOOR_CONTROL}, repeats)
        for stem in notebooks:
            times |= _update_times(browser, lab, lab.root / "notebooks" / f"{stem}.ipynb", WIDGET_CONTROLS[stem], repeats)
        _, floor_end_ms, floor_end_load = _update_times(browser, lab, floor, {"interactive_figure": FLOOR_CONTROL}, repeats)["interactive_figure"]
    _, floor_ms, floor_load = times.pop("interactive_figure")
    results |= {"widget_update_floor_ms": round(floor_ms, 1), "widget_load_1min_floor": round(floor_load, 2),
                "widget_update_floor_end_ms": round(floor_end_ms, 1), "widget_load_1min_floor_end": round(floor_end_load, 2)}
    for name, (first, median, load) in times.items():
        results |= {f"widget_first_update_ms_{name}": round(first, 1), f"widget_update_ms_{name}": round(median, 1), f"widget_load_1min_{name}": round(load, 2)}
    if all(f"widget_update_ms_{name}" in results for name in HEADLINE):
        results["widget_update_ms"] = max(results[f"widget_update_ms_{name}"] for name in HEADLINE)
    return results
