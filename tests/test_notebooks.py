"""Every notebook runs top to bottom on the sample data, without errors.

The code cells run in order in a separate IPython process (the same
interpreter a notebook kernel uses, magics included), not through a Jupyter
kernel: driving a kernel over ZeroMQ from inside a long test session hung
intermittently, with kernel and client both idle, each waiting for the other.
"""

import os
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

NOTEBOOKS = sorted((Path(__file__).parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path):
    notebook = nbformat.read(path, as_version=4)
    cells = [cell.source for cell in notebook.cells if cell.cell_type == "code"]
    assert cells, f"{path.name} has no code"
    script = tmp_path / f"{path.stem}.ipy"
    script.write_text("\n\n".join(cells) + "\n")
    env = {**os.environ, "FISHNB_FAST": "1", "MPLBACKEND": "Agg", "FISHNB_NOTEBOOK_OUT": str(tmp_path)}
    run = subprocess.run(
        [sys.executable, "-m", "IPython", "--quick", "--no-banner", "--colors=nocolor", str(script)],
        cwd=path.parent, env=env, capture_output=True, text=True, timeout=1800,
    )
    assert run.returncode == 0, f"{path.name} failed:\n{run.stdout[-6000:]}\n{run.stderr[-3000:]}"
