"""Rig configuration: frozen, validated dataclasses, loadable from and savable to TOML or JSON.

Every quantity is in SI units with the unit in the field name. Construction validates each field
and raises :class:`ValueError` naming it (``catheter.length_m must be > 0, got -1``). Loading a
file adds the file name and the dotted path of the offending field to the message.

The twin-specific parts (camera placement, contact face, sensor noise) live beside the physical
parameters because a real bench has the same quantities; the hardware-driver sections (ports,
pins, calibration files) are added by the bench-driver work.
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

__all__ = [
    "CameraConfig",
    "CatheterConfig",
    "ContactConfig",
    "StageConfig",
    "SensorConfig",
    "RigConfig",
    "load_config",
    "save_config",
    "config_to_dict",
    "config_from_dict",
]

BACKENDS = ("twin", "hardware")


def _check(cond: bool, name: str, msg: str, value: Any) -> None:
    if not cond:
        raise ValueError(f"{name} {msg}, got {value!r}")


def _finite(name: str, value: Any) -> None:
    _check(isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value),
           name, "must be a finite number", value)


def _positive(name: str, value: Any) -> None:
    _finite(name, value)
    _check(value > 0, name, "must be > 0", value)


def _nonneg(name: str, value: Any) -> None:
    _finite(name, value)
    _check(value >= 0, name, "must be >= 0", value)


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
        Twin only: standard deviation of the sensor's read noise in grey levels.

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
    mu : float
        Coulomb friction coefficient between tip and face.
    gap_m : float
        Normal gap between the unloaded tip and the face at stage position 0 (0: first contact
        at the first sample).
    """

    face_angle_deg: float = 55.0
    mu: float = 0.3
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
        Lead-screw travel per revolution.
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
    lead_m: float = 0.008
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
        Twin: white noise on each gauge voltage (sets a Fx/Fy noise of a few mN).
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


@dataclass(frozen=True)
class RigConfig:
    """The whole bench: which backend, and each device's configuration."""

    backend: str = "twin"
    camera: CameraConfig = field(default_factory=CameraConfig)
    catheter: CatheterConfig = field(default_factory=CatheterConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    stage: StageConfig = field(default_factory=StageConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)

    def __post_init__(self) -> None:
        _check(self.backend in BACKENDS, "rig.backend", f"must be one of {BACKENDS}", self.backend)
        for name, cls in (("camera", CameraConfig), ("catheter", CatheterConfig),
                          ("contact", ContactConfig), ("stage", StageConfig),
                          ("sensor", SensorConfig)):
            _check(isinstance(getattr(self, name), cls), f"rig.{name}",
                   f"must be a {cls.__name__}", getattr(self, name))


# --------------------------------------------------------------------------------------------
# (de)serialisation


def config_to_dict(cfg: Any) -> dict:
    """Turn a config dataclass (nested) into plain dicts, lists and numbers."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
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
