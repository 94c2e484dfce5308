"""ArUco check that the camera looks straight at the bending plane (thesis §2.3.2, Fig 2.5).

Markers printed in (or beside, coplanar with) the bending plane are detected with OpenCV's
:class:`cv2.aruco.ArucoDetector` (sub-pixel corner refinement). Each marker's pose comes from
``cv2.solvePnPGeneric`` with ``SOLVEPNP_IPPE_SQUARE`` (the planar-square solver that replaced
``estimatePoseSingleMarkers``); of the two IPPE solutions the one with the lower reprojection
error is kept. A marker's **tilt** is the angle between the optical axis ``(0, 0, 1)`` and the
marker-plane normal (the marker's z axis), in degrees: 0° means the sensor is parallel to the
bending plane. The overall tilt is the angle of the mean of the per-marker normals (all markers
are assumed coplanar), and the check passes when it is within the user's tolerance.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

from cflab._validation import as_grey
from cflab.camera import CameraModel
from cflab.exceptions import MarkerNotFoundError
from cflab.vision.calibration import CameraCalibration
from cflab.vision.undistort import camera_model_of

__all__ = ["MarkerNotFoundError", "aruco_dictionary", "MarkerPose", "ParallelCheck",
           "detect_markers", "check_parallel", "draw_parallel_check", "plot_parallel_checks"]

logger = logging.getLogger(__name__)


def aruco_dictionary(
        dictionary: str | int | cv2.aruco.Dictionary = "DICT_4X4_50") -> cv2.aruco.Dictionary:
    """Return an OpenCV predefined ArUco dictionary.

    Parameters
    ----------
    dictionary : str, int or cv2.aruco.Dictionary
        A name such as ``"DICT_4X4_50"`` / ``"DICT_6X6_250"``, the matching ``cv2.aruco``
        constant, or a dictionary object (returned unchanged).
    """
    if isinstance(dictionary, cv2.aruco.Dictionary):
        return dictionary
    if isinstance(dictionary, str):
        const = getattr(cv2.aruco, dictionary, None)
        if not dictionary.startswith("DICT_") or not isinstance(const, int):
            raise ValueError("dictionary must name a cv2.aruco predefined dictionary "
                             "(e.g. 'DICT_4X4_50'), "
                             f"got {dictionary!r}")
        dictionary = const
    if isinstance(dictionary, bool) or not isinstance(dictionary, (int, np.integer)):
        raise ValueError(f"dictionary must be a name, a cv2.aruco.DICT_* constant or a Dictionary, "
                         f"got {dictionary!r}")
    return cv2.aruco.getPredefinedDictionary(int(dictionary))


def detect_markers(image: np.ndarray, dictionary: str | int = "DICT_4X4_50",
                   refine: bool = True) -> tuple[np.ndarray, list[np.ndarray]]:
    """Detect ArUco markers.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8 ndarray
    dictionary : str or int
        Predefined dictionary (``"DICT_4X4_50"``, ``"DICT_6X6_250"``, or the cv2 constant).
    refine : bool
        Sub-pixel corner refinement (``CORNER_REFINE_SUBPIX``).

    Returns
    -------
    ids : (N,) int ndarray
    corners : list of (4, 2) float64 arrays
        Corners in OpenCV order (top-left, top-right, bottom-right, bottom-left of the
        marker), px.
    """
    params = cv2.aruco.DetectorParameters()
    if refine:
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 4
        params.cornerRefinementMaxIterations = 100
        params.cornerRefinementMinAccuracy = 1e-3
    detector = cv2.aruco.ArucoDetector(aruco_dictionary(dictionary), params)
    corners, ids, _ = detector.detectMarkers(as_grey(np.asarray(image)))
    if ids is None or len(ids) == 0:
        return np.zeros(0, dtype=int), []
    return (np.asarray(ids).reshape(-1).astype(int),
            [np.asarray(c, np.float64).reshape(4, 2) for c in corners])


@dataclass(frozen=True, eq=False)
class MarkerPose:
    """Pose of one detected marker.

    Attributes
    ----------
    marker_id : int
    corners_px : (4, 2) ndarray
        Detected corners, px.
    rvec : (3,) ndarray
        Rodrigues rotation marker → camera.
    tvec_m : (3,) ndarray
        Marker centre in the camera frame, metres.
    tilt_deg : float
        Angle between the optical axis and the marker normal, degrees.
    reprojection_error_px : float
        RMS corner reprojection error of the chosen pose, px.
    """

    marker_id: int
    corners_px: np.ndarray
    rvec: np.ndarray
    tvec_m: np.ndarray
    tilt_deg: float
    reprojection_error_px: float

    @property
    def normal(self) -> np.ndarray:
        """Marker-plane normal (marker z axis) in the camera frame, oriented towards ``+z``."""
        n = cv2.Rodrigues(self.rvec)[0][:, 2]
        return n if n[2] >= 0 else -n


@dataclass(frozen=True, eq=False)
class ParallelCheck:
    """Result of :func:`check_parallel`.

    Attributes
    ----------
    markers : tuple of MarkerPose
    tilt_deg : float
        Overall tilt between the optical axis and the bending-plane normal, degrees.
    tolerance_deg : float
        Pass/fail tolerance, degrees.
    passed : bool
        ``tilt_deg <= tolerance_deg``.
    marker_length_m : float
        Marker side used for the poses, metres.
    """

    markers: tuple
    tilt_deg: float
    tolerance_deg: float
    passed: bool
    marker_length_m: float

    def __post_init__(self) -> None:
        if not self.markers:
            raise ValueError("markers must not be empty")
        if not (math.isfinite(self.tolerance_deg) and self.tolerance_deg >= 0):
            raise ValueError(f"tolerance_deg must be >= 0, got {self.tolerance_deg!r}")

    @property
    def ids(self) -> np.ndarray:
        """Marker ids, (N,) int."""
        return np.array([m.marker_id for m in self.markers], dtype=int)

    @property
    def rvecs(self) -> np.ndarray:
        """Rodrigues vectors, (N, 3)."""
        return np.array([m.rvec for m in self.markers])

    @property
    def tvecs_m(self) -> np.ndarray:
        """Marker centres in the camera frame, (N, 3) metres."""
        return np.array([m.tvec_m for m in self.markers])

    @property
    def tilts_deg(self) -> np.ndarray:
        """Per-marker tilt, (N,) degrees."""
        return np.array([m.tilt_deg for m in self.markers])

    def to_pandas(self):
        """One row per marker: id, tilt_deg, distance_m, reprojection_error_px."""
        import pandas as pd

        return pd.DataFrame({"marker_id": self.ids, "tilt_deg": self.tilts_deg,
                             "distance_m": np.linalg.norm(self.tvecs_m, axis=1),
                             "reprojection_error_px": [m.reprojection_error_px
                                                       for m in self.markers]})

    def summary(self) -> str:
        """One line: overall tilt, tolerance and verdict."""
        verdict = "PASS" if self.passed else "FAIL"
        return (f"{verdict}: camera {self.tilt_deg:.2f} deg from parallel to the marker plane "
                f"(tolerance {self.tolerance_deg:g} deg, {len(self.markers)} marker(s))")


def check_parallel(image: np.ndarray, calibration: CameraCalibration | CameraModel,
                   marker_length_m: float,
                   dictionary: str | int = "DICT_4X4_50", tolerance_deg: float = 1.0,
                   ids: tuple[int, ...] | None = None) -> ParallelCheck:
    """Check that the camera's optical axis is normal to the plane of the ArUco markers.

    Parameters
    ----------
    image : uint8 ndarray
        Raw (distorted) camera image.
    calibration : CameraCalibration or CameraModel
        Intrinsics and distortion of the camera.
    marker_length_m : float
        Side of the printed markers (black border included), metres.
    dictionary : str or int
        Predefined ArUco dictionary.
    tolerance_deg : float
        Largest acceptable tilt, degrees.
    ids : tuple of int, optional
        Only use these marker ids (others, e.g. on other objects, are ignored).

    Returns
    -------
    ParallelCheck

    Raises
    ------
    MarkerNotFoundError
        No marker of ``dictionary`` (restricted to ``ids``) is visible.
    """
    if not (math.isfinite(marker_length_m) and marker_length_m > 0):
        raise ValueError(f"marker_length_m must be > 0, got {marker_length_m!r}")
    if not (math.isfinite(tolerance_deg) and tolerance_deg >= 0):
        raise ValueError(f"tolerance_deg must be >= 0, got {tolerance_deg!r}")
    model = camera_model_of(calibration)
    k, d = model.camera_matrix, model.dist_coeffs
    found_ids, corners = detect_markers(image, dictionary)
    keep = [i for i, mid in enumerate(found_ids) if ids is None or mid in set(ids)]
    if not keep:
        what = f"ids {sorted(ids)} of " if ids is not None else ""
        extra = f" (found other ids {found_ids.tolist()})" if len(found_ids) else ""
        raise MarkerNotFoundError(f"no ArUco marker of {what}{dictionary} found in the image"
                                  f"{extra}; check "
                                  "the dictionary, the lighting and that the markers are in view")
    half = marker_length_m / 2
    obj = np.array([[-half, half, 0], [half, half, 0], [half, -half, 0], [-half, -half, 0]],
                   np.float64)
    poses = []
    for i in keep:
        img_pts = corners[i]
        n_sol, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, img_pts, k, d,
                                                        flags=cv2.SOLVEPNP_IPPE_SQUARE)
        best = int(np.argmin(np.asarray(errs).reshape(-1))) if n_sol > 1 else 0
        rvec = np.asarray(rvecs[best], np.float64).reshape(3)
        tvec = np.asarray(tvecs[best], np.float64).reshape(3)
        rvec, tvec = cv2.solvePnPRefineLM(obj, img_pts, k, d, rvec.copy(), tvec.copy())
        rvec, tvec = rvec.reshape(3), tvec.reshape(3)
        proj = cv2.projectPoints(obj, rvec, tvec, k, d)[0].reshape(4, 2)
        err = float(np.sqrt(np.mean(np.sum((proj - img_pts) ** 2, axis=1))))
        normal = cv2.Rodrigues(rvec)[0][:, 2]
        tilt = math.degrees(math.acos(min(1.0, abs(float(normal[2])))))
        poses.append(MarkerPose(int(found_ids[i]), img_pts, rvec, tvec, tilt, err))
        logger.debug("marker %d: tilt %.3f deg, reprojection %.3f px", found_ids[i], tilt, err)
    normals = np.array([p.normal for p in poses])
    mean_n = normals.mean(axis=0)
    mean_n /= np.linalg.norm(mean_n)
    overall = math.degrees(math.acos(min(1.0, abs(float(mean_n[2])))))
    result = ParallelCheck(tuple(poses), overall, float(tolerance_deg),
                           bool(overall <= tolerance_deg), float(marker_length_m))
    logger.info(result.summary())
    return result


def draw_parallel_check(image: np.ndarray, result: ParallelCheck,
                        calibration: CameraCalibration | CameraModel,
                        axis_length_m: float | None = None) -> np.ndarray:
    """Colour image with the detected markers, their axes (``cv2.drawFrameAxes``) and tilts.

    Parameters
    ----------
    image : uint8 ndarray
    result : ParallelCheck
    calibration : CameraCalibration or CameraModel
    axis_length_m : float, optional
        Length of the drawn axes (default: 0.6 × the marker side), metres.

    Returns
    -------
    (H, W, 3) uint8 ndarray (BGR)
    """
    model = camera_model_of(calibration)
    k, d = model.camera_matrix, model.dist_coeffs
    img = np.asarray(image)
    vis = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img.copy()
    length = axis_length_m or 0.6 * result.marker_length_m
    cv2.aruco.drawDetectedMarkers(vis, [m.corners_px.reshape(1, 4, 2).astype(np.float32)
                                        for m in result.markers],
                                  result.ids.reshape(-1, 1))
    for m in result.markers:
        cv2.drawFrameAxes(vis, k, d, m.rvec, m.tvec_m, length, 2)
        org = tuple(int(v) for v in m.corners_px[3] + (0, 14))
        cv2.putText(vis, f"{m.tilt_deg:.1f} deg", org, cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 0, 255), 1, cv2.LINE_AA)
    return vis


def plot_parallel_checks(images, results, calibration: CameraCalibration | CameraModel,
                         true_tilts_deg=None):
    """Figure (Fig 2.5 style): markers with their axes and tilts, one panel per image.

    Parameters
    ----------
    images : sequence of uint8 ndarray
    results : sequence of ParallelCheck
    calibration : CameraCalibration or CameraModel
    true_tilts_deg : sequence of float, optional
        Known tilts (twin), shown in the titles.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    n = len(images)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for i, ax in enumerate(axes.ravel()):
        ax.axis("off")
        if i >= n:
            continue
        r = results[i]
        vis = draw_parallel_check(images[i], r, calibration)
        ax.imshow(cv2.cvtColor(vis, cv2.COLOR_BGR2RGB))
        t = f"true {true_tilts_deg[i]:.1f} deg, " if true_tilts_deg is not None else ""
        ax.set_title(f"{t}measured {r.tilt_deg:.2f} deg ({'pass' if r.passed else 'fail'})",
                     fontsize=9)
    fig.tight_layout()
    return fig
