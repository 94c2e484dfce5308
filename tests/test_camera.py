"""Tests of cflab.camera: distortion model, projection and ray-casting onto planes."""

import cv2
import numpy as np
import pytest

from cflab.camera import CameraModel, PlanePose, plane_coordinates


@pytest.fixture(scope="module")
def cam() -> CameraModel:
    return CameraModel.thesis_c920()


def _pixel_grid(cam: CameraModel) -> np.ndarray:
    u, v = np.meshgrid(np.arange(cam.width_px, dtype=float), np.arange(cam.height_px, dtype=float))
    return np.stack([u, v], axis=-1)


def test_defaults_are_thesis_values(cam):
    assert cam == CameraModel()
    assert (cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px) == (645.0, 643.0, 330.0, 225.0)
    assert (cam.width_px, cam.height_px) == (640, 480)
    np.testing.assert_array_equal(cam.dist_coeffs, [0.0372, -0.00811, -0.00427, 0.000751, -0.272])
    k = cam.camera_matrix
    assert k.shape == (3, 3) and k.dtype == np.float64
    np.testing.assert_array_equal(k, [[645, 0, 330], [0, 643, 225], [0, 0, 1]])
    assert cam.dist_coeffs.shape == (5,)
    hash(cam)  # usable as a cache key


def test_project_matches_cv2_projectPoints(cam):
    rng = np.random.default_rng(1)
    n = 2000
    z = rng.uniform(0.05, 1.0, n)
    # Cover the field of view and a bit beyond.
    x = rng.uniform(-0.6, 0.6, n) * z
    y = rng.uniform(-0.45, 0.45, n) * z
    pts = np.stack([x, y, z], axis=-1)
    ours = cam.project(pts)
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.camera_matrix, cam.dist_coeffs)
    np.testing.assert_allclose(ours, ref.reshape(-1, 2), rtol=0, atol=1e-9)


def test_project_behind_camera_is_nan(cam):
    out = cam.project(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]))
    assert np.all(np.isnan(out[0]))
    np.testing.assert_allclose(out[1], [cam.cx_px, cam.cy_px])


def test_undistort_inverts_distort_over_image(cam):
    # Ideal normalized coordinates covering the whole image (plus a margin).
    rays = cam.pixel_rays().reshape(-1, 2)
    lo, hi = rays.min(axis=0) * 1.05, rays.max(axis=0) * 1.05
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 161), np.linspace(lo[1], hi[1], 121))
    ideal = np.stack([gx.ravel(), gy.ravel()], axis=-1)
    back = cam.undistort_normalized(cam.distort_normalized(ideal))
    np.testing.assert_allclose(back, ideal, rtol=0, atol=1e-9)
    # And the other way round, starting from distorted pixel positions.
    uv = _pixel_grid(cam).reshape(-1, 2)
    xd = (uv - [cam.cx_px, cam.cy_px]) / [cam.fx_px, cam.fy_px]
    np.testing.assert_allclose(cam.distort_normalized(cam.undistort_normalized(xd)), xd, rtol=0,
                               atol=1e-10)


def test_newton_undistort_beats_cv2_default_iterations(cam):
    uv = _pixel_grid(cam).reshape(-1, 2)
    ours = cam.pixels_to_normalized(uv)
    cv_default = cv2.undistortPoints(uv[:, None, :], cam.camera_matrix,
                                     cam.dist_coeffs).reshape(-1, 2)
    xd = (uv - [cam.cx_px, cam.cy_px]) / [cam.fx_px, cam.fy_px]
    err_ours = np.abs(cam.distort_normalized(ours) - xd).max()
    err_cv = np.abs(cam.distort_normalized(cv_default) - xd).max()
    assert err_ours < 1e-10
    assert err_ours < err_cv


def test_pixel_rays_reproject_to_pixel_centres(cam):
    rays = cam.pixel_rays()
    assert rays.shape == (480, 640, 2) and rays.dtype == np.float64
    assert not rays.flags.writeable
    assert cam.pixel_rays() is rays  # cached
    pts = np.concatenate([rays.reshape(-1, 2), np.ones((rays.shape[0] * rays.shape[1], 1))], axis=1)
    uv = cam.project(pts).reshape(480, 640, 2)
    np.testing.assert_allclose(uv, _pixel_grid(cam), rtol=0, atol=1e-6)


def test_facing_camera_axes_and_origin():
    pinhole = CameraModel(dist=(0.0, 0.0, 0.0, 0.0, 0.0))
    z = 0.152
    pose = PlanePose.facing_camera(z, (40.0, 330.0), pinhole)
    np.testing.assert_allclose(pose.origin_m[2], z)
    np.testing.assert_allclose(pinhole.project(pose.origin_m[None]), [[40.0, 330.0]], atol=1e-12)
    # +X → +u, +Y → −v (up), scale fx/Z and fy/Z.
    uv = pinhole.project(pose.to_camera(np.array([[0.01, 0.0], [0.0, 0.01]])))
    np.testing.assert_allclose(uv[0], [40.0 + 645.0 * 0.01 / z, 330.0], atol=1e-9)
    np.testing.assert_allclose(uv[1], [40.0, 330.0 - 643.0 * 0.01 / z], atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(pose.rotation), 1.0)


@pytest.mark.parametrize("tilt_deg", [(0.0, 0.0), (10.0, -15.0)])
def test_plane_coordinates_map_back_to_pixels(cam, tilt_deg):
    pose = PlanePose.facing_camera(0.152, (40.0, 330.0), cam, tilt_deg=tilt_deg)
    xy = plane_coordinates(cam, pose)
    assert xy.shape == (480, 640, 2)
    assert np.all(np.isfinite(xy))
    assert plane_coordinates(cam, pose) is xy  # cached
    uv = cam.project(pose.to_camera(xy.reshape(-1, 2))).reshape(480, 640, 2)
    np.testing.assert_allclose(uv, _pixel_grid(cam), rtol=0, atol=1e-6)
    if tilt_deg == (0.0, 0.0):
        # Facing plane: X increases with u, Y decreases with v, ~Z/f metres per pixel.
        assert np.all(np.diff(xy[..., 0], axis=1) > 0)
        assert np.all(np.diff(xy[..., 1], axis=0) < 0)
        np.testing.assert_allclose(np.median(np.diff(xy[..., 0], axis=1)), 0.152 / 645, rtol=0.05)


def test_plane_coordinates_nan_behind_camera(cam):
    pose = PlanePose(rotation=np.diag([1.0, -1.0, -1.0]), origin_m=np.array([0.0, 0.0, -0.1]))
    xy = plane_coordinates(cam, pose)
    assert np.all(np.isnan(xy))


def test_straight_line_near_edge_projects_curved(cam):
    # A straight vertical 3D line near the right image edge.
    z = 0.2
    y = np.linspace(-0.33, 0.38, 200) * z
    pts = np.stack([np.full_like(y, 0.45 * z), y, np.full_like(y, z)], axis=-1)
    uv = cam.project(pts)
    assert np.all((uv[:, 0] > 0) & (uv[:, 0] < 640))
    a, b = uv[0], uv[-1]
    d = (b - a) / np.linalg.norm(b - a)
    deviation_px = np.abs((uv - a) @ np.array([-d[1], d[0]]))
    assert deviation_px.max() > 0.5
    # Without distortion the same line is straight.
    pinhole = CameraModel(dist=(0.0,) * 5)
    uv0 = pinhole.project(pts)
    d0 = (uv0[-1] - uv0[0]) / np.linalg.norm(uv0[-1] - uv0[0])
    assert np.abs((uv0 - uv0[0]) @ np.array([-d0[1], d0[0]])).max() < 1e-9


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"fx_px": 0.0}, "fx_px"),
        ({"fy_px": -3.0}, "fy_px"),
        ({"cx_px": 700.0}, "cx_px"),
        ({"cy_px": float("nan")}, "cy_px"),
        ({"dist": (0.1, 0.2)}, "dist"),
        ({"dist": (0.1, 0.2, 0.0, 0.0, float("inf"))}, "dist"),
        ({"width_px": 0}, "width_px"),
    ],
)
def test_camera_validation_names_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        CameraModel(**kwargs)


def test_plane_pose_validation():
    with pytest.raises(ValueError, match="rotation"):
        PlanePose(rotation=np.diag([1.0, 1.0, -1.0]), origin_m=np.zeros(3))
    with pytest.raises(ValueError, match="origin_m"):
        PlanePose(rotation=np.eye(3), origin_m=np.array([0.0, np.nan, 1.0]))
    with pytest.raises(ValueError, match="distance_m"):
        PlanePose.facing_camera(0.0, (0.0, 0.0), CameraModel())
