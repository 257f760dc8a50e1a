"""Matplotlib figures for the notebooks and reports: each function returns a Figure.

One section per pipeline stage, in data-flow order.
"""

import matplotlib.pyplot as plt
import numpy as np

QUALITY_COLOURS = {"low": "#d62728", "medium": "#ff7f0e", "high": "#2ca02c"}

# ---------------------------------------------------------------- geometry

# ---------------------------------------------------------------- calibration

# ---------------------------------------------------------------- detection

# ---------------------------------------------------------------- stereo

# ---------------------------------------------------------------- growth
