"""Twin rendering of calibration targets: geometry through the distortion model, AA, poses."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cflab.camera import CameraModel, PlanePose
from cflab.sim.targets import (
    CharucoSpec,
    ChessboardSpec,
    PlanarPattern,
    random_board_poses,
    render_marker_scene,
    render_pattern,
)
from cflab.vision.chessboard import detect_chessboard

CAM = CameraModel.thesis_c920()


def test_poses_are_seeded_varied_and_visible():
    board = ChessboardSpec()
    a = random_board_poses(CAM, board, 9, np.random.default_rng(3))
    b = random_board_poses(CAM, board, 9, np.random.default_rng(3))
    assert all(p == q for p, q in zip(a, b))
    tilts = [np.degrees(np.arccos(abs(p.normal[2]))) for p in a]
    assert max(tilts) > 15 and max(tilts) < 57
    outline = board.pattern().outline_m()
    for p in a:
        uv = CAM.project(p.to_camera(outline))
        assert uv.min() >= 0 and uv[:, 0].max() <= 639 and uv[:, 1].max() <= 479
        assert 0.25 < p.to_camera(board.centre_m)[0, 2] < 0.8


def test_corners_land_where_the_distorted_projection_puts_them():
    board = ChessboardSpec()
    rng = np.random.default_rng(0)
    poses = random_board_poses(CAM, board, 3, rng)
    for pose in poses:
        img = render_pattern(CAM, pose, board.pattern(), rng, noise_std=1.0)
        det = detect_chessboard(img, board.pattern_size)
        assert det.found
        true = CAM.project(pose.to_camera(board.object_points()[:, :2]))
        err = det.corners_px - true
        if np.abs(err).max() > 5:  # OpenCV may number a symmetric board from the other end
            err = det.corners_px[::-1] - true
        assert np.sqrt(np.mean(err ** 2)) < 0.08


def test_distortion_is_ray_cast_not_skipped():
    """A straight edge near the image border comes out curved exactly as the lens bends it."""
    x_edge = 0.4  # edge X = 0.4 m on the plane Z = 1 m (normalized x = 0.4, near the right border)
    pattern = PlanarPattern(np.array([[0.0, 255.0]]), [-2.0, x_edge, 2.0], [-2.0, 2.0], 0.0)
    pose = PlanePose(np.eye(3), [0.0, 0.0, 1.0])
    img = render_pattern(CAM, pose, pattern, noise_std=0.0, vignetting=0.0).astype(float)
    rows = np.arange(10, 480, 30)
    edge_u = np.array([np.sum(1 - img[r] / 255.0) - 0.5 for r in rows])  # sub-pixel edge column
    assert np.ptp(edge_u) > 0.5, "the edge must bend with the distortion"
    back = CAM.pixels_to_normalized(np.stack([edge_u, rows], -1))
    assert np.abs(back[:, 0] - x_edge).max() * CAM.fx_px < 0.05  # every edge pixel lies on X = 0.4


def test_antialiasing_is_area_exact_on_a_straight_edge():
    pattern = PlanarPattern(np.array([[0.0, 200.0]]), [-1.0, 0.0123, 1.0], [-1.0, 1.0], 0.0)
    cam = CameraModel(dist=(0, 0, 0, 0, 0))
    pose = PlanePose(np.eye(3), [0.0, 0.0, 1.0])
    img = render_pattern(cam, pose, pattern, noise_std=0.0, vignetting=0.0).astype(float)
    row = img[200]
    edge = (row > 0) & (row < 200)
    assert 1 <= edge.sum() <= 2  # a one-pixel ramp, not a hard step
    covered_px = np.sum(row) / 200.0
    assert covered_px == pytest.approx(640 - (cam.cx_px + 0.0123 * cam.fx_px + 0.5), abs=0.02)


def test_noise_needs_rng_and_is_seeded():
    board = ChessboardSpec()
    pose = random_board_poses(CAM, board, 1, np.random.default_rng(0))[0]
    with pytest.raises(ValueError, match="rng"):
        render_pattern(CAM, pose, board.pattern(), None, noise_std=2.0)
    a = render_pattern(CAM, pose, board.pattern(), np.random.default_rng(5))
    b = render_pattern(CAM, pose, board.pattern(), np.random.default_rng(5))
    assert np.array_equal(a, b)


def test_marker_scene_is_decodable_and_not_mirrored():
    sc = render_marker_scene(CAM, tilt_deg=(10, 0), marker_ids=(7, 3, 11),
                             rng=np.random.default_rng(0))
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    _, ids, _ = det.detectMarkers(sc.image)
    assert sorted(ids.ravel().tolist()) == [3, 7, 11]
    assert sc.tilt_deg == pytest.approx(10.0)


def test_charuco_board_renders_and_detects():
    spec = CharucoSpec()
    pose = PlanePose(np.eye(3), [-0.1, -0.14, 0.45])
    img = render_pattern(CAM, pose, spec.pattern(), np.random.default_rng(0))
    corners, ids, _, _ = cv2.aruco.CharucoDetector(spec.board()).detectBoard(img)
    assert ids is not None and len(ids) == 24


def test_spec_validation_names_field():
    with pytest.raises(ValueError, match="square_size_m"):
        ChessboardSpec(square_size_m=0)
    with pytest.raises(ValueError, match="pattern_size"):
        ChessboardSpec(pattern_size=(1, 6))
    with pytest.raises(ValueError, match="edges_x_m"):
        PlanarPattern(np.zeros((1, 2)), [0, 1], [0, 1])
