"""Where fishnb's shipped files are: the models and the embedded sample.

The repository keeps them in its top-level ``data/``; building a wheel maps
that folder into the package as ``fishnb/data`` (``setup.py``), so an
installed fishnb finds them with :mod:`importlib.resources`, from any
folder.  Run from a source checkout (installed editable, or not at all),
they are the checkout's ``data/`` beside the package.
"""

from importlib import resources
from pathlib import Path


def data_dir() -> Path:
    """The folder that holds ``models/`` and ``sample/``: inside the installed package, else the checkout's ``data/``."""
    packaged = Path(str(resources.files("fishnb") / "data"))
    return packaged if packaged.is_dir() else Path(__file__).resolve().parents[1] / "data"


DATA = data_dir()
MODELS = DATA / "models"
SAMPLE = DATA / "sample"
