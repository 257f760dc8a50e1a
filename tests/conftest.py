import os
import tempfile

import matplotlib
import numpy as np
import pytest
from hypothesis import settings
from jaxtyping import install_import_hook

# The shapes in the annotations (jaxtyping) are checked at run time, by beartype, in every function of these modules:
# the hook rewrites them as they are imported, so it comes before anything imports them.
SHAPE_CHECKED = ["fishnb.geometry", "fishnb.calibration.refractive", "fishnb.calibration.covariance"]
install_import_hook(SHAPE_CHECKED, "beartype.beartype")

import fishnb  # noqa: E402, F401  (turns on float64 before any test builds an array)
from fishnb import compilation_cache  # noqa: E402

matplotlib.use("Agg")
os.environ.setdefault("FISHNB_FAST", "1")
# One compilation cache for the whole run, shared with the notebook kernels.
os.environ.setdefault("FISHNB_CACHE_DIR", os.path.join(tempfile.gettempdir(), f"fishnb-test-cache-{os.getuid()}"))
compilation_cache.enable()

# Few but varied examples: every example jit-compiles nothing new (shapes are
# fixed), so the cost is in the geometry, not in tracing.
settings.register_profile("fishnb", max_examples=25, deadline=None, print_blob=True)
settings.load_profile("fishnb")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def pytest_collection_modifyitems(config, items):
    """Units of work for the worker processes (pytest-xdist's ``--dist loadgroup``): a test module goes to one worker,
    so that its fixtures are made once; each notebook run in JupyterLab is a unit of its own (they take minutes and
    share only the server), so that they spread over the workers."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            unit = item.nodeid if item.path.name == "test_browser.py" else item.nodeid.split("::", 1)[0]
            item.add_marker(pytest.mark.xdist_group(unit))
