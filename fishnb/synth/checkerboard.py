"""Rendered checkerboard shots, in air and through the glass, with known truth.

Each pixel is back-projected exactly (:func:`fishnb.geometry.backproject`,
through the port for shots in water) and its ray met with the board plane;
the board pattern is then averaged over ``supersample × supersample`` points
of the pixel's footprint.  The footprint is the pixel square mapped by the
local Jacobian of pixel → board coordinates (central differences of the
per-pixel hits), which is exact to second order: the rendered corners land
where :func:`fishnb.geometry.project` puts them to well below 0.01 px.
Optical blur (Gaussian), vignetting, haze (contrast loss in water) and sensor
noise are applied afterwards, then 8-bit quantisation.

:func:`write_calibration_folder` lays out a whole session in the folder
layout of ``fishnb calibrate`` (``DIR/air/left`` … ``DIR/water/right``), with
the truth in ``DIR/truth.json``: a test fixture, the data of notebook 02, and
a way to plan a session (how many views, which depths) before getting wet.
"""

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from fishnb.calibration.board import Board
from fishnb.geometry.camera import Camera
from fishnb.geometry.port import FlatPort, backproject, project
from fishnb.geometry.rotation import rotvec_to_matrix
from fishnb.rig import StereoRig, rig_to_dict

BLACK, WHITE, BACKGROUND = 0.08, 0.92, 0.30
_ROWS_PER_CHUNK = 64  # back-projection batch: bounded memory, one compilation per image width
_project = eqx.filter_jit(project)
# Where successive boards are aimed, as fractions of the field of view: the
# centre, the corners and the edges in turn, so that the corners of the
# corner grid cover the whole image (the distortion is not extrapolated).
_REGIONS = ((0, 0), (1, 1), (-1, -1), (1, -1), (-1, 1), (1, 0), (-1, 0), (0, 1), (0, -1))


@dataclass(frozen=True)
class ShotStyle:
    """How a shot looks: optics and sensor (grey levels in 0..1 before 8-bit quantisation)."""

    supersample: int = 3
    blur_px: float = 0.8  # Gaussian sigma of the optics
    noise: float = 0.01  # sensor noise sigma
    vignetting: float = 0.3  # brightness loss at the image corners
    contrast: float = 1.0  # < 1 mimics haze in water


WATER_STYLE = ShotStyle(contrast=0.8)


def pixel_rays(camera: Camera, port: FlatPort | None) -> tuple[np.ndarray, np.ndarray]:
    """Rays of every pixel centre, ``(H, W, 3)`` origins and directions (float32; NaN where none).

    Rows are back-projected in fixed-size chunks so that one compilation
    serves the whole image and memory stays bounded.
    """
    width, height = camera.size
    trace = jax.jit(lambda uv: backproject(camera, port, uv))
    u = np.arange(width, dtype=float)
    origins = np.empty((height, width, 3), np.float32)
    directions = np.empty((height, width, 3), np.float32)
    for row in range(0, height, _ROWS_PER_CHUNK):
        v = np.minimum(np.arange(row, row + _ROWS_PER_CHUNK, dtype=float), height - 1)
        uv = np.stack(np.meshgrid(u, v), axis=-1)
        ray = trace(jnp.asarray(uv))
        n = min(_ROWS_PER_CHUNK, height - row)
        origins[row : row + n] = np.asarray(ray.origin)[:n]
        directions[row : row + n] = np.asarray(ray.direction)[:n]
    return origins, directions


@jax.jit
def _board_hits(origins, directions, R_world_board, t_world_board):
    """Board-frame ``(x, y)`` of each pixel ray's hit on the printed side, and whether it hits."""
    R = R_world_board.astype(jnp.float32)
    o_board = (origins - t_world_board.astype(jnp.float32)) @ R
    d_board = directions @ R
    along = -o_board[..., 2] / d_board[..., 2]
    hit = (d_board[..., 2] > 0) & (along > 0)
    xy = o_board[..., :2] + along[..., None] * d_board[..., :2]
    return jnp.where(hit[..., None], xy, jnp.nan), hit


@jax.jit
def _shade(xy, hit, square_mm, grid, outline, supersample_offsets):
    """Pattern brightness averaged over the footprint of each pixel (``grid = (cols, rows)``)."""
    # Footprint Jacobian d(x, y)/d(u, v) by central differences of neighbouring hits.
    d_du = jnp.gradient(xy, axis=1)
    d_dv = jnp.gradient(xy, axis=0)
    d_du = jnp.where(jnp.isfinite(d_du), d_du, 0.0)
    d_dv = jnp.where(jnp.isfinite(d_dv), d_dv, 0.0)
    centre = jnp.where(hit[..., None], xy, 1e9)

    def add_sample(k, total):
        ou, ov = supersample_offsets[k]
        p = centre + ou * d_du + ov * d_dv
        x, y = p[..., 0], p[..., 1]
        a = jnp.floor(x / square_mm) + 1
        b = jnp.floor(y / square_mm) + 1
        in_squares = (a >= 0) & (a <= grid[0]) & (b >= 0) & (b <= grid[1])
        in_print = (x >= outline[0]) & (x <= outline[1]) & (y >= outline[0]) & (y <= outline[2])
        black = jnp.mod(a + b, 2) == 0
        value = jnp.where(in_print, jnp.where(in_squares & black, BLACK, WHITE), BACKGROUND)
        return total + value

    total = jax.lax.fori_loop(0, supersample_offsets.shape[0], add_sample, jnp.zeros(hit.shape, jnp.float32))
    return total / supersample_offsets.shape[0]


def render_board(
    rays: tuple[np.ndarray, np.ndarray],
    board: Board,
    R_world_board,
    t_world_board,
    style: ShotStyle = ShotStyle(),
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """8-bit grey image of the board at pose ``p_world = R_world_board p_board + t_world_board``.

    ``rays`` comes from :func:`pixel_rays` for the camera (and port) of the
    shot, so that one back-projection serves every pose.
    """
    origins, directions = rays
    xy, hit = _board_hits(origins, directions, jnp.asarray(R_world_board), jnp.asarray(t_world_board))
    n = style.supersample
    cell = (np.arange(n) + 0.5) / n - 0.5
    offsets = np.stack(np.meshgrid(cell, cell), axis=-1).reshape(-1, 2).astype(np.float32)
    outline = board.outline()
    limits = np.array([outline[0, 0], outline[1, 0], outline[2, 1]], np.float32)
    grid = np.array([board.cols, board.rows], np.float32)
    image = np.asarray(_shade(xy, hit, np.float32(board.square_mm), grid, limits, offsets))
    image = BACKGROUND + style.contrast * (image - BACKGROUND)
    if style.blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), style.blur_px)
    height, width = image.shape
    v, u = np.mgrid[0:height, 0:width]
    r2 = ((u - width / 2) ** 2 + (v - height / 2) ** 2) / ((width / 2) ** 2 + (height / 2) ** 2)
    image = image * (1.0 - style.vignetting * r2)
    if style.noise > 0:
        rng = np.random.default_rng() if rng is None else rng
        image = image + rng.normal(0.0, style.noise, image.shape)
    return np.clip(np.round(image * 255), 0, 255).astype(np.uint8)


def board_fully_visible(camera: Camera, port: FlatPort | None, board: Board, R_world_board, t_world_board, margin_px=10.0) -> bool:
    """Whether the corner grid and half of each outer square project inside the image."""
    outline = board.outline(margin_squares=-0.5)
    edges = np.concatenate([np.linspace(outline[i], outline[(i + 1) % 4], 12) for i in range(4)])
    points = edges @ np.asarray(R_world_board).T + np.asarray(t_world_board)
    uv, valid = _project(camera, port, jnp.asarray(points))
    uv = np.asarray(uv)
    width, height = camera.size
    inside = np.asarray(valid) & (uv[:, 0] > margin_px) & (uv[:, 0] < width - 1 - margin_px)
    inside &= (uv[:, 1] > margin_px) & (uv[:, 1] < height - 1 - margin_px)
    return bool(inside.all())


@dataclass
class BoardPoses:
    """Board poses of a set of shots (``p_world = R p_board + t``) and which camera sees each fully."""

    R_world_board: np.ndarray  # (n, 3, 3)
    t_world_board: np.ndarray  # (n, 3) mm
    seen: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), bool))  # (n, 2) left, right


def random_board_poses(
    rig: StereoRig,
    board: Board,
    rng: np.random.Generator,
    n: int,
    in_water: bool,
    depth_mm=(150.0, 500.0),
    max_tilt_deg: float = 35.0,
    tries: int = 400,
) -> BoardPoses:
    """``n`` varied board poses, each fully visible in both cameras where the depth allows, else in one.

    Depths are spread evenly over ``depth_mm`` (in a random order): behind
    the water-side glass surface along the normal in water, from the left
    camera along its axis in air.  Boards are aimed at the centre, corners
    and edges of the view in turn.  Each pose tilts the board by up to
    ``max_tilt_deg`` about a random in-plane axis and turns it by up to 15°;
    later candidates are more frontal and central.  Candidates centred
    between the cameras are drawn until the board fits in both images; after
    half of ``tries``, a board that fits one image (centred on it) is kept.
    """
    port = rig.port_left if in_water else None
    normal = np.asarray(port.normal) if port is not None else np.array([0.0, 0.0, 1.0])
    glass = float(port.distance + port.thickness) if port is not None else 0.0
    views = [(rig.left, port), (rig.right, rig.port_right if in_water else None)]
    depths = rng.permutation(np.linspace(*depth_mm, n))
    Rs, ts, seen = [], [], []
    for i, depth in enumerate(depths):
        target = np.asarray(_REGIONS[i % len(_REGIONS)]) * 0.45
        best = None
        for attempt in range(tries):
            # Later draws are more frontal and more central, so that near boards fit too.
            spread = 1.0 - attempt / tries
            axis = rng.normal(size=3) * [1.0, 1.0, 0.0]
            axis /= np.linalg.norm(axis)
            tilt = spread * np.deg2rad(max_tilt_deg) * np.sqrt(rng.uniform())
            turn = spread * np.deg2rad(rng.uniform(-15, 15))
            R = np.asarray(rotvec_to_matrix(jnp.asarray(axis * tilt + [0.0, 0.0, turn])))
            side = 0.5 if attempt < tries // 2 else rng.choice([0.0, 1.0])
            centre = np.array([side * rig.baseline_mm, 0.0, 0.0]) + (glass + depth) * normal
            centre[:2] += spread * (target + rng.uniform(-0.1, 0.1, 2)) * (glass + depth) * [1.0, 0.75]
            t = centre - R @ board.centre()
            visible = [board_fully_visible(camera, p, board, R, t) for camera, p in views]
            if all(visible):
                best = (R, t, visible)
                break
            if any(visible) and best is None and attempt >= tries // 2:
                best = (R, t, visible)
        if best is None:
            raise ValueError(f"no pose of the board at {depth:.0f} mm fits in either image; use a smaller board")
        Rs.append(best[0])
        ts.append(best[1])
        seen.append(best[2])
    return BoardPoses(np.array(Rs), np.array(ts), np.array(seen, bool))


@dataclass
class CalibrationSession:
    """The truth of a rendered calibration folder."""

    directory: Path
    rig: StereoRig
    board: Board
    air: BoardPoses
    water: BoardPoses


def write_calibration_folder(
    directory,
    rig: StereoRig,
    board: Board,
    rng: np.random.Generator,
    n_air: int = 15,
    n_water: int = 15,
    air_depth_mm=(350.0, 800.0),
    water_depth_mm=(150.0, 500.0),
    air_style: ShotStyle = ShotStyle(),
    water_style: ShotStyle = WATER_STYLE,
) -> CalibrationSession:
    """Render a calibration session into ``DIR/air/{left,right}`` and ``DIR/water/{left,right}``.

    Files are ``00.png``, ``01.png``, … (pairs by name).  ``DIR/truth.json``
    holds the rig (``rig.json`` format), the board and every pose.
    """
    directory = Path(directory)
    air = random_board_poses(rig, board, rng, n_air, False, air_depth_mm, max_tilt_deg=40.0)
    water = random_board_poses(rig, board, rng, n_water, True, water_depth_mm, max_tilt_deg=35.0)
    for medium, poses, style in (("air", air, air_style), ("water", water, water_style)):
        for side in ("left", "right"):
            camera, port = rig.view(side)
            rays = pixel_rays(camera, port if medium == "water" else None)
            folder = directory / medium / side
            folder.mkdir(parents=True, exist_ok=True)
            for i, (R, t) in enumerate(zip(poses.R_world_board, poses.t_world_board)):
                cv2.imwrite(str(folder / f"{i:02d}.png"), render_board(rays, board, R, t, style, rng))
    truth = {
        "rig": rig_to_dict(rig),
        "board": {"cols": board.cols, "rows": board.rows, "square_mm": board.square_mm},
        **{
            medium: {"R_world_board": poses.R_world_board.tolist(), "t_world_board": poses.t_world_board.tolist(), "seen": poses.seen.tolist()}
            for medium, poses in (("air", air), ("water", water))
        },
    }
    (directory / "truth.json").write_text(json.dumps(truth, indent=1) + "\n")
    return CalibrationSession(directory, rig, board, air, water)
