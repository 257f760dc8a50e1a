"""Fish lengths from stereo keypoint tables (``fishnb lengths``).

Input: one row per fish and keypoint, ``fish,keypoint,u_left,v_left,u_right,v_right``
(pixels; rows for some keypoints may be missing, empty cells mean "not
seen"), optionally ``sd_px``: the keypoint's per-axis pixel standard
deviation in both images.  Output: one row per fish with ``length_mm``
(mouth -> caudal fin) and its standard error ``length_sd_mm`` (keypoint
noise and the rig's calibration covariance, :mod:`fishnb.stereo.uncertainty`),
the 3D point of every keypoint seen with its standard deviations, the
reprojection error and, for fish that cannot be measured, the reason.
"""

from pathlib import Path

import numpy as np
import pandas as pd

from fishnb.errors import FishnbInputError
from fishnb.keypoints import CAUDAL, KEYPOINTS, MOUTH, fish_length
from fishnb.stereo.uncertainty import fish_uncertainty, uncertainty_columns

__all__ = [
    "DEFAULT_KEYPOINT_SD_PX", "SD_COLUMN", "check_keypoints", "keypoint_grid", "length_error_quantiles", "length_errors_by_depth", "measure_lengths",
    "read_keypoints",
]


PIXEL_COLUMNS = ("u_left", "v_left", "u_right", "v_right")
REQUIRED_COLUMNS = ("fish", "keypoint", *PIXEL_COLUMNS)
SD_COLUMN = "sd_px"  # optional
# Hand-digitised or tool-made keypoints without a stated uncertainty: about a
# pixel, the usual precision of a careful click on a sharp landmark.
DEFAULT_KEYPOINT_SD_PX = 1.0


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
    for column in [c for c in (*PIXEL_COLUMNS, SD_COLUMN) if c in table.columns]:
        if pd.api.types.is_numeric_dtype(table[column]):  # tables built in memory (format readers) carry NaN as missing
            table[column] = table[column].astype(float)
            continue
        text = table[column].astype(str).str.strip()
        values = pd.to_numeric(text.where(text != "", np.nan), errors="coerce")
        bad = values.isna() & text.ne("") & text.str.lower().ne("nan")
        for i in np.flatnonzero(bad.to_numpy())[:1]:
            raise FishnbInputError(f"{where}, line {line[i]}, column {column}: {text[i]!r} is not a number")
        table[column] = values.astype(float)
    if SD_COLUMN in table.columns:
        for i in np.flatnonzero((table[SD_COLUMN] < 0).to_numpy())[:1]:
            raise FishnbInputError(f"{where}, line {line[i]}, column {SD_COLUMN}: {table[SD_COLUMN][i]:g} is negative; a standard deviation is >= 0 px")
    duplicated = table.duplicated(["fish", "keypoint"])
    for i in np.flatnonzero(duplicated.to_numpy())[:1]:
        raise FishnbInputError(
            f"{where}, line {line[i]}: fish {table['fish'][i]!r} has keypoint {table['keypoint'][i]!r} twice"
        )
    return table


def keypoint_grid(table: pd.DataFrame, keypoint_sd_px: float | None = None):
    """The fish of a keypoint table (first-seen order) and their ``(m, k)`` grids: pixels ``(m, k, 4)`` (NaN where missing) and per-axis sds.

    The sd of a keypoint is its ``sd_px`` cell where given, else
    ``keypoint_sd_px``, else :data:`DEFAULT_KEYPOINT_SD_PX`.
    """
    fish = list(dict.fromkeys(table["fish"]))
    index = pd.MultiIndex.from_product([fish, KEYPOINTS])
    grid = table.set_index(["fish", "keypoint"]).reindex(index)
    pixels = grid[list(PIXEL_COLUMNS)].to_numpy(float).reshape(len(fish), len(KEYPOINTS), 4)
    fallback = DEFAULT_KEYPOINT_SD_PX if keypoint_sd_px is None else float(keypoint_sd_px)
    given = grid[SD_COLUMN].to_numpy(float) if SD_COLUMN in grid else np.full(len(grid), np.nan)
    return fish, pixels, np.where(np.isfinite(given), given, fallback).reshape(len(fish), len(KEYPOINTS))


def measure_lengths(rig, keypoints: pd.DataFrame, refine: bool = False, keypoint_sd_px: float | None = None) -> pd.DataFrame:
    """One row per fish: ``length_mm`` and ``length_sd_mm``, 3D keypoints, reprojection error, and ``reason`` when unmeasured.

    ``rig`` is anything with ``triangulate(uv_left, uv_right, refine)`` that
    returns a :class:`fishnb.geometry.Triangulation` (a :class:`fishnb.rig.StereoRig`
    or a DLT rig).  All keypoints of all fish are triangulated in one batch.
    ``keypoint_sd_px``: see :func:`keypoint_grid`.  With ``refine`` the
    standard errors are still those of the plain triangulation (first order).
    """
    fish, pixels, sd = keypoint_grid(keypoints.reset_index(drop=True), keypoint_sd_px)
    flat = pixels.reshape(-1, 4)
    seen = np.isfinite(flat).all(axis=1)
    result = rig.triangulate(np.where(seen[:, None], flat[:, :2], 0.0), np.where(seen[:, None], flat[:, 2:], 0.0), refine)
    shape = (len(fish), len(KEYPOINTS))
    points = np.asarray(result.p_world).reshape(*shape, 3)
    errors = np.asarray(result.reprojection_px).reshape(*shape, 2)
    seen = seen.reshape(shape)
    valid = np.asarray(result.valid).reshape(shape) & seen
    spread = uncertainty_columns(fish_uncertainty(rig, pixels[..., :2], pixels[..., 2:], sd, sd), sd, sd)
    rows = [_fish_row(name, points[f], errors[f], valid[f], seen[f]) for f, name in enumerate(fish)]
    table = pd.DataFrame(rows, columns=["fish", "length_mm", "reprojection_px", "n_keypoints", "reason", *(f"{k}_{a}" for k in KEYPOINTS for a in "xyz")])
    table.insert(2, "length_sd_mm", np.where(table["length_mm"].notna(), spread.pop("length_sd_mm"), np.nan))
    return pd.concat([table, pd.DataFrame(spread)], axis=1)


def _fish_row(fish, points, errors, valid, seen) -> dict:
    """One fish's output row from its ``(k, ...)`` keypoint grid (in :data:`KEYPOINTS` order)."""
    row = {"fish": fish}
    for name, point, ok in zip(KEYPOINTS, points, valid):
        if ok:
            row.update({f"{name}_{axis}": value for axis, value in zip("xyz", point)})
    ok_errors = errors[valid]
    row["reprojection_px"] = float(np.sqrt(np.mean(ok_errors**2))) if ok_errors.size else np.nan
    row["n_keypoints"] = int(valid.sum())
    reasons = []
    for end in (MOUTH, CAUDAL):
        if not seen[end]:
            reasons.append(f"no {KEYPOINTS[end]} keypoint")
        elif not valid[end]:
            reasons.append(f"{KEYPOINTS[end]}: the two rays do not meet in front of both cameras (in the water; check the left/right pixels and the rig)")
    if reasons:
        row.update(length_mm=np.nan, reason="; ".join(reasons))
    else:
        row.update(length_mm=float(fish_length(points)), reason="")
    return row


def length_errors_by_depth(
    true_rig,
    measuring_rig,
    depths_mm=(50.0, 100.0, 200.0, 300.0, 400.0),
    length_mm: float = 50.0,
    n_fish: int = 200,
    max_tilt_deg: float = 45.0,
    seed: int = 0,
) -> pd.DataFrame:
    """Length error of ``measuring_rig`` on fish imaged by ``true_rig``, per depth behind the glass.

    At each depth, ``n_fish`` straight fish of ``length_mm`` are placed over
    the left camera's field of view (mouth at that depth, body tilted up to
    ``max_tilt_deg`` out of the glass plane); their exact pixels in
    ``true_rig`` are triangulated with ``measuring_rig`` (the in-air
    calibration, a fitted pinhole, a rig with a calibration error ...).
    Returns one row per fish that both rigs see: ``depth_mm``, ``error_mm``
    (measured minus true) and ``error_pct``.
    """
    rng = np.random.default_rng(seed)
    camera, port = true_rig.view("left")
    normal = np.asarray(port.normal) if port is not None else np.asarray(camera.optical_axis_world)
    glass = float(port.distance + port.thickness) if port is not None else 0.0
    e1 = np.cross(normal, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    rows = []
    for depth in depths_mm:
        # Over the central 80 % of a pinhole-in-water field of view at that depth.
        half_width = 0.4 * camera.size[0] / float(camera.K[0, 0]) * (glass + depth) * float(port.n_air / port.n_water if port is not None else 1.0)
        offsets = rng.uniform(-half_width, half_width, (n_fish, 2))
        mouth = (glass + depth) * normal + offsets[:, :1] * e1 + offsets[:, 1:] * e2 * 0.8
        azimuth = rng.uniform(0, 2 * np.pi, n_fish)
        tilt = np.deg2rad(rng.uniform(-max_tilt_deg, max_tilt_deg, n_fish))
        direction = np.cos(tilt)[:, None] * (np.cos(azimuth)[:, None] * e1 + np.sin(azimuth)[:, None] * e2) + np.sin(tilt)[:, None] * normal
        tail = mouth + length_mm * direction
        points = np.stack([mouth, tail], axis=1)
        uv_left, uv_right, ok_left, ok_right = (np.asarray(a) for a in true_rig.project(points))
        measured = np.asarray(measuring_rig.triangulate(uv_left, uv_right).p_world)
        ok = (ok_left & ok_right).all(axis=1) & np.isfinite(measured).all(axis=(1, 2))
        error = np.linalg.norm(measured[:, 0] - measured[:, 1], axis=-1) - length_mm
        rows.append(pd.DataFrame({"depth_mm": depth, "error_mm": error[ok], "error_pct": 100 * error[ok] / length_mm}))
    return pd.concat(rows, ignore_index=True)


def length_error_quantiles(errors: pd.DataFrame) -> pd.DataFrame:
    """The 10, 50 and 90 % quantiles of ``error_mm`` and ``error_pct`` per depth of a :func:`length_errors_by_depth` table.

    Indexed by ``depth_mm``; columns ``(error_mm | error_pct, 0.1 | 0.5 | 0.9)``.
    """
    grouped = errors.groupby("depth_mm")
    return pd.concat({column: grouped[column].quantile([0.1, 0.5, 0.9]).unstack() for column in ("error_mm", "error_pct")}, axis=1)
