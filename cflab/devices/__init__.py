"""Device interfaces (foundation layer): one Protocol per device kind, the :class:`Rig` bundle,
the clocks, and the F/T gauge arithmetic shared by the twin and the DAQ driver.

* :mod:`cflab.devices.protocols` — ``Camera``, ``ForceSensor``, ``Stage``, ``InsertionMotor``,
  ``Heartbeat``, ``Clock``, :class:`ForceReading`, :class:`ResumePoint`, :class:`Rig`;
* :mod:`cflab.devices.clocks` — :class:`WallClock` (bench), :class:`SimClock` (twin);
* :mod:`cflab.devices.ftsensor` — gauge volts → wrench, DAQ quantisation.

The device errors (:class:`~cflab.exceptions.DeviceError`, ``TravelLimitError``,
``LinkLostError``) live in :mod:`cflab.exceptions` and are re-exported here.
"""

from cflab.devices.clocks import SimClock, WallClock
from cflab.devices.protocols import (
    Camera,
    Clock,
    ForceReading,
    ForceSensor,
    Heartbeat,
    InsertionMotor,
    ResumePoint,
    Rig,
    Stage,
)
from cflab.exceptions import DeviceError, LinkLostError, TravelLimitError

__all__ = ["Camera", "Clock", "ForceReading", "ForceSensor", "Heartbeat", "InsertionMotor",
           "ResumePoint", "Rig", "Stage", "SimClock", "WallClock", "DeviceError",
           "LinkLostError", "TravelLimitError"]
