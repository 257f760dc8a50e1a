"""Every notebook in JupyterLab in headless Chromium, as a reader uses it.

Run All in the browser, then: no cell shows an error, every widget cell
shows its widget (controls and figure), and moving one control of each
widget draws a different figure.  Screenshots of the widgets go to
``test-artifacts/browser/``, each executed notebook (saved from the page) and
its HTML rendering to ``test-artifacts/notebooks/`` (``$FISHNB_ARTIFACTS``
moves both).  Skipped only where Debian's chromium is not installed
(``apt-get install chromium``).
"""

import pytest

from tests.browser_lab import CHROMIUM, NOTEBOOKS, WIDGET_CONTROLS, artifacts_dir, changed_fraction, chromium, jupyter_lab, open_notebook, widget_cells

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is not installed (apt-get install chromium)")

# Share of the figure's pixels that must change when a control moves: a figure drawn again unchanged
# differs in none, five fewer markers of the ablation plot in 0.15 %.
MIN_CHANGED = 0.0005
# Notebooks that take more than a minute in JupyterLab on two cores (02: 110 s, 07: 83 s, 05: 65 s): slow tests by the
# project's rule (pyproject's markers), run by CI's second step like the others.
SLOW = {"02_calibration", "05_filter_ablations", "07_your_own_aquarium"}
assert SLOW <= {p.stem for p in NOTEBOOKS}, f"SLOW names notebooks that are not in notebooks/: {sorted(SLOW - {p.stem for p in NOTEBOOKS})}"


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    with jupyter_lab(tmp_path_factory.mktemp("jupyterlab"), tmp_path_factory.mktemp("notebook-out")) as running:
        yield running


@pytest.fixture(scope="module")
def browser():
    with chromium() as running:
        yield running


@pytest.mark.parametrize("path", [pytest.param(p, id=p.stem, marks=[pytest.mark.slow] if p.stem in SLOW else []) for p in NOTEBOOKS])
def test_notebook_in_jupyterlab(path, lab, browser):
    cells = widget_cells(path)
    controls = WIDGET_CONTROLS.get(path.stem, {})
    assert [cell.name for cell in cells] == list(controls), f"{path.name}: widget cells {[c.name for c in cells]}, WIDGET_CONTROLS says {list(controls)}"
    shots = artifacts_dir()
    shots.mkdir(parents=True, exist_ok=True)
    with open_notebook(browser, lab, path) as notebook:
        try:
            succeeded = notebook.run_all(timeout_s=1200)
            errors = notebook.errors()
            assert not errors, f"{path.name}:\n" + "\n\n".join(errors)
            assert succeeded, f"{path.name}: Run All reported a failed cell but none shows an error\n{lab.log_tail()}"
            for cell in cells:
                shown = notebook.wait_for_widget(cell)
                assert shown is None, f"{path.name} cell {cell.index} ({cell.name}): no widget view; the cell shows:\n{shown}"
                stem = f"{path.stem}-cell{cell.index:02d}-{cell.name}"
                (shots / f"{stem}.png").write_bytes(notebook.widget_png(cell))
                before = notebook.figure_png(cell)
                control = controls[cell.name]
                notebook.move(cell, control, control.action)
                errors = notebook.errors()
                assert not errors, f"{path.name}, after moving {control.label!r} of {cell.name}:\n" + "\n\n".join(errors)
                after = notebook.figure_png(cell)
                (shots / f"{stem}-moved.png").write_bytes(notebook.widget_png(cell))
                changed = changed_fraction(before, after)
                assert changed >= MIN_CHANGED, (f"{path.name} cell {cell.index} ({cell.name}): moving {control.label!r} ({control.action}) "
                                                f"changed {changed:.3%} of the figure's pixels, expected >= {MIN_CHANGED:.2%}")
        finally:
            notebook.keep_executed(artifacts_dir("notebooks"))  # also when a check failed: what the reader saw
