"""The real bench behind :class:`cflab.devices.Rig`, and the *virtual bench* that stands in for it.

:func:`open_bench_rig` composes the drivers a rig file's ``[hardware]`` section names:

* stage, insertion motor, heartbeat — :class:`cflab.hardware.serial_link.SerialLink` (UNO);
* force sensor — :class:`cflab.hardware.daq.DaqForceSensor` with the ATI calibration file;
* camera — :func:`cflab.hardware.camera.open_camera`;
* servos — :func:`cflab.hardware.dynamixel.open_servos` (``{"roll": ..., "knob": ...}``);
* clock — :class:`WallClock` (:class:`cflab.devices.WallClock`).

:class:`VirtualBench` starts software stand-ins for every part — an
:class:`~cflab.hardware.emulated_board.EmulatedBoard` and an
:class:`~cflab.hardware.virtual.EmulatedDynamixel` on ptys, a video file rendered by the twin,
an ATI-format calibration file, and ``daq.driver = "virtual"`` (the twin-backed ``nidaqmx``
stand-in whose wrench follows the stage through a private twin) — and writes a rig file for
them, so ``open_rig(file, backend="hardware")`` runs the whole hardware path without hardware.
Its video frames are pre-rendered (one per ``microsteps_per_sample`` of stage travel), so they
follow the acquisition's first loading run, not arbitrary moves; its forces follow the stage.
"""

from __future__ import annotations

import dataclasses
import logging
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import (CameraDeviceConfig, DaqConfig, HardwareConfig, RigConfig, SerialPortConfig,
                      ServosConfig, StageConfig, save_config)
from ..devices import DeviceError, ResumePoint, Rig, WallClock

__all__ = ["WallClock", "BenchRig", "open_bench_rig", "VirtualBench", "virtual_bench",
           "watchdog_check", "render_twin_video"]

log = logging.getLogger(__name__)


@dataclass
class BenchRig(Rig):
    """A :class:`Rig` on hardware, with the serial link and the bench's extras.

    Attributes
    ----------
    link : SerialLink
        The UNO link (``link.hello`` holds the firmware's handshake answer).
    ati : ATICalibration or None
        The parsed calibration file.
    base_dir : Path
        Folder relative file names were resolved against.
    """

    link: object = None
    ati: object = None
    base_dir: Path | None = None

    def resume(self, point: ResumePoint) -> None:
        """Move the stage back to the data set's last position (if it is elsewhere) and restore
        the tare, so an interrupted acquisition continues where it stopped."""
        target = point.stage_steps[-1] if point.stage_steps else 0
        delta = target - self.stage.position_steps
        if delta:
            log.warning("resuming: moving the stage %+d micro-steps back to the data set's last "
                        "position (%d)", delta, target)
            self.stage.move_steps(delta)
        if self.stage.position_steps != target:
            raise DeviceError(f"cannot resume: stage at {self.stage.position_steps} micro-steps, "
                              f"the data set's last sample at {target}")
        self.sensor.set_tare(point.tare)


def _resolve(base: Path, name: str) -> Path:
    p = Path(name)
    return p if p.is_absolute() else base / p


class _TwinMirror:
    """A private twin whose stage follows the bench stage: the virtual DAQ's wrench source."""

    def __init__(self, config: RigConfig, seed: int, stage) -> None:
        from ..sim.twin import UniplanarTwin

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


def open_bench_rig(config: RigConfig, *, base_dir: str | Path | None = None, seed: int = 0) -> BenchRig:
    """Open the bench a rig configuration describes.

    Parameters
    ----------
    config : RigConfig
        Must have a ``hardware`` section.
    base_dir : path, optional
        Folder against which relative file names are resolved (the rig file's folder); default
        the working directory.
    seed : int
        Seeds the virtual DAQ's noise (``daq.driver = "virtual"``); unused on real hardware.

    Returns
    -------
    BenchRig

    Raises
    ------
    ValueError
        No ``hardware`` section.
    DeviceError
        A part cannot be opened (subclasses name it: ``LinkLostError``, ``DaqNotInstalledError``,
        ``CameraError``, ``ServoError``...); everything opened so far is closed again.
    """
    from .ati import load_ati_calibration
    from .camera import open_camera
    from .daq import DaqForceSensor
    from .dynamixel import open_servos
    from .serial_link import SerialLink, SerialLinkConfig

    hw = config.hardware
    if hw is None:
        raise ValueError("rig.hardware: missing; the hardware backend needs a [hardware] section "
                         "(serial port, DAQ, camera, servos): see README, 'Pointing the notebooks "
                         "at a real rig'")
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    closers: list = []
    clock = WallClock()

    def close_all() -> None:
        while closers:
            try:
                closers.pop()()
            except Exception as exc:  # keep closing the rest
                log.warning("closing a bench device failed: %s", exc)

    try:
        s = hw.serial
        link = SerialLink(SerialLinkConfig(port=s.port, baudrate=s.baudrate, timeout_s=s.timeout_s,
                                           retries=s.retries, watchdog_ms=s.watchdog_ms,
                                           connect_timeout_s=s.connect_timeout_s,
                                           heartbeat_step_m=hw.heartbeat.step_m), config.stage)
        closers.append(link.close)
        if s.home_on_open and link.stage.position_steps:
            log.info("%s: stage at %d micro-steps, moving back to the origin", s.port,
                     link.stage.position_steps)
            link.stage.move_steps(-link.stage.position_steps)
        ati = load_ati_calibration(_resolve(base, hw.daq.calibration_file))
        module = None
        if hw.daq.driver == "virtual":
            from .virtual import FakeNidaqmx, twin_backed_volts

            mirror = _TwinMirror(config, seed, link.stage)
            module = FakeNidaqmx(twin_backed_volts(mirror.wrench, ati.calibration, seed=seed,
                                                   noise_V=config.sensor.gauge_noise_V),
                                 realtime=True)
        sensor = DaqForceSensor(hw.daq, ati.calibration, clock, nidaqmx_module=module)
        closers.append(sensor.close)
        camera = open_camera(hw.camera, base)
        closers.append(camera.close)
        servos: dict = {}
        if hw.servos is not None:
            bus, servos = open_servos(hw.servos)

            def release_servos(servos=servos, bus=bus) -> None:
                for sv in servos.values():
                    try:
                        sv.torque_off()
                    except DeviceError as exc:
                        log.warning("could not switch %s's torque off: %s", sv.name, exc)
                bus.close()

            closers.append(release_servos)
        else:
            log.info("no [hardware.servos] section: the rig has no servos")
    except BaseException:
        close_all()
        raise
    rig = BenchRig(backend="hardware", camera=camera, sensor=sensor, stage=link.stage, clock=clock,
                   config=config, twin=None, motor=link.motor, heartbeat=link.heartbeat,
                   servos=servos, link=link, ati=ati, base_dir=base)
    rig._closers.append(close_all)
    log.info("bench open: board protocol %s, sensor %s, camera %s, servos %s",
             link.hello[:1], ati.serial, getattr(camera, "name", "?"), sorted(servos))
    return rig


def watchdog_check(rig: BenchRig, pwm: int = 60, *, resolution_ms: float = 2.0,
                   max_trials: int = 16, first_silent_factor: float = 1.5) -> dict:
    """Measure the firmware's motor watchdog: the time from the last host line to duty 0.

    Any valid line resets the watchdog, so the host cannot watch the duty fall without
    feeding it. It measures by trials instead: each trial commands ``pwm`` (the last line),
    stays silent for a chosen interval (the keep-alive is stopped, as in a hung host), then
    sends ``PING``, which reports the duty and the watchdog flag (bit 2): tripped means the
    watchdog stopped the motor within that silent interval, not tripped means it had not yet.
    The first trial is silent for ``first_silent_factor`` (1.5) watchdog periods (it must
    trip), the second for half a period (it must not); then bisection until the bracket is at
    most ``resolution_ms`` wide.
    Silent intervals are measured on the host's monotonic clock between the calls that write
    the ``PWM`` and the ``PING`` lines (the link's transmission delay is the same for both and
    cancels). The motor is stopped after every trial. **Moves the insertion motor briefly**
    (about 3 s in all).

    Returns
    -------
    dict
        ``pwm_running`` (duty read back right after the command), ``pwm_after`` and
        ``tripped`` (after the first trial's ``first_silent_factor`` periods),
        ``watchdog_ms`` (configured), ``silent_ms_lo`` (the
        longest silence that did not trip), ``silent_ms_hi`` (the shortest that did),
        ``silent_ms`` (their midpoint: the measured time from the last host line to duty 0),
        ``trials`` (list of ``(silent_ms, tripped)``).
    """
    link = rig.link
    wd_ms = float(link.config.watchdog_ms)

    def trial(silent_ms: float) -> tuple[float, bool, int]:
        try:
            t0 = time.monotonic()
            rig.motor.set_pwm(pwm)  # the last line before the silence
            link._stop_keepalive()  # the host "hangs": no command reaches the board any more
            time.sleep(max(0.0, t0 + silent_ms / 1000.0 - time.monotonic()))
            t1 = time.monotonic()
            _, pwm_now, flags = link.ping()
        finally:
            rig.motor.stop()
        return (t1 - t0) * 1e3, bool(flags & 4), pwm_now

    rig.motor.set_pwm(pwm)
    try:
        _, pwm_running, _ = link.ping()
    finally:
        rig.motor.stop()
    trials = []
    silent, tripped, pwm_after = trial(first_silent_factor * wd_ms)
    trials.append((silent, tripped))
    lo, hi = float("nan"), (silent if tripped else float("nan"))
    if tripped:
        silent, t, _ = trial(0.5 * wd_ms)
        trials.append((silent, t))
        if not t:
            lo = silent
            while hi - lo > resolution_ms and len(trials) < max_trials:
                silent, t, _ = trial(0.5 * (lo + hi))
                trials.append((silent, t))
                if t:
                    hi = min(hi, silent)
                else:
                    lo = max(lo, silent)
    return {"pwm_running": pwm_running, "pwm_after": pwm_after, "tripped": tripped,
            "watchdog_ms": int(wd_ms), "silent_ms_lo": lo, "silent_ms_hi": hi,
            "silent_ms": 0.5 * (lo + hi), "trials": trials}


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

    from ..sim.twin import UniplanarTwin

    cfg = dataclasses.replace(config or RigConfig(), backend="twin", hardware=None)
    twin = UniplanarTwin(cfg, seed)
    rng = np.random.default_rng([seed, 21])
    size = (cfg.camera.width_px, cfg.camera.height_px)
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
        from .ati import write_ati_calibration
        from .emulated_board import EmulatedBoard
        from .virtual import EmulatedDynamixel
        from ..ftsensor import synthetic_mini40_calibration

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
            render_twin_video(self.folder / "camera.avi", n_frames, stage.microsteps_per_sample, seed)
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

    def open(self, seed: int = 0) -> BenchRig:
        """``open_rig(self.rig_file, backend="hardware")``."""
        from ..rigs import open_rig

        return open_rig(self.rig_file, backend="hardware", seed=seed)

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
