"""Tracks: the measurements of one fish across consecutive frames, and one robust length per track.

Within a clip a fish moves a few millimetres and turns a few degrees from one
frame to the next, while its neighbours are usually further away or head
elsewhere.  :func:`link_tracks` links measurements frame by frame: a
measurement may continue a track last seen ``g`` frames before
(``1 <= g <= max_gap_frames + 1``) when its body centre (midpoint of mouth and
caudal fin, mm, left-camera frame) moved at most ``g * max_step_mm`` and its
mouth->tail direction turned at most ``g * max_turn_deg``; candidate links are
taken greedily, cheapest first, with cost ``step / max_step + turn / max_turn``
(per frame).  A measurement that continues no track starts one, so a fish
seen once is a track of one.

Each track then gives one length: the median of its measurements, with the
scaled median absolute deviation and interquartile range as its spread and
``n`` - the "length per fish or track" that users of stereo-video tools such
as VIAME ask for.  Track medians shrug off the odd bad frame (a bent fish, a
wrong keypoint) and stop a fish that stays in view from counting many times
in the session's distribution.  Where the table gives each measurement's
standard error (``length_sd_mm``, as ``fishnb measure`` writes it), the
median is weighted by the precisions ``w_i = 1 / σ_i²`` (the robust
counterpart of the inverse-variance mean, the right estimator for repeated
measurements of one fish), and the track's own measurement error is
``length_sd_mm = sqrt(c / Σ w_i)``, ``c = π/2`` (the median's large-sample
efficiency under Gaussian errors) for three or more measurements and 1 for
one or two (a median of two is their mean).
"""

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

MAD_TO_SD = 1.4826  # MAD of a normal distribution x 1.4826 = its standard deviation
MEDIAN_VARIANCE_FACTOR = np.pi / 2  # var(median) / var(mean) of many Gaussian measurements
TRACK_KEYS = ["group", "session", "track"]


@dataclass(frozen=True)
class TrackOptions:
    """Track linking: on/off and its limits (per frame).

    The defaults suit clips at about 4 frames per second, those of the
    synthetic aquarium, whose fish cruise at about a body length per second
    (median 17 mm, 90 % below 35 mm per frame) and turn ~12 degrees per
    frame; scale ``max_step_mm`` and ``max_turn_deg`` with ``1 / fps``.
    """

    link: bool = True
    max_step_mm: float = 40.0
    max_turn_deg: float = 30.0
    max_gap_frames: int = 2

    def as_dict(self) -> dict:
        return asdict(self)


def clip_centres(measurements: pd.DataFrame, session: str | None = None, clip=None) -> pd.DataFrame:
    """The body centres (mm) of one clip's linked measurements by frame, with their track (the top view of :func:`fishnb.plotting.plot_tracks`).

    ``session`` and ``clip`` default to the first row's; the table has
    ``session, clip, frame, track, x_mm, y_mm, z_mm``.
    """
    session = session or measurements["session"].iloc[0]
    part = measurements[measurements["session"] == session]
    clip = clip if clip is not None else part["clip"].iloc[0]
    part = part[part["clip"] == clip].sort_values("frame")
    centre, _ = body_geometry(part)
    return pd.DataFrame({"session": session, "clip": clip, "frame": part["frame"].to_numpy(), "track": part["track"].to_numpy(),
                         "x_mm": centre[:, 0], "y_mm": centre[:, 1], "z_mm": centre[:, 2]})


def body_geometry(table: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Body centre (n, 3) mm and unit mouth->tail direction (n, 3); NaN where the keypoints are missing."""
    names = [f"{k}_{axis}" for k in ("mouth", "caudal_fin") for axis in "xyz"]
    if not set(names) <= set(table.columns):
        nan = np.full((len(table), 3), np.nan)
        return nan, nan
    mouth = table[names[:3]].to_numpy(float)
    tail = table[names[3:]].to_numpy(float)
    axis = tail - mouth
    with np.errstate(invalid="ignore", divide="ignore"):
        return (mouth + tail) / 2, axis / np.linalg.norm(axis, axis=1, keepdims=True)


def link_clip(frames: np.ndarray, centre_mm: np.ndarray, direction: np.ndarray, options: TrackOptions) -> np.ndarray:
    """Track number (n,) of each measurement of one clip; ``frames`` (n,) int, geometry (n, 3) finite."""
    track = np.full(len(frames), -1)
    last_frame = np.empty(0)
    last_centre, last_direction = np.empty((0, 3)), np.empty((0, 3))
    for frame in np.unique(frames):
        rows = np.flatnonzero(frames == frame)
        gap = frame - last_frame
        open_tracks = np.flatnonzero((gap >= 1) & (gap <= options.max_gap_frames + 1))
        cost = _link_costs(centre_mm[rows], direction[rows], last_centre[open_tracks], last_direction[open_tracks], gap[open_tracks], options)
        taken = np.zeros(len(open_tracks), bool)
        for flat in np.argsort(cost, axis=None):
            r, c = np.unravel_index(flat, cost.shape)
            if not np.isfinite(cost[r, c]):
                break
            if track[rows[r]] < 0 and not taken[c]:
                track[rows[r]], taken[c] = open_tracks[c], True
        new = rows[track[rows] < 0]
        track[new] = len(last_frame) + np.arange(len(new))
        last_frame = np.concatenate([last_frame, np.zeros(len(new))])
        last_centre = np.concatenate([last_centre, np.zeros((len(new), 3))])
        last_direction = np.concatenate([last_direction, np.zeros((len(new), 3))])
        last_frame[track[rows]], last_centre[track[rows]], last_direction[track[rows]] = frame, centre_mm[rows], direction[rows]
    return track


def _link_costs(centre_mm, direction, track_centre_mm, track_direction, gap, options: TrackOptions) -> np.ndarray:
    """Cost (rows, tracks) of each candidate link, ``inf`` beyond the limits."""
    step = np.linalg.norm(centre_mm[:, None] - track_centre_mm[None], axis=2) / gap
    turn = np.degrees(np.arccos(np.clip(direction @ track_direction.T, -1.0, 1.0))) / gap
    within = (step <= options.max_step_mm) & (turn <= options.max_turn_deg)
    return np.where(within, step / options.max_step_mm + turn / options.max_turn_deg, np.inf)


def link_tracks(table: pd.DataFrame, options: TrackOptions = TrackOptions()) -> pd.DataFrame:
    """The table with a ``track`` label per row, unique within its group and session.

    A ``track`` column already in the table is kept.  Otherwise rows are linked
    by :func:`link_clip` (when ``options.link`` and the 3D mouth and caudal-fin
    points and ``frame`` are there); rows that cannot be linked share a track
    when they share a ``fish`` id (a minimal table of repeated measurements of
    named fish), else each is its own track.
    """
    table = table.copy()
    if "track" in table.columns and table["track"].astype(str).str.strip().ne("").all():
        table["track"] = table["track"].astype(str).str.strip()
        return table
    several_files = table["source"].nunique() > 1
    labels = _single_labels(table, several_files)
    centre, direction = body_geometry(table)
    linkable = np.isfinite(centre).all(1) & np.isfinite(direction).all(1)
    if options.link and "frame" in table.columns:
        linkable &= table["frame"].notna().to_numpy()
        positions = pd.Series(np.arange(len(table)), index=table.index)
        for (source, _, _, clip), rows in table[linkable].groupby(["source", "group", "session", "clip"], sort=False):
            at = positions[rows.index].to_numpy()
            number = link_clip(rows["frame"].to_numpy(int), centre[at], direction[at], options)
            prefix = f"{source}:" if several_files else ""
            labels[rows.index] = [f"{prefix}c{clip}-t{n:04d}" for n in number]
    table["track"] = labels
    return table


def _single_labels(table: pd.DataFrame, several_files: bool) -> pd.Series:
    """``fish-ID`` where a fish id is given, else ``row-LINE``; prefixed by the file when there are several."""
    fish = table["fish"].astype(str).str.strip() if "fish" in table.columns else pd.Series("", index=table.index)
    named = fish.ne("") & fish.ne("nan")
    labels = ("fish-" + fish).where(named, "row-" + table["line"].astype(str))
    return (table["source"] + ":" + labels) if several_files else labels


def weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """The ``m`` minimising ``Σ w_i |x_i - m|``: where the sorted cumulative weight passes half the total.

    When it reaches exactly one half at a value, the mean of that value and
    the next (so equal weights give :func:`numpy.median`).
    """
    order = np.argsort(values, kind="stable")
    x, w = values[order], weights[order]
    cumulative = np.cumsum(w)
    half = 0.5 * cumulative[-1]
    i = int(np.searchsorted(cumulative, half))
    if np.isclose(cumulative[i], half, rtol=1e-12, atol=0.0) and i + 1 < len(x):
        return 0.5 * (x[i] + x[i + 1])
    return float(x[i])


def _track_estimate(rows: pd.DataFrame) -> pd.Series:
    """A track's length and its measurement error (module docstring); the plain median and NaN without ``length_sd_mm``."""
    x = rows["length_mm"].to_numpy(float)
    sd = rows["length_sd_mm"].to_numpy(float) if "length_sd_mm" in rows else np.full(len(x), np.nan)
    if not (np.isfinite(sd).all() and (sd > 0).all()):
        return pd.Series({"length_mm": float(np.median(x)), "length_sd_mm": np.nan})
    weights = 1.0 / sd**2
    factor = MEDIAN_VARIANCE_FACTOR if len(x) >= 3 else 1.0
    return pd.Series({"length_mm": weighted_median(x, weights), "length_sd_mm": float(np.sqrt(factor / weights.sum()))})


def _most_common_fish(table: pd.DataFrame, tracks: pd.MultiIndex) -> tuple[pd.Series, pd.Series]:
    """Each track's most common ``true_fish`` (the first seen among equally common ones) and its share of the track's rows.

    One count per track and fish instead of a ``value_counts`` per track (a
    widget that moves a filter links and counts afresh on every change).
    """
    counts = table.groupby([*TRACK_KEYS, "true_fish"], sort=False).size().rename("n").reset_index()
    counts["share"] = counts["n"] / counts.groupby(TRACK_KEYS, sort=False)["n"].transform("sum")
    most = counts.sort_values("n", ascending=False, kind="stable").drop_duplicates(TRACK_KEYS).set_index(TRACK_KEYS).reindex(tracks)
    return most["true_fish"], most["share"]


def track_lengths(table: pd.DataFrame) -> pd.DataFrame:
    """One row per track: ``group, session, day, track, n_measurements, length_mm, length_sd_mm, mad_mm, iqr_mm``.

    ``length_mm`` is the (precision-weighted) median and ``length_sd_mm`` its
    measurement error (module docstring); ``mad_mm`` is the median absolute
    deviation scaled to a standard deviation (NaN for a single measurement).
    Simulated tables (with ``true_fish``) also get the track's most common
    ``true_fish`` and its share, ``purity``.
    """
    grouped = table.groupby(TRACK_KEYS, sort=False)
    lengths = grouped["length_mm"]
    median = lengths.transform("median")
    columns = [c for c in ("length_mm", "length_sd_mm") if c in table.columns]
    estimate = grouped[columns].apply(_track_estimate)
    out = pd.DataFrame({
        "day": grouped["day"].first(),
        "n_measurements": lengths.size(),
        "length_mm": estimate["length_mm"],
        "length_sd_mm": estimate["length_sd_mm"],
        "mad_mm": (table["length_mm"] - median).abs().groupby([table[k] for k in TRACK_KEYS], sort=False).median() * MAD_TO_SD,
        "iqr_mm": lengths.quantile(0.75) - lengths.quantile(0.25),
    })
    if "frame" in table.columns:
        out["first_frame"], out["last_frame"] = grouped["frame"].min(), grouped["frame"].max()
    if "true_fish" in table.columns:
        out["true_fish"], out["purity"] = _most_common_fish(table, out.index)
    single = out["n_measurements"] == 1
    out.loc[single, ["mad_mm", "iqr_mm"]] = np.nan
    return out.reset_index().sort_values(["group", "day", "track"], kind="stable").reset_index(drop=True)
