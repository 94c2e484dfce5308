"""The real bench's sections (``[hardware]`` of a rig file): serial link, pins, heartbeat drive,
DAQ, camera device, servos. The twin ignores them; relative file names are resolved against
the rig file's folder. :class:`SerialPortConfig` is the one serial-settings type: the host
driver (:class:`cflab.hardware.serial_link.SerialLink`) takes it as it is, and it owns the
motor watchdog's time (:data:`WATCHDOG_MS`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from cflab._validation import (
    FINITE,
    Flag,
    InstanceOf,
    Integer,
    OneOf,
    Real,
    Text,
    Validated,
    Vector,
    check,
)

__all__ = ["SerialPortConfig", "PinsConfig", "HeartbeatDriveConfig", "DaqConfig",
           "CameraDeviceConfig", "ServoConfig", "ServosConfig", "HardwareConfig", "WATCHDOG_MS",
           "WATCHDOG_RANGE_MS",
           "FIRMWARE_PINS", "XL430_TICKS_PER_REV", "DAQ_TERMINALS", "DAQ_TIMINGS", "DAQ_DRIVERS"]

#: Motor watchdog time (ms) the firmware uses from power-on and the host sends at the handshake:
#: with no valid line for this long the firmware zeroes the motor duty (firmware/PROTOCOL.md).
WATCHDOG_MS = 300
#: The range of watchdog times the firmware accepts (ms).
WATCHDOG_RANGE_MS = (50, 10_000)


@dataclass(frozen=True)
class SerialPortConfig(Validated):
    """The Arduino UNO's serial link (``[hardware.serial]``); see ``firmware/PROTOCOL.md``.

    Parameters
    ----------
    port : str
        Serial device, e.g. ``/dev/ttyACM0`` or ``COM3`` (required).
    baudrate : int
        Bits per second; the firmware uses 115200.
    timeout_s : float
        Reply timeout per attempt, in seconds (beyond a move's expected duration).
    retries : int
        Re-sends after a timeout or a corrupted exchange.
    watchdog_ms : int
        Motor watchdog time sent to the firmware, in milliseconds (50…10000).
    connect_timeout_s : float
        How long the handshake retries ``HELLO`` (an UNO resets when the port opens).
    home_on_open : bool
        If the board reports a non-zero stage position at the handshake, move back to 0 so
        every opened rig starts at the origin like the twin (an UNO that reset on opening
        reports 0 anyway: its origin is where the stage stood when the port was opened).
    keepalive : bool
        Send ``PING`` every ``watchdog_ms / 3`` while the motor duty is non-zero (off only in
        tests that let the watchdog fire).
    """

    _prefix = "hardware.serial"
    _constraints = {
        "port": Text(),
        "baudrate": Integer(1, 10_000_000),
        "timeout_s": Real(0.0, 3600.0, lo_open=True),
        "retries": Integer(0, 20),
        "watchdog_ms": Integer(*WATCHDOG_RANGE_MS),
        "connect_timeout_s": Real(0.0, 3600.0, lo_open=True),
        "home_on_open": Flag(),
        "keepalive": Flag(),
    }

    port: str
    baudrate: int = 115200
    timeout_s: float = 0.5
    retries: int = 3
    watchdog_ms: int = WATCHDOG_MS
    connect_timeout_s: float = 3.0
    home_on_open: bool = True
    keepalive: bool = True


FIRMWARE_PINS = {"stage_step": 2, "stage_dir": 3, "motor_dir": 4, "motor_pwm": 5,
                 "heartbeat_step": 8, "heartbeat_dir": 9}


@dataclass(frozen=True)
class PinsConfig(Validated):
    """UNO pin numbers (``[hardware.pins]``), for the wiring documentation only.

    The firmware fixes them (``firmware/PROTOCOL.md``); a rig file that names other pins is
    refused, because the bench would not be wired as the firmware drives it.
    """

    _prefix = "hardware.pins"
    _constraints = {}


    stage_step: int = 2
    stage_dir: int = 3
    motor_dir: int = 4
    motor_pwm: int = 5
    heartbeat_step: int = 8
    heartbeat_dir: int = 9

    def _check_relations(self) -> None:
        for name, pin in FIRMWARE_PINS.items():
            v = getattr(self, name)
            check(v == pin and isinstance(v, int) and not isinstance(v, bool),
                  f"hardware.pins.{name}",
                  f"must be D{pin} (fixed by the firmware, see "
                  "cflab/hardware/firmware/PROTOCOL.md)", v)


@dataclass(frozen=True)
class HeartbeatDriveConfig(Validated):
    """The heartbeat simulator's stepper drive (``[hardware.heartbeat]``).

    Parameters
    ----------
    microsteps_per_rev : int
        Driver micro-steps per revolution.
    lead_m : float
        Lead-screw travel per revolution, in metres.
    """

    _prefix = "hardware.heartbeat"
    _constraints = {
        "microsteps_per_rev": Integer(1, 1_000_000),
        "lead_m": Real(0.0, 1.0, lo_open=True),
    }

    microsteps_per_rev: int = 1600
    lead_m: float = 0.008


    @property
    def step_m(self) -> float:
        """Surface travel of one heartbeat micro-step in metres."""
        return self.lead_m / self.microsteps_per_rev


DAQ_TERMINALS = ("DIFF", "RSE", "NRSE")

DAQ_TIMINGS = ("finite", "continuous")

DAQ_DRIVERS = ("nidaqmx", "virtual")


@dataclass(frozen=True)
class DaqConfig(Validated):
    """The force sensor's DAQ (``[hardware.daq]``): an ATI Mini40 on a NI USB-6211.

    Parameters
    ----------
    calibration_file : str
        The transducer's ATI calibration file (``FTxxxxx.cal``, XML), required.
    device : str
        NI-DAQmx device name (NI MAX), e.g. ``"Dev1"``.
    channels : tuple of 6 str
        Analog inputs of gauges G0…G5, in the calibration file's order (``ai0`` … ``ai5``).
    terminal : {"DIFF", "RSE", "NRSE"}
        Input configuration; the Mini40's DAQ cable is differential.
    min_V, max_V : float
        Input range in volts (±10 V for the bipolar ±10 V transducer output).
    rate_hz : float
        Sample clock per channel, in Hz.
    samples_per_read : int
        Samples per channel averaged into one reading.
    timing : {"finite", "continuous"}
        ``finite``: each reading acquires ``samples_per_read`` fresh samples; ``continuous``:
        the task runs and each reading averages the most recent ``samples_per_read`` samples.
    timeout_s : float
        Read timeout in seconds.
    tare_reads : int
        Readings averaged by ``tare()``.
    force_signs : tuple of 3 float
        Multipliers from the transducer's Fx, Fy, Fz to the force on the tip in bending-plane
        axes (how the sensor is mounted). The thesis's mounting (and the twin's) needs none.
    driver : {"nidaqmx", "virtual"}
        ``virtual``: the twin-backed DAQ stand-in of the virtual bench
        (:mod:`cflab.hardware.emulators.fake_nidaqmx`, provided by :func:`cflab.open_rig`).
    """

    _prefix = "hardware.daq"
    _constraints = {
        "calibration_file": Text(),
        "device": Text(),
        "channels": Vector(6, Text(), what="must name 6 analog inputs (one per gauge)"),
        "terminal": OneOf(*DAQ_TERMINALS),
        "min_V": Real(-100.0, 100.0),
        "max_V": Real(-100.0, 100.0),
        "rate_hz": Real(0.0, 1e7, lo_open=True),
        "samples_per_read": Integer(1, 100000),
        "timing": OneOf(*DAQ_TIMINGS),
        "timeout_s": Real(0.0, 3600.0, lo_open=True),
        "tare_reads": Integer(1, 10000),
        "force_signs": Vector(3),
        "driver": OneOf(*DAQ_DRIVERS),
    }

    calibration_file: str
    device: str = "Dev1"
    channels: tuple[str, str, str, str, str, str] = ("ai0", "ai1", "ai2", "ai3", "ai4", "ai5")
    terminal: str = "DIFF"
    min_V: float = -10.0
    max_V: float = 10.0
    rate_hz: float = 1000.0
    samples_per_read: int = 10
    timing: str = "finite"
    timeout_s: float = 1.0
    tare_reads: int = 8
    force_signs: tuple[float, float, float] = (1.0, 1.0, 1.0)
    driver: str = "nidaqmx"

    def _check_relations(self) -> None:
        check(len(set(self.channels)) == 6, "hardware.daq.channels",
              "must not repeat a channel", self.channels)
        check(self.max_V > self.min_V, "hardware.daq.max_V", f"must exceed min_V={self.min_V}",
              self.max_V)


@dataclass(frozen=True)
class CameraDeviceConfig(Validated):
    """The camera device (``[hardware.camera]``): a Logitech C920 at 640×480.

    Parameters
    ----------
    index : int
        OpenCV device index (used when ``path`` is empty).
    path : str
        A device path (``/dev/video2``), stream URL, video file or image folder; overrides
        ``index``. Files and folders are read sequentially, one frame per ``grab()``.
    width_px, height_px : int
        Requested frame size; frames of another size are an error.
    auto_exposure : bool
        Leave exposure to the camera; ``false`` fixes it to ``exposure``.
    exposure : float
        ``CAP_PROP_EXPOSURE`` value when ``auto_exposure`` is false (driver units; on Linux
        V4L2 the C920 takes 3…2047 in 100 µs units).
    calibration_file : str
        Optional ``calibration.json`` (notebook 01); frames are undistorted with it.
    grey : bool
        Return 8-bit grey frames (as the twin does); ``false`` returns BGR.
    loop : bool
        Files and folders: start again at the end instead of raising.
    open_timeout_s : float
        How long to wait for the first frame, in seconds.
    new_frame_wait_s : float
        Live sources: how long ``grab()`` waits for a frame newer than the one it returned
        last before returning that one again (a repeat, which the control loop's frozen-frame
        check counts). 0 (default): never wait, so a control tick is not delayed by the camera.
    stale_after_s : float
        Live sources: ``grab()`` raises when the newest frame is older than this (a stalled
        stream), seconds; 0 (default): ``open_timeout_s``.
    """

    _prefix = "hardware.camera"
    _constraints = {
        "index": Integer(0, 1000),
        "path": Text(empty=True),
        "width_px": Integer(1, 100_000),
        "height_px": Integer(1, 100_000),
        "auto_exposure": Flag(),
        "exposure": FINITE,
        "calibration_file": Text(empty=True),
        "grey": Flag(),
        "loop": Flag(),
        "open_timeout_s": Real(0.0, 3600.0, lo_open=True),
        "new_frame_wait_s": Real(0.0, 60.0),
        "stale_after_s": Real(0.0, 3600.0),
    }

    index: int = 0
    path: str = ""
    width_px: int = 640
    height_px: int = 480
    auto_exposure: bool = True
    exposure: float = 0.0
    calibration_file: str = ""
    grey: bool = True
    loop: bool = False
    open_timeout_s: float = 3.0
    new_frame_wait_s: float = 0.0
    stale_after_s: float = 0.0


XL430_TICKS_PER_REV = 4096


@dataclass(frozen=True)
class ServoConfig(Validated):
    """One Dynamixel XL430-W250 (``[hardware.servos.roll]``, ``[hardware.servos.knob]``).

    Parameters
    ----------
    id : int
        Dynamixel ID (1…252).
    min_rad, max_rad : float
        Allowed goal range in radians around ``zero_ticks``; goals outside are refused.
    zero_ticks : int
        Position (0…4095 ticks) that is 0 rad.
    """

    _prefix = "servo"
    _constraints = {
        "id": Integer(0, 252),
        "min_rad": Real(-100.0, 100.0),
        "max_rad": Real(-100.0, 100.0),
        "zero_ticks": Integer(0, XL430_TICKS_PER_REV - 1),
    }

    id: int
    min_rad: float = -math.pi / 2
    max_rad: float = math.pi / 2
    zero_ticks: int = 2048

    def _check_relations(self) -> None:
        check(self.max_rad > self.min_rad, "servo.max_rad",
              f"must exceed min_rad={self.min_rad}", self.max_rad)
        lo = self.zero_ticks + self.min_rad * XL430_TICKS_PER_REV / (2 * math.pi)
        hi = self.zero_ticks + self.max_rad * XL430_TICKS_PER_REV / (2 * math.pi)
        check(lo >= -1e-6, "servo.min_rad", "lies below tick 0 of the servo's single turn",
              self.min_rad)
        check(hi <= XL430_TICKS_PER_REV - 1 + 1e-6, "servo.max_rad",
              "lies beyond tick 4095 of the servo's single turn", self.max_rad)


@dataclass(frozen=True)
class ServosConfig(Validated):
    """The manipulator's two servos on one Dynamixel bus (``[hardware.servos]``, Protocol 2.0).

    Parameters
    ----------
    port : str
        The U2D2 (or similar) serial device, e.g. ``/dev/ttyUSB0`` (required).
    baudrate : int
        Bus speed; XL430 factory default 57600.
    roll, knob : ServoConfig
        Handle roll (default ID 1) and deflection knob (default ID 2).
    """

    _prefix = "hardware.servos"
    _constraints = {
        "port": Text(),
        "baudrate": OneOf(9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000, 4500000),
        "roll": InstanceOf(ServoConfig),
        "knob": InstanceOf(ServoConfig),
    }

    port: str
    baudrate: int = 57600
    roll: ServoConfig = field(default_factory=lambda: ServoConfig(id=1))
    knob: ServoConfig = field(default_factory=lambda: ServoConfig(id=2))

    def _check_relations(self) -> None:
        check(self.roll.id != self.knob.id, "hardware.servos.knob.id",
              f"must differ from roll.id={self.roll.id}", self.knob.id)


@dataclass(frozen=True)
class HardwareConfig(Validated):
    """A real bench (``[hardware]``): which port, device and file each part uses.

    Parameters
    ----------
    serial : SerialPortConfig
        The Arduino UNO (stage, insertion motor, heartbeat), required.
    daq : DaqConfig
        The force sensor, required.
    camera : CameraDeviceConfig
    servos : ServosConfig or None
        The two manipulator servos; ``None``: a bench without them (``Rig.servos`` is empty).
    pins : PinsConfig
        Documentation of the wiring (fixed by the firmware).
    heartbeat : HeartbeatDriveConfig
    """

    _prefix = "hardware"
    _constraints = {
        "serial": InstanceOf(SerialPortConfig),
        "daq": InstanceOf(DaqConfig),
        "camera": InstanceOf(CameraDeviceConfig),
        "servos": InstanceOf(ServosConfig, optional=True),
        "pins": InstanceOf(PinsConfig),
        "heartbeat": InstanceOf(HeartbeatDriveConfig),
    }

    serial: SerialPortConfig
    daq: DaqConfig
    camera: CameraDeviceConfig = field(default_factory=CameraDeviceConfig)
    servos: ServosConfig | None = None
    pins: PinsConfig = field(default_factory=PinsConfig)
    heartbeat: HeartbeatDriveConfig = field(default_factory=HeartbeatDriveConfig)
