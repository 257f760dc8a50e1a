"""What the growth figures draw, computed from an analysis: each group's curves on a day grid, and the length distributions.

:func:`growth_curves` evaluates each group's fits on a grid of days (the
von Bertalanffy curve with its delta-method 1-sigma band and the 95 % band
of its bootstrap refits, the straight line, the true curve of simulated
data); :func:`length_distributions` puts the track lengths of every session
and group on common bins, with their kernel densities;
:func:`parameter_cloud` gathers the bootstrap refits and Gauss-Newton
ellipses of ``(L_inf, k)``.  :func:`fishnb.plotting.plot_growth`,
:func:`fishnb.plotting.plot_session_distributions` and
:func:`fishnb.plotting.plot_growth_parameters` draw them.
"""

from dataclasses import dataclass

import numpy as np

from fishnb.growth.fit import CentralRegion, GrowthFit, von_bertalanffy_mm
from fishnb.growth.sessions import length_kde

# Bootstrap refits needed for a band of the curve.
MIN_BAND_REFITS = 10
# The level of the curve's bands: the central part of the bootstrap refits' curves, and the delta method's
# +- BAND_Z sigma (the normal quantile of the same level).
BAND_LEVEL, BAND_Z = 0.95, 1.96


@dataclass(frozen=True)
class GroupCurves:
    """One group's curves (mm) on ``day``; None where the group has no such fit (or no truth is known)."""

    day: np.ndarray
    von_bertalanffy_mm: np.ndarray | None
    von_bertalanffy_sd_mm: np.ndarray | None  # delta-method 1 sigma
    bootstrap_band_mm: np.ndarray | None  # (2, n): the central BAND_LEVEL of the bootstrap refits' curves
    linear_mm: np.ndarray | None
    truth_mm: np.ndarray | None


def bootstrap_band(fit: GrowthFit, day) -> np.ndarray | None:
    """``BAND_LEVEL`` band ``(2, n)`` of a von Bertalanffy fit's curve from its bootstrap refits (None without enough of them)."""
    if fit.bootstrap is None:
        return None
    draws = fit.bootstrap.draws[np.isfinite(fit.bootstrap.draws).all(1)]
    if len(draws) < MIN_BAND_REFITS:
        return None
    curves = von_bertalanffy_mm(np.asarray(day)[None], draws[:, :1], draws[:, 1:2], draws[:, 2:3])
    return np.quantile(curves, [(1 - BAND_LEVEL) / 2, (1 + BAND_LEVEL) / 2], axis=0)


def group_curves(growth, truth=None, extend_days: float = 0.0, n_days: int = 200) -> GroupCurves:
    """The curves of one group (:class:`fishnb.growth.analysis.GroupGrowth`) from its first session to ``extend_days`` past its last.

    ``truth`` = ``(L_inf_mm, k_per_day, t0_day)`` adds the true curve (simulated data).
    """
    table = growth.sessions
    day = np.linspace(table["day"].min(), table["day"].max() + extend_days, n_days)
    vb, line = growth.von_bertalanffy, growth.linear
    mean = sd = band = None
    if vb is not None and np.isfinite(vb.values).all():
        mean, sd = vb.predict(day)
        band = bootstrap_band(vb, day)
    linear = line.predict(day)[0] if line is not None else None
    return GroupCurves(day, mean, sd, band, linear, von_bertalanffy_mm(day, *truth) if truth is not None else None)


def growth_curves(analysis, truth=None) -> dict[str, GroupCurves]:
    """:func:`group_curves` of every group of an analysis (:func:`fishnb.growth.analyse_growth`); the truth with the first group only."""
    return {name: group_curves(growth, truth if n == 0 else None) for n, (name, growth) in enumerate(analysis.groups.items())}


@dataclass(frozen=True)
class SessionLengths:
    """One group's track lengths in one session, their density (1/mm) on the grid (None for one track), the session's median and expectation."""

    session: str
    group: str
    lengths_mm: np.ndarray
    density_per_mm: np.ndarray | None
    median_mm: float
    expected_mm: float  # held out from the other sessions' fit; NaN for a session outside the fit
    flagged: bool  # an anomaly was found in the session


@dataclass(frozen=True)
class LengthDistributions:
    """Track lengths of every session (by day) and group on common bins ``edges_mm``, densities on ``grid_mm``."""

    edges_mm: np.ndarray
    grid_mm: np.ndarray
    sessions: tuple[str, ...]
    groups: tuple[str, ...]
    panels: tuple[SessionLengths, ...]  # by session, then group; a group without tracks in a session has none


def length_distributions(analysis, bins_mm: float = 2.5, n_grid: int = 300) -> LengthDistributions:
    """The track lengths of each session and group of an analysis, binned by ``bins_mm``, with Gaussian kernel densities."""
    tracks = analysis.tracks
    sessions = sorted(tracks["session"].unique(), key=lambda s: tracks.loc[tracks["session"] == s, "day"].iloc[0])
    low, high = np.nanquantile(tracks["length_mm"], [0.0, 1.0])
    edges = np.arange(np.floor(low / bins_mm) * bins_mm, high + bins_mm, bins_mm)
    grid = np.linspace(edges[0], edges[-1], n_grid)
    panels = []
    for session in sessions:
        for name, growth in analysis.groups.items():
            lengths = tracks.loc[(tracks["session"] == session) & (tracks["group"] == name), "length_mm"].to_numpy()
            if len(lengths) == 0:
                continue
            row = growth.sessions[growth.sessions["session"] == session].iloc[0]
            density = length_kde(lengths, grid) if len(lengths) > 1 else None
            flagged = any(a.session == session for a in growth.anomalies)
            panels.append(SessionLengths(session, name, lengths, density, float(row["median_mm"]), float(row["expected_mm"]), flagged))
    return LengthDistributions(edges, grid, tuple(sessions), tuple(analysis.groups), tuple(panels))


@dataclass(frozen=True)
class ParameterCloud:
    """``(L_inf, k)`` of a von Bertalanffy fit: the estimate, its correlation, the Gauss-Newton ellipses and the bootstrap refits."""

    L_inf_mm: float
    k_per_day: float
    correlation: float
    ellipses: dict[float, np.ndarray | None]  # radius (sigma) -> (2, n) points; None when the covariance is not finite
    region: CentralRegion | None  # the refits and the box of their central part; None without a bootstrap


def parameter_cloud(fit: GrowthFit, coverage: float = 0.96, radii=(1.0, 2.0)) -> ParameterCloud:
    """The identifiability picture of ``fit``: its ``radii``-sigma ellipses and the refits' central ``coverage`` (:meth:`Bootstrap.central_region`)."""
    region = None if fit.bootstrap is None else fit.bootstrap.central_region(coverage)
    return ParameterCloud(fit.L_inf_mm, fit.k_per_day, float(fit.correlation[0, 1]), {radius: fit.ellipse(radius) for radius in radii}, region)
