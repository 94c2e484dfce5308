"""Digital-twin views of calibration targets: chessboards, ChArUco boards and ArUco markers.

Every view is rendered by ray-casting: each camera pixel centre is cast through the lens
distortion model onto the target plane (:func:`cflab.camera.plane_coordinates`), and the
planar pattern is evaluated at the plane coordinates it hits. Nothing is pasted as a warped
texture, so straight board edges come out curved exactly as the lens bends them, and a
calibration recovers the camera's distortion.

Anti-aliasing: each pixel is split into ``supersample × supersample`` sub-pixels. Their plane
coordinates come from the pixel-centre hit and the local Jacobian ``d(X, Y)/d(u, v)`` (central
differences of the ray-cast grid; the second-order term over a third of a pixel is below
1e-4 px for the C920). Each sub-pixel is then box-filtered analytically: a pattern is a
piecewise-constant grid of cells (chessboard squares, marker bits, the white margin), and
the fraction of a sub-pixel's footprint falling in each neighbouring cell is the 1-D ramp
``clip(0.5 + d / w, 0, 1)`` along each plane axis (``d`` the distance to the nearest cell
boundary, ``w`` the footprint extent along that axis). The image is then scaled by a
vignetting gain and Gaussian noise from the caller's generator is added.

Pattern coordinates follow OpenCV: the chessboard's inner corner ``(i, j)`` sits at plane
point ``(i·s, j·s)`` (``s`` the square size), i.e. the object points of
:func:`cv2.calibrateCamera`; boards are posed with plane ``Y`` pointing down in the image when
untilted. Marker scenes use the bending-plane convention of :class:`PlanePose.facing_camera`
(``Y`` up) and flip the marker bitmaps accordingly, so markers are never mirrored.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from cflab.camera import CameraModel, PlanePose, plane_coordinates
from cflab.sim.patterns import CharucoSpec, ChessboardSpec, PlanarPattern
from cflab.vision.aruco import aruco_dictionary

__all__ = [
    "PlanarPattern",
    "ChessboardSpec",
    "CharucoSpec",
    "MarkerScene",
    "render_pattern",
    "render_chessboard_views",
    "random_board_poses",
    "render_marker_scene",
]

logger = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------
# planar patterns


# --------------------------------------------------------------------------------------------
# rendering


def _jacobian(coords: np.ndarray) -> tuple[np.ndarray, ...]:
    x, y = coords[..., 0], coords[..., 1]
    dxdv, dxdu = np.gradient(x)
    dydv, dydu = np.gradient(y)
    return dxdu, dxdv, dydu, dydv


def render_pattern(camera: CameraModel, pose: PlanePose, pattern: PlanarPattern,
                   rng: np.random.Generator | None = None, *, noise_std: float = 2.0,
                   vignetting: float = 0.1, supersample: int = 3,
                   blur_sigma_px: float = 0.0) -> np.ndarray:
    """Ray-cast a planar pattern through the camera (with distortion) into an 8-bit image.

    Parameters
    ----------
    camera : CameraModel
        Camera intrinsics and distortion.
    pose : PlanePose
        Pose of the pattern plane in the camera frame.
    pattern : PlanarPattern
        What is printed on the plane.
    rng : numpy.random.Generator, optional
        Source of the sensor noise (required when ``noise_std > 0``).
    noise_std : float
        Gaussian sensor noise, grey levels.
    vignetting : float
        Fractional brightness loss at the image corners (quadratic in radius).
    supersample : int
        Sub-pixels per pixel along each axis (each is box-filtered analytically as well).
    blur_sigma_px : float
        Optional Gaussian optical blur, px (0 = none).

    Returns
    -------
    (H, W) ndarray of uint8
    """
    if not isinstance(supersample, (int, np.integer)) or supersample < 1:
        raise ValueError(f"supersample must be a positive integer, got {supersample!r}")
    if not (math.isfinite(noise_std) and noise_std >= 0):
        raise ValueError(f"noise_std must be >= 0, got {noise_std!r}")
    if noise_std > 0 and rng is None:
        raise ValueError("rng is required when noise_std > 0 (pass numpy.random.default_rng(seed))")
    coords = plane_coordinates(camera, pose)
    dxdu, dxdv, dydu, dydv = _jacobian(coords)
    # NaN gradients next to invalid pixels: those pixels see the backdrop anyway.
    for a in (dxdu, dxdv, dydu, dydv):
        np.nan_to_num(a, copy=False, nan=0.0)
    n = int(supersample)
    half_x = 0.5 / n * (np.abs(dxdu) + np.abs(dxdv))
    half_y = 0.5 / n * (np.abs(dydu) + np.abs(dydv))
    x0, y0 = coords[..., 0], coords[..., 1]
    # Only pixels whose footprint can touch the pattern grid are evaluated; the rest see the
    # backdrop.
    xmin, xmax, ymin, ymax = pattern.extent_m
    reach_x, reach_y = 4.0 * n * half_x, 4.0 * n * half_y
    roi = ((x0 >= xmin - reach_x) & (x0 <= xmax + reach_x)
           & (y0 >= ymin - reach_y) & (y0 <= ymax + reach_y))
    img = np.full(x0.shape, float(pattern.outside_grey))
    if roi.any():
        xs, ys, hx, hy = x0[roi], y0[roi], half_x[roi], half_y[roi]
        jxu, jxv, jyu, jyv = dxdu[roi], dxdv[roi], dydu[roi], dydv[roi]
        acc = np.zeros(xs.shape, dtype=np.float64)
        offs = (np.arange(n) + 0.5) / n - 0.5
        for b in offs:
            for a in offs:
                acc += pattern.sample(xs + a * jxu + b * jxv, ys + a * jyu + b * jyv, hx, hy)
        img[roi] = acc / (n * n)
    if blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=float(blur_sigma_px))
    if vignetting:
        h, w = img.shape
        u, v = np.meshgrid(np.arange(w), np.arange(h))
        r2 = ((u - camera.cx_px) / (w / 2)) ** 2 + ((v - camera.cy_px) / (h / 2)) ** 2
        img = img * (1.0 - vignetting * r2 / r2.max())
    if noise_std > 0:
        img = img + rng.normal(0.0, noise_std, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _rotation(tilt_x_deg: float, tilt_y_deg: float, roll_deg: float) -> np.ndarray:
    ax, ay, az = (math.radians(t) for t in (tilt_x_deg, tilt_y_deg, roll_deg))
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    return rx @ ry @ rz


def _board_pose(camera: CameraModel, centre_m: np.ndarray, distance_m: float,
                centre_px: tuple[float, float], tilt_x_deg: float, tilt_y_deg: float,
                roll_deg: float) -> PlanePose:
    rot = _rotation(tilt_x_deg, tilt_y_deg, roll_deg)
    ray = np.array([(centre_px[0] - camera.cx_px) / camera.fx_px,
                    (centre_px[1] - camera.cy_px) / camera.fy_px, 1.0])
    origin = distance_m * ray - rot[:, :2] @ centre_m
    return PlanePose(rotation=rot, origin_m=origin)


def random_board_poses(camera: CameraModel, board: ChessboardSpec | CharucoSpec, n_views: int,
                       rng: np.random.Generator, *, max_tilt_deg: float = 40.0,
                       distance_range_m: tuple[float, float] = (0.3, 0.75),
                       max_roll_deg: float = 20.0, border_px: float = 3.0,
                       max_tries: int = 20000) -> list[PlanePose]:
    """Varied poses in which the whole board (with its margin) is visible.

    Each pose draws a distance (uniform in ``distance_range_m``), tilts about the plane X and Y
    axes (uniform in ±``max_tilt_deg``, at least one of them above a third of it so that no
    view is fronto-parallel), an in-plane roll (±``max_roll_deg``) and the pixel where the
    board centre appears: view ``k`` aims at the ``k mod 9``-th of the 4 image corners, 4 edge
    midpoints and the centre (jittered), and the board is slid from the principal point
    towards it as far as its outline stays ``border_px`` inside the image, so that the corners
    cover the image borders where the distortion is strongest. Poses not visible even at the
    principal point are redrawn.

    Parameters
    ----------
    camera : CameraModel
    board : ChessboardSpec or CharucoSpec
    n_views : int
        Number of poses.
    rng : numpy.random.Generator
        Seeded generator (``numpy.random.default_rng(seed)``); the poses depend only on it.
    max_tilt_deg, max_roll_deg : float
        Angle limits, degrees.
    distance_range_m : (float, float)
        Range of the board-centre depth, metres.
    border_px : float
        Minimum distance of the board outline from the image border, px.
    max_tries : int
        Give up (ValueError) after this many rejected draws.

    Returns
    -------
    list of PlanePose
    """
    if n_views < 1:
        raise ValueError(f"n_views must be >= 1, got {n_views!r}")
    lo, hi = distance_range_m
    if not (0 < lo <= hi):
        raise ValueError(f"distance_range_m must be 0 < min <= max, got {distance_range_m!r}")
    pattern = board.pattern()
    centre = (board.centre_m if isinstance(board, ChessboardSpec)
              else np.array(pattern.extent_m)[[1, 3]] / 2)
    outline = pattern.outline_m()
    # Densify the outline so that distortion bulges between its corners are caught as well.
    t = np.linspace(0, 1, 9)[:-1, None]
    dense = np.concatenate([outline[k] + t * (outline[(k + 1) % 4] - outline[k]) for k in range(4)])
    w, h = camera.width_px, camera.height_px

    def visible(pose: PlanePose) -> bool:
        pts = pose.to_camera(dense)
        if np.any(pts[:, 2] <= 0.05):
            return False
        uv = camera.project(pts)
        return bool(np.all(np.isfinite(uv))
                    and uv[:, 0].min() >= border_px and uv[:, 0].max() <= w - 1 - border_px
                    and uv[:, 1].min() >= border_px and uv[:, 1].max() <= h - 1 - border_px)

    # Placement targets cycle through the 4 image corners, the 4 edge midpoints and the centre:
    # the board is slid from the image centre towards the target as far as it stays visible.
    targets = [(0, 0), (1, 1), (1, 0), (0, 1), (0.5, 0), (0.5, 1), (0, 0.5), (1, 0.5), (0.5, 0.5)]
    poses: list[PlanePose] = []
    tries = 0
    while len(poses) < n_views:
        tries += 1
        if tries > max_tries:
            raise ValueError(f"random_board_poses: only {len(poses)} of {n_views} visible poses "
                             f"after {max_tries} draws; reduce the board or widen "
                             "distance_range_m")
        d = rng.uniform(lo, hi)
        tx, ty = rng.uniform(-max_tilt_deg, max_tilt_deg, 2)
        if max(abs(tx), abs(ty)) < max_tilt_deg / 3:
            continue
        roll = rng.uniform(-max_roll_deg, max_roll_deg)
        tu, tv = targets[len(poses) % len(targets)]
        target = np.array([tu * (w - 1), tv * (h - 1)]) + rng.normal(0.0, 0.05, 2) * (w, h)
        mid = np.array([camera.cx_px, camera.cy_px])
        if not visible(_board_pose(camera, centre, d, tuple(mid), tx, ty, roll)):
            continue
        lo_f, hi_f = 0.0, 1.0  # bisection on the fraction of the way to the target
        if visible(_board_pose(camera, centre, d, tuple(mid + (target - mid)), tx, ty, roll)):
            lo_f = 1.0
        else:
            for _ in range(12):
                f = 0.5 * (lo_f + hi_f)
                if visible(_board_pose(camera, centre, d, tuple(mid + f * (target - mid)),
                                       tx, ty, roll)):
                    lo_f = f
                else:
                    hi_f = f
        c_px = mid + lo_f * (target - mid)
        poses.append(_board_pose(camera, centre, d, tuple(c_px), tx, ty, roll))
    logger.debug("random_board_poses: %d poses from %d draws", n_views, tries)
    return poses


def render_chessboard_views(camera: CameraModel | None = None, board: ChessboardSpec | None = None,
                            n_views: int = 20, seed: int = 0, *, noise_std: float = 2.0,
                            supersample: int = 3,
                            **pose_kwargs) -> tuple[list[np.ndarray], list[PlanePose]]:
    """Render ``n_views`` chessboard views in random visible poses (seeded).

    Parameters
    ----------
    camera : CameraModel, optional
        Default: the thesis C920.
    board : ChessboardSpec, optional
        Default: 9 × 6 inner corners, 25 mm squares.
    n_views : int
        Number of views.
    seed : int
        Seed of ``numpy.random.default_rng`` for poses and noise.
    noise_std : float
        Sensor noise, grey levels.
    supersample : int
        Sub-pixels per axis.
    **pose_kwargs
        Passed to :func:`random_board_poses`.

    Returns
    -------
    images : list of (H, W) uint8 arrays
    poses : list of PlanePose
        The true board poses (plane origin at inner corner (0, 0)).
    """
    camera = camera or CameraModel.thesis_c920()
    board = board or ChessboardSpec()
    rng = np.random.default_rng(seed)
    poses = random_board_poses(camera, board, n_views, rng, **pose_kwargs)
    pattern = board.pattern()
    images = [render_pattern(camera, p, pattern, rng, noise_std=noise_std, supersample=supersample)
              for p in poses]
    return images, poses


@dataclass(frozen=True, eq=False)
class MarkerScene:
    """A rendered view of ArUco markers lying in the bending plane.

    Attributes
    ----------
    image : (H, W) uint8 ndarray
    pose : PlanePose
        True pose of the bending plane.
    marker_ids : tuple of int
    centres_m : (N, 2) ndarray
        Marker centres in bending-plane coordinates, metres.
    marker_length_m : float
        Side of each marker's black square, metres.
    tilt_deg : float
        True angle between the optical axis and the plane normal, degrees.
    """

    image: np.ndarray
    pose: PlanePose
    marker_ids: tuple
    centres_m: np.ndarray
    marker_length_m: float
    tilt_deg: float = field(default=0.0)


def render_marker_scene(camera: CameraModel | None = None, *,
                        tilt_deg: tuple[float, float] = (0.0, 0.0),
                        marker_ids: tuple[int, ...] = (0, 1, 2, 3), marker_length_m: float = 0.02,
                        spacing_m: float = 0.035, distance_m: float = 0.152,
                        centre_px: tuple[float, float] | None = None,
                        dictionary: str | int = "DICT_4X4_50",
                        rng: np.random.Generator | None = None,
                        noise_std: float = 2.0, supersample: int = 3, backdrop_grey: float = 150.0,
                        white_grey: float = 215.0, black_grey: float = 30.0) -> MarkerScene:
    """Render ArUco markers printed in the bending plane, the plane tilted by ``tilt_deg``.

    The markers sit on a white card in a row-major grid of up to 2 columns, ``spacing_m``
    apart, centred on ``centre_px`` (default: the principal point); each has a white quiet
    zone of one bit around it.

    Parameters
    ----------
    camera : CameraModel, optional
        Default: thesis C920.
    tilt_deg : (float, float)
        Rotation of the plane about its X and then Y axis, degrees (``(0, 0)`` = parallel).
    marker_ids : tuple of int
        Dictionary ids to print.
    marker_length_m : float
        Side of the marker (black border included), metres.
    spacing_m : float
        Centre-to-centre marker spacing, metres.
    distance_m : float
        Depth of the plane origin (grid centre), metres (the rig's 0.152 m by default).
    dictionary : str or int
        Predefined ArUco dictionary.
    rng : numpy.random.Generator, optional
        Noise source (required if ``noise_std > 0``).
    noise_std, supersample :
        As in :func:`render_pattern`.

    Returns
    -------
    MarkerScene
    """
    camera = camera or CameraModel.thesis_c920()
    d = aruco_dictionary(dictionary)
    nbits = d.markerSize + 2
    bit = marker_length_m / nbits
    ids = tuple(int(i) for i in marker_ids)
    if not ids:
        raise ValueError("marker_ids must not be empty")
    ncol = min(2, len(ids))
    nrow = math.ceil(len(ids) / ncol)
    if spacing_m < marker_length_m + 2 * bit:
        raise ValueError(f"spacing_m={spacing_m} leaves no quiet zone between markers of "
                         f"{marker_length_m} m")
    # Cell grid: one column of cells per bit; the card spans the marker grid plus one quiet bit.
    cells_per_pitch = spacing_m / bit
    k = round(cells_per_pitch)
    if abs(cells_per_pitch - k) > 1e-6:
        spacing_m = k * bit  # snap so that every marker's bits fall on whole cells
    pad = 2
    gx = (ncol - 1) * k + nbits + 2 * pad
    gy = (nrow - 1) * k + nbits + 2 * pad
    vals = np.full((gy, gx), white_grey)
    centres = []
    for n, mid in enumerate(ids):
        r, c = divmod(n, ncol)
        bits = cv2.aruco.generateImageMarker(d, mid, nbits, borderBits=1)
        bits = black_grey + (white_grey - black_grey) * (bits.astype(np.float64) / 255.0)
        # Plane Y points up: grid row index grows with Y, so marker row 0 (top) goes last.
        y0 = pad + (nrow - 1 - r) * k
        x0 = pad + c * k
        vals[y0:y0 + nbits, x0:x0 + nbits] = bits[::-1]
        centres.append(((x0 + nbits / 2) * bit, (y0 + nbits / 2) * bit))
    ex = np.arange(gx + 1) * bit
    ey = np.arange(gy + 1) * bit
    mid_xy = np.array([gx * bit / 2, gy * bit / 2])
    ex, ey = ex - mid_xy[0], ey - mid_xy[1]
    centres_m = np.array(centres) - mid_xy
    pattern = PlanarPattern(vals, ex, ey, backdrop_grey)
    if centre_px is None:
        centre_px = (camera.cx_px, camera.cy_px)
    pose = PlanePose.facing_camera(distance_m, centre_px, camera, tilt_deg)
    image = render_pattern(camera, pose, pattern, rng, noise_std=noise_std, supersample=supersample)
    tilt = math.degrees(math.acos(min(1.0, abs(float(pose.normal[2])))))
    return MarkerScene(image, pose, ids, centres_m, float(marker_length_m), tilt)
