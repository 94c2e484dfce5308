"""Chessboard views: reading them as one-size grey images, finding and refining the inner
corners (``cv2.findChessboardCorners`` + ``cv2.cornerSubPix`` with a half-window scaled to the
square size seen in the view; see :mod:`cflab.vision.calibration`), drawing them.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from cflab._validation import as_grey
from cflab.exceptions import CalibrationError

logger = logging.getLogger(__name__)

__all__ = ["ChessboardDetection", "detect_chessboard", "load_images", "subpix_half_window_px",
           "draw_chessboard"]

_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)


def _to_grey(img: np.ndarray, name: str) -> np.ndarray:
    try:
        return as_grey(np.asarray(img), name, convert=True)
    except ValueError as exc:
        raise CalibrationError(str(exc)) from None


def load_images(images: Sequence[str | Path | np.ndarray]) -> tuple[list[np.ndarray], list[str]]:
    """Read images (paths or arrays) as 8-bit grey arrays of one common size.

    Parameters
    ----------
    images : sequence of path or ndarray
        PNG/JPEG files (colour or grey) or arrays (grey, BGR or BGRA; uint8, uint16 or float).

    Returns
    -------
    greys : list of (H, W) uint8 arrays
    names : list of str
        File paths, or ``"image[i]"`` for arrays.

    Raises
    ------
    CalibrationError
        Empty input, unreadable files (all named), or images of different sizes (each size with
        the files that have it).
    """
    if isinstance(images, (str, Path, np.ndarray)):
        raise CalibrationError("images must be a sequence of images or paths "
                               "(wrap a single one in a list)")
    items = list(images)
    if not items:
        raise CalibrationError("no images given")
    greys, names, bad = [], [], []
    for i, item in enumerate(items):
        if isinstance(item, (str, Path)):
            name = str(item)
            p = Path(item)
            img = cv2.imread(name, cv2.IMREAD_UNCHANGED) if p.is_file() else None
            if img is None:
                bad.append(f"{name} ({'not found' if not p.exists() else 'not a readable image'})")
                continue
            greys.append(_to_grey(img, name))
        else:
            name = f"image[{i}]"
            greys.append(_to_grey(item, name))
        names.append(name)
    if bad:
        raise CalibrationError(f"cannot read {len(bad)} image file(s): {', '.join(bad)}")
    sizes: dict[tuple[int, int], list[str]] = {}
    for g, n in zip(greys, names):
        sizes.setdefault((g.shape[1], g.shape[0]), []).append(n)
    if len(sizes) > 1:
        desc = "; ".join(f"{w}x{h}: {', '.join(ns)}" for (w, h), ns in sizes.items())
        raise CalibrationError("images have different sizes (all views must come from one camera "
                               f"mode): {desc}")
    return greys, names


def subpix_half_window_px(corners_px: np.ndarray, pattern_size: tuple[int, int],
                          factor: float = 0.3, max_half_px: int = 11) -> int:
    """cornerSubPix half-window scaled to the square size seen in a view.

    Parameters
    ----------
    corners_px : (N, 2) or (N, 1, 2) array
        Detected inner corners in OpenCV order, px.
    pattern_size : (int, int)
        Inner corners (columns, rows).
    factor : float
        Half-window as a fraction of the smallest adjacent-corner distance ``d_min``.
    max_half_px : int
        Upper limit (11 = the OpenCV tutorial's window).

    Returns
    -------
    int
        ``clip(round(factor · d_min), 2, max_half_px)`` px.
    """
    nx, ny = pattern_size
    g = np.asarray(corners_px, dtype=np.float64).reshape(ny, nx, 2)
    d_min = min(np.linalg.norm(np.diff(g, axis=0), axis=-1).min(),
                np.linalg.norm(np.diff(g, axis=1), axis=-1).min())
    return int(np.clip(round(factor * d_min), 2, max_half_px))


@dataclass(frozen=True, eq=False)
class ChessboardDetection:
    """Chessboard corners found in one view.

    Attributes
    ----------
    found : bool
    corners_px : (N, 2) ndarray or None
        Sub-pixel refined inner corners in OpenCV order, px.
    half_window_px : int
        cornerSubPix half-window used (0 if not found).
    """

    found: bool
    corners_px: np.ndarray | None
    half_window_px: int = 0


def detect_chessboard(image: np.ndarray, pattern_size: tuple[int, int], *,
                      window_factor: float = 0.3,
                      fixed_half_window_px: int | None = None) -> ChessboardDetection:
    """Find and sub-pixel refine the inner corners of a chessboard in one grey image.

    Parameters
    ----------
    image : (H, W) uint8 ndarray
    pattern_size : (int, int)
        Inner corners (columns, rows), e.g. ``(9, 6)``.
    window_factor : float
        See :func:`subpix_half_window_px`.
    fixed_half_window_px : int, optional
        Use this cornerSubPix half-window instead of the scaled one (11 = OpenCV tutorial).

    Returns
    -------
    ChessboardDetection
    """
    grey = _to_grey(image, "image")
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(grey, tuple(pattern_size), flags=flags)
    if not ok or corners is None:
        return ChessboardDetection(False, None, 0)
    half = fixed_half_window_px or subpix_half_window_px(corners, pattern_size, window_factor)
    refined = cv2.cornerSubPix(grey, corners.astype(np.float32), (half, half), (-1, -1),
                               _SUBPIX_CRITERIA)
    return ChessboardDetection(True, refined.reshape(-1, 2).astype(np.float64), int(half))


def draw_chessboard(image: np.ndarray, corners_px: np.ndarray,
                    pattern_size: tuple[int, int]) -> np.ndarray:
    """Colour copy of ``image`` with the detected corners drawn (``cv2.drawChessboardCorners``)."""
    img = np.asarray(image)
    vis = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img.copy()
    cv2.drawChessboardCorners(vis, tuple(pattern_size),
                              np.asarray(corners_px, np.float32).reshape(-1, 1, 2), True)
    return vis
