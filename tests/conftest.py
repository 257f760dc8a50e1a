import os
import tempfile

import matplotlib
import numpy as np
import pytest
from hypothesis import settings

import fishnb  # noqa: F401  (turns on float64 before any test builds an array)
from fishnb import compilation_cache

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
