"""JupyterLab in headless Chromium: the notebooks run as a reader runs them.

Used by ``tests/test_browser.py`` and ``benchmarks/bench_widgets.py``.  The
server listens on 127.0.0.1 (a free port, a token) with a temporary home and
Jupyter folders, serves a copy of ``notebooks/`` (so that nothing it saves
touches the checkout) beside a link to ``data/``, and starts the kernels with
this interpreter.  The browser is Debian's ``chromium``, driven by Playwright;
nothing is downloaded.
"""

import json
import os
import re
import secrets
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from contextlib import contextmanager
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path

import nbformat
import numpy as np
from PIL import Image
from playwright.sync_api import sync_playwright

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
CHROMIUM = Path("/usr/bin/chromium")
# A cell that shows a fishnb widget: its source calls ``widgets.NAME(...)`` at the start of a line.
WIDGET_CALL = re.compile(r"^widgets\.(\w+)\(", re.M)
# The two forms of an IPython traceback (every error output shows one; a warning on stderr does not).
TRACEBACK = re.compile(r"Traceback \(most recent call last\)|^\s*Cell In\[\d+\], line \d+", re.M)
STDERR_OUTPUT = '.jp-OutputArea-output[data-mime-type="application/vnd.jupyter.stderr"]'
# JupyterLab's user settings: every cell stays in the page, nothing is saved, no news is fetched.
LAB_SETTINGS = {
    "@jupyterlab/notebook-extension/tracker": {"windowingMode": "none"},
    "@jupyterlab/docmanager-extension/plugin": {"autosave": False},
    "@jupyterlab/apputils-extension/notification": {"fetchNews": "false", "checkForUpdates": False},
}


@dataclass(frozen=True)
class Control:
    """The control a test or benchmark moves: its label, and a key pressed on a slider's handle or a dropdown option.

    ``back`` undoes ``action`` (the benchmark moves the control to and fro).
    """

    label: str
    action: str
    back: str

    @property
    def is_dropdown(self) -> bool:
        return not self.action.startswith("Page")


# The widget cells of each notebook, in order, with the control that moves each one's figure.
WIDGET_CONTROLS = {
    "01_refraction_geometry": {"epipolar_explorer": Control("glass mm", "PageUp", "PageDown")},
    "02_calibration": {
        "length_bias_explorer": Control("distance mm", "PageUp", "PageDown"),
        "error_budget_explorer": Control("keypoints px", "PageUp", "PageDown"),
    },
    "05_filter_ablations": {"ablation_explorer": Control("angle deg", "PageUp", "PageDown")},
    "06_growth_statistics": {"growth_explorer": Control("quality >=", "off", "high")},
}


def artifacts_dir(kind: str = "browser") -> Path:
    """Where the tests keep what a reader looks at: ``$FISHNB_ARTIFACTS/KIND`` (default ``test-artifacts/KIND``).

    ``browser`` holds the widget screenshots, ``notebooks`` each executed notebook and its HTML rendering.
    """
    return Path(os.environ.get("FISHNB_ARTIFACTS", ROOT / "test-artifacts")) / kind


def changed_fraction(png_before: bytes, png_after: bytes, level: int = 24) -> float:
    """Share of pixels whose colour moved by more than ``level`` (of 255) in some channel; 1 if the sizes differ."""
    before, after = (np.asarray(Image.open(BytesIO(png)).convert("RGB"), dtype=np.int16) for png in (png_before, png_after))
    if before.shape != after.shape:
        return 1.0
    return float((np.abs(before - after).max(axis=-1) > level).mean())


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@dataclass
class Lab:
    """A running JupyterLab: its address, token, served folder and log."""

    url: str
    token: str
    root: Path
    log: Path

    def log_tail(self, chars: int = 3000) -> str:
        return self.log.read_text(errors="replace")[-chars:]


def _prepare_home(folder: Path, notebook_out: Path) -> tuple[Path, dict]:
    """The served folder (a copy of the notebooks, a link to the data) and the server's environment."""
    from fishnb.compilation_cache import cache_dir

    root, home = folder / "root", folder / "home"
    notebook_out.mkdir(parents=True, exist_ok=True)
    shutil.copytree(ROOT / "notebooks", root / "notebooks", ignore=shutil.ignore_patterns(".ipynb_checkpoints"))
    (root / "data").symlink_to(ROOT / "data")
    config, data = home / ".jupyter", home / ".local" / "share" / "jupyter"
    for plugin, values in LAB_SETTINGS.items():
        path = config / "lab" / "user-settings" / f"{plugin}.jupyterlab-settings"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(values))
    # The kernel is this interpreter with the figures inline, as a notebook user gets them.
    kernel = {"argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"], "display_name": "Python 3",
              "language": "python", "env": {"MPLBACKEND": "module://matplotlib_inline.backend_inline"}}
    (data / "kernels" / "python3").mkdir(parents=True)
    (data / "kernels" / "python3" / "kernel.json").write_text(json.dumps(kernel))
    cache = cache_dir()  # read before HOME moves, so the kernels share the caller's compiled code
    env = {**os.environ, "HOME": str(home), "JUPYTER_CONFIG_DIR": str(config), "JUPYTER_DATA_DIR": str(data),
           "JUPYTER_RUNTIME_DIR": str(home / "runtime"), "IPYTHONDIR": str(home / ".ipython"),
           "FISHNB_FAST": "1", "FISHNB_NOTEBOOK_OUT": str(notebook_out), "FISHNB_CACHE_DIR": str(cache or "off")}
    return root, env


@contextmanager
def jupyter_lab(folder: Path, notebook_out: Path, start_timeout_s: float = 120.0):
    """Run JupyterLab (``FISHNB_FAST=1``, notebook outputs in ``notebook_out``) until the block ends; stop it always."""
    root, env = _prepare_home(folder, notebook_out)
    port, token, log = _free_port(), secrets.token_hex(16), folder / "jupyterlab.log"
    command = [sys.executable, "-m", "jupyterlab", "--no-browser", "--allow-root", "--ip=127.0.0.1", f"--port={port}",
               "--ServerApp.port_retries=0", f"--IdentityProvider.token={token}", f"--ServerApp.root_dir={root}",
               "--LabApp.expose_app_in_browser=True", "--LabApp.news_url=",
               "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate"]
    with log.open("w") as log_file:
        server = subprocess.Popen(command, env=env, cwd=root, stdout=log_file, stderr=subprocess.STDOUT)
    lab = Lab(f"http://127.0.0.1:{port}", token, root, log)
    try:
        _wait_until_serving(server, lab, start_timeout_s)
        yield lab
    finally:
        server.terminate()
        try:
            server.wait(30)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()


def _wait_until_serving(server: subprocess.Popen, lab: Lab, timeout_s: float) -> None:
    request = urllib.request.Request(f"{lab.url}/api/status", headers={"Authorization": f"token {lab.token}"})
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise RuntimeError(f"JupyterLab exited with status {server.returncode}:\n{lab.log_tail()}")
        try:
            with urllib.request.urlopen(request, timeout=5):
                return
        except OSError:
            time.sleep(0.5)
    raise RuntimeError(f"JupyterLab did not answer on {lab.url} within {timeout_s:.0f} s:\n{lab.log_tail()}")


@contextmanager
def chromium():
    """Headless Debian chromium under Playwright until the block ends; closed always."""
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), headless=True)
        try:
            yield browser
        finally:
            browser.close()


@dataclass(frozen=True)
class WidgetCell:
    index: int
    name: str  # the fishnb.widgets function the cell calls


def widget_cells(path: Path) -> list[WidgetCell]:
    """The cells of a notebook that show a fishnb widget."""
    notebook = nbformat.read(path, as_version=4)
    return [WidgetCell(index, call.group(1)) for index, cell in enumerate(notebook.cells)
            if cell.cell_type == "code" and (call := WIDGET_CALL.search(cell.source))]


# JavaScript run in the page; ``window.fishnbPanel`` is the open notebook.
_OPEN = """async (path) => {
    const app = window.jupyterapp;
    await app.restored;
    const panel = await app.commands.execute('docmanager:open', {path, factory: 'Notebook'});
    await panel.context.ready;
    await panel.sessionContext.ready;
    window.fishnbPanel = panel;
    return panel.id;
}"""
_RUN_ALL = """async (timeoutMs) => {
    const timeout = new Promise(resolve => setTimeout(() => resolve('timeout'), timeoutMs));
    return await Promise.race([window.jupyterapp.commands.execute('notebook:run-all-cells'), timeout]);
}"""
_KERNEL_IDLE = "() => window.fishnbPanel.sessionContext.session?.kernel?.status === 'idle'"
_CELLS = """(stderrSelector) => window.fishnbPanel.content.widgets.map(cell => ({
    type: cell.model.type,
    prompt: cell.node.querySelector('.jp-InputPrompt')?.innerText.trim() ?? '',
    stderr: [...cell.node.querySelectorAll(stderrSelector)].map(node => node.innerText),
}))"""
# Watches one widget's output area: the time of the first input event after this call and the time when
# a new figure image (or an error) is in place and decoded after it.
_WATCH = """([index, stderrSelector]) => {
    const output = window.fishnbPanel.content.widgets[index].node.querySelector('.widget-output');
    let old = output.querySelector('img');
    const redraw = window.fishnbRedraw = {start: null, end: null};
    const mark = () => { redraw.start ??= performance.now(); };
    for (const type of ['keydown', 'input', 'change']) document.addEventListener(type, mark, {capture: true, once: true});
    const observer = new MutationObserver(async () => {
        const image = output.querySelector('img');
        const failed = output.querySelector(stderrSelector);
        if (redraw.start === null) { old = image; return; }  // still the figure of an earlier change
        if (!failed && (!image || image === old)) return;
        observer.disconnect();
        if (image && !failed) await image.decode();
        redraw.end = performance.now();
    });
    observer.observe(output, {childList: true, subtree: true});
}"""


class NotebookPage:
    """One notebook opened in JupyterLab in its own browser page."""

    def __init__(self, browser, lab: Lab, path: Path):
        self.lab, self.path = lab, path
        self.page = browser.new_page(viewport={"width": 1400, "height": 1000})
        self.page.goto(f"{lab.url}/lab?reset&token={lab.token}")  # reset: no notebook of an earlier page reopens
        self.page.wait_for_function("() => window.jupyterapp !== undefined", timeout=120_000)
        panel_id = self.page.evaluate(_OPEN, f"notebooks/{path.name}")
        self.cells = self.page.locator(f"[id='{panel_id}'] .jp-Cell")
        self.source = nbformat.read(path, as_version=4)

    def keep_executed(self, folder: Path) -> None:
        """Save the notebook as the page shows it (outputs included) and keep it in ``folder`` with its HTML rendering."""
        from nbconvert import HTMLExporter

        self.page.evaluate("() => window.fishnbPanel.context.save()")
        executed = nbformat.read(self.lab.root / "notebooks" / self.path.name, as_version=4)
        folder.mkdir(parents=True, exist_ok=True)
        nbformat.write(executed, folder / self.path.name)
        html, _ = HTMLExporter().from_notebook_node(executed)
        (folder / self.path.with_suffix(".html").name).write_text(html, encoding="utf-8")

    def close(self) -> None:
        try:
            self.page.evaluate("() => window.fishnbPanel.sessionContext.shutdown()")
        finally:
            self.page.close()

    def run_all(self, timeout_s: float) -> bool:
        """JupyterLab's Run All, then wait for the kernel to be idle; False when a cell failed or was not run."""
        result = self.page.evaluate(_RUN_ALL, int(timeout_s * 1000))
        if result == "timeout":
            raise AssertionError(f"{self.path.name}: Run All did not finish within {timeout_s:.0f} s\n{self.lab.log_tail()}")
        self.page.wait_for_function(_KERNEL_IDLE, timeout=60_000)
        return bool(result)

    def errors(self) -> list[str]:
        """One message per code cell that shows a traceback (its own or a widget's) or was not run."""
        messages = []
        for index, cell in enumerate(self.page.evaluate(_CELLS, STDERR_OUTPUT)):
            if cell["type"] != "code":
                continue
            tracebacks = [text for text in cell["stderr"] if TRACEBACK.search(text)]
            first_line = (self.source.cells[index].source.strip().splitlines() or [""])[0]
            if tracebacks:
                messages.append(f"cell {index} ({first_line!r}) shows an error:\n" + "\n".join(tracebacks))
            elif not re.fullmatch(r"\[\d+\]:", cell["prompt"]):
                messages.append(f"cell {index} ({first_line!r}) did not run (prompt {cell['prompt']!r})")
        return messages

    def cell(self, index: int):
        return self.cells.nth(index)

    def wait_for_widget(self, cell: WidgetCell, timeout_s: float = 60.0) -> str | None:
        """None once the cell shows its widget view with a figure, else what the cell shows instead."""
        figure = self.cell(cell.index).locator(".jupyter-widgets.widget-vbox .widget-output img")
        try:
            figure.first.wait_for(state="visible", timeout=timeout_s * 1000)
        except Exception:  # noqa: BLE001  (Playwright's TimeoutError: report what is shown instead)
            return self.cell(cell.index).locator(".jp-Cell-outputArea").inner_text() or "(no output)"
        return None

    def widget_png(self, cell: WidgetCell) -> bytes:
        return self.cell(cell.index).locator(".jp-Cell-outputArea").screenshot()

    def figure_png(self, cell: WidgetCell) -> bytes:
        return self.cell(cell.index).locator(".widget-output").screenshot()

    def move(self, cell: WidgetCell, control: Control, action: str, timeout_s: float = 120.0) -> float:
        """Move ``control`` of the widget in ``cell`` (``action``: a key or an option) and wait for the new figure.

        Returns the milliseconds from the input event until the new figure
        image is decoded in the page (or an error is shown).
        """
        widget = self.cell(cell.index)
        self.page.evaluate(_WATCH, [cell.index, STDERR_OUTPUT])
        if control.is_dropdown:
            box = widget.locator(".widget-dropdown", has=self.page.locator(".widget-label", has_text=control.label))
            box.locator("select").select_option(action)
        else:
            box = widget.locator(".widget-slider", has=self.page.locator(".widget-label", has_text=control.label))
            box.locator(".noUi-handle").press(action)
        try:
            self.page.wait_for_function("() => window.fishnbRedraw.end !== null", timeout=timeout_s * 1000)
        except Exception as error:  # noqa: BLE001  (Playwright's TimeoutError, told in the project's words)
            raise AssertionError(f"{self.path.name} cell {cell.index}: no new figure within {timeout_s:.0f} s of moving {control.label!r}") from error
        self.page.wait_for_function(_KERNEL_IDLE, timeout=60_000)
        redraw = self.page.evaluate("() => window.fishnbRedraw")
        return redraw["end"] - redraw["start"]


@contextmanager
def open_notebook(browser, lab: Lab, path: Path):
    """A :class:`NotebookPage` until the block ends; its kernel is shut down and the page closed always."""
    notebook = NotebookPage(browser, lab, path)
    try:
        yield notebook
    finally:
        notebook.close()
