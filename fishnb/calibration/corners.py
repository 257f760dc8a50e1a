"""Checkerboard corners in calibration shots (OpenCV), in the board's own order.

Detection runs ``cv2.findChessboardCornersSB`` on a copy shrunk to about
1000 px across (four to ten times faster than at 2448×2048, and as
reliable), then ``cv2.cornerSubPix`` refines every corner on the full image
with a window of a third of the square's size in pixels: 0.03-0.05 px RMS on
rendered 5 MP shots, in air and through the glass.

OpenCV may start the grid at any of its four corners.  :func:`canonical_order`
puts it in the board's frame (:mod:`fishnb.calibration.board`): rows run so
that the board's ``x × y`` points away from the camera (the printed side
faces it), and, for boards with ``cols + rows`` odd, the black outer square
sits at corner 0.  Left and right views of one board then list the same
physical corners in the same order.
"""

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm.auto import tqdm

from fishnb.calibration.board import Board
from fishnb.errors import FishnbInputError
from fishnb.validate import IMAGE_SUFFIXES, image_files, read_image
DETECT_WIDTH_PX = 1000  # width of the copy that findChessboardCornersSB searches
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)


@dataclass(frozen=True)
class Detection:
    """Corners found in one image (``uv_px`` None when the board was not found)."""

    path: Path
    size: tuple[int, int]  # (width, height) px
    uv_px: np.ndarray | None  # (cols·rows, 2), board order

    @property
    def found(self) -> bool:
        return self.uv_px is not None


def list_images(folder: Path) -> list[Path]:
    """Image files of a folder, sorted by name (the pairing rule of the calibration folder)."""
    if not folder.is_dir():
        raise FishnbInputError(f"{folder}: no such folder (a calibration folder has air/left, air/right, water/left, water/right)")
    files = image_files(folder)
    if not files:
        raise FishnbInputError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def read_grey(path: Path) -> np.ndarray:
    """A calibration shot as grey levels, decoded completely (a damaged file is refused)."""
    return read_image(path, cv2.IMREAD_GRAYSCALE)


def _mean_at(image: np.ndarray, uv: np.ndarray, radius: int) -> float:
    """Mean grey level of a small square patch around a (clipped) pixel."""
    height, width = image.shape
    u = int(np.clip(round(uv[0]), radius, width - 1 - radius))
    v = int(np.clip(round(uv[1]), radius, height - 1 - radius))
    return float(image[v - radius : v + radius + 1, u - radius : u + radius + 1].mean())


def canonical_order(image: np.ndarray, uv_px: np.ndarray, board: Board) -> np.ndarray:
    """Corners of a detected grid reordered into the board frame (see the module docstring)."""
    grid = uv_px.reshape(board.rows, board.cols, 2)
    along_x = grid[0, -1] - grid[0, 0]
    along_y = grid[-1, 0] - grid[0, 0]
    if along_x[0] * along_y[1] - along_x[1] * along_y[0] < 0:
        grid = grid[:, ::-1]
    if board.oriented:
        step_x = grid[0, 1] - grid[0, 0]
        step_y = grid[1, 0] - grid[0, 0]
        radius = max(1, int(0.15 * min(np.linalg.norm(step_x), np.linalg.norm(step_y))))
        outer = _mean_at(image, grid[0, 0] - 0.5 * (step_x + step_y), radius)  # square (0, 0): black
        beside = _mean_at(image, grid[0, 0] + 0.5 * (step_x - step_y), radius)  # square (1, 0): white
        if outer > beside:
            grid = grid[::-1, ::-1]
    return np.ascontiguousarray(grid.reshape(-1, 2))


def detect_corners(image: np.ndarray, board: Board) -> np.ndarray | None:
    """Sub-pixel corners ``(cols·rows, 2)`` of the board in a grey image, or None when not found."""
    height, width = image.shape
    scale = min(1.0, DETECT_WIDTH_PX / width)
    small = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else image
    found, corners = cv2.findChessboardCornersSB(small, board.pattern_size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found:
        return None
    uv = (corners.reshape(-1, 2).astype(np.float64) + 0.5) / scale - 0.5
    grid = uv.reshape(board.rows, board.cols, 2)
    square_px = min(np.median(np.linalg.norm(np.diff(grid, axis=1), axis=-1)), np.median(np.linalg.norm(np.diff(grid, axis=0), axis=-1)))
    half_window = int(np.clip(square_px / 3, 2, 20))
    refined = cv2.cornerSubPix(image, uv.astype(np.float32).reshape(-1, 1, 2), (half_window, half_window), (-1, -1), _SUBPIX_CRITERIA)
    return canonical_order(image, refined.reshape(-1, 2).astype(np.float64), board)


def _detect_file(path: Path, board: Board) -> Detection:
    image = read_grey(path)
    return Detection(path, (image.shape[1], image.shape[0]), detect_corners(image, board))


def detect_files(paths: list[Path], board: Board, progress: bool = True, desc: str = "corners") -> list[Detection]:
    """Detect the board in every file (two threads; OpenCV releases the GIL), with a progress bar."""
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = pool.map(lambda p: _detect_file(p, board), paths)
        return list(tqdm(results, total=len(paths), desc=desc, unit="image", disable=not progress, leave=False))


def suggest_board(image: np.ndarray, board: Board) -> Board | None:
    """A nearby board size (swapped, ±1 corner) that is found in ``image``, for a wrong ``--board``."""
    scale = min(1.0, DETECT_WIDTH_PX / image.shape[1])
    small = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    candidates = {(board.rows, board.cols)}
    candidates |= {(board.cols + dc, board.rows + dr) for dc in (-1, 0, 1) for dr in (-1, 0, 1)}
    candidates -= {(board.cols, board.rows)}
    for cols, rows in sorted(candidates, key=lambda c: -c[0] * c[1]):
        if min(cols, rows) >= 3 and cv2.findChessboardCornersSB(small, (cols, rows), flags=cv2.CALIB_CB_NORMALIZE_IMAGE)[0]:
            return Board(cols, rows, board.square_mm)
    return None
