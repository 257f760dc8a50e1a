import os

import matplotlib
import numpy as np
import pytest
from hypothesis import settings

import fishnb  # noqa: F401  (turns on float64 before any test builds an array)

matplotlib.use("Agg")
os.environ.setdefault("FISHNB_FAST", "1")

# Few but varied examples: every example jit-compiles nothing new (shapes are
# fixed), so the cost is in the geometry, not in tracing.
settings.register_profile("fishnb", max_examples=25, deadline=None, print_blob=True)
settings.load_profile("fishnb")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
