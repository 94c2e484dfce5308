"""OpenCV camera driver on a video file (MJPG .avi) and on an image folder; named errors."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from cflab.camera import CameraModel
from cflab.config import CameraDeviceConfig
from cflab.devices import Camera
from cflab.hardware import capture as hwcam
from cflab.hardware.capture import CameraError, ImageFolderCamera, OpenCVCamera, open_camera


def _frames(n, w=640, h=480):
    out = []
    for k in range(n):
        img = np.full((h, w), 30, np.uint8)
        cv2.rectangle(img, (20 + 40 * k, 100), (60 + 40 * k, 200), 220, -1)  # moves per frame
        out.append(img)
    return out


@pytest.fixture
def video(tmp_path):
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480), isColor=False)
    assert w.isOpened(), "MJPG writing is not available in this OpenCV build"
    for f in _frames(5):
        w.write(f)
    w.release()
    return path


def _x_of_box(img):
    if img.ndim == 3:
        img = img.max(axis=2)
    cols = np.flatnonzero((img > 128).any(axis=0))
    return int(cols[0])


def test_video_file_is_read_sequentially_grey(video):
    cam = OpenCVCamera(str(video))
    assert isinstance(cam, Camera) and cam.frame_size == (640, 480) and not cam.latest
    xs = []
    for _ in range(5):
        f = cam.grab()
        assert f.shape == (480, 640) and f.dtype == np.uint8
        xs.append(_x_of_box(f))
    assert np.allclose(xs, [20, 60, 100, 140, 180], atol=2)
    with pytest.raises(CameraError, match=r"clip\.avi.*no more frames.*5 frames"):
        cam.grab()
    cam.close()


def test_video_loop_and_bgr(video):
    cam = OpenCVCamera(str(video), loop=True, grey=False)
    frames = [cam.grab() for _ in range(7)]
    assert frames[0].shape == (480, 640, 3)
    assert _x_of_box(frames[5]) == pytest.approx(20, abs=2)  # wrapped around
    cam.close()


def test_wrong_size_and_missing_file_are_named(video, tmp_path):
    with pytest.raises(CameraError, match=r"clip\.avi.*640x480 px, expected 320x240"):
        OpenCVCamera(str(video), width_px=320, height_px=240)
    with pytest.raises(CameraError, match=r"missing\.avi'.*no such video file"):
        OpenCVCamera(str(tmp_path / "missing.avi"))
    bad = tmp_path / "junk.avi"
    bad.write_bytes(b"not a video" * 10)
    with pytest.raises(CameraError, match=r"junk\.avi"):
        OpenCVCamera(str(bad))


def test_missing_device_index_is_named():
    with pytest.raises(CameraError, match=r"camera 57: cannot open"):
        OpenCVCamera(57, open_timeout_s=0.5)


def test_undistortion_matches_vision_undistort(video):
    from cflab.vision.undistort import undistort

    model = CameraModel(fx_px=645.0, fy_px=643.0, cx_px=330.0, cy_px=225.0,
                        dist=(0.0372, -0.00811, -0.00427, 0.000751, -0.272), width_px=640,
                        height_px=480)
    raw = OpenCVCamera(str(video)).grab()
    und = OpenCVCamera(str(video), calibration=model).grab()
    ref = undistort(raw, model)
    assert np.abs(und.astype(int) - ref.astype(int)).max() <= 1
    assert np.abs(und.astype(int) - raw.astype(int)).max() > 50  # it did change the image


def test_image_folder_source(tmp_path):
    for k, f in enumerate(_frames(3)):
        cv2.imwrite(str(tmp_path / f"img_{k:03d}.png"), f)
    (tmp_path / "notes.txt").write_text("ignored")
    cam = open_camera(CameraDeviceConfig(path=str(tmp_path)))
    assert isinstance(cam, ImageFolderCamera) and isinstance(cam, Camera)
    assert [_x_of_box(cam.grab()) for _ in range(3)] == [20, 60, 100]
    with pytest.raises(CameraError, match=r"no more images \(all 3 served\)"):
        cam.grab()
    (tmp_path / "empty").mkdir()
    with pytest.raises(CameraError, match=r"empty'.*holds no images"):
        ImageFolderCamera(tmp_path / "empty")


class _FakeLiveCapture:
    """A 'device' producing numbered frames at 200 Hz, to test the latest-frame thread."""

    def __init__(self, *a):
        self.k = 0
        self.t0 = time.monotonic()

    def isOpened(self):
        return True

    def set(self, *a):
        return True

    def get(self, prop):
        return 200.0

    period_s = 0.005
    stall_after = 10**9  # frames before the stream hangs (reads then never return a frame)

    def read(self):
        time.sleep(self.period_s)
        if self.k >= self.stall_after:
            return False, None
        self.k += 1
        img = np.zeros((480, 640), np.uint8)
        img[0, 0] = self.k % 256
        return True, img

    def release(self):
        pass


def test_live_source_serves_the_latest_frame_never_a_stale_one(monkeypatch):
    """With a wait for a new frame (``new_frame_wait_s``), never the same frame twice."""
    monkeypatch.setattr(hwcam.cv2, "VideoCapture", _FakeLiveCapture)
    cam = OpenCVCamera(0, new_frame_wait_s=1.0)
    assert cam.latest
    a = int(cam.grab()[0, 0])
    time.sleep(0.1)  # ~20 frames arrive meanwhile; a buffered driver would return the next one
    b = int(cam.grab()[0, 0])
    assert b - a >= 10
    c = int(cam.grab()[0, 0])
    assert c > b  # never the same frame twice
    assert not cam.last_frame_repeated
    cam.close()
    assert not cam._thread.is_alive()


class _StallingLiveCapture(_FakeLiveCapture):
    """Numbered frames every 50 ms (until ``stall_after`` frames, then a hung stream)."""

    period_s = 0.05


def test_live_source_by_default_never_waits_and_flags_a_repeat(monkeypatch):
    """The default (``new_frame_wait_s = 0``): the newest frame at once — a control tick is not
    delayed by the camera; without a newer one, the same frame again, flagged as a repeat, with
    its true age."""
    monkeypatch.setattr(hwcam.cv2, "VideoCapture", _StallingLiveCapture)
    cam = OpenCVCamera(0)
    try:
        time.sleep(0.06)
        cam.grab()  # the newest; a fresh one arrives only every 50 ms
        t0 = time.perf_counter()
        a = cam.grab()
        b = cam.grab()
        waited = time.perf_counter() - t0
        assert waited < 0.02  # two grabs within one frame period: no wait for a new frame
        assert b is a and cam.last_frame_repeated
        time.sleep(0.12)  # two new frames meanwhile: the newest, not the next
        c = cam.grab()
        assert not cam.last_frame_repeated and int(c[0, 0]) >= int(a[0, 0]) + 2
        assert 0.0 <= cam.last_frame_age_s < 0.06
    finally:
        cam.close()


def test_grab_new_waits_for_a_frame_from_after_the_call(monkeypatch):
    """Acquisition's grab after a move: a frame that arrived after the call, never a repeat."""
    monkeypatch.setattr(hwcam.cv2, "VideoCapture", _StallingLiveCapture)
    cam = OpenCVCamera(0)
    try:
        a = cam.grab()
        t0 = time.perf_counter()
        b = cam.grab_new()
        waited = time.perf_counter() - t0
        assert int(b[0, 0]) > int(a[0, 0]) and not cam.last_frame_repeated
        assert cam.last_frame_age_s <= waited  # it arrived during the call
    finally:
        cam.close()


def test_live_source_stalled_stream_is_an_error(monkeypatch):
    monkeypatch.setattr(_StallingLiveCapture, "stall_after", 3)
    monkeypatch.setattr(hwcam.cv2, "VideoCapture", _StallingLiveCapture)
    cam = OpenCVCamera(0, stale_after_s=0.2)
    try:
        time.sleep(0.15)  # the three frames arrive, then nothing
        cam.grab()
        time.sleep(0.3)
        with pytest.raises(CameraError, match=r"no new frame for \d+ ms.*stale_after_s = 0.2 s.*"
                                              r"stalled"):
            cam.grab()
    finally:
        cam.close()


def test_camera_config_live_options_are_checked():
    from cflab.config import CameraDeviceConfig

    with pytest.raises(ValueError, match="new_frame_wait_s"):
        CameraDeviceConfig(new_frame_wait_s=-1.0)
    with pytest.raises(ValueError, match="stale_after_s"):
        CameraDeviceConfig(stale_after_s=-0.5)


def test_camera_config_with_a_bad_calibration_file_names_it(tmp_path, video):
    (tmp_path / "calibration.json").write_text("{not json")
    with pytest.raises(CameraError, match=r"calibration\.json: not valid JSON"):
        open_camera(CameraDeviceConfig(path=str(video), calibration_file="calibration.json"),
                    tmp_path)
