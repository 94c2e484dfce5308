"""Adaptive imaging (thesis §4.2.4): frames, device interfaces, camera tracking, OOD context.

* :mod:`cflab.imaging.frames` — :class:`Pose` and the rig / junction / camera frames;
* :mod:`cflab.imaging.interfaces` — :class:`CameraMount` and :class:`EMTracker` protocols;
* :mod:`cflab.imaging.tracking` — :class:`CameraTracker`: EM pose → camera pose command.

The twin implementations are in :mod:`cflab.sim.manipulator3d`.
"""

from cflab.imaging.frames import Pose, reference_plane_pose
from cflab.imaging.interfaces import CameraMount, EMReading, EMTracker
from cflab.imaging.tracking import CameraTracker, TrackingConfig, target_camera_pose

__all__ = ["Pose", "reference_plane_pose", "CameraMount", "EMReading", "EMTracker",
           "CameraTracker", "TrackingConfig", "target_camera_pose"]
