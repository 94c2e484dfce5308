"""Rig configuration: frozen, validated dataclasses, loadable from and savable to TOML or JSON.

* :mod:`cflab.config.rig_config` — the physical rig: camera, catheter, contact, stage, sensor and
  :class:`RigConfig`;
* :mod:`cflab.config.hardware_section` — the real bench's ``[hardware]`` section (serial link, DAQ,
  camera device, servos);
* :mod:`cflab.config.io` — :func:`load_config` / :func:`save_config` (TOML, JSON).

Every quantity is in SI units with the unit in its name; a bad value raises
:class:`cflab.exceptions.ConfigError` (a ``ValueError``) naming the field, and a file adds its
name: ``rig.toml: rig.stage.lead_m must be a number, got 'eight'``.

Examples
--------
>>> from cflab.config import RigConfig, StageConfig
>>> cfg = RigConfig(stage=StageConfig(lead_m=0.008))
>>> round(cfg.stage.step_m * 1e6, 3)  # micro-step travel, µm
5.0
>>> StageConfig(lead_m=-1.0)
Traceback (most recent call last):
...
cflab.exceptions.ConfigError: stage.lead_m must be > 0, got -1.0
"""

from cflab.config.hardware_section import (
    DAQ_DRIVERS,
    DAQ_TERMINALS,
    DAQ_TIMINGS,
    FIRMWARE_PINS,
    WATCHDOG_MS,
    XL430_TICKS_PER_REV,
    CameraDeviceConfig,
    DaqConfig,
    HardwareConfig,
    HeartbeatDriveConfig,
    PinsConfig,
    SerialPortConfig,
    ServoConfig,
    ServosConfig,
)
from cflab.config.io import config_from_dict, config_to_dict, load_config, save_config
from cflab.config.realism import SOURCES, RealismConfig, rig_preset
from cflab.config.rig_config import (
    BACKENDS,
    CameraConfig,
    CatheterConfig,
    ContactConfig,
    RigConfig,
    SensorConfig,
    StageConfig,
)

__all__ = [
    "CameraConfig", "CatheterConfig", "ContactConfig", "StageConfig", "SensorConfig", "RigConfig",
    "SerialPortConfig", "PinsConfig", "HeartbeatDriveConfig", "DaqConfig", "CameraDeviceConfig",
    "ServoConfig", "ServosConfig", "HardwareConfig", "load_config", "save_config",
    "config_to_dict", "config_from_dict", "BACKENDS", "WATCHDOG_MS", "FIRMWARE_PINS",
    "XL430_TICKS_PER_REV", "DAQ_TERMINALS", "DAQ_TIMINGS", "DAQ_DRIVERS",
    "RealismConfig", "SOURCES", "rig_preset",
]
