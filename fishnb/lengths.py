"""Fish lengths from stereo keypoint tables (``fishnb lengths``).

Input: one row per fish and keypoint, ``fish,keypoint,u_left,v_left,u_right,v_right``
(pixels; rows for some keypoints may be missing, empty cells mean "not
seen").  Output: one row per fish with ``length_mm`` (mouth -> caudal fin),
the 3D point of every keypoint seen, the reprojection error and, for fish
that cannot be measured, the reason.
"""

from pathlib import Path

import numpy as np
import pandas as pd

from fishnb.errors import FishnbInputError
from fishnb.keypoints import KEYPOINTS, LENGTH_FROM, LENGTH_TO

PIXEL_COLUMNS = ("u_left", "v_left", "u_right", "v_right")
REQUIRED_COLUMNS = ("fish", "keypoint", *PIXEL_COLUMNS)


def read_keypoints(path: str | Path, keypoint_names=KEYPOINTS) -> pd.DataFrame:
    """Read and check a stereo keypoint CSV; errors name the file, line and column."""
    path = Path(path)
    if not path.is_file():
        raise FishnbInputError(f"{path}: no such keypoint file")
    try:
        table = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, UnicodeDecodeError) as err:
        raise FishnbInputError(f"{path}: not a readable CSV ({err})") from None
    except pd.errors.EmptyDataError:
        raise FishnbInputError(f"{path}: the file is empty; expected the header {','.join(REQUIRED_COLUMNS)}") from None
    return check_keypoints(table, str(path), keypoint_names)


def check_keypoints(table: pd.DataFrame, where: str, keypoint_names=KEYPOINTS) -> pd.DataFrame:
    """Validate a keypoint table of strings or numbers and return it with float pixel columns.

    Line numbers in messages count the header as line 1, as an editor shows them.
    """
    missing = [c for c in REQUIRED_COLUMNS if c not in table.columns]
    if missing:
        raise FishnbInputError(
            f"{where}: missing column(s) {', '.join(missing)}; the header must include {','.join(REQUIRED_COLUMNS)} "
            f"(found {','.join(map(str, table.columns))})"
        )
    table = table.reset_index(drop=True).copy()
    line = table.index + 2
    table["fish"] = table["fish"].astype(str).str.strip()
    table["keypoint"] = table["keypoint"].astype(str).str.strip()
    for i in np.flatnonzero(table["fish"].eq("").to_numpy()):
        raise FishnbInputError(f"{where}, line {line[i]}, column fish: empty fish id")
    unknown = ~table["keypoint"].isin(keypoint_names)
    for i in np.flatnonzero(unknown.to_numpy())[:1]:
        raise FishnbInputError(
            f"{where}, line {line[i]}, column keypoint: {table['keypoint'][i]!r} is not one of {', '.join(keypoint_names)}"
        )
    for column in PIXEL_COLUMNS:
        text = table[column].astype(str).str.strip()
        values = pd.to_numeric(text.where(text != "", np.nan), errors="coerce")
        bad = values.isna() & text.ne("") & text.str.lower().ne("nan")
        for i in np.flatnonzero(bad.to_numpy())[:1]:
            raise FishnbInputError(f"{where}, line {line[i]}, column {column}: {text[i]!r} is not a number")
        table[column] = values.astype(float)
    duplicated = table.duplicated(["fish", "keypoint"])
    for i in np.flatnonzero(duplicated.to_numpy())[:1]:
        raise FishnbInputError(
            f"{where}, line {line[i]}: fish {table['fish'][i]!r} has keypoint {table['keypoint'][i]!r} twice"
        )
    return table


def measure_lengths(rig, keypoints: pd.DataFrame, refine: bool = False, keypoint_names=KEYPOINTS) -> pd.DataFrame:
    """One row per fish: ``length_mm``, 3D keypoints, reprojection error, and ``reason`` when unmeasured.

    ``rig`` is anything with ``triangulate(uv_left, uv_right, refine)`` that
    returns a :class:`fishnb.geometry.Triangulation` (a :class:`fishnb.rig.StereoRig`
    or a DLT rig).  All keypoints of all fish are triangulated in one batch.
    """
    table = keypoints.reset_index(drop=True)
    pixels = table[list(PIXEL_COLUMNS)].to_numpy(float)
    seen = np.isfinite(pixels).all(axis=1)
    result = rig.triangulate(
        np.where(seen[:, None], pixels[:, :2], 0.0), np.where(seen[:, None], pixels[:, 2:], 0.0), refine
    )
    points = np.asarray(result.p_world)
    errors = np.asarray(result.reprojection_px)
    valid = np.asarray(result.valid) & seen
    rows = []
    for fish, index in table.groupby("fish", sort=False).indices.items():
        rows.append(_fish_row(fish, table["keypoint"].to_numpy()[index], points[index], errors[index], valid[index], seen[index], keypoint_names))
    columns = ["fish", "length_mm", "reprojection_px", "n_keypoints", "reason"]
    columns += [f"{name}_{axis}" for name in keypoint_names for axis in "xyz"]
    return pd.DataFrame(rows, columns=columns)


def _fish_row(fish, names, points, errors, valid, seen, keypoint_names) -> dict:
    row = {"fish": fish}
    for name, point, ok in zip(names, points, valid):
        if ok:
            row.update({f"{name}_{axis}": value for axis, value in zip("xyz", point)})
    ok_errors = errors[valid]
    row["reprojection_px"] = float(np.sqrt(np.mean(ok_errors**2))) if ok_errors.size else np.nan
    row["n_keypoints"] = int(valid.sum())
    reasons = []
    for end in (LENGTH_FROM, LENGTH_TO):
        where = np.flatnonzero(names == end)
        if where.size == 0 or not seen[where[0]]:
            reasons.append(f"no {end} keypoint")
        elif not valid[where[0]]:
            reasons.append(f"{end}: the two rays do not meet in the water (check the left/right pixels and the rig)")
    if reasons:
        row.update(length_mm=np.nan, reason="; ".join(reasons))
    else:
        a = points[np.flatnonzero(names == LENGTH_FROM)[0]]
        b = points[np.flatnonzero(names == LENGTH_TO)[0]]
        row.update(length_mm=float(np.linalg.norm(a - b)), reason="")
    return row
