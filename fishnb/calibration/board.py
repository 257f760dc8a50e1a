"""The calibration checkerboard: its inner-corner grid and its frame.

Board frame: the first inner corner at the origin, ``x`` along a row of
``cols`` corners, ``y`` down the ``rows`` rows, ``z = x × y`` away from the
printed side (so a camera that sees the print sits on the board's ``-z``
side).  Corner ``k`` is ``(k % cols, k // cols) · square_mm``, the order of
OpenCV's ``findChessboardCornersSB`` for ``patternSize = (cols, rows)``.

Squares are numbered ``(a, b)`` with ``a = 0..cols``, ``b = 0..rows``;
square ``(a, b)`` spans ``x ∈ [(a-1) S, a S]``, ``y ∈ [(b-1) S, b S]`` and is
black when ``a + b`` is even, so the square outside the first corner is
black.  With ``cols + rows`` odd (9×6, the usual choice) the square outside
the last corner is white, which fixes the board's orientation in an image.
"""

from dataclasses import dataclass

import numpy as np

from fishnb.errors import FishnbInputError


@dataclass(frozen=True)
class Board:
    """A checkerboard with ``cols × rows`` inner corners and ``square_mm`` squares."""

    cols: int
    rows: int
    square_mm: float

    @classmethod
    def parse(cls, text: str, square_mm: float) -> "Board":
        """``Board.parse("9x6", 25.0)``; the message names the option on bad input."""
        try:
            cols, rows = (int(part) for part in text.lower().replace("×", "x").split("x"))
        except ValueError:
            raise FishnbInputError(f"--board {text!r}: expected COLSxROWS inner corners, e.g. 9x6") from None
        if min(cols, rows) < 3:
            raise FishnbInputError(f"--board {text!r}: a board needs at least 3x3 inner corners")
        if not square_mm > 0:
            raise FishnbInputError(f"--square-mm must be positive, got {square_mm}")
        return cls(cols, rows, float(square_mm))

    @property
    def n_corners(self) -> int:
        return self.cols * self.rows

    @property
    def pattern_size(self) -> tuple[int, int]:
        """OpenCV's ``patternSize`` (corners per row, rows)."""
        return (self.cols, self.rows)

    @property
    def oriented(self) -> bool:
        """True when the colours fix the board's 180° orientation (``cols + rows`` odd)."""
        return (self.cols + self.rows) % 2 == 1

    def object_points(self) -> np.ndarray:
        """``(cols·rows, 3)`` corner positions in the board frame (mm, ``z = 0``)."""
        i, j = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        return np.stack([i.ravel(), j.ravel(), np.zeros(i.size)], axis=1) * self.square_mm

    def centre(self) -> np.ndarray:
        """Centre of the corner grid in the board frame (mm)."""
        return np.array([(self.cols - 1) / 2, (self.rows - 1) / 2, 0.0]) * self.square_mm

    def outline(self, margin_squares: float = 1.0) -> np.ndarray:
        """``(4, 3)`` corners of the printed area: the squares plus a white margin, board frame (mm)."""
        lo = -(1.0 + margin_squares) * self.square_mm
        hi_x = (self.cols + margin_squares) * self.square_mm
        hi_y = (self.rows + margin_squares) * self.square_mm
        return np.array([[lo, lo, 0.0], [hi_x, lo, 0.0], [hi_x, hi_y, 0.0], [lo, hi_y, 0.0]])
