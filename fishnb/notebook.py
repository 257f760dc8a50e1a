"""Shared set-up for the notebooks: one call at the top of each.

``nb = fishnb.notebook.setup()`` gives the paths of the embedded sample, an
output folder, and ``nb.fast`` - True when ``FISHNB_FAST=1`` (the tests set
it), in which case notebooks shrink their work.
"""

import os
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt

from fishnb.resources import DATA

__all__ = ["NotebookSetup", "setup"]


@dataclass(frozen=True)
class NotebookSetup:
    fast: bool
    data: Path
    sample: Path
    models: Path
    out: Path

    def scale(self, full: int, fast: int) -> int:
        """``fast`` when running in fast mode, else ``full``."""
        return fast if self.fast else full


def setup(name: str = "notebook") -> NotebookSetup:
    """Read ``FISHNB_FAST`` and ``FISHNB_NOTEBOOK_OUT``, create the output folder, set figure defaults.

    Also turns on the on-disk compilation cache (:mod:`fishnb.compilation_cache`).
    """
    from fishnb import compilation_cache

    compilation_cache.enable()
    fast = os.environ.get("FISHNB_FAST", "0") == "1"
    out = Path(os.environ.get("FISHNB_NOTEBOOK_OUT", Path.cwd() / "out")) / name
    out.mkdir(parents=True, exist_ok=True)
    plt.rcParams.update({"figure.dpi": 90, "savefig.dpi": 120, "axes.grid": True, "grid.alpha": 0.3})
    return NotebookSetup(fast, DATA, DATA / "sample", DATA / "models", out)
