"""The growth explorer widget redraws with the filters it shows (errors surface outside a kernel)."""

import matplotlib.pyplot as plt

from fishnb import plotting, widgets
from fishnb.growth import GrowthOptions, SessionOptions, check_measurements, place_in_time, simulate_sessions


def test_growth_explorer_applies_its_controls(monkeypatch):
    table, _ = simulate_sessions(sessions=4, fish=40, seed=8)
    table = place_in_time(check_measurements(table, "simulated"))
    drawn = []
    original = plotting.plot_growth

    def record(analysis, *args, **kwargs):
        drawn.append(analysis)
        return original(analysis, *args, **kwargs)

    monkeypatch.setattr(plotting, "plot_growth", record)
    explorer = widgets.growth_explorer(table, GrowthOptions(sessions=SessionOptions(n_boot=100)))
    quality, aspect, angle, link = explorer.children[0].children
    quality.value = "off"
    link.value = False
    angle.value = 80.0
    plt.close("all")
    first, loose, unlinked, steep = drawn
    assert first.options.filters.min_quality == "high" and loose.options.filters.min_quality is None
    assert len(loose.measurements) > len(first.measurements)
    assert len(unlinked.tracks) == len(unlinked.measurements) and len(loose.tracks) < len(loose.measurements)
    assert len(steep.measurements) < len(unlinked.measurements)
