"""The rig camera through OpenCV (a Logitech C920 at 640×480), plus file and folder sources.

:class:`OpenCVCamera` opens a device index, a device path / stream URL, or a video file with
``cv2.VideoCapture(source, cv2.CAP_ANY)``. Frame semantics:

* **live sources** (an index, ``/dev/video*``, a URL): a background thread grabs continuously
  and keeps only the newest frame, so the control loop never sees a stale frame from the
  driver's buffer. :meth:`OpenCVCamera.grab` returns that newest frame at once. When none has
  arrived since the previous ``grab`` it waits at most ``new_frame_wait_s`` for one (default 0:
  a control tick never waits on the camera), then returns the newest again — a repeat, flagged
  in ``last_frame_repeated`` and counted by the control loop's frozen-frame check — with its
  true age in ``last_frame_age_s``. (Waiting for a newer frame made a 30 Hz loop against a
  30 frames/s camera drift into the camera's phase and miss deadlines: 38–384 per 33 ms run on
  the virtual bench.) A newest frame older than ``stale_after_s`` (default: ``open_timeout_s``)
  is a stalled stream: :class:`CameraError`;
* **video files**: read sequentially, one file frame per ``grab()`` (the file's frame rate is
  not honoured: the loops pace themselves); at the end, ``loop`` restarts, else
  :class:`CameraError`.

:class:`ImageFolderCamera` serves the images of a folder in name order, the same way as files.
Both return 8-bit grey frames like the twin (``grey=False``: BGR), of the configured size
(another size is an error), optionally undistorted with a :class:`CameraCalibration` (with
:func:`cflab.vision.calibration.undistort`, the same as the vision code).
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from cflab.config import CameraDeviceConfig
from cflab.exceptions import CameraError  # noqa: F401

__all__ = ["CameraError", "OpenCVCamera", "ImageFolderCamera", "open_camera", "IMAGE_SUFFIXES"]

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm")


class _Postprocess:
    """Size check, grey conversion and undistortion shared by the sources."""

    def __init__(self, name: str, size: tuple[int, int], grey: bool, calibration) -> None:
        self.name, self.size, self.grey = name, size, grey
        self.calibration = calibration

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        h, w = frame.shape[:2]
        if (w, h) != self.size:
            raise CameraError(f"{self.name}: frames are {w}x{h} px, expected "
                              f"{self.size[0]}x{self.size[1]} px (set width_px/height_px)")
        if frame.dtype != np.uint8:
            raise CameraError(f"{self.name}: frames are {frame.dtype}, expected 8-bit")
        if self.grey and frame.ndim == 3:
            frame = cv2.cvtColor(frame, cv2.COLOR_BGRA2GRAY if frame.shape[2] == 4
                                 else cv2.COLOR_BGR2GRAY)
        elif not self.grey and frame.ndim == 2:
            frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
        if self.calibration is not None:
            from cflab.vision.undistort import undistort

            frame = undistort(frame, self.calibration)
        return frame


def _is_live(source: int | str) -> bool:
    if isinstance(source, int):
        return True
    s = str(source)
    return s.startswith("/dev/") or "://" in s


class OpenCVCamera:
    """A :class:`cflab.devices.Camera` on ``cv2.VideoCapture``.

    Parameters
    ----------
    source : int or str
        Device index, device path, stream URL or video file.
    width_px, height_px : int
        Frame size requested from a device and required of every frame.
    exposure : float or None
        Fixed exposure (``CAP_PROP_EXPOSURE``, driver units) with auto exposure off; ``None``
        leaves auto exposure on.
    calibration : CameraCalibration or CameraModel, optional
        Undistort every frame with it.
    grey : bool
        Return grey (H, W) frames; ``False``: BGR (H, W, 3).
    loop : bool
        Video files: restart at the end instead of raising.
    open_timeout_s : float
        Wait this long for the first frame.
    latest : bool or None
        Use the latest-frame grab thread; default: for live sources only.
    """

    def __init__(self, source: int | str, *, width_px: int = 640, height_px: int = 480,
                 exposure: float | None = None, calibration=None, grey: bool = True,
                 loop: bool = False, open_timeout_s: float = 3.0,
                 latest: bool | None = None, new_frame_wait_s: float = 0.0,
                 stale_after_s: float | None = None) -> None:
        self.source = source
        self.name = f"camera {source}" if isinstance(source, int) else f"camera '{source}'"
        self._size = (int(width_px), int(height_px))
        self.loop = loop
        self.timeout_s = float(open_timeout_s)
        self.new_frame_wait_s = float(new_frame_wait_s)
        # a stream silent for as long as a first frame may take has stalled (the tolerance the
        # driver had when grab waited for a new frame up to open_timeout_s)
        self.stale_after_s = self.timeout_s if stale_after_s is None else float(stale_after_s)
        for name, v in (("new_frame_wait_s", self.new_frame_wait_s),
                        ("stale_after_s", self.stale_after_s)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{self.name}: {name} must be a finite number >= 0, got {v!r}")
        self.latest = _is_live(source) if latest is None else bool(latest)
        if not isinstance(source, int) and not _is_live(source) and not Path(source).is_file():
            raise CameraError(f"{self.name}: no such video file")
        self._cap = cv2.VideoCapture(source, cv2.CAP_ANY)
        if not self._cap.isOpened():
            self._cap.release()
            raise CameraError(f"{self.name}: cannot open (no such device, busy, or an unsupported "
                              "format for this OpenCV build)")
        if _is_live(source):
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, self._size[0])
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self._size[1])
            if exposure is not None:
                # V4L2: 1 = manual, 3 = aperture priority (auto); DirectShow uses 0.25/0.75
                self._cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)
                self._cap.set(cv2.CAP_PROP_EXPOSURE, float(exposure))
                log.info("%s: exposure fixed at %g (reads back %g)", self.name, exposure,
                         self._cap.get(cv2.CAP_PROP_EXPOSURE))
        self.fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self._post = _Postprocess(self.name, self._size, grey, calibration)
        self.frames = 0
        self._cond = threading.Condition()
        self._frame: np.ndarray | None = None
        self._stamp = 0.0  # time.perf_counter() when the grab thread received _frame
        #: Seconds the last frame ``grab`` returned had waited on the host since it arrived
        #: (latest-frame thread only, else None): part of its age at use, beside the device's
        #: own latency. The control loop's look-ahead adds it.
        self.last_frame_age_s: float | None = None
        #: Whether the last frame ``grab`` returned had been returned before (no newer frame
        #: arrived within ``new_frame_wait_s``; latest-frame thread only).
        self.last_frame_repeated = False
        self._last_out: np.ndarray | None = None
        self._seq = 0
        self._taken = 0
        self._error: str | None = None
        self._stop = threading.Event()
        self._release_by_grabber = False
        self._thread = None
        if self.latest:
            self._thread = threading.Thread(target=self._grabber, name=f"grab {source}",
                                            daemon=True)
            self._thread.start()
        try:
            first = self.grab()  # fail now, with the device named, if no frames come (or bad size)
        except CameraError:
            self.close()
            raise
        self._pending = None
        if not self.latest:  # files: the probe frame is served by the first grab()
            self._pending, self.frames = first, 0
        log.info("%s: %dx%d px, %s, %s", self.name, *self._size,
                 "latest-frame thread" if self.latest else "sequential", f"{self.fps:g} fps")

    @property
    def frame_size(self) -> tuple[int, int]:
        """(width_px, height_px)."""
        return self._size

    def _grabber(self) -> None:
        try:
            self._grab_frames()
        finally:
            with self._cond:
                if self._release_by_grabber:  # close() gave up waiting: release it here
                    self._cap.release()

    def _grab_frames(self) -> None:
        fails = 0
        while not self._stop.is_set():
            ok, frame = self._cap.read()
            if not ok:
                fails += 1
                if fails > 50:
                    with self._cond:
                        self._error = "the device stopped delivering frames"
                        self._cond.notify_all()
                    return
                time.sleep(0.01)
                continue
            fails = 0
            with self._cond:
                self._frame, self._seq = frame, self._seq + 1
                self._stamp = time.perf_counter()
                self._cond.notify_all()

    def grab(self) -> np.ndarray:
        """The next frame (see the module notes), post-processed.

        Raises
        ------
        CameraError
            No frame within ``open_timeout_s``, the end of a file (without ``loop``), or a
            frame of the wrong size.
        """
        pending = getattr(self, "_pending", None)
        if pending is not None:
            self._pending = None
            self.frames += 1
            return pending
        if self.latest:
            with self._cond:
                # the first frame may take the device's start-up; later ones wait at most
                # new_frame_wait_s for a frame the caller has not had yet
                first = self._taken == 0
                ok = self._cond.wait_for(lambda: self._seq > self._taken or self._error is not None
                                         or self._stop.is_set(),
                                         timeout=self.timeout_s if first else self.new_frame_wait_s)
                if self._error is not None:
                    raise CameraError(f"{self.name}: {self._error}")
                if self._stop.is_set() or (first and not ok):
                    raise CameraError(f"{self.name}: no frame within {self.timeout_s:g} s")
                held = time.perf_counter() - self._stamp
                if not ok and held > self.stale_after_s:
                    raise CameraError(f"{self.name}: no new frame for {held * 1e3:.0f} ms (more "
                                      f"than stale_after_s = {self.stale_after_s:g} s): the "
                                      "stream stalled")
                self.last_frame_repeated = not ok
                frame, self._taken, stamp = self._frame, self._seq, self._stamp
        else:
            ok, frame = self._cap.read()
            if not ok and self.loop and self.frames > 0:
                self._cap.release()  # reopen: seeking is unreliable for some codecs
                self._cap = cv2.VideoCapture(self.source, cv2.CAP_ANY)
                ok, frame = self._cap.read()
            if not ok:
                raise CameraError(f"{self.name}: no more frames (end of the file after "
                                  f"{self.frames} frames, or unreadable)")
        self.frames += 1
        if self.latest and self.last_frame_repeated and self._last_out is not None:
            out = self._last_out  # the same frame: the same (post-processed) array
        else:
            out = self._post(frame)
        if self.latest:
            self._last_out = out
            self.last_frame_age_s = time.perf_counter() - stamp
        return out

    def grab_new(self) -> np.ndarray:
        """A frame that arrived after this call (waiting for it, up to ``open_timeout_s``):
        what acquisition wants after a move — never a frame from before the move, never a
        repeat. Files and folders: :meth:`grab`."""
        if not self.latest or getattr(self, "_pending", None) is not None:
            return self.grab()
        t_call = time.perf_counter()
        with self._cond:
            ok = self._cond.wait_for(lambda: self._stamp > t_call or self._error is not None
                                     or self._stop.is_set(), timeout=self.timeout_s)
            if self._error is not None:
                raise CameraError(f"{self.name}: {self._error}")
            if not ok or self._stop.is_set():
                raise CameraError(f"{self.name}: no new frame within {self.timeout_s:g} s")
        return self.grab()

    def close(self) -> None:
        """Stop the grab thread and release the device."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            with self._cond:
                if self._thread.is_alive():
                    # still inside a blocking read (a stalled stream): releasing the capture
                    # under it would crash the process; the thread releases it on its way out
                    log.warning("%s: the grab thread is blocked in a read; it releases the "
                                "device when the read returns", self.name)
                    self._release_by_grabber = True
                    return
        self._cap.release()

    def __enter__(self) -> "OpenCVCamera":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ImageFolderCamera:
    """A :class:`cflab.devices.Camera` serving a folder's images in name order.

    Parameters
    ----------
    folder : path
    width_px, height_px, calibration, grey, loop
        As :class:`OpenCVCamera`.
    """

    def __init__(self, folder: str | Path, *, width_px: int = 640, height_px: int = 480,
                 calibration=None, grey: bool = True, loop: bool = False) -> None:
        self.folder = Path(folder)
        self.name = f"image folder '{self.folder}'"
        if not self.folder.is_dir():
            raise CameraError(f"{self.name}: not a folder")
        self.files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise CameraError(f"{self.name}: holds no images ({', '.join(IMAGE_SUFFIXES)})")
        self._size = (int(width_px), int(height_px))
        self._post = _Postprocess(self.name, self._size, grey, calibration)
        self.loop = loop
        self.frames = 0

    @property
    def frame_size(self) -> tuple[int, int]:
        """(width_px, height_px)."""
        return self._size

    def grab(self) -> np.ndarray:
        """The next image (see :class:`OpenCVCamera` for the post-processing)."""
        i = self.frames
        if i >= len(self.files):
            if not self.loop:
                raise CameraError(f"{self.name}: no more images (all {len(self.files)} served)")
            i %= len(self.files)
        path = self.files[i]
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise CameraError(f"{self.name}: cannot read {path.name}")
        self.frames += 1
        return self._post(img)

    def close(self) -> None:
        """Nothing to release."""


def open_camera(config: CameraDeviceConfig,
                base_dir: str | Path = ".") -> OpenCVCamera | ImageFolderCamera:
    """Open the camera a rig file describes (relative paths against ``base_dir``).

    ``path`` empty → device ``index``; a folder → :class:`ImageFolderCamera`; anything else →
    :class:`OpenCVCamera`. ``calibration_file`` (optional) is a ``calibration.json`` from
    notebook 01 (:meth:`cflab.vision.calibration.CameraCalibration.load`).
    """
    base = Path(base_dir)
    cal = None
    if config.calibration_file:
        from cflab.vision.calibration import CameraCalibration

        cal_path = Path(config.calibration_file)
        cal_path = cal_path if cal_path.is_absolute() else base / cal_path
        try:
            cal = CameraCalibration.load(cal_path)
        except ValueError as exc:
            raise CameraError(f"camera calibration_file: {exc}") from None
        if tuple(cal.image_size_px) != (config.width_px, config.height_px):
            raise CameraError(f"{cal_path}: calibrated at "
                              f"{cal.image_size_px[0]}x{cal.image_size_px[1]} "
                              f"px, the camera runs at {config.width_px}x{config.height_px} px")
    kw = dict(width_px=config.width_px, height_px=config.height_px, calibration=cal,
              grey=config.grey, loop=config.loop)
    live = dict(new_frame_wait_s=config.new_frame_wait_s,
                stale_after_s=config.stale_after_s or None)
    if not config.path:
        return OpenCVCamera(config.index,
                            exposure=None if config.auto_exposure else config.exposure,
                            open_timeout_s=config.open_timeout_s, **live, **kw)
    src = config.path
    if not _is_live(src):
        p = Path(src)
        p = p if p.is_absolute() else base / p
        if p.is_dir():
            return ImageFolderCamera(p, **kw)
        src = str(p)
    return OpenCVCamera(src, exposure=None if config.auto_exposure else config.exposure,
                        open_timeout_s=config.open_timeout_s, **live, **kw)
