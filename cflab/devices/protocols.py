"""Device interfaces: one :class:`typing.Protocol` per device kind, and the :class:`Rig` bundle.

The digital twin (:mod:`cflab.sim`) and the hardware drivers (:mod:`cflab.hardware`) both
implement these, so the acquisition and control loops never know which one they drive.
Conventions: SI units, forces in N in the bending-plane frame (x along the clamped shaft's
unloaded tangent, y toward the side the shaft bends under positive fy), images 8-bit.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from cflab.exceptions import DeviceError

log = logging.getLogger(__name__)

__all__ = ["ForceReading", "Camera", "ForceSensor", "Stage", "InsertionMotor", "Heartbeat",
           "Clock", "ResumePoint", "Rig"]


@dataclass(frozen=True)
class ForceReading:
    """One force-sensor reading (averaged over the sensor's samples), tare removed.

    Attributes
    ----------
    fx_N, fy_N, fz_N : float
        Force components in newtons.
    t_s : float
        Time of the reading on the rig's clock, in seconds.
    """

    fx_N: float
    fy_N: float
    fz_N: float
    t_s: float


@runtime_checkable
class Camera(Protocol):
    """A camera that returns the latest frame."""

    @property
    def frame_size(self) -> tuple[int, int]:
        """(width_px, height_px)."""

    def grab(self) -> np.ndarray:
        """Return the latest frame as an 8-bit grey (H, W) or BGR (H, W, 3) array."""


@runtime_checkable
class ForceSensor(Protocol):
    """A multi-axis force sensor with tare."""

    def read(self) -> ForceReading:
        """Read the current force (tare removed)."""

    def tare(self) -> list[float]:
        """Take the current raw signal as zero; return the tare offsets (JSON-serialisable)."""

    def set_tare(self, offsets: list[float]) -> None:
        """Restore tare offsets previously returned by :meth:`tare` (used when resuming)."""


@runtime_checkable
class Stage(Protocol):
    """A stepper-driven linear stage with travel limits."""

    @property
    def position_steps(self) -> int:
        """Current position in micro-steps from the origin."""

    @property
    def step_m(self) -> float:
        """Travel of one micro-step in metres."""

    @property
    def limits_m(self) -> tuple[float, float]:
        """(min_m, max_m) travel limits."""

    def move_steps(self, n: int) -> None:
        """Move by ``n`` micro-steps (signed); block until the move is acknowledged.

        Raises :class:`TravelLimitError` (and does not move) if the target leaves the limits.
        """


@runtime_checkable
class InsertionMotor(Protocol):
    """The geared DC motor that inserts the catheter, driven through an H-bridge.

    The command is a signed PWM duty: ``-255 … 255``; the magnitude goes to the H-bridge's PWM
    pin (0…255, as in the thesis) and the sign to its direction pin (positive = insert, toward
    the tissue; negative = retract). Values outside the range are clamped by the driver.
    """

    def set_pwm(self, pwm: int) -> None:
        """Command a signed duty (−255…255)."""

    def stop(self) -> None:
        """Duty 0 at once (also what the firmware's watchdog does when commands stop)."""


@runtime_checkable
class Heartbeat(Protocol):
    """The stepper-driven heartbeat simulator that moves the tissue surface."""

    def start(self, amplitude_m: float, rate_hz: float) -> None:
        """Oscillate the surface sinusoidally with this amplitude (m, zero-to-peak) and rate."""

    def stop(self) -> None:
        """Stop oscillating and hold the surface at its rest position."""


@runtime_checkable
class Clock(Protocol):
    """Time source: simulated for the twin, the wall clock for hardware."""

    def now_s(self) -> float:
        """Seconds since the rig was opened."""

    def sleep(self, dt_s: float) -> None:
        """Wait ``dt_s`` seconds (the twin advances its simulated time)."""


@dataclass(frozen=True)
class ResumePoint:
    """What an interrupted acquisition had done, read back from the data set.

    Attributes
    ----------
    stage_steps : list of int
        Stage position (micro-steps) after each stored sample, in order.
    samples_done : int
        Number of stored samples (each took one move, one frame and one force reading).
    t_s : float
        Rig clock at the end of the last stored sample.
    tare : list of float
        Tare offsets in use.
    """

    stage_steps: list[int]
    samples_done: int
    t_s: float
    tare: list[float]


@dataclass
class Rig:
    """The bench as the loops see it: camera, force sensor, stage and clock.

    Attributes
    ----------
    backend : str
        ``"twin"`` or ``"hardware"``.
    camera, sensor, stage, clock
        Devices implementing the protocols above.
    config : object
        The configuration the rig was opened with (recorded in data-set metadata).
    twin : object or None
        The twin's simulator, for ground truth (``None`` on hardware).
    motor : InsertionMotor or None
        The insertion motor (control experiments).
    heartbeat : Heartbeat or None
        The heartbeat simulator.
    servos : dict
        Named servos (e.g. ``"roll"``, ``"knob"``) of the manipulator.
    extras : dict
        Backend-specific handles for bring-up and diagnostics, e.g. on the bench ``"link"``
        (the UNO's :class:`~cflab.hardware.serial_link.SerialLink`), ``"ati"`` (the parsed
        calibration file) and ``"base_dir"``; also reachable as attributes (``rig.link``).
    resume_moves_stage : bool
        Hardware: :meth:`resume` moves the stage back to the data set's last position
        (the bench does); otherwise a stage found elsewhere is an error.
    """

    backend: str
    camera: Camera
    sensor: ForceSensor | None
    stage: Stage | None
    clock: Clock
    config: Any = None
    twin: Any = None
    motor: Any = None
    heartbeat: Any = None
    servos: dict = field(default_factory=dict)
    extras: dict = field(default_factory=dict)
    resume_moves_stage: bool = False
    _closers: list = field(default_factory=list, repr=False)

    def ground_truth(self) -> dict:
        """Twin only: true quantities of the current state (e.g. ``fx_true_N``); ``{}`` on
        hardware."""
        return self.twin.ground_truth() if self.twin is not None else {}

    def __getattr__(self, name: str) -> Any:
        extras = self.__dict__.get("extras") or {}
        if name in extras:
            return extras[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def resume(self, point: ResumePoint) -> None:
        """Bring the rig to the state an interrupted acquisition had reached: the twin restores
        its state; on hardware the stage must stand at the data set's last position (with
        ``resume_moves_stage`` it is moved back there first). Then the tare is restored."""
        if self.twin is not None:
            self.twin.resume(point)
        else:
            target = point.stage_steps[-1] if point.stage_steps else 0
            delta = target - self.stage.position_steps
            if delta and self.resume_moves_stage:
                log.warning("resuming: moving the stage %+d micro-steps back to the data set's "
                            "last position (%d)", delta, target)
                self.stage.move_steps(delta)
            if self.stage.position_steps != target:
                raise DeviceError(f"cannot resume: stage at {self.stage.position_steps} "
                                  f"micro-steps, the data set's last sample at {target}")
        self.sensor.set_tare(point.tare)

    def close(self) -> None:
        """Release all devices."""
        while self._closers:
            self._closers.pop()()

    def __enter__(self) -> "Rig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
