"""Device interfaces of adaptive imaging: the camera-holding arm and the EM tracker.

A lab implements these two :class:`typing.Protocol` classes for its hardware (a KINOVA Gen2 arm
holding the camera, a Polhemus 6-DoF sensor at the junction of the distal and stiff shaft);
the digital twin implements them in :mod:`cflab.sim.manipulator3d`. Frames and units: see
:mod:`cflab.imaging.frames` (all poses are in the rig frame ``W``, metres and rotation
matrices; times in seconds on the rig's clock).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from cflab.imaging.frames import Pose

__all__ = ["EMReading", "EMTracker", "CameraMount"]


@dataclass(frozen=True)
class EMReading:
    """One 6-DoF EM sample.

    Parameters
    ----------
    t_s : float
        Sample time on the rig clock, s.
    pose : Pose
        ``T_WS``: the EM sensor's pose in the rig frame ``W`` (the lab applies the
        transmitter-to-``W`` registration), metres.
    valid : bool
        False when the tracker reports a distorted field / sensor out of range.
    """

    t_s: float
    pose: Pose
    valid: bool = True


@runtime_checkable
class EMTracker(Protocol):
    """A 6-DoF electromagnetic tracker (Polhemus Liberty/Patriot class)."""

    def read(self) -> EMReading:
        """Latest sample of the sensor at the shaft junction (non-blocking)."""
        ...


@runtime_checkable
class CameraMount(Protocol):
    """The arm that holds the camera (KINOVA Gen2 class), commanded in Cartesian space."""

    def move_to(self, pose_wc: Pose) -> None:
        """Command the camera pose ``T_WC`` (camera frame ``C`` in ``W``, OpenCV axes);
        non-blocking: the arm moves there under its own speed limits."""
        ...

    def pose(self) -> Pose:
        """The camera pose ``T_WC`` now (from the arm's forward kinematics and the hand–eye
        calibration)."""
        ...

    def stop(self) -> None:
        """Stop moving (hold the current pose)."""
        ...
