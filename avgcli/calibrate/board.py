"""The ChArUco calibration board: its spec, its OpenCV object and its printable image.

Board frame (OpenCV's, ``cv2.aruco.CharucoBoard``): origin at the outer top-left corner of the
chessboard as :meth:`BoardSpec.image` draws it, x along the columns (image right), y along the
rows (image down), z into the board (away from someone looking at the printed side), metres.
The inner chessboard corners, the points detected and solved for, lie at
``((i + 1) * square_m, (j + 1) * square_m, 0)``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from avgcli.errors import UsageError

__all__ = ["DICTIONARIES", "BoardSpec", "parse_board"]

#: ArUco dictionaries a board may use (names as ``cv2.aruco.DICT_*`` without the prefix).
DICTIONARIES = ("4X4_50", "4X4_100", "5X5_50", "5X5_100", "6X6_50", "6X6_250", "ARUCO_ORIGINAL")


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board.

    Attributes:
        cols: squares across (x), >= 3.
        rows: squares down (y), >= 3.
        square_m: side of one chessboard square, metres (measure the print!).
        marker_m: side of one ArUco marker inside a white square, metres (< ``square_m``).
        dictionary: ArUco dictionary name, one of :data:`DICTIONARIES`.
    """

    cols: int = 5
    rows: int = 7
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "4X4_50"

    def __post_init__(self) -> None:
        if self.cols < 3 or self.rows < 3:
            raise UsageError(f"--board {self.cols}x{self.rows}: use at least 3x3 squares")
        if not 0 < self.marker_m < self.square_m:
            raise UsageError(
                f"marker size {self.marker_m} m must be > 0 and below the square size "
                f"{self.square_m} m (e.g. --square 0.04 --marker 0.03)"
            )
        if self.dictionary not in DICTIONARIES:
            raise UsageError(
                f"unknown ArUco dictionary {self.dictionary!r}; choose one of "
                f"{', '.join(DICTIONARIES)}"
            )
        markers = (self.cols * self.rows) // 2
        capacity = int(re.sub(r"^.*_", "", self.dictionary)) if "X" in self.dictionary else 1024
        if markers > capacity:
            raise UsageError(
                f"a {self.cols}x{self.rows} board needs {markers} markers but "
                f"{self.dictionary} has {capacity}; pick a larger dictionary"
            )

    @property
    def label(self) -> str:
        """Short description, e.g. ``'5x7 charuco 40/30 mm 4X4_50'``."""
        return (
            f"{self.cols}x{self.rows} charuco {self.square_m * 1000:g}/{self.marker_m * 1000:g} mm "
            f"{self.dictionary}"
        )

    @property
    def size_m(self) -> tuple[float, float]:
        """``(width, height)`` of the chessboard area, metres."""
        return self.cols * self.square_m, self.rows * self.square_m

    @property
    def n_corners(self) -> int:
        """Inner chessboard corners: ``(cols - 1) * (rows - 1)``."""
        return (self.cols - 1) * (self.rows - 1)

    def cv_board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board object (cached per spec)."""
        return _cv_board(self)

    def corners_m(self) -> np.ndarray:
        """``(n_corners, 3)`` float64 inner-corner positions in the board frame, metres."""
        return np.asarray(self.cv_board().getChessboardCorners(), dtype=np.float64)

    def image(self, px_per_square: int = 60, margin_squares: float = 0.5) -> np.ndarray:
        """The printable board: ``(H, W)`` uint8 (0 black, 255 white) with a white margin.

        Args:
            px_per_square: pixels per chessboard square.
            margin_squares: white margin around the chessboard, in squares.

        Returns:
            ``(rows * p + 2 m, cols * p + 2 m)`` uint8 where ``p = px_per_square`` and
            ``m = round(margin_squares * p)``: board pixel ``(i, j)`` covers board-frame
            ``x in [(i - m) s, (i - m + 1) s]`` with ``s = square_m / p``.
        """
        return _board_image(self, int(px_per_square), round(margin_squares * px_per_square))

    def printable_png(self, dpi: int = 300) -> bytes:
        """The board as PNG bytes that print at true size at ``dpi`` (stored in the file;
        print at 100 %, no "fit to page", then measure a square and pass it as --square)."""
        import io

        from PIL import Image

        px_per_square = round(self.square_m / 0.0254 * dpi)
        buf = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(self.image(px_per_square))).save(
            buf, format="PNG", dpi=(dpi, dpi)
        )
        return buf.getvalue()


@lru_cache(maxsize=8)
def _cv_board(spec: BoardSpec) -> cv2.aruco.CharucoBoard:
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, f"DICT_{spec.dictionary}"))
    return cv2.aruco.CharucoBoard((spec.cols, spec.rows), spec.square_m, spec.marker_m, dictionary)


@lru_cache(maxsize=8)
def _board_image(spec: BoardSpec, p: int, m: int) -> np.ndarray:
    size = (spec.cols * p + 2 * m, spec.rows * p + 2 * m)
    img = spec.cv_board().generateImage(size, marginSize=m, borderBits=1)
    img.setflags(write=False)
    return img


def parse_board(
    text: str, square_m: float = 0.04, marker_m: float = 0.03, dictionary: str = "4X4_50"
) -> BoardSpec:
    """A :class:`BoardSpec` from ``--board COLSxROWS`` (e.g. ``'5x7'``) and the sizes."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m:
        raise UsageError(f"--board {text!r} is not COLSxROWS, e.g. --board 5x7")
    return BoardSpec(int(m.group(1)), int(m.group(2)), square_m, marker_m, dictionary.upper())
