"""The notebooks as shipped, and the kernel they run in.

The notebooks are executed in ``tests/test_browser.py``: JupyterLab runs every
cell in headless Chromium, as a reader does, and keeps each executed notebook
and its HTML rendering under ``test-artifacts/notebooks/``.

ipykernel stays below 7 (environment.txt): since 7.0 the kernel writes shell
replies on the ROUTER socket from another thread, which can swallow the
socket's wake-up so that the next request is never read and client and kernel
wait for each other (ipython/ipykernel#1554, also #1471).  A test below checks
the installed version, so the pin cannot slip.
"""

from importlib.metadata import version
from pathlib import Path

import nbformat
import pytest

NOTEBOOKS = sorted((Path(__file__).parents[1] / "notebooks").glob("*.ipynb"))


def test_kernel_without_the_lost_reply():
    major = int(version("ipykernel").split(".")[0])
    assert major < 7, f"ipykernel {version('ipykernel')} can lose shell replies (ipython/ipykernel#1554): pin ipykernel<7"


def test_every_notebook_is_numbered_and_there_are_seven():
    assert [p.name[:3] for p in NOTEBOOKS] == [f"{i:02d}_" for i in range(1, 8)]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_ships_valid_and_without_outputs(path):
    """Valid nbformat, code to run, and no stored outputs or execution counts (light, nothing stale shown)."""
    notebook = nbformat.read(path, as_version=4)
    nbformat.validate(notebook)
    code = [cell for cell in notebook.cells if cell.cell_type == "code"]
    assert code, f"{path.name} has no code"
    stale = [index for index, cell in enumerate(notebook.cells) if cell.cell_type == "code" and (cell.outputs or cell.execution_count)]
    assert not stale, f"{path.name}: cells {stale} carry outputs; clear them before committing (Edit > Clear Outputs of All Cells)"
