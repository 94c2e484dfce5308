"""Rig configuration: frozen, validated dataclasses, loadable from and savable to TOML or JSON.

Every quantity is in SI units with the unit in the field name. Construction validates each field
and raises :class:`ValueError` naming it (``catheter.length_m must be > 0, got -1``). Loading a
file adds the file name and the dotted path of the offending field to the message.

The twin-specific parts (camera placement, contact face, sensor noise) live beside the physical
parameters because a real bench has the same quantities. The optional ``hardware`` section
(:class:`HardwareConfig`: serial port, pins, DAQ, camera device, servos) describes a real bench
for ``open_rig(..., backend="hardware")``; the twin ignores it. Relative file names in it are
resolved against the rig file's folder.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from ._validate import check as _check
from ._validate import finite as _finite
from ._validate import nonneg as _nonneg
from ._validate import positive as _positive

__all__ = [
    "CameraConfig",
    "CatheterConfig",
    "ContactConfig",
    "StageConfig",
    "SensorConfig",
    "RigConfig",
    "SerialPortConfig",
    "PinsConfig",
    "HeartbeatDriveConfig",
    "DaqConfig",
    "CameraDeviceConfig",
    "ServoConfig",
    "ServosConfig",
    "HardwareConfig",
    "load_config",
    "save_config",
    "config_to_dict",
    "config_from_dict",
]

BACKENDS = ("twin", "hardware")


@dataclass(frozen=True)
class CameraConfig:
    """Camera intrinsics (OpenCV pinhole + Brown–Conrady) and, for the twin, its placement.

    Defaults are the thesis's calibration of the Logitech C920 at 640×480 (DIGEST.md, §2.3.2).

    Parameters
    ----------
    fx_px, fy_px, cx_px, cy_px : float
        Focal lengths and principal point in pixels.
    dist : tuple of 5 float
        Distortion ``(k1, k2, p1, p2, k3)``.
    width_px, height_px : int
        Image size in pixels.
    distance_m : float
        Twin only: distance from the camera centre to the bending plane along the optical axis.
    base_px : tuple of 2 float
        Twin only: ideal (undistorted) pixel where the clamped base of the shaft appears.
    noise_std : float
        Twin only: standard deviation of the sensor's read noise in grey levels. Source:
        assumed — the thesis reports no image noise and we have no measurement of its C920;
        plausible range 1–5 grey levels for an 8-bit webcam frame under bench lighting. 2.0 was
        set in the first commit, before the twin or any result existed, and has not been tuned.

    Notes
    -----
    The twin's default placement (0.168 m, clamp at x = 8 px, the holder's right end just
    inside the left border) makes the straight shaft span about 250 px and the catheter run
    from the left border to x ≈ 262 px. That is the span the thesis's chapter-3 feature
    dimensions imply (skip 5/15/24 → 53/18/11 points → 106/36/22 features; see
    ``cflab.vision.features``), so full-length twin frames give the thesis's dimensions.
    """

    fx_px: float = 645.0
    fy_px: float = 643.0
    cx_px: float = 330.0
    cy_px: float = 225.0
    dist: tuple[float, float, float, float, float] = (0.0372, -0.00811, -0.00427, 0.000751, -0.272)
    width_px: int = 640
    height_px: int = 480
    distance_m: float = 0.168
    base_px: tuple[float, float] = (8.0, 330.0)
    noise_std: float = 2.0

    def __post_init__(self) -> None:
        for name in ("fx_px", "fy_px", "distance_m"):
            _positive(f"camera.{name}", getattr(self, name))
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            _check(isinstance(v, int) and not isinstance(v, bool) and v > 0, f"camera.{name}",
                   "must be a positive integer", v)
        _finite("camera.cx_px", self.cx_px)
        _finite("camera.cy_px", self.cy_px)
        _check(0 <= self.cx_px < self.width_px, "camera.cx_px", f"must lie inside [0, {self.width_px})",
               self.cx_px)
        _check(0 <= self.cy_px < self.height_px, "camera.cy_px",
               f"must lie inside [0, {self.height_px})", self.cy_px)
        _check(len(self.dist) == 5, "camera.dist", "must hold 5 coefficients (k1, k2, p1, p2, k3)",
               self.dist)
        for i, v in enumerate(self.dist):
            _finite(f"camera.dist[{i}]", v)
        _check(len(self.base_px) == 2, "camera.base_px", "must be (x, y)", self.base_px)
        for i, v in enumerate(self.base_px):
            _finite(f"camera.base_px[{i}]", v)
        _nonneg("camera.noise_std", self.noise_std)


@dataclass(frozen=True)
class CatheterConfig:
    """The deflectable distal shaft, modelled as an inextensible elastica.

    Defaults from published 7 Fr measurements (DIGEST.md): flexible length 65 mm, EI 4.3e-4 N·m²
    at small deflection stiffening to 6.8e-4 N·m² at a 1 rad tip angle, 2.33 mm outer
    diameter. ``stiffening_m = 0.0312`` reproduces that stiffening: under a lateral tip load
    that turns the tip by 1 rad, a linear elastica would need EI = 6.8e-4 N·m² to carry the
    same load (checked in ``tests/test_twin.py``).

    Parameters
    ----------
    length_m : float
        Flexible length from the clamp (third holder) to the tip.
    ei_Nm2 : float
        Flexural rigidity at small curvature.
    stiffening_m : float
        Curvature stiffening: bending moment ``M = EI·κ·(1 + stiffening_m·|κ|)``. 0 is linear.
    diameter_m : float
        Outer diameter (7 Fr = 2.33 mm).
    """

    length_m: float = 0.065
    ei_Nm2: float = 4.3e-4
    stiffening_m: float = 0.0312
    diameter_m: float = 2.33e-3

    def __post_init__(self) -> None:
        _positive("catheter.length_m", self.length_m)
        _positive("catheter.ei_Nm2", self.ei_Nm2)
        _nonneg("catheter.stiffening_m", self.stiffening_m)
        _positive("catheter.diameter_m", self.diameter_m)


@dataclass(frozen=True)
class ContactConfig:
    """The force sensor's face pushed against the tip by the stage (twin).

    Parameters
    ----------
    face_angle_deg : float
        Tilt of the face normal from the +y (bending) axis toward −x; 0 pushes purely laterally.
        Source: assumed — the thesis gives no geometry of the sensor mount (its Fig 2.2 shows
        the sensor's axes, the text no angle). Range: the field accepts −80…80°; roughly 30–60°
        gives what the thesis records, a load with both an Fx and an Fy part (notebook 02's
        Fig 2.7 shows both on the twin's ramp). 55° was set when the
        contact model was written (commit b901ec5, changed from 30°), before any model or
        control result existed; not tuned to a reported number.
    mu : float
        Coulomb friction coefficient between tip and face (the thesis gives none; 0.1, a
        smooth/wet contact, is also the control surface's — the manipulator twin uses this
        contact — so the estimator sees the same friction cone in the data set and the loop).
    gap_m : float
        Normal gap between the unloaded tip and the face at stage position 0 (0: first contact
        at the first sample).
    face_centre_offset_m : float
        Where the sensor's face centre sits relative to the contact point, along the face
        (m). Source: assumed — the thesis gives no mount geometry; the Mini40 is 40 mm across
        (its name), so a contact on the face lies within ±20 mm of its centre (the rendered
        block is 40 mm wide, ``SceneConfig.sensor_half_width_m``). −10 mm puts the tip on the
        face off-centre; set with the contact model (commit b901ec5) before any result. It
        moves the rendered sensor block and the torques of the sensor wrench; it does not
        enter Fx or Fy.
    """

    face_angle_deg: float = 55.0
    mu: float = 0.1
    gap_m: float = 0.0
    face_centre_offset_m: float = -0.010

    def __post_init__(self) -> None:
        _finite("contact.face_angle_deg", self.face_angle_deg)
        _finite("contact.face_centre_offset_m", self.face_centre_offset_m)
        _check(-80.0 <= self.face_angle_deg <= 80.0, "contact.face_angle_deg",
               "must lie in [-80, 80] degrees", self.face_angle_deg)
        _nonneg("contact.mu", self.mu)
        _nonneg("contact.gap_m", self.gap_m)


@dataclass(frozen=True)
class StageConfig:
    """Stepper-driven linear stage (17HS4401 on a TB6600-class driver, lead screw).

    Parameters
    ----------
    microsteps_per_rev : int
        Driver setting; the thesis uses 1600.
    lead_m : float
        Lead-screw travel per revolution (the thesis does not give it; 10 mm makes the
        thesis's 2000 × 3 micro-steps a 37.5 mm sweep that reaches about 0.38 N, above the
        control experiments' 0.3 N top level, so the estimator never extrapolates there).
    microsteps_per_sample : int
        Micro-steps commanded per acquisition sample (the thesis: 3).
    min_m, max_m : float
        Travel limits; a move that would leave them is refused.
    step_rate_hz : float
        Pulse rate used for moves (sets how long a move takes).
    settle_s : float
        Delay after the last pulse before the acknowledge.
    """

    microsteps_per_rev: int = 1600
    lead_m: float = 0.010
    microsteps_per_sample: int = 3
    min_m: float = -0.005
    max_m: float = 0.040
    step_rate_hz: float = 800.0
    settle_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("microsteps_per_rev", "microsteps_per_sample"):
            v = getattr(self, name)
            _check(isinstance(v, int) and not isinstance(v, bool) and v > 0, f"stage.{name}",
                   "must be a positive integer", v)
        _positive("stage.lead_m", self.lead_m)
        _finite("stage.min_m", self.min_m)
        _finite("stage.max_m", self.max_m)
        _check(self.max_m > self.min_m, "stage.max_m", f"must exceed stage.min_m={self.min_m}",
               self.max_m)
        _positive("stage.step_rate_hz", self.step_rate_hz)
        _nonneg("stage.settle_s", self.settle_s)

    @property
    def step_m(self) -> float:
        """Travel of one micro-step in metres."""
        return self.lead_m / self.microsteps_per_rev


@dataclass(frozen=True)
class SensorConfig:
    """Six-axis force/torque sensor read through a 16-bit DAQ (ATI Mini40-like).

    Parameters
    ----------
    adc_bits : int
        DAQ resolution.
    adc_range_V : float
        Symmetric input range (±V).
    gauge_noise_V : float
        Twin: white noise on each gauge voltage (sets a Fx/Fy noise of a few mN). Source:
        assumed — no noise figure of the thesis's bench is available. Range: from about one
        16-bit step of the ±10 V range (0.3 mV) to a few mV on an unshielded bench; 1.5 mV
        (changed from 4 mV when the twin's sensor was written, commit b901ec5, before any
        result) gives the Fx, Fy error notebook 02 measures. It is not derived from, and not
        comparable with, the Mini40's quoted 1/200 N resolution.
    drift_V : float
        Twin: amplitude of the slow bias drift on each gauge voltage.
    drift_period_s : float
        Twin: time scale of the drift.
    samples_per_read : int
        Readings averaged per ``read()``.
    """

    adc_bits: int = 16
    adc_range_V: float = 10.0
    gauge_noise_V: float = 0.0015
    drift_V: float = 0.001
    drift_period_s: float = 900.0
    samples_per_read: int = 4

    def __post_init__(self) -> None:
        _check(isinstance(self.adc_bits, int) and 8 <= self.adc_bits <= 24, "sensor.adc_bits",
               "must be an integer in [8, 24]", self.adc_bits)
        _positive("sensor.adc_range_V", self.adc_range_V)
        _nonneg("sensor.gauge_noise_V", self.gauge_noise_V)
        _nonneg("sensor.drift_V", self.drift_V)
        _positive("sensor.drift_period_s", self.drift_period_s)
        _check(isinstance(self.samples_per_read, int) and self.samples_per_read >= 1,
               "sensor.samples_per_read", "must be a positive integer", self.samples_per_read)


# --------------------------------------------------------------------------------------------
# the real bench (``[hardware]`` section of a rig file)


def _int(name: str, value: Any, lo: int | None = None, hi: int | None = None) -> None:
    ok = isinstance(value, int) and not isinstance(value, bool)
    if ok and lo is not None:
        ok = value >= lo
    if ok and hi is not None:
        ok = value <= hi
    rng = f" in [{lo}, {hi}]" if lo is not None and hi is not None else (
        f" >= {lo}" if lo is not None else "")
    _check(ok, name, f"must be an integer{rng}", value)


def _text(name: str, value: Any, allow_empty: bool = False) -> None:
    _check(isinstance(value, str) and (allow_empty or bool(value.strip())), name,
           "must be a non-empty string" if not allow_empty else "must be a string", value)


def _flag(name: str, value: Any) -> None:
    _check(isinstance(value, bool), name, "must be true or false", value)


@dataclass(frozen=True)
class SerialPortConfig:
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
    """

    port: str
    baudrate: int = 115200
    timeout_s: float = 0.5
    retries: int = 3
    watchdog_ms: int = 300
    connect_timeout_s: float = 3.0
    home_on_open: bool = True

    def __post_init__(self) -> None:
        _text("hardware.serial.port", self.port)
        _int("hardware.serial.baudrate", self.baudrate, 1)
        _positive("hardware.serial.timeout_s", self.timeout_s)
        _int("hardware.serial.retries", self.retries, 0, 20)
        _int("hardware.serial.watchdog_ms", self.watchdog_ms, 50, 10000)
        _positive("hardware.serial.connect_timeout_s", self.connect_timeout_s)
        _flag("hardware.serial.home_on_open", self.home_on_open)


#: The UNO pins the firmware uses (``firmware/PROTOCOL.md``); they are compiled in.
FIRMWARE_PINS = {"stage_step": 2, "stage_dir": 3, "motor_dir": 4, "motor_pwm": 5,
                 "heartbeat_step": 8, "heartbeat_dir": 9}


@dataclass(frozen=True)
class PinsConfig:
    """UNO pin numbers (``[hardware.pins]``), for the wiring documentation only.

    The firmware fixes them (``firmware/PROTOCOL.md``); a rig file that names other pins is
    refused, because the bench would not be wired as the firmware drives it.
    """

    stage_step: int = 2
    stage_dir: int = 3
    motor_dir: int = 4
    motor_pwm: int = 5
    heartbeat_step: int = 8
    heartbeat_dir: int = 9

    def __post_init__(self) -> None:
        for name, pin in FIRMWARE_PINS.items():
            v = getattr(self, name)
            _check(v == pin and isinstance(v, int) and not isinstance(v, bool),
                   f"hardware.pins.{name}",
                   f"must be D{pin} (fixed by the firmware, see cflab/hardware/firmware/PROTOCOL.md)",
                   v)


@dataclass(frozen=True)
class HeartbeatDriveConfig:
    """The heartbeat simulator's stepper drive (``[hardware.heartbeat]``).

    Parameters
    ----------
    microsteps_per_rev : int
        Driver micro-steps per revolution.
    lead_m : float
        Lead-screw travel per revolution, in metres.
    """

    microsteps_per_rev: int = 1600
    lead_m: float = 0.008

    def __post_init__(self) -> None:
        _int("hardware.heartbeat.microsteps_per_rev", self.microsteps_per_rev, 1)
        _positive("hardware.heartbeat.lead_m", self.lead_m)

    @property
    def step_m(self) -> float:
        """Surface travel of one heartbeat micro-step in metres."""
        return self.lead_m / self.microsteps_per_rev


DAQ_TERMINALS = ("DIFF", "RSE", "NRSE")
DAQ_TIMINGS = ("finite", "continuous")
DAQ_DRIVERS = ("nidaqmx", "virtual")


@dataclass(frozen=True)
class DaqConfig:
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
        ``virtual``: the twin-backed DAQ stand-in of :mod:`cflab.hardware.virtual` (virtual bench).
    """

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

    def __post_init__(self) -> None:
        _text("hardware.daq.calibration_file", self.calibration_file)
        _text("hardware.daq.device", self.device)
        _check(isinstance(self.channels, tuple) and len(self.channels) == 6, "hardware.daq.channels",
               "must name 6 analog inputs (one per gauge)", self.channels)
        for i, ch in enumerate(self.channels):
            _text(f"hardware.daq.channels[{i}]", ch)
        _check(len(set(self.channels)) == 6, "hardware.daq.channels", "must not repeat a channel",
               self.channels)
        _check(self.terminal in DAQ_TERMINALS, "hardware.daq.terminal", f"must be one of {DAQ_TERMINALS}",
               self.terminal)
        _finite("hardware.daq.min_V", self.min_V)
        _finite("hardware.daq.max_V", self.max_V)
        _check(self.max_V > self.min_V, "hardware.daq.max_V", f"must exceed min_V={self.min_V}",
               self.max_V)
        _positive("hardware.daq.rate_hz", self.rate_hz)
        _int("hardware.daq.samples_per_read", self.samples_per_read, 1, 100000)
        _check(self.timing in DAQ_TIMINGS, "hardware.daq.timing", f"must be one of {DAQ_TIMINGS}",
               self.timing)
        _positive("hardware.daq.timeout_s", self.timeout_s)
        _int("hardware.daq.tare_reads", self.tare_reads, 1, 10000)
        _check(len(self.force_signs) == 3, "hardware.daq.force_signs", "must hold 3 values",
               self.force_signs)
        for i, v in enumerate(self.force_signs):
            _finite(f"hardware.daq.force_signs[{i}]", v)
        _check(self.driver in DAQ_DRIVERS, "hardware.daq.driver", f"must be one of {DAQ_DRIVERS}",
               self.driver)


@dataclass(frozen=True)
class CameraDeviceConfig:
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
    """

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

    def __post_init__(self) -> None:
        _int("hardware.camera.index", self.index, 0)
        _text("hardware.camera.path", self.path, allow_empty=True)
        _int("hardware.camera.width_px", self.width_px, 1)
        _int("hardware.camera.height_px", self.height_px, 1)
        _flag("hardware.camera.auto_exposure", self.auto_exposure)
        _finite("hardware.camera.exposure", self.exposure)
        _text("hardware.camera.calibration_file", self.calibration_file, allow_empty=True)
        _flag("hardware.camera.grey", self.grey)
        _flag("hardware.camera.loop", self.loop)
        _positive("hardware.camera.open_timeout_s", self.open_timeout_s)


#: Dynamixel XL430-W250 position range in position-control mode (one turn).
XL430_TICKS_PER_REV = 4096


@dataclass(frozen=True)
class ServoConfig:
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

    id: int
    min_rad: float = -math.pi / 2
    max_rad: float = math.pi / 2
    zero_ticks: int = 2048

    def __post_init__(self) -> None:
        _int("servo.id", self.id, 0, 252)
        _finite("servo.min_rad", self.min_rad)
        _finite("servo.max_rad", self.max_rad)
        _check(self.max_rad > self.min_rad, "servo.max_rad", f"must exceed min_rad={self.min_rad}",
               self.max_rad)
        _int("servo.zero_ticks", self.zero_ticks, 0, XL430_TICKS_PER_REV - 1)
        lo = self.zero_ticks + self.min_rad * XL430_TICKS_PER_REV / (2 * math.pi)
        hi = self.zero_ticks + self.max_rad * XL430_TICKS_PER_REV / (2 * math.pi)
        _check(lo >= -1e-6, "servo.min_rad", "lies below tick 0 of the servo's single turn",
               self.min_rad)
        _check(hi <= XL430_TICKS_PER_REV - 1 + 1e-6, "servo.max_rad",
               "lies beyond tick 4095 of the servo's single turn", self.max_rad)


@dataclass(frozen=True)
class ServosConfig:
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

    port: str
    baudrate: int = 57600
    roll: ServoConfig = field(default_factory=lambda: ServoConfig(id=1))
    knob: ServoConfig = field(default_factory=lambda: ServoConfig(id=2))

    def __post_init__(self) -> None:
        _text("hardware.servos.port", self.port)
        _check(self.baudrate in (9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000, 4500000),
               "hardware.servos.baudrate", "must be an XL430 baud rate (57600, 115200, 1000000, ...)",
               self.baudrate)
        for name in ("roll", "knob"):
            _check(isinstance(getattr(self, name), ServoConfig), f"hardware.servos.{name}",
                   "must be a ServoConfig", getattr(self, name))
        _check(self.roll.id != self.knob.id, "hardware.servos.knob.id",
               f"must differ from roll.id={self.roll.id}", self.knob.id)


@dataclass(frozen=True)
class HardwareConfig:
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

    serial: SerialPortConfig
    daq: DaqConfig
    camera: CameraDeviceConfig = field(default_factory=CameraDeviceConfig)
    servos: ServosConfig | None = None
    pins: PinsConfig = field(default_factory=PinsConfig)
    heartbeat: HeartbeatDriveConfig = field(default_factory=HeartbeatDriveConfig)

    def __post_init__(self) -> None:
        for name, cls in (("serial", SerialPortConfig), ("daq", DaqConfig),
                          ("camera", CameraDeviceConfig), ("pins", PinsConfig),
                          ("heartbeat", HeartbeatDriveConfig)):
            _check(isinstance(getattr(self, name), cls), f"hardware.{name}",
                   f"must be a {cls.__name__}", getattr(self, name))
        _check(self.servos is None or isinstance(self.servos, ServosConfig), "hardware.servos",
               "must be a ServosConfig or absent", self.servos)


@dataclass(frozen=True)
class RigConfig:
    """The whole bench: which backend, and each device's configuration."""

    backend: str = "twin"
    camera: CameraConfig = field(default_factory=CameraConfig)
    catheter: CatheterConfig = field(default_factory=CatheterConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    stage: StageConfig = field(default_factory=StageConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    hardware: HardwareConfig | None = None

    def __post_init__(self) -> None:
        _check(self.backend in BACKENDS, "rig.backend", f"must be one of {BACKENDS}", self.backend)
        for name, cls in (("camera", CameraConfig), ("catheter", CatheterConfig),
                          ("contact", ContactConfig), ("stage", StageConfig),
                          ("sensor", SensorConfig)):
            _check(isinstance(getattr(self, name), cls), f"rig.{name}",
                   f"must be a {cls.__name__}", getattr(self, name))
        _check(self.hardware is None or isinstance(self.hardware, HardwareConfig), "rig.hardware",
               "must be a HardwareConfig or absent", self.hardware)


# --------------------------------------------------------------------------------------------
# (de)serialisation


def config_to_dict(cfg: Any) -> dict:
    """Turn a config dataclass (nested) into plain dicts, lists and numbers."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v):  # absent optional sections (None) are left out
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)
                    if getattr(v, f.name) is not None}
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v

    return conv(cfg)


def _coerce(value: Any, tp: Any, path: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ValueError(f"{path} must be a table/object, got {value!r}")
        return config_from_dict(tp, value, path)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{path} must be a list of {len(args)} numbers, got {value!r}")
        if len(value) != len(args):
            raise ValueError(f"{path} must hold {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        if len(args) == 1:
            return _coerce(value, args[0], path)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{path} must be a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{path} must be an integer, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"{path} must be a string, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{path} must be true or false, got {value!r}")
        return value
    return value


def config_from_dict(cls: type, data: dict, path: str | None = None) -> Any:
    """Build config dataclass ``cls`` from a dict, naming unknown, mistyped or invalid fields.

    Missing fields take their defaults; unknown fields are an error (a typo must not be ignored).
    """
    path = path or cls.__name__
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{path}: unknown field(s) {unknown}; expected some of {sorted(names)}")
    required = [f.name for f in dataclasses.fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    missing = [k for k in required if k not in data]
    if missing:
        raise ValueError(f"{path}: missing required field(s) "
                         f"{', '.join(f'{path}.{k}' for k in missing)}")
    kwargs = {k: _coerce(v, hints[k], f"{path}.{k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def load_config(path: str | Path, cls: type = RigConfig) -> Any:
    """Load a config from a ``.toml`` or ``.json`` file; errors name the file and the field."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read config file ({exc.strerror})") from None
    try:
        if path.suffix.lower() == ".toml":
            data = tomllib.loads(raw.decode("utf-8"))
        elif path.suffix.lower() == ".json":
            data = json.loads(raw)
        else:
            raise ValueError(f"{path}: unsupported config format {path.suffix!r} (use .toml or .json)")
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid {path.suffix[1:].upper()}: {exc}") from None
    try:
        return config_from_dict(cls, data, "rig" if cls is RigConfig else None)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def save_config(cfg: Any, path: str | Path) -> Path:
    """Save a config dataclass as ``.toml`` or ``.json`` (by the file suffix)."""
    path = Path(path)
    data = config_to_dict(cfg)
    if path.suffix.lower() == ".toml":
        path.write_text(tomli_w.dumps(data), encoding="utf-8")
    elif path.suffix.lower() == ".json":
        path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    else:
        raise ValueError(f"{path}: unsupported config format {path.suffix!r} (use .toml or .json)")
    return path
