"""Undistortion of images and points with a camera model or a calibration result."""

from __future__ import annotations

import logging

import cv2
import numpy as np

from cflab.camera import CameraModel

logger = logging.getLogger(__name__)

__all__ = ["camera_model_of", "undistort", "undistort_points"]


def camera_model_of(calibration) -> CameraModel:
    """The :class:`~cflab.camera.CameraModel` of a calibration result (anything with a
    ``camera`` model, e.g. :class:`~cflab.vision.calibration.CameraCalibration`) or a model."""
    if isinstance(calibration, CameraModel):
        return calibration
    model = getattr(calibration, "camera", None)
    if isinstance(model, CameraModel):
        return model
    raise TypeError("calibration must be a CameraCalibration or CameraModel, got "
                    f"{type(calibration).__name__}")


def _km_dist(calibration) -> tuple[np.ndarray, np.ndarray]:
    model = camera_model_of(calibration)
    return model.camera_matrix, model.dist_coeffs


def undistort(image: np.ndarray, calibration) -> np.ndarray:
    """Remove lens distortion from an image, keeping the same camera matrix.

    Parameters
    ----------
    image : ndarray
        Grey or colour image of the calibrated size.
    calibration : CameraCalibration or CameraModel

    Returns
    -------
    ndarray
        The image an ideal pinhole camera with the same ``K`` would see (bilinear resampling).
    """
    k, d = _km_dist(calibration)
    img = np.asarray(image)
    return cv2.undistort(img, k, d, None, k)


def undistort_points(points_px: np.ndarray,
                     calibration) -> np.ndarray:
    """Map distorted pixel coordinates to ideal (undistorted) pixel coordinates.

    Parameters
    ----------
    points_px : (N, 2) array_like
        Pixel coordinates in the raw image, px.
    calibration : CameraCalibration or CameraModel

    Returns
    -------
    (N, 2) ndarray
        Ideal pinhole pixel coordinates under the same camera matrix, px.
    """
    k, d = _km_dist(calibration)
    pts = np.asarray(points_px, dtype=np.float64)
    if pts.ndim == 1 and pts.shape[0] == 2:
        pts = pts[None]
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points_px must have shape (N, 2), got {np.shape(points_px)}")
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    out = cv2.undistortPoints(pts.reshape(-1, 1, 2), k, d, None, None, k, crit)
    return out.reshape(-1, 2)
