"""Chessboard camera calibration (OpenCV) and its result, saved as JSON.

Views and corners: :mod:`cflab.vision.chessboard`; undistortion: :mod:`cflab.vision.undistort`.

The thesis calibrated its Logitech C920 with a chessboard and OpenCV (``findChessboardCorners``,
``calibrateCamera``; §2.3.2). :func:`calibrate_chessboard` does the same on real photographs or
on digital-twin views (:mod:`cflab.sim.targets`):

1. every image is read (file path or array; colour is converted to grey) and all must share one
   size;
2. ``cv2.findChessboardCorners`` (adaptive threshold + normalisation) finds the inner corners;
   a view where the pattern is not found is rejected with that reason;
3. corners are refined with ``cv2.cornerSubPix`` using a half-window **scaled to the square
   size seen in that view**: ``clip(round(0.3 · d_min), 2, 11)`` px, where ``d_min`` is the
   smallest distance between adjacent detected corners. The fixed 11 × 11 half-window of the
   OpenCV tutorial (a 23 × 23 px window) reaches past the outer squares into the board's
   margin on small boards: on OpenCV's ``left02.jpg`` it pulls bottom-row corners by up to
   6.6 px (per-view error 1.22 px, overall RMS 0.41 px); the scaled window gives 0.18 px;
4. ``cv2.calibrateCameraExtended`` (5-coefficient Brown–Conrady model) gives the intrinsics
   and per-view RMS reprojection errors;
5. outlier rule: a view whose per-view RMS exceeds both ``outlier_factor`` × the median
   per-view RMS and ``outlier_min_px`` is rejected (reason recorded) and the calibration is
   repeated once on the remaining views, if at least ``min_views`` remain.

Fewer than ``min_views`` usable views, mixed image sizes and unreadable files raise
:class:`CalibrationError` naming the files.
"""

from __future__ import annotations

import json
import logging
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from cflab.camera import CameraModel
from cflab.exceptions import CalibrationError, CflabWarning
from cflab.vision.chessboard import detect_chessboard, load_images

__all__ = ["CalibrationError", "CameraCalibration", "calibrate_chessboard"]

logger = logging.getLogger(__name__)

_FORMAT = "cflab.camera_calibration"
_FORMAT_VERSION = 1


# --------------------------------------------------------------------------------------------
# image input


# --------------------------------------------------------------------------------------------
# detection


# --------------------------------------------------------------------------------------------
# result


def _as_matrix(value, shape, name) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric with shape {shape}, got {value!r}") from exc
    if arr.size == int(np.prod(shape)):
        arr = arr.reshape(shape)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite with shape {shape}, got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """Result of a chessboard calibration: the camera model and the calibration's quality.

    Build one from OpenCV's outputs with :meth:`from_opencv`; ``camera_matrix``,
    ``dist_coeffs`` and ``image_size_px`` are read from :attr:`camera`.

    Parameters
    ----------
    camera : CameraModel
        The calibrated intrinsics and distortion (:class:`cflab.camera.CameraModel`).
    rms_error_px : float
        Overall RMS reprojection error of the used views, px.
    per_view_errors_px : (M,) array_like
        RMS reprojection error of each used view, px.
    used_views : tuple of str
        Names (file paths or ``image[i]``) of the views in the final calibration.
    rejected_views : tuple of (str, str)
        ``(name, reason)`` of each view left out.
    pattern_size : (int, int)
        Chessboard inner corners (columns, rows).
    square_size_m : float
        Square side, metres.
    rvecs, tvecs : (M, 3) array_like, optional
        Board pose of each used view (Rodrigues vector; translation in metres).
    image_points_px : tuple of (N, 2) arrays, optional
        Refined corners of each used view, px (not saved to JSON).
    """

    camera: CameraModel
    rms_error_px: float
    per_view_errors_px: np.ndarray = field(default_factory=lambda: np.zeros(0))
    used_views: tuple = ()
    rejected_views: tuple = ()
    pattern_size: tuple[int, int] = (9, 6)
    square_size_m: float = 0.025
    rvecs: np.ndarray | None = None
    tvecs: np.ndarray | None = None
    image_points_px: tuple | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.camera, CameraModel):
            raise ValueError(f"camera must be a CameraModel, got {type(self.camera).__name__}")
        if not (isinstance(self.rms_error_px, (int, float, np.floating))
                and math.isfinite(self.rms_error_px) and self.rms_error_px >= 0):
            raise ValueError("rms_error_px must be a finite number >= 0, "
                             f"got {self.rms_error_px!r}")
        object.__setattr__(self, "rms_error_px", float(self.rms_error_px))
        pv = np.array(self.per_view_errors_px, dtype=np.float64).reshape(-1)
        pv.setflags(write=False)
        object.__setattr__(self, "per_view_errors_px", pv)
        used = tuple(str(v) for v in self.used_views)
        if used and len(used) != pv.size:
            raise ValueError(f"used_views has {len(used)} names but per_view_errors_px has "
                             f"{pv.size} values")
        object.__setattr__(self, "used_views", used)
        try:
            rej = tuple((str(n), str(r)) for n, r in self.rejected_views)
        except (TypeError, ValueError) as exc:
            raise ValueError("rejected_views must be (name, reason) pairs, "
                             f"got {self.rejected_views!r}") from exc
        object.__setattr__(self, "rejected_views", rej)
        ps = tuple(int(v) for v in self.pattern_size)
        if len(ps) != 2 or min(ps) < 2:
            raise ValueError(f"pattern_size must be two integers >= 2, got {self.pattern_size!r}")
        object.__setattr__(self, "pattern_size", ps)
        if not (math.isfinite(self.square_size_m) and self.square_size_m > 0):
            raise ValueError(f"square_size_m must be > 0, got {self.square_size_m!r}")
        object.__setattr__(self, "square_size_m", float(self.square_size_m))
        for name in ("rvecs", "tvecs"):
            val = getattr(self, name)
            if val is not None:
                arr = np.array(val, dtype=np.float64).reshape(-1, 3)
                arr.setflags(write=False)
                object.__setattr__(self, name, arr)

    @classmethod
    def from_opencv(cls, camera_matrix, dist_coeffs, image_size_px, rms_error_px: float,
                    **results) -> CameraCalibration:
        """Build from OpenCV's ``K`` (3×3, zero skew), distortion (5,) and ``(width, height)``;
        ``results`` are the other fields (``per_view_errors_px``, ``used_views``, ...)."""
        k = _as_matrix(camera_matrix, (3, 3), "camera_matrix")
        if not (k[0, 0] > 0 and k[1, 1] > 0 and np.allclose(k[2], [0, 0, 1]) and k[1, 0] == 0
                and k[0, 1] == 0):
            raise ValueError("camera_matrix must be [[fx,0,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0,"
                             f" got {k.tolist()}")
        d = _as_matrix(dist_coeffs, (5,), "dist_coeffs")
        try:
            w, h = (int(v) for v in image_size_px)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"image_size_px must be (width, height), got {image_size_px!r}") \
                from exc
        if w <= 0 or h <= 0:
            raise ValueError(f"image_size_px must be positive, got {image_size_px!r}")
        camera = CameraModel(fx_px=float(k[0, 0]), fy_px=float(k[1, 1]), cx_px=float(k[0, 2]),
                             cy_px=float(k[1, 2]), dist=tuple(float(c) for c in d), width_px=w,
                             height_px=h)
        return cls(camera, rms_error_px, **results)

    # ------------------------------------------------------------------ accessors
    @property
    def camera_matrix(self) -> np.ndarray:
        """Intrinsic matrix ``K`` (px), read-only."""
        k = self.camera.camera_matrix
        k.setflags(write=False)
        return k

    @property
    def dist_coeffs(self) -> np.ndarray:
        """Distortion ``(k1, k2, p1, p2, k3)``, read-only."""
        d = self.camera.dist_coeffs
        d.setflags(write=False)
        return d

    @property
    def image_size_px(self) -> tuple[int, int]:
        """``(width, height)`` px."""
        return self.camera.image_size

    @property
    def fx_px(self) -> float:
        """Focal length along u, px."""
        return self.camera.fx_px

    @property
    def fy_px(self) -> float:
        """Focal length along v, px."""
        return self.camera.fy_px

    @property
    def cx_px(self) -> float:
        """Principal point u, px."""
        return self.camera.cx_px

    @property
    def cy_px(self) -> float:
        """Principal point v, px."""
        return self.camera.cy_px

    @property
    def n_views(self) -> int:
        """Number of views in the final calibration."""
        return int(self.per_view_errors_px.size)

    def to_camera_model(self) -> CameraModel:
        """The calibrated :class:`cflab.camera.CameraModel` (same as :attr:`camera`)."""
        return self.camera

    def summary(self) -> dict:
        """Headline numbers: fx, fy, cx, cy (px), k1, k2, p1, p2, k3, RMS (px), views."""
        k1, k2, p1, p2, k3 = (float(c) for c in self.dist_coeffs)
        return {"fx_px": self.fx_px, "fy_px": self.fy_px, "cx_px": self.cx_px, "cy_px": self.cy_px,
                "k1": k1, "k2": k2, "p1": p1, "p2": p2, "k3": k3, "rms_error_px": self.rms_error_px,
                "n_views": self.n_views, "n_rejected": len(self.rejected_views)}

    def to_pandas(self):
        """Per-view table: ``view``, ``used``, ``rms_error_px`` (NaN if rejected), ``reason``."""
        import pandas as pd

        rows = [{"view": n, "used": True, "rms_error_px": float(e), "reason": ""}
                for n, e in zip(self.used_views, self.per_view_errors_px)]
        rows += [{"view": n, "used": False, "rms_error_px": float("nan"), "reason": r}
                 for n, r in self.rejected_views]
        return pd.DataFrame(rows, columns=["view", "used", "rms_error_px", "reason"])

    def plot(self, ax=None):
        """Bar chart of the per-view RMS reprojection errors (px); returns the axes."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(6, 3))
        names = [Path(n).stem for n in self.used_views] or [str(i) for i in range(self.n_views)]
        ax.bar(range(self.n_views), self.per_view_errors_px, color="C0")
        ax.axhline(self.rms_error_px, color="C3", lw=1,
                   label=f"overall RMS {self.rms_error_px:.3f} px")
        ax.set_xticks(range(self.n_views), names, rotation=90, fontsize=7)
        ax.set_ylabel("RMS reprojection error (px)")
        ax.legend(fontsize=8)
        return ax

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        """JSON-ready dict (image points are not included)."""
        d = {
            "format": _FORMAT, "version": _FORMAT_VERSION,
            "camera_matrix": self.camera_matrix.tolist(),
            "dist_coeffs": self.dist_coeffs.tolist(),
            "image_size_px": list(self.image_size_px),
            "rms_error_px": self.rms_error_px,
            "per_view_errors_px": self.per_view_errors_px.tolist(),
            "used_views": list(self.used_views),
            "rejected_views": [list(r) for r in self.rejected_views],
            "pattern_size": list(self.pattern_size),
            "square_size_m": self.square_size_m,
        }
        if self.rvecs is not None:
            d["rvecs"] = self.rvecs.tolist()
        if self.tvecs is not None:
            d["tvecs"] = self.tvecs.tolist()
        return d

    def save(self, path: str | Path) -> Path:
        """Write the calibration as JSON and return the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")
        logger.info("saved camera calibration %s", path)
        return path

    @classmethod
    def from_dict(cls, data: dict, source: str = "calibration") -> CameraCalibration:
        """Build from :meth:`to_dict` output; errors name ``source`` and the field."""
        if not isinstance(data, dict):
            raise ValueError(f"{source}: expected a JSON object, got {type(data).__name__}")
        if data.get("format", _FORMAT) != _FORMAT:
            raise ValueError(f"{source}: field 'format' must be {_FORMAT!r}, "
                             f"got {data.get('format')!r}")
        required = ("camera_matrix", "dist_coeffs", "image_size_px", "rms_error_px")
        missing = [k for k in required if k not in data]
        if missing:
            raise ValueError(f"{source}: missing field(s) {missing}")
        known = set(required) | {"format", "version", "per_view_errors_px", "used_views",
                                 "rejected_views", "pattern_size", "square_size_m", "rvecs",
                                 "tvecs"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{source}: unknown field(s) {unknown}")
        kwargs = {k: data[k] for k in known - {"format", "version"} if k in data}
        if "rms_error_px" in kwargs and (isinstance(kwargs["rms_error_px"], bool)
                                         or not isinstance(kwargs["rms_error_px"], (int, float))):
            raise ValueError(f"{source}: rms_error_px must be a number, "
                             f"got {kwargs['rms_error_px']!r}")
        try:
            return cls.from_opencv(**kwargs)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{source}: {exc}") from None

    @classmethod
    def load(cls, path: str | Path) -> CameraCalibration:
        """Read a calibration saved by :meth:`save`; errors name the file and the field."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ValueError(f"{path}: cannot read calibration file ({exc.strerror})") from None
        except UnicodeDecodeError as exc:
            raise ValueError(f"{path}: not a UTF-8 JSON file ({exc})") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON: {exc}") from None
        return cls.from_dict(data, str(path))


# --------------------------------------------------------------------------------------------
# calibration


def _calibrate(obj: np.ndarray, pts: list[np.ndarray], size: tuple[int, int], flags: int):
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    try:
        out = cv2.calibrateCameraExtended([obj] * len(pts),
                                          [p.astype(np.float32).reshape(-1, 1, 2) for p in pts],
                                          size, None, None, flags=flags, criteria=criteria)
    except cv2.error as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else repr(exc)
        raise CalibrationError(f"OpenCV calibrateCamera failed on {len(pts)} view(s) "
                               f"(flags={flags}): {msg}") from None
    rms, k, d, rvecs, tvecs, _, _, per_view = out
    return (float(rms), k, np.asarray(d).reshape(-1)[:5], rvecs, tvecs,
            np.asarray(per_view).reshape(-1))


#: ``calibrateCamera`` flags :func:`calibrate_chessboard` accepts: those that keep the
#: 5-coefficient Brown–Conrady model of :class:`~cflab.camera.CameraModel` and need no
#: initial guess (``CALIB_RATIONAL_MODEL`` and the like would be silently truncated).
CALIBRATION_FLAGS = {name: getattr(cv2, name) for name in (
    "CALIB_FIX_ASPECT_RATIO", "CALIB_FIX_PRINCIPAL_POINT", "CALIB_ZERO_TANGENT_DIST",
    "CALIB_FIX_K1", "CALIB_FIX_K2", "CALIB_FIX_K3", "CALIB_FIX_TANGENT_DIST", "CALIB_USE_LU",
    "CALIB_USE_QR") if hasattr(cv2, name)}
#: Two views whose corners all agree within this many pixels are the same view.
DUPLICATE_VIEW_PX = 1e-3


def _check_flags(flags) -> int:
    if isinstance(flags, bool) or not isinstance(flags, (int, np.integer)) or flags < 0:
        raise CalibrationError(f"flags must be an integer >= 0 made of "
                               f"{sorted(CALIBRATION_FLAGS)}, got {flags!r}")
    allowed = 0
    for v in CALIBRATION_FLAGS.values():
        allowed |= v
    extra = int(flags) & ~allowed
    if extra:
        names = [n for n in dir(cv2) if n.startswith("CALIB_") and not n.startswith("CALIB_CB_")
                 and isinstance(getattr(cv2, n), int) and getattr(cv2, n) & extra]
        raise CalibrationError(f"flags={flags}: bit(s) {extra:#x} ({', '.join(names) or '?'}) "
                               f"are not supported; allowed: {sorted(CALIBRATION_FLAGS)}")
    return int(flags)


def calibrate_chessboard(images: Sequence[str | Path | np.ndarray],
                         pattern_size: tuple[int, int] = (9, 6),
                         square_size_m: float = 0.025, *, min_views: int = 3,
                         window_factor: float = 0.3,
                         fixed_half_window_px: int | None = None, reject_outliers: bool = True,
                         outlier_factor: float = 3.0, outlier_min_px: float = 0.5,
                         flags: int = 0) -> CameraCalibration:
    """Calibrate a camera from chessboard views.

    Parameters
    ----------
    images : sequence of path or ndarray
        Views of the board: PNG/JPEG paths or arrays, colour or grey, all the same size.
    pattern_size : (int, int)
        Inner corners (columns, rows), e.g. ``(9, 6)``.
    square_size_m : float
        Square side, metres (only scales the extrinsics).
    min_views : int
        Minimum number of usable views (>= 2; default 3).
    window_factor : float
        cornerSubPix half-window as a fraction of the square size in px (see
        :func:`subpix_half_window_px`).
    fixed_half_window_px : int, optional
        Fixed cornerSubPix half-window instead (11 reproduces the OpenCV tutorial).
    reject_outliers : bool
        Apply the outlier rule (see module docstring) once.
    outlier_factor, outlier_min_px : float
        A view is an outlier if its RMS > ``outlier_factor`` × median and > ``outlier_min_px`` px.
    flags : int
        Extra ``cv2.CALIB_*`` flags for ``calibrateCamera`` (those of
        :data:`CALIBRATION_FLAGS`; others raise :class:`CalibrationError`).

    Returns
    -------
    CameraCalibration

    Raises
    ------
    CalibrationError
        Unreadable files, mixed sizes, unsupported ``flags``, OpenCV refusing the views, or
        fewer than ``min_views`` distinct views with the pattern (the message lists the files
        and why each was rejected). A view whose corners repeat an earlier view's (the same
        image passed twice) is dropped with a warning and listed in ``rejected_views``.

    Examples
    --------
    Calibrate from twin-rendered views of the 9 × 6 board (the twin's camera is the thesis's
    C920, so the result recovers it by construction of the renderer):

    >>> from cflab.sim.targets import render_chessboard_views
    >>> from cflab.vision.calibration import calibrate_chessboard
    >>> views, _ = render_chessboard_views(n_views=12, seed=0)
    >>> cal = calibrate_chessboard(views, (9, 6), 0.025)
    >>> cal.n_views, abs(cal.fx_px - 645.0) < 5.0, cal.rms_error_px < 0.5
    (12, True, True)
    """
    if not (math.isfinite(square_size_m) and square_size_m > 0):
        raise ValueError(f"square_size_m must be > 0, got {square_size_m!r}")
    ps = tuple(int(v) for v in pattern_size)
    if len(ps) != 2 or min(ps) < 2:
        raise ValueError(f"pattern_size must be two integers >= 2, got {pattern_size!r}")
    if min_views < 2:
        raise ValueError(f"min_views must be >= 2, got {min_views!r}")
    flags = _check_flags(flags)
    greys, names = load_images(images)
    size = (greys[0].shape[1], greys[0].shape[0])
    nx, ny = ps
    obj = np.zeros((nx * ny, 3), np.float32)
    obj[:, :2] = np.mgrid[0:nx, 0:ny].T.reshape(-1, 2) * square_size_m

    used_names, used_pts, rejected = [], [], []
    for g, n in zip(greys, names):
        det = detect_chessboard(g, ps, window_factor=window_factor,
                                fixed_half_window_px=fixed_half_window_px)
        dup = next((u for u, q in zip(used_names, used_pts) if det.found
                    and np.max(np.abs(q - det.corners_px)) <= DUPLICATE_VIEW_PX), None)
        if dup is not None:
            rejected.append((n, f"duplicate of {dup} (identical corners)"))
            logger.warning("%s: the same view as %s (identical corners); dropped", n, dup)
            warnings.warn(CflabWarning(f"calibrate_chessboard: {n} is the same view as {dup} "
                                       "(identical corners); dropped"), stacklevel=2)
        elif det.found:
            used_names.append(n)
            used_pts.append(det.corners_px)
            logger.debug("%s: %d corners, subpix half-window %d px", n, len(det.corners_px),
                         det.half_window_px)
        else:
            rejected.append((n, f"{nx}x{ny} chessboard not found"))
            logger.info("%s: chessboard %dx%d not found", n, nx, ny)

    def too_few(msg: str) -> CalibrationError:
        rej = "; ".join(f"{n}: {r}" for n, r in rejected) or "none"
        return CalibrationError(f"{msg}: {len(used_names)} usable view(s) "
                                f"({', '.join(used_names) or 'none'}), "
                                f"need at least {min_views}. Rejected: {rej}")

    if not used_names:
        raise too_few(f"no {nx}x{ny} chessboard found in any of {len(names)} image(s)")
    if len(used_names) < min_views:
        raise too_few("too few views for calibration (duplicates count once)")

    rms, k, d, rvecs, tvecs, per_view = _calibrate(obj, used_pts, size, flags)
    logger.info("calibration on %d views: RMS %.4f px", len(used_names), rms)
    if reject_outliers:
        med = float(np.median(per_view))
        bad = [i for i, e in enumerate(per_view) if e > outlier_factor * med and e > outlier_min_px]
        if bad and len(used_names) - len(bad) >= min_views:
            for i in bad:
                rejected.append((used_names[i], f"outlier: per-view RMS {per_view[i]:.3f} px > "
                                 f"{outlier_factor:g} x median {med:.3f} px"))
                logger.info("rejecting outlier view %s (%.3f px)", used_names[i], per_view[i])
            keep = [i for i in range(len(used_names)) if i not in bad]
            used_names = [used_names[i] for i in keep]
            used_pts = [used_pts[i] for i in keep]
            rms, k, d, rvecs, tvecs, per_view = _calibrate(obj, used_pts, size, flags)
            logger.info("recalibrated on %d views: RMS %.4f px", len(used_names), rms)
    return CameraCalibration.from_opencv(
        k, d, size, rms,
        per_view_errors_px=per_view, used_views=tuple(used_names), rejected_views=tuple(rejected),
        pattern_size=ps, square_size_m=square_size_m,
        rvecs=np.array([np.ravel(r) for r in rvecs]), tvecs=np.array([np.ravel(t) for t in tvecs]),
        image_points_px=tuple(used_pts),
    )


# --------------------------------------------------------------------------------------------
# undistortion


# --------------------------------------------------------------------------------------------
# figures


