"""An MJPEG-over-HTTP camera on 127.0.0.1: the virtual bench's camera device.

IP cameras and ``mjpg-streamer`` serve ``multipart/x-mixed-replace`` JPEG streams over HTTP;
OpenCV's FFmpeg backend reads them with ``cv2.VideoCapture("http://127.0.0.1:PORT/stream.mjpg")``.
So the bench's camera driver (:class:`cflab.hardware.capture.OpenCVCamera`, opened from the rig
file's ``camera.path``) is used unchanged: a URL is a live source, read by its latest-frame
thread, exactly as a real network camera would be.

:class:`FrameServer` sends each image given to :meth:`FrameServer.publish` to every connected
client — or, given a ``render`` callable, calls it at ``fps`` on its own pacing thread (one image
per frame period, on the wall clock): latest-frame semantics (a client that cannot keep up
loses frames at its socket; nothing is queued here). It binds 127.0.0.1 only. ``stall()`` stops the
frames while keeping the connection open (a hung camera), ``resume()`` restarts them.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from typing import Callable

import cv2
import numpy as np

__all__ = ["FrameServer"]

log = logging.getLogger(__name__)

_BOUNDARY = b"cflabframe"


class FrameServer:
    """Serve ``render()`` images as an MJPEG stream on ``http://127.0.0.1:<port>/stream.mjpg``.

    Parameters
    ----------
    render : callable() -> ndarray, optional
        The next frame (8-bit grey or BGR), called once per frame period; ``None``: frames
        come from :meth:`publish`.
    fps : float
        Frame rate of the ``render`` pacing (the twin's camera: 30 frames/s).
    jpeg_quality : int
        JPEG quality of the stream (a webcam's MJPG mode compresses too).
    port : int
        0: any free port.

    Attributes
    ----------
    url : str
        What the camera driver opens.
    frames_sent : int
        Frames rendered and offered to the clients.
    render_s : list of float
        Wall time of each ``render()`` + encode (diagnostics).
    """

    def __init__(self, render: Callable[[], np.ndarray] | None = None, *, fps: float = 30.0,
                 jpeg_quality: int = 95, port: int = 0) -> None:
        self.render = render
        self.period_s = 1.0 / float(fps)
        self.jpeg_quality = int(jpeg_quality)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind(("127.0.0.1", port))  # local only: never reachable from the network
        self._sock.listen(4)
        self.port = self._sock.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}/stream.mjpg"
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._stalled = threading.Event()
        self.frames_sent = 0
        self.render_s: list[float] = []
        self._accept = threading.Thread(target=self._accept_loop, name="FrameServer accept",
                                        daemon=True)
        self._pace = threading.Thread(target=self._pace_loop, name="FrameServer frames",
                                      daemon=True)
        self._params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
        self._accept.start()
        if render is not None:
            self._pace.start()

    # ------------------------------------------------------------------ control
    def stall(self) -> None:
        """Stop sending frames (the connection stays open): a hung camera."""
        self._stalled.set()

    def resume(self) -> None:
        """Send frames again after :meth:`stall`."""
        self._stalled.clear()

    def close(self) -> None:
        """Stop the threads and close every connection."""
        self._stop.set()
        try:
            self._sock.close()
        except OSError:
            pass
        with self._lock:
            for c in self._clients:
                try:
                    c.close()
                except OSError:
                    pass
            self._clients.clear()
        if self._pace.is_alive():
            self._pace.join(timeout=2.0)
        self._accept.join(timeout=2.0)

    def __enter__(self) -> "FrameServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ threads
    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return
            threading.Thread(target=self._handshake, args=(conn,), daemon=True,
                             name="FrameServer client").start()

    def _handshake(self, conn: socket.socket) -> None:
        conn.settimeout(2.0)
        try:
            req = b""
            while b"\r\n\r\n" not in req and len(req) < 8192:
                chunk = conn.recv(1024)
                if not chunk:
                    conn.close()
                    return
                req += chunk
            conn.sendall(b"HTTP/1.0 200 OK\r\nCache-Control: no-cache\r\nConnection: close\r\n"
                         b"Content-Type: multipart/x-mixed-replace; boundary=" + _BOUNDARY
                         + b"\r\n\r\n")
        except OSError:
            conn.close()
            return
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.settimeout(1.0)
        with self._lock:
            self._clients.append(conn)

    def publish(self, img: np.ndarray) -> int:
        """Encode ``img`` and send it to every connected client; returns the client count."""
        ok, jpg = cv2.imencode(".jpg", img, self._params)
        if not ok:
            log.error("frame server: JPEG encoding failed; frame dropped")
            return 0
        part = (b"--" + _BOUNDARY + b"\r\nContent-Type: image/jpeg\r\nContent-Length: "
                + str(len(jpg)).encode() + b"\r\n\r\n" + jpg.tobytes() + b"\r\n")
        self.frames_sent += 1
        with self._lock:
            alive = []
            for c in self._clients:
                try:
                    c.sendall(part)
                    alive.append(c)
                except OSError:
                    try:
                        c.close()
                    except OSError:
                        pass
            self._clients = alive
            return len(alive)

    def _pace_loop(self) -> None:
        next_t = time.perf_counter()
        while not self._stop.is_set():
            next_t += self.period_s
            now = time.perf_counter()
            if next_t < now - self.period_s:  # fell behind (a stalled machine): skip, don't burst
                next_t = now
            self._stop.wait(max(0.0, next_t - now))
            if self._stop.is_set() or self._stalled.is_set():
                continue
            with self._lock:
                if not self._clients:
                    continue
            t0 = time.perf_counter()
            try:
                img = self.render()
            except Exception as exc:  # noqa: BLE001 - a render failure stalls the camera, logged
                log.error("frame server: render failed (%s); no frame this period", exc)
                continue
            self.publish(img)
            self.render_s.append(time.perf_counter() - t0)
