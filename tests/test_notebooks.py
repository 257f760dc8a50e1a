"""Every notebook runs top to bottom on the sample data through a Jupyter kernel, without errors.

The cells are executed by nbclient in an ipykernel, as JupyterLab runs them.
The executed notebook and its HTML rendering are kept under
``test-artifacts/notebooks/`` (or ``$FISHNB_ARTIFACTS/notebooks/``), so a reader
can look at the outputs without running anything.

ipykernel stays below 7 (environment.txt): since 7.0 the kernel writes shell
replies on the ROUTER socket from another thread, which can swallow the
socket's wake-up so that the next request is never read and client and kernel
wait for each other forever (ipython/ipykernel#1554, also #1471).  A test
below checks the installed version, so the pin cannot slip.
"""

import os
from importlib.metadata import version
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient
from nbconvert import HTMLExporter

ROOT = Path(__file__).parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
ARTIFACTS = Path(os.environ.get("FISHNB_ARTIFACTS", ROOT / "test-artifacts")) / "notebooks"
CELL_TIMEOUT_S = 900


def test_kernel_without_the_lost_reply():
    major = int(version("ipykernel").split(".")[0])
    assert major < 7, f"ipykernel {version('ipykernel')} can lose shell replies (ipython/ipykernel#1554): pin ipykernel<7"


def _errors(notebook):
    return [
        (index, output.get("ename", ""), output.get("evalue", ""))
        for index, cell in enumerate(notebook.cells)
        if cell.cell_type == "code"
        for output in cell.get("outputs", [])
        if output.get("output_type") == "error"
    ]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path, monkeypatch):
    for name, value in {"FISHNB_FAST": "1", "MPLBACKEND": "Agg", "FISHNB_NOTEBOOK_OUT": str(tmp_path)}.items():
        monkeypatch.setenv(name, value)  # the kernel inherits this process's environment
    notebook = nbformat.read(path, as_version=4)
    assert any(cell.cell_type == "code" for cell in notebook.cells), f"{path.name} has no code"
    client = NotebookClient(
        notebook,
        timeout=CELL_TIMEOUT_S,
        startup_timeout=120,
        kernel_name="python3",
        allow_errors=True,
        resources={"metadata": {"path": str(path.parent)}},
    )
    try:
        client.execute()
    finally:
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        nbformat.write(notebook, ARTIFACTS / path.name)
        html, _ = HTMLExporter().from_notebook_node(notebook)
        (ARTIFACTS / path.with_suffix(".html").name).write_text(html, encoding="utf-8")
    errors = _errors(notebook)
    assert not errors, f"{path.name}: " + "; ".join(f"cell {i}: {name}: {value}" for i, name, value in errors)
