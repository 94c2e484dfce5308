"""Planar calibration patterns as piecewise-constant reflectance maps: :class:`PlanarPattern`,
:class:`ChessboardSpec`, :class:`CharucoSpec` (rendered by :mod:`cflab.sim.targets`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from cflab.vision.aruco import aruco_dictionary

__all__ = ['PlanarPattern', 'ChessboardSpec', 'CharucoSpec']


@dataclass(frozen=True, eq=False)
class PlanarPattern:
    """A piecewise-constant planar pattern: a (possibly non-uniform) grid of grey cells.

    Parameters
    ----------
    values : (ny, nx) array_like
        Grey level of each cell (0–255); row ``j`` spans ``edges_y_m[j]..edges_y_m[j+1]``.
    edges_x_m : (nx + 1,) array_like
        Increasing cell boundaries along plane X, metres.
    edges_y_m : (ny + 1,) array_like
        Increasing cell boundaries along plane Y, metres.
    outside_grey : float
        Grey level outside the grid (the backdrop), 0–255.
    """

    values: np.ndarray
    edges_x_m: np.ndarray
    edges_y_m: np.ndarray
    outside_grey: float = 110.0

    def __post_init__(self) -> None:
        vals = np.array(self.values, dtype=np.float64)
        ex = np.array(self.edges_x_m, dtype=np.float64).reshape(-1)
        ey = np.array(self.edges_y_m, dtype=np.float64).reshape(-1)
        if vals.ndim != 2 or vals.size == 0:
            raise ValueError(f"values must be a non-empty 2-D array, got shape {vals.shape}")
        if ex.shape != (vals.shape[1] + 1,) or not np.all(np.diff(ex) > 0):
            raise ValueError(f"edges_x_m must be {vals.shape[1] + 1} increasing boundaries, "
                             f"got {ex.shape}")
        if ey.shape != (vals.shape[0] + 1,) or not np.all(np.diff(ey) > 0):
            raise ValueError(f"edges_y_m must be {vals.shape[0] + 1} increasing boundaries, "
                             f"got {ey.shape}")
        if not math.isfinite(self.outside_grey):
            raise ValueError(f"outside_grey must be finite, got {self.outside_grey!r}")
        padded = np.pad(vals, 1, constant_values=float(self.outside_grey))
        for a in (vals, ex, ey, padded):
            a.setflags(write=False)
        object.__setattr__(self, "values", vals)
        object.__setattr__(self, "edges_x_m", ex)
        object.__setattr__(self, "edges_y_m", ey)
        object.__setattr__(self, "_padded", padded)

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the grid, metres."""
        return (float(self.edges_x_m[0]), float(self.edges_x_m[-1]),
                float(self.edges_y_m[0]), float(self.edges_y_m[-1]))

    def outline_m(self) -> np.ndarray:
        """The four corners of the grid's outer boundary, (4, 2) metres."""
        x0, x1, y0, y1 = self.extent_m
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])

    def sample(self, x_m: np.ndarray, y_m: np.ndarray, half_x_m: np.ndarray,
               half_y_m: np.ndarray) -> np.ndarray:
        """Box-filtered pattern value at plane points.

        Parameters
        ----------
        x_m, y_m : ndarray
            Plane coordinates of the sample centres, metres (NaN → outside grey).
        half_x_m, half_y_m : ndarray
            Half-extent of each sample's footprint along plane X and Y, metres.

        Returns
        -------
        ndarray
            Grey levels (float64), same shape as ``x_m``.
        """
        ix, nx_idx, wx = _axis_weights(x_m, half_x_m, self.edges_x_m)
        iy, ny_idx, wy = _axis_weights(y_m, half_y_m, self.edges_y_m)
        p = self._padded
        return (wx * wy * p[iy, ix] + (1 - wx) * wy * p[iy, nx_idx]
                + wx * (1 - wy) * p[ny_idx, ix] + (1 - wx) * (1 - wy) * p[ny_idx, nx_idx])


def _axis_weights(c: np.ndarray, half: np.ndarray, edges: np.ndarray):
    """Cell index (in the 1-padded grid), neighbour index and own-cell weight along one axis."""
    c = np.where(np.isfinite(c), c, edges[0] - 1e3)
    n = edges.size
    i = np.searchsorted(edges, c, side="right")  # 0 = before the grid, n = after it
    left = edges[np.clip(i - 1, 0, n - 1)]
    right = edges[np.clip(i, 0, n - 1)]
    dl = np.where(i > 0, c - left, np.inf)
    dr = np.where(i < n, right - c, np.inf)
    use_left = dl < dr
    d = np.minimum(dl, dr)
    nb = np.where(use_left, i - 1, i + 1)
    nb = np.clip(nb, 0, n)
    w = np.clip(0.5 + d / np.maximum(2.0 * half, 1e-15), 0.5, 1.0)
    return i, nb, w


@dataclass(frozen=True)
class ChessboardSpec:
    """A printed chessboard calibration target.

    Parameters
    ----------
    pattern_size : (int, int)
        Inner corners ``(columns, rows)`` as OpenCV counts them, e.g. ``(9, 6)``.
    square_size_m : float
        Side of one square, metres.
    margin_m : float
        Width of the white paper margin around the squares, metres.
    black_grey, white_grey : float
        Grey levels of the black squares and of the white squares/margin (0–255).
    """

    pattern_size: tuple[int, int] = (9, 6)
    square_size_m: float = 0.025
    margin_m: float = 0.006
    black_grey: float = 30.0
    white_grey: float = 215.0

    def __post_init__(self) -> None:
        ps = tuple(self.pattern_size)
        if len(ps) != 2 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool)
                                   and v >= 2 for v in ps):
            raise ValueError(f"pattern_size must be two integers >= 2, got {self.pattern_size!r}")
        object.__setattr__(self, "pattern_size", (int(ps[0]), int(ps[1])))
        if not (math.isfinite(self.square_size_m) and self.square_size_m > 0):
            raise ValueError(f"square_size_m must be > 0, got {self.square_size_m!r}")
        if not (math.isfinite(self.margin_m) and self.margin_m >= 0):
            raise ValueError(f"margin_m must be >= 0, got {self.margin_m!r}")
        for name in ("black_grey", "white_grey"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 255):
                raise ValueError(f"{name} must be in [0, 255], got {v!r}")

    def object_points(self) -> np.ndarray:
        """Inner-corner positions ``(i·s, j·s, 0)`` in OpenCV order (row-major), (N, 3) metres."""
        nx, ny = self.pattern_size
        j, i = np.mgrid[0:ny, 0:nx]
        pts = np.stack([i.ravel(), j.ravel(), np.zeros(nx * ny)], axis=-1) * self.square_size_m
        pts[:, 2] = 0.0
        return pts

    @property
    def centre_m(self) -> np.ndarray:
        """Plane coordinates of the centre of the inner-corner grid, metres."""
        nx, ny = self.pattern_size
        return np.array([(nx - 1) / 2, (ny - 1) / 2]) * self.square_size_m

    def pattern(self, outside_grey: float = 110.0) -> PlanarPattern:
        """The board as a :class:`PlanarPattern` (squares, then the white margin)."""
        nx, ny = self.pattern_size
        s = self.square_size_m
        sq = np.indices((ny + 1, nx + 1)).sum(axis=0) % 2  # square (-1, -1) is black
        vals = np.where(sq == 0, self.black_grey, self.white_grey).astype(np.float64)
        ex = np.arange(-1, nx + 1) * s
        ey = np.arange(-1, ny + 1) * s
        if self.margin_m > 0:
            vals = np.pad(vals, 1, constant_values=self.white_grey)
            ex = np.concatenate([[ex[0] - self.margin_m], ex, [ex[-1] + self.margin_m]])
            ey = np.concatenate([[ey[0] - self.margin_m], ey, [ey[-1] + self.margin_m]])
        return PlanarPattern(vals, ex, ey, outside_grey)


@dataclass(frozen=True)
class CharucoSpec:
    """A ChArUco board (chessboard with ArUco markers in the white squares).

    Parameters
    ----------
    squares : (int, int)
        Squares ``(columns, rows)``, e.g. ``(5, 7)``.
    square_size_m, marker_size_m : float
        Square side and marker side, metres.
    dictionary : str
        Predefined ArUco dictionary name.
    cells_per_square : int
        Resolution of the generated board bitmap (cells per square); must make the marker bits
        fall on whole cells (checked).
    """

    squares: tuple[int, int] = (5, 7)
    square_size_m: float = 0.04
    marker_size_m: float = 0.02
    dictionary: str = "DICT_6X6_250"
    cells_per_square: int = 32

    def __post_init__(self) -> None:
        if self.marker_size_m >= self.square_size_m or self.marker_size_m <= 0:
            raise ValueError("marker_size_m must be in (0, square_size_m), "
                             f"got {self.marker_size_m!r}")
        aruco_dictionary(self.dictionary)

    def board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV :class:`cv2.aruco.CharucoBoard`."""
        return cv2.aruco.CharucoBoard(tuple(self.squares), self.square_size_m, self.marker_size_m,
                                      aruco_dictionary(self.dictionary))

    def pattern(self, outside_grey: float = 110.0, black_grey: float = 30.0,
                white_grey: float = 215.0) -> PlanarPattern:
        """The board bitmap as a :class:`PlanarPattern`, plane origin at the board's top-left."""
        nx, ny = self.squares
        c = self.cells_per_square
        img = self.board().generateImage((nx * c, ny * c), marginSize=0, borderBits=1)
        vals = black_grey + (white_grey - black_grey) * (img.astype(np.float64) / 255.0)
        cell = self.square_size_m / c
        ex = np.arange(nx * c + 1) * cell
        ey = np.arange(ny * c + 1) * cell
        return PlanarPattern(vals, ex, ey, outside_grey)

