"""Keep the data set's view of the bending plane: camera pose from the EM pose (§4.2.4).

The estimator was trained on frames in which the camera looks at the bending plane from a fixed
distance with its image plane parallel to it. That view is the pose ``T_CJ`` of the bending
plane (junction frame ``J``) in the camera frame
(:func:`cflab.imaging.frames.reference_plane_pose`). From an EM reading ``T_WS`` and the
sensor-to-junction offset ``T_SJ`` the camera pose that reproduces it is

.. math:: T_{WC}^* = T_{WS}\\,T_{SJ}\\,T_{CJ}^{-1}.

:class:`CameraTracker` low-passes the EM pose (time constant ``filter_time_constant_s``; the
sensor's noise would otherwise shake the camera), and re-commands the mount only when the
target has moved by more than a dead band (an arm is not sent sub-resolution moves; it also
keeps the view — and the twin's renderer cache — still at rest).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from cflab.imaging.frames import Pose, from_rotation_vector, rotation_vector
from cflab.imaging.interfaces import CameraMount, EMReading, EMTracker

__all__ = ["TrackingConfig", "target_camera_pose", "CameraTracker"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrackingConfig:
    """How the camera follows the bending plane.

    Parameters
    ----------
    plane_in_camera : Pose
        ``T_CJ`` of the data set's view (distance, image plane parallel to the bending plane).
    sensor_to_junction : Pose
        ``T_SJ``: the junction/bending-plane frame in the EM sensor's frame (identity when the
        sensor's axes are aligned with the shaft and the bending plane at the junction).
    filter_time_constant_s : float
        First-order low-pass of the EM pose, s (0: none).
    deadband_m, deadband_rad : float
        The mount is re-commanded only when the view (the junction's pose in the camera frame)
        would change by more than this (m / rad): 0.03 mm ≈ 0.12 px at the data set's distance.
    """

    plane_in_camera: Pose
    sensor_to_junction: Pose = field(default_factory=Pose)
    filter_time_constant_s: float = 0.03
    deadband_m: float = 3.0e-5
    deadband_rad: float = math.radians(0.1)

    def __post_init__(self) -> None:
        for n in ("plane_in_camera", "sensor_to_junction"):
            if not isinstance(getattr(self, n), Pose):
                raise ValueError(f"TrackingConfig.{n} must be a Pose")
        for n in ("filter_time_constant_s", "deadband_m", "deadband_rad"):
            v = getattr(self, n)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < 0:
                raise ValueError(f"TrackingConfig.{n} must be a finite number >= 0, got {v!r}")


def target_camera_pose(sensor_pose: Pose, config: TrackingConfig) -> Pose:
    """``T_WC* = T_WS T_SJ T_CJ⁻¹``: the camera pose that sees the plane as in the data set."""
    return sensor_pose @ config.sensor_to_junction @ config.plane_in_camera.inverse()


class CameraTracker:
    """Closed-loop camera placement: EM tracker → filtered junction pose → mount command.

    Parameters
    ----------
    tracker : EMTracker
    mount : CameraMount
    config : TrackingConfig

    Attributes
    ----------
    commands : int
        Mount commands sent so far.
    invalid_readings : int
        EM readings flagged invalid (ignored: the mount holds its last target).
    """

    def __init__(self, tracker: EMTracker, mount: CameraMount, config: TrackingConfig) -> None:
        if not isinstance(tracker, EMTracker) or not isinstance(mount, CameraMount):
            raise TypeError("tracker must implement EMTracker and mount CameraMount")
        self.tracker = tracker
        self.mount = mount
        self.config = config
        self._filtered: Pose | None = None
        self._t_s: float | None = None
        self._commanded: Pose | None = None
        self.commands = 0
        self.invalid_readings = 0

    def _filter(self, reading: EMReading) -> Pose:
        tau = self.config.filter_time_constant_s
        if self._filtered is None or tau == 0:
            self._filtered, self._t_s = reading.pose, reading.t_s
            return self._filtered
        dt = max(reading.t_s - (self._t_s or reading.t_s), 0.0)
        a = 1.0 - math.exp(-dt / tau) if dt > 0 else 0.0
        f = self._filtered
        p = f.position_m + a * (reading.pose.position_m - f.position_m)
        r = f.rotation @ from_rotation_vector(
            a * rotation_vector(f.rotation.T @ reading.pose.rotation))
        self._filtered, self._t_s = Pose(r, p), reading.t_s
        return self._filtered

    def target(self) -> Pose | None:
        """Current camera target ``T_WC*`` from the filtered EM pose (None before any reading)."""
        return None if self._filtered is None else target_camera_pose(self._filtered, self.config)

    def update(self) -> Pose | None:
        """Read the tracker once and re-command the mount if the target moved past the dead
        band; returns the target ``T_WC*`` (None while no valid reading has arrived)."""
        reading = self.tracker.read()
        if not reading.valid:
            self.invalid_readings += 1
            log.warning("EM reading at t=%.3f s invalid: camera holds its target", reading.t_s)
            return self.target()
        self._filter(reading)
        tgt = self.target()
        if self._commanded is not None:
            # dead band on the *view*: the junction's pose in the commanded vs the new camera
            j = self._filtered @ self.config.sensor_to_junction
            d_m, d_rad = (self._commanded.inverse() @ j).distance_to(tgt.inverse() @ j)
            if d_m <= self.config.deadband_m and d_rad <= self.config.deadband_rad:
                return tgt
        self.mount.move_to(tgt)
        self._commanded = tgt
        self.commands += 1
        return tgt

    def settle(self, clock, duration_s: float, period_s: float = 0.01) -> None:
        """Run :meth:`update` every ``period_s`` for ``duration_s`` on ``clock`` (which must
        advance the mount, e.g. the twin's clock)."""
        n = int(math.ceil(duration_s / period_s))
        for _ in range(n):
            self.update()
            clock.sleep(period_s)
