"""Rig configuration: validation names the field; TOML/JSON round trips; file errors name the
file."""

from __future__ import annotations

import pytest

from cflab.camera import CameraModel
from cflab.config import (
    CameraConfig,
    CatheterConfig,
    ContactConfig,
    RigConfig,
    SensorConfig,
    StageConfig,
    load_config,
    save_config,
)


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_round_trip(tmp_path, suffix):
    cfg = RigConfig(catheter=CatheterConfig(length_m=0.06, ei_Nm2=5e-4),
                    stage=StageConfig(lead_m=0.004))
    path = save_config(cfg, tmp_path / f"rig{suffix}")
    assert load_config(path) == cfg


@pytest.mark.parametrize("cls, kwargs, field", [
    (CatheterConfig, {"length_m": -0.01}, "catheter.length_m"),
    (CatheterConfig, {"ei_Nm2": 0.0}, "catheter.ei_Nm2"),
    (CameraModel, {"cx_px": 700.0}, "camera.cx_px"),
    (CameraModel, {"dist": (0.1, 0.2)}, "camera.dist"),
    (CameraModel, {"width_px": 0}, "camera.width_px"),
    (CameraConfig, {"distance_m": 0.0}, "camera.distance_m"),
    (StageConfig, {"max_m": -1.0}, "stage.max_m"),
    (StageConfig, {"microsteps_per_rev": 0}, "stage.microsteps_per_rev"),
    (SensorConfig, {"adc_bits": 40}, "sensor.adc_bits"),
    (ContactConfig, {"mu": -0.1}, "contact.mu"),
    (RigConfig, {"backend": "mock"}, "rig.backend"),
])
def test_validation_names_field(cls, kwargs, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        cls(**kwargs)


def test_config_is_frozen():
    cfg = RigConfig()
    with pytest.raises(AttributeError):
        cfg.backend = "hardware"  # type: ignore[misc]


def test_file_errors_name_file_and_field(tmp_path):
    bad = tmp_path / "rig.toml"
    bad.write_text("[camera]\nfxx_px = 600\n")
    with pytest.raises(ValueError, match=r"rig\.toml.*rig\.camera.*fxx_px"):
        load_config(bad)
    bad.write_text("[stage]\nlead_m = 'eight'\n")
    with pytest.raises(ValueError, match=r"rig\.stage\.lead_m must be a number"):
        load_config(bad)
    bad.write_text("[catheter]\nlength_m = -2.0\n")
    with pytest.raises(ValueError, match=r"catheter\.length_m must be > 0"):
        load_config(bad)
    bad.write_text("this is = = not toml")
    with pytest.raises(ValueError, match=r"rig\.toml: not valid TOML"):
        load_config(bad)
    with pytest.raises(ValueError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    with pytest.raises(ValueError, match="unsupported config format"):
        (tmp_path / "rig.yaml").write_text("backend: twin\n")
        load_config(tmp_path / "rig.yaml")
