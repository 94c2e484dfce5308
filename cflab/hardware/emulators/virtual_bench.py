"""The *virtual bench*: software stand-ins for every bench part plus a rig file pointing at them.

:class:`VirtualBench` starts an :class:`~cflab.hardware.emulators.uno.EmulatedBoard` and an
:class:`~cflab.hardware.emulators.dynamixel_bus.EmulatedDynamixel` on ptys, a video file
rendered by the twin, an ATI-format calibration file, and ``daq.driver = "virtual"`` (the
twin-backed ``nidaqmx`` stand-in of :func:`virtual_nidaqmx_factory`, whose wrench follows the
stage through a private twin) — and writes a rig file for them, so
``open_rig(file, backend="hardware")`` runs the whole hardware path without hardware. Its video
frames are pre-rendered (one per ``microsteps_per_sample`` of stage travel), so they follow the
acquisition's first loading run, not arbitrary moves; its forces follow the stage.
"""

from __future__ import annotations

import dataclasses
import logging
import tempfile
from pathlib import Path

import numpy as np

from cflab.config import (
    CameraDeviceConfig,
    DaqConfig,
    HardwareConfig,
    RigConfig,
    SerialPortConfig,
    ServosConfig,
    StageConfig,
    save_config,
)
from cflab.devices import DeviceError, Rig
from cflab.devices.ftsensor import synthetic_mini40_calibration
from cflab.hardware.ati import write_ati_calibration
from cflab.hardware.bench import open_bench_rig
from cflab.hardware.emulators.dynamixel_bus import EmulatedDynamixel
from cflab.hardware.emulators.fake_nidaqmx import FakeNidaqmx, twin_backed_volts
from cflab.hardware.emulators.uno import EmulatedBoard
from cflab.sim.twin import UniplanarTwin

__all__ = ["VirtualBench", "virtual_bench", "render_twin_video", "virtual_nidaqmx_factory"]

log = logging.getLogger(__name__)


class _TwinMirror:
    """A private twin whose stage follows the bench stage: the virtual DAQ's wrench source."""

    def __init__(self, config: RigConfig, seed: int, stage) -> None:
        cfg = dataclasses.replace(config, backend="twin", hardware=None)
        self.twin = UniplanarTwin(cfg, seed)
        self.stage = stage

    def wrench(self) -> np.ndarray:
        delta = self.stage.position_steps - self.twin.stage.position_steps
        while delta:
            step = int(np.clip(delta, -15, 15))
            self.twin.stage.move_steps(step)
            delta -= step
        return self.twin.sensor_wrench()


def virtual_nidaqmx_factory(config: RigConfig, seed: int = 0):
    """The ``nidaqmx_factory`` of :func:`cflab.hardware.bench.open_bench_rig` for
    ``daq.driver = "virtual"``: a :class:`FakeNidaqmx` whose gauge volts come from a private
    twin following the bench stage (noise from ``config.sensor``)."""

    def factory(stage, calibration):
        mirror = _TwinMirror(config, seed, stage)
        return FakeNidaqmx(twin_backed_volts(mirror.wrench, calibration, seed=seed,
                                             noise_V=config.sensor.gauge_noise_V), realtime=True)

    return factory


def render_twin_video(path: str | Path, n_frames: int = 60, microsteps_per_frame: int = 3,
                      seed: int = 0, config: RigConfig | None = None, fps: float = 30.0) -> Path:
    """Write an MJPG ``.avi`` of the twin's camera while its stage advances each frame.

    Parameters
    ----------
    path : path
        Output ``.avi``.
    n_frames : int
    microsteps_per_frame : int
        Stage micro-steps before each frame (the acquisition's ``microsteps_per_sample``).
    seed : int
    config : RigConfig, optional
    fps : float
        Frame rate stored in the file.
    """
    import cv2

    cfg = dataclasses.replace(config or RigConfig(), backend="twin", hardware=None)
    twin = UniplanarTwin(cfg, seed)
    rng = np.random.default_rng([seed, 21])
    size = cfg.camera.intrinsics.image_size
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size, isColor=False)
    if not writer.isOpened():
        raise DeviceError(f"{path}: OpenCV cannot write MJPG video here")
    try:
        for _ in range(n_frames):
            twin.stage.move_steps(microsteps_per_frame)
            writer.write(twin.render(rng))
    finally:
        writer.release()
    return Path(path)


class VirtualBench:
    """Software stand-ins for every bench part plus a rig file pointing at them.

    Parameters
    ----------
    folder : path, optional
        Where the rig file, video and calibration file go (default: a new temporary folder).
    seed : int
    n_frames : int
        Length of the pre-rendered camera video (the camera loops over it).
    stage : StageConfig, optional
        Default: the thesis geometry, with a fast step rate (4000 Hz) and a 10 ms settle so
        runs are quick.
    servos : bool
        Start the emulated Dynamixel bus (IDs 1 and 2).

    Attributes
    ----------
    rig_file : Path
        ``virtual_bench.toml``: give it to ``open_rig(..., backend="hardware")``.
    config : RigConfig
    board : EmulatedBoard
    dynamixel : EmulatedDynamixel or None
    """

    def __init__(self, folder: str | Path | None = None, *, seed: int = 0, n_frames: int = 60,
                 stage: StageConfig | None = None, servos: bool = True) -> None:
        self._tmp = None
        if folder is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="cflab_vbench_")
            folder = self._tmp.name
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        stage = stage or StageConfig(step_rate_hz=4000.0, settle_s=0.01)
        self.board = EmulatedBoard()
        self.dynamixel = EmulatedDynamixel(ids=(1, 2)) if servos else None
        try:
            cal = synthetic_mini40_calibration()
            cal = type(cal)(cal.matrix, serial="FT-VIRTUAL")
            write_ati_calibration(self.folder / "FT-VIRTUAL.cal", cal, basic_dz=5.0)
            render_twin_video(self.folder / "camera.avi", n_frames, stage.microsteps_per_sample,
                              seed)
            hw = HardwareConfig(
                serial=SerialPortConfig(port=self.board.port, connect_timeout_s=2.0),
                daq=DaqConfig(calibration_file="FT-VIRTUAL.cal", driver="virtual",
                              samples_per_read=10, rate_hz=1000.0),
                camera=CameraDeviceConfig(path="camera.avi", loop=True),
                servos=ServosConfig(port=self.dynamixel.port) if servos else None)
            self.config = RigConfig(backend="hardware", stage=stage, hardware=hw)
            self.rig_file = save_config(self.config, self.folder / "virtual_bench.toml")
        except BaseException:
            self.close()
            raise
        log.info("virtual bench in %s: board %s, servos %s", self.folder, self.board.port,
                 self.dynamixel.port if self.dynamixel else None)

    def open(self, seed: int = 0) -> Rig:
        """Open the bench drivers on the stand-ins (what ``open_rig(self.rig_file,
        backend="hardware", seed=seed)`` does)."""
        return open_bench_rig(self.config, base_dir=self.folder,
                              nidaqmx_factory=virtual_nidaqmx_factory(self.config, seed))

    def close(self) -> None:
        """Stop the emulators and remove a temporary folder."""
        self.board.close()
        if self.dynamixel is not None:
            self.dynamixel.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> "VirtualBench":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def virtual_bench(folder: str | Path | None = None, **kwargs) -> VirtualBench:
    """Start a :class:`VirtualBench` (see there); ``.rig_file`` is the rig file to open."""
    return VirtualBench(folder, **kwargs)
