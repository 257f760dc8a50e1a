"""Measurement tables for growth statistics: read, check, place in time, filter.

A measurement table has one row per measured fish per stereo pair, as
``fishnb measure`` writes it (CSV or Parquet).  Growth statistics need only
``session`` (an ISO date; a date-time is accepted too) and ``length_mm``;
they use, when present, ``status`` (only ``measured`` rows count), ``fish`` or
``track`` (measurements of one fish), ``clip``/``frame``/``pair`` and the 3D
keypoints (track linking), and the quality, box-aspect, direction and
reprojection columns (filters).

Reading adds ``source`` (file name), ``line`` (line in that file, header =
1), ``group``, ``day`` (days since the earliest session of all the tables
read together), ``clip`` (clips of consecutive frames; derived from
``frame`` when absent: a pair whose frame number does not increase starts a
new clip), ``measured`` (a positive length up to :data:`MAX_LENGTH_MM`,
status ``measured`` or no status column, and a session date: rows without
a session, which ``fishnb measure`` writes for single pairs, cannot be
placed in time) and ``not_measured``, the reason when a row is not.
Session dates are read strictly (:func:`fishnb.validate.parse_timestamp`);
one instant written in two time zones is one session.
"""

from pathlib import Path

import numpy as np
import pandas as pd

from fishnb.errors import FishnbInputError
from fishnb.keypoints import KEYPOINTS
from fishnb.stereo.filters import MeasurementFilters, filter_masks, first_failures, passes_all
from fishnb.validate import check_distinct, parse_timestamp

REQUIRED_COLUMNS = ("session", "length_mm")
NUMERIC_COLUMNS = (
    "length_mm", "length_sd_mm", "frame", "time_s", "p_high_left", "p_high_right", "box_aspect_left", "box_aspect_right",
    "direction_angle_deg", "reprojection_px", *(f"{k}_{axis}" for k in KEYPOINTS for axis in "xyz"),
)
FILE_GROUPS = "file"
# No fish measured in an aquarium is longer: beyond this a length is an error (units, a wrong match), not a fish.
MAX_LENGTH_MM = 1000.0


def read_measurements(paths, group: str | None = None) -> pd.DataFrame:
    """Read and check one or more measurement tables (``.csv`` or ``.parquet``) into one table.

    ``group`` is a column naming the tank or group of each row, or
    ``"file"`` for one group per file; by default every row is in group
    ``"all"``.  Errors name the file, line and column.
    """
    paths = [Path(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
    if not paths:
        raise FishnbInputError("no measurement table given")
    check_distinct(paths, "measurement table")
    labels = _file_labels(paths)
    tables = [check_measurements(_read(path), str(path), group, labels[i]) for i, path in enumerate(paths)]
    return place_in_time(pd.concat(tables, ignore_index=True))


def _file_labels(paths) -> list[str]:
    stems = [p.stem for p in paths]
    return stems if len(set(stems)) == len(stems) else [str(p) for p in paths]


def _read(path: Path) -> pd.DataFrame:
    if path.is_dir() and any(path.rglob("*.parquet")):  # a Parquet dataset: fishnb measure --recordings, partitioned by tank and session
        table = pd.read_parquet(path)
        return table.astype({column: str for column in table.columns if isinstance(table[column].dtype, pd.CategoricalDtype)})
    if not path.is_file():
        raise FishnbInputError(f"{path}: no such measurement table")
    try:
        if path.suffix == ".parquet":
            return pd.read_parquet(path)
        return pd.read_csv(path, dtype=str, keep_default_na=False)
    except pd.errors.EmptyDataError:
        raise FishnbInputError(f"{path}: the file is empty; expected a header with at least {','.join(REQUIRED_COLUMNS)}") from None
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError, OSError) as err:
        raise FishnbInputError(f"{path}: not a readable CSV or Parquet table ({err})") from None


def check_measurements(table: pd.DataFrame, where: str, group: str | None = None, file_label: str = "") -> pd.DataFrame:
    """Validate one table (strings or numbers) and add ``source, line, group, measured`` and a parsed ``session_time``."""
    missing = [c for c in REQUIRED_COLUMNS if c not in table.columns]
    if missing:
        raise FishnbInputError(
            f"{where}: missing column(s) {', '.join(missing)}; a measurement table needs at least "
            f"{','.join(REQUIRED_COLUMNS)} (found {','.join(map(str, table.columns)) or 'no columns'})"
        )
    table = table.reset_index(drop=True).copy()
    line = table.index.to_numpy() + 2
    for column in [c for c in NUMERIC_COLUMNS if c in table.columns]:
        table[column] = _numbers(table[column], where, column, line)
    if "frame" in table.columns:
        bad = table["frame"].notna() & (table["frame"] % 1 != 0)
        for i in np.flatnonzero(bad.to_numpy())[:1]:
            raise FishnbInputError(f"{where}, line {line[i]}, column frame: {table['frame'][i]!r} is not a whole frame number")
    table["session"] = table["session"].astype(str).str.strip().replace({"nan": "", "None": "", "NaT": ""})
    table["session_time"] = _session_times(table["session"], where, line)
    table.insert(0, "source", Path(where).name)
    table.insert(1, "line", line)
    table["group"] = _groups(table, where, group, file_label, line)
    table["not_measured"] = _not_measured(table)
    table["measured"] = table["not_measured"].eq("")
    return table


def _not_measured(table: pd.DataFrame) -> pd.Series:
    """Why each row is not a measurement (the first reason that applies), ``""`` for a measurement."""
    status = table["status"].astype(str).str.strip() if "status" in table.columns else pd.Series("measured", index=table.index)
    length = table["length_mm"]
    reasons = pd.Series("", index=table.index)
    for reason, applies in (
        ("status is not 'measured' (dropped by fishnb measure)", status.ne("measured")),
        ("no length", length.isna()),
        ("length not positive", length <= 0),
        (f"length above {MAX_LENGTH_MM:g} mm (an outlier: wrong units or a wrong match)", length > MAX_LENGTH_MM),
        ("no session date", table["session"].eq("")),
    ):
        reasons = reasons.mask(reasons.eq("") & applies, reason)
    return reasons


def _numbers(values: pd.Series, where: str, column: str, line) -> pd.Series:
    if pd.api.types.is_numeric_dtype(values):
        return values.astype(float)
    text = values.astype(str).str.strip()
    numbers = pd.to_numeric(text.where(~text.isin(["", "nan", "NaN", "None"]), np.nan), errors="coerce")
    bad = numbers.isna() & ~text.isin(["", "nan", "NaN", "None"])
    for i in np.flatnonzero(bad.to_numpy())[:1]:
        raise FishnbInputError(f"{where}, line {line[i]}, column {column}: {text.iloc[i]!r} is not a number")
    return numbers.astype(float)


def _session_times(sessions: pd.Series, where: str, line) -> pd.Series:
    """The time of each non-empty session (UTC where a zone is given); a value that is not ISO is an error naming its first line."""
    parsed = {}
    for value in sessions.unique():
        if value == "":
            continue
        try:
            parsed[value] = parse_timestamp(value)
        except ValueError as err:
            i = int(np.flatnonzero((sessions == value).to_numpy())[0])
            raise FishnbInputError(f"{where}, line {line[i]}, column session: {err}; write the recording day as YYYY-MM-DD") from None
    return pd.to_datetime(sessions.map(parsed))


def _groups(table: pd.DataFrame, where: str, group: str | None, file_label: str, line) -> pd.Series:
    if group is None:
        return pd.Series("all", index=table.index)
    if group == FILE_GROUPS:
        return pd.Series(file_label or Path(where).stem, index=table.index)
    if group not in table.columns:
        raise FishnbInputError(f"{where}: no column {group!r} for --group (found {','.join(map(str, table.columns))}); or use --group file")
    values = table[group].astype(str).str.strip()
    for i in np.flatnonzero(values.isin(["", "nan", "None"]).to_numpy())[:1]:
        raise FishnbInputError(f"{where}, line {line[i]}, column {group}: empty group")
    return values


def place_in_time(table: pd.DataFrame) -> pd.DataFrame:
    """Add ``day`` (days since the earliest session) and ``clip``; refuse a table without a measured row."""
    if not table["measured"].any():
        sources = ", ".join(table["source"].unique())
        reasons = "; ".join(f"{reason}: {n}" for reason, n in table["not_measured"].value_counts().items())
        raise FishnbInputError(f"{sources}: no measured rows among {len(table)} ({reasons})")
    # One instant is one session however its time zone was written: the first spelling names it.
    named = table["session_time"].notna()
    table.loc[named, "session"] = table[named].groupby("session_time")["session"].transform("first")
    first = table.loc[table["measured"], "session_time"].min()
    table["day"] = (table["session_time"] - first).dt.total_seconds() / 86400.0
    if "clip" in table.columns:
        table["clip"] = table["clip"].astype(str).str.strip()
    else:
        table["clip"] = _derived_clips(table)
    return table


def _derived_clips(table: pd.DataFrame) -> pd.Series:
    """Clip number per row: within a file and session, a pair whose frame does not increase starts a new clip."""
    if "frame" not in table.columns:
        return pd.Series("0", index=table.index)
    key = table["pair"].astype(str) if "pair" in table.columns else table["frame"].astype(str)
    clips = pd.Series("0", index=table.index)
    for _, part in table.groupby(["source", "group", "session"], sort=False):
        pairs = part.assign(_key=key[part.index]).drop_duplicates("_key")
        frames = pairs["frame"].to_numpy(float)
        number = np.concatenate([[0], np.cumsum(~(frames[1:] > frames[:-1]))])
        clips[part.index] = key[part.index].map(dict(zip(pairs["_key"], number.astype(str))))
    return clips


def apply_filters(table: pd.DataFrame, filters: MeasurementFilters) -> tuple[pd.DataFrame, dict]:
    """Measured rows that pass ``filters`` (:func:`fishnb.stereo.filters.filter_masks`; a filter whose columns are absent or
    empty in a row lets the row pass), and how many each filter removed (a row counts for the first it fails)."""
    measured = table[table["measured"]]
    column = lambda name: measured[name].to_numpy() if name in measured.columns else None
    masks = filter_masks(
        filters, len(measured), column("quality_left"), column("quality_right"), column("box_aspect_left"), column("box_aspect_right"),
        column("direction_angle_deg"), column("reprojection_px"),
    )
    return measured[passes_all(masks, len(measured))].copy(), first_failures(masks, len(measured))
