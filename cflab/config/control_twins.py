"""Configurations of the manipulator twins (the chapter-4 control plant and the 3D adaptive-imaging
twin). They are plain validated data, so experiments and notebooks can describe a twin without
importing :mod:`cflab.sim`; :func:`cflab.open_rig` opens the twin they describe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cflab._validation import (
    FINITE,
    NONNEG,
    POSITIVE,
    Flag,
    Integer,
    Optional,
    Real,
    Validated,
    check,
)

__all__ = ["ManipulatorConfig", "AdaptiveImagingConfig", "WAVEFORMS"]

#: Heartbeat-surface waveforms of the manipulator twin.
WAVEFORMS = ("sine", "cardiac")


@dataclass(frozen=True)
class ManipulatorConfig(Validated):
    """The manipulator twin's parameters (SI units).

    Parameters
    ----------
    no_load_rpm : float
        Gear-motor output speed at full duty (5840-31ZY: 130 RPM).
    lead_m : float
        Lead-screw travel per revolution. The thesis gives only the motor (130 RPM); the
        default 60 mm (130 mm/s) is chosen so that the plant can produce the thesis's measured
        0.2 s step rise to 0.2 N (Fig 4.7): :func:`cflab.experiments.force_control.plant_limits`
        reports the resulting force rates and the fastest possible rise.
    motor_time_constant_s : float
        First-order speed time constant (20 ms, a small geared DC motor under light load).
    dead_band_pwm : int
        Duty below which the motor does not turn (static friction of the gear train).
    travel_min_m, travel_max_m : float
        Insertion end stops.
    initial_gap_m : float
        Distance along ``x`` from the unloaded tip to the surface at insertion 0.
    surface_stiffness_N_per_m : float or None
        Series compliance of the surface along its normal; None: rigid.
    camera_fps : float
        Frame rate (30 frames/s, like fluoroscopy and the C920).
    frame_latency_frames : int
        Frames of camera latency (the delivered frame was exposed this many frames earlier).
    command_latency_s : float
        Serial-link delay between sending a PWM command and the H-bridge applying it.
    physics_dt_s : float
        Fixed integration step of motor and surface.
    watchdog_s : float
        Firmware watchdog: the motor stops if no command arrives for this long.
    render : bool
        Render camera frames (False: the camera delivers "truth frames" ``[k, fx_N, fy_N]`` for
        fast surrogate runs, see :class:`ManipulatorCamera`).
    """

    _prefix = "manipulator"
    _constraints = {
        "no_load_rpm": Real(0.0, 1e5, lo_open=True), "lead_m": Real(0.0, 1.0, lo_open=True),
        "motor_time_constant_s": Real(0.0, 100.0, lo_open=True),
        "camera_fps": Real(0.0, 1e4, lo_open=True), "physics_dt_s": Real(0.0, 1.0, lo_open=True),
        "watchdog_s": Real(0.0, 100.0, lo_open=True),
        "initial_gap_m": Real(0.0, 1.0), "command_latency_s": Real(0.0, 100.0),
        "dead_band_pwm": Integer(0, 254), "frame_latency_frames": Integer(0, 1000),
        "travel_min_m": Real(-10.0, 10.0), "travel_max_m": Real(-10.0, 10.0),
        "surface_stiffness_N_per_m": Optional(POSITIVE), "render": Flag(),
    }

    no_load_rpm: float = 130.0
    lead_m: float = 0.06
    motor_time_constant_s: float = 0.02
    dead_band_pwm: int = 20
    travel_min_m: float = -0.010
    travel_max_m: float = 0.060
    initial_gap_m: float = 0.0005
    surface_stiffness_N_per_m: float | None = None
    camera_fps: float = 30.0
    frame_latency_frames: int = 1
    command_latency_s: float = 0.005
    physics_dt_s: float = 0.001
    watchdog_s: float = 0.5
    render: bool = True

    def _check_relations(self) -> None:
        check(self.travel_max_m > self.travel_min_m, "manipulator.travel_max_m",
              f"must exceed travel_min_m={self.travel_min_m}", self.travel_max_m)
        check(self.physics_dt_s <= 0.5 / self.camera_fps, "manipulator.physics_dt_s",
              f"must be at most half a frame period ({0.5 / self.camera_fps:.4f} s)",
              self.physics_dt_s)

    @property
    def max_speed_m_per_s(self) -> float:
        """No-load insertion speed at full duty, m/s (130 RPM × 60 mm = 130 mm/s)."""
        return self.no_load_rpm / 60.0 * self.lead_m

    @property
    def frame_period_s(self) -> float:
        """Camera frame period, s."""
        return 1.0 / self.camera_fps


@dataclass(frozen=True)
class AdaptiveImagingConfig(Validated):
    """Roll/knob servos, EM sensor and camera arm of the 3D twin (SI units).

    Parameters
    ----------
    roll_speed_rad_per_s, knob_speed_rad_per_s : float
        Servo profile speeds (Dynamixel XL430-W250: up to ≈ 6 rad/s no-load; the handle is rolled
        slowly, 0.25 rad/s assumed; knob 1 rad/s).
    knob_tip_angle_per_rad : float
        Pre-bend tip angle of the unloaded distal shaft per knob-servo radian (assumed 1).
    em_position_noise_m, em_rotation_noise_rad : float
        Per-sample Gaussian jitter of the EM pose (assumed 0.02 mm, 0.02°; Polhemus Liberty
        quotes 0.0038 mm / 0.0012° resolution and 0.76 mm / 0.15° RMS static *accuracy* — the
        latter a field distortion a lab must register away: an uncorrected 0.76 mm offset
        would shift the image by ≈ 3 px).
    mount_time_constant_s : float
        First-order lag of the arm's Cartesian motion.
    mount_max_speed_m_per_s, mount_max_angular_speed_rad_per_s : float
        Rate limits (KINOVA Gen2: ≈ 0.2 m/s linear; 0.15 m/s and 1.0 rad/s assumed).
    mount_latency_s : float
        Command latency of the arm.
    tracking_period_s : float
        Period of the tracking loop (EM read → arm command).
    """

    _prefix = "imaging"
    _constraints = {
        **{n: POSITIVE for n in ("roll_speed_rad_per_s", "knob_speed_rad_per_s",
                                 "mount_time_constant_s", "mount_max_speed_m_per_s",
                                 "mount_max_angular_speed_rad_per_s", "tracking_period_s")},
        **{n: NONNEG for n in ("em_position_noise_m", "em_rotation_noise_rad", "mount_latency_s")},
        "knob_tip_angle_per_rad": FINITE,
    }

    roll_speed_rad_per_s: float = 0.25
    knob_speed_rad_per_s: float = 1.0
    knob_tip_angle_per_rad: float = 1.0
    em_position_noise_m: float = 2.0e-5
    em_rotation_noise_rad: float = math.radians(0.02)
    mount_time_constant_s: float = 0.05
    mount_max_speed_m_per_s: float = 0.15
    mount_max_angular_speed_rad_per_s: float = 1.0
    mount_latency_s: float = 0.02
    tracking_period_s: float = 0.01
