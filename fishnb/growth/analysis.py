"""From a measurement table to growth estimates: filter, link, summarise, fit, flag, compare.

:func:`analyse_growth` runs the whole chain with visible options and returns
a :class:`GrowthAnalysis`; every intermediate table stays on it, so a
notebook can show each step and a report can write them.
"""

from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from fishnb.errors import FishnbInputError
from fishnb.growth.anomalies import Anomaly, find_anomalies
from fishnb.growth.compare import compare_groups
from fishnb.growth.fit import (
    GrowthFit, IdentifiabilityLimits, LinearFit, fit_linear, fit_von_bertalanffy, held_out_linear, held_out_von_bertalanffy,
)
from fishnb.growth.sessions import SessionOptions, Sessions, summarise_sessions
from fishnb.growth.table import apply_filters
from fishnb.growth.tracks import TrackOptions, link_tracks, track_lengths
from fishnb.stereo.filters import MeasurementFilters

POOLED = "all groups pooled"


@dataclass(frozen=True)
class GrowthOptions:
    """Everything that shapes a growth estimate, with the defaults of ``fishnb growth``."""

    filters: MeasurementFilters = MeasurementFilters()
    tracks: TrackOptions = TrackOptions()
    sessions: SessionOptions = SessionOptions()
    fit_bootstrap: int = 200  # refits of the curve on resampled session medians
    absolute_sigma: bool = False  # True: trust the session errors, never scale by chi2/dof
    anomaly_z: float = 2.5
    limits: IdentifiabilityLimits = IdentifiabilityLimits()

    def with_changes(self, filters: dict | None = None, tracks: dict | None = None, **changes) -> "GrowthOptions":
        """A copy with some filter or tracking fields (dicts) and top-level fields replaced."""
        return replace(self, filters=replace(self.filters, **(filters or {})), tracks=replace(self.tracks, **(tracks or {})), **changes)


@dataclass(frozen=True)
class GroupGrowth:
    """One group's sessions (with held-out expectations), fits, preferred model, anomalies and warnings."""

    group: str
    sessions: pd.DataFrame
    von_bertalanffy: GrowthFit | None
    linear: LinearFit | None
    model: str  # "von_bertalanffy", "linear" or "none"
    anomalies: list = field(default_factory=list)
    warnings: tuple = ()


@dataclass(frozen=True)
class GrowthAnalysis:
    options: GrowthOptions
    n_rows: int
    n_measured: int
    filtered_out: dict
    measurements: pd.DataFrame  # rows used, with their track
    tracks: pd.DataFrame
    sessions: Sessions
    groups: dict
    overall: GroupGrowth
    comparison: pd.DataFrame | None
    first_session: str
    not_measured: dict = field(default_factory=dict)  # rows that are no measurement, by reason
    filtered_sessions: dict = field(default_factory=dict)  # sessions whose every measurement the filters removed: {session: measured rows}

    @property
    def anomalies(self) -> list[Anomaly]:
        return [a for g in self.groups.values() for a in g.anomalies]


def fit_group(name: str, sessions: Sessions, options: GrowthOptions) -> GroupGrowth:
    """Fit the sessions of one group: line (2+ sessions), von Bertalanffy (3+), held-out expectations, anomalies."""
    table = sessions.table.copy()
    used = table["in_fit"].to_numpy()
    warnings = [f"session {s}: only {n} tracks (at least {options.sessions.min_tracks} needed): left out of the fit"
                for s, n in table.loc[~used, ["session", "n_tracks"]].itertuples(index=False)]
    day, length, sd = (table.loc[used, c].to_numpy(float) for c in ("day", "median_mm", "median_se_mm"))
    table["expected_mm"], table["expected_sd_mm"] = np.nan, np.nan
    linear = fit_linear(day, length, sd, options.absolute_sigma) if used.sum() >= 2 else None
    vb = None
    if used.sum() >= 3:
        boot = sessions.boot_median_mm[used][:, : options.fit_bootstrap].T
        vb, leave_one_out = fit_von_bertalanffy(day, length, sd, boot if options.fit_bootstrap else None, options.absolute_sigma, options.limits)
    model = "von_bertalanffy" if vb is not None and vb.identifiable else "linear" if linear is not None else "none"
    if model == "von_bertalanffy":
        expected = held_out_von_bertalanffy(day, length, sd, leave_one_out, options.absolute_sigma)
    else:
        expected = held_out_linear(day, length, sd)
    table.loc[used, "expected_mm"], table.loc[used, "expected_sd_mm"] = expected
    if vb is not None and not vb.identifiable:
        warnings.append("von Bertalanffy curve not identifiable - " + "; ".join(vb.warnings) + "; the straight line is reported as the model")
    if model == "none":
        warnings.append(f"only {int(used.sum())} usable session(s): no growth curve")
    return GroupGrowth(name, table, vb, linear, model, find_anomalies(table, options.anomaly_z), tuple(warnings))


def analyse_growth(table: pd.DataFrame, options: GrowthOptions = GrowthOptions(), progress=None) -> GrowthAnalysis:
    """Growth statistics of a measurement table (:func:`fishnb.growth.table.read_measurements`).

    ``progress`` is called with a short line before each stage (e.g. ``print``).
    Raises :class:`FishnbInputError` when no measurement passes the filters.
    """
    say = progress or (lambda line: None)
    say(f"filtering {int(table['measured'].sum())} measured rows")
    used, filtered_out = apply_filters(table, options.filters)
    if used.empty:
        removed = ", ".join(f"{k} {v}" for k, v in filtered_out.items() if v)
        raise FishnbInputError(f"no measurement passes the filters ({removed or 'none measured'}); loosen them (e.g. --min-quality medium)")
    say(f"linking {len(used)} measurements into tracks" if options.tracks.link else "tracks: linking off")
    used = link_tracks(used, options.tracks)
    tracks = track_lengths(used)
    say(f"summarising {tracks['session'].nunique()} sessions ({options.sessions.n_boot} bootstrap resamples)")
    sessions = summarise_sessions(tracks, options.sessions)
    names = list(dict.fromkeys(sessions.table["group"]))
    say(f"fitting growth curves ({len(names)} group{'s' * (len(names) > 1)}, {options.fit_bootstrap} bootstrap refits)")
    groups = {name: fit_group(name, sessions.of_group(name), options) for name in names}
    if len(groups) == 1:
        overall, comparison = groups[names[0]], None
    else:
        pooled = summarise_sessions(tracks.assign(group=POOLED), options.sessions)
        overall, comparison = fit_group(POOLED, pooled, options), compare_groups(groups)
    first = table.loc[table["measured"]].sort_values("session_time")["session"].iloc[0]
    not_measured = table.loc[~table["measured"], "not_measured"].value_counts().to_dict() if "not_measured" in table else {}
    measured_per_session = table.loc[table["measured"], "session"].value_counts()
    filtered_sessions = {str(s): int(n) for s, n in measured_per_session.sort_index().items() if s not in set(used["session"])}
    return GrowthAnalysis(options, len(table), int(table["measured"].sum()), filtered_out, used, tracks, sessions, groups, overall, comparison, first,
                          {str(k): int(v) for k, v in not_measured.items()}, filtered_sessions)
