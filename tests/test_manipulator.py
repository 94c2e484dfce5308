"""The manipulator twin: motor (sign, clamp, dead band, speed, lag, latency, watchdog),
heartbeat, surface compliance, camera latency, protocols."""

from __future__ import annotations

import numpy as np
import pytest

from cflab.devices import Camera, Clock, Heartbeat, InsertionMotor, LinkLostError
from cflab.sim.manipulator import (
    ManipulatorConfig,
    ManipulatorTwin,
    heartbeat_waveform,
    open_manipulator_twin,
)


def fast(**kw):
    return ManipulatorConfig(render=False, **kw)


def test_protocols():
    rig = open_manipulator_twin(fast())
    assert isinstance(rig.motor, InsertionMotor)
    assert isinstance(rig.heartbeat, Heartbeat)
    assert isinstance(rig.clock, Clock)
    assert isinstance(rig.camera, Camera)


def test_config_validation():
    with pytest.raises(ValueError, match="lead_m"):
        ManipulatorConfig(lead_m=0)
    with pytest.raises(ValueError, match="dead_band_pwm"):
        ManipulatorConfig(dead_band_pwm=300)
    with pytest.raises(ValueError, match="physics_dt_s"):
        ManipulatorConfig(physics_dt_s=0.03)
    assert ManipulatorConfig().max_speed_m_per_s == pytest.approx(130 / 60 * 0.060)


def test_full_duty_speed_clamp_sign_and_dead_band():
    rig = open_manipulator_twin(fast(travel_min_m=-0.1, travel_max_m=0.1))  # no end stop in reach
    rig.motor.set_pwm(1000)  # clamped to 255
    assert rig.motor.last_pwm == 255 and rig.motor.direction == 1
    rig.clock.sleep(0.4)
    assert rig.twin.speed_m_per_s == pytest.approx(rig.twin.config.max_speed_m_per_s, rel=1e-3)
    rig.motor.set_pwm(-1000)
    assert rig.motor.last_pwm == -255 and rig.motor.direction == 0
    rig.clock.sleep(0.4)
    assert rig.twin.speed_m_per_s == pytest.approx(-rig.twin.config.max_speed_m_per_s, rel=1e-3)
    rig.motor.set_pwm(15)  # inside the dead band
    rig.clock.sleep(0.4)
    assert abs(rig.twin.speed_m_per_s) < 1e-4


def test_first_order_lag_and_command_latency():
    cfg = fast(motor_time_constant_s=0.05, command_latency_s=0.005)
    tw = ManipulatorTwin(cfg)
    tw.command(255)
    tw.advance(0.005)
    assert tw.speed_m_per_s == 0.0  # not applied before the link latency
    tw.advance(0.05)
    assert tw.speed_m_per_s == pytest.approx(cfg.max_speed_m_per_s * (1 - np.exp(-1)), rel=0.03)


def test_watchdog_stops_motor_without_commands():
    tw = ManipulatorTwin(fast(watchdog_s=0.2))
    tw.command(200)
    tw.advance(0.5)
    assert tw.watchdog_tripped and tw.duty == 0


def test_force_grows_with_insertion_and_compliance_softens():
    rigid, soft = ManipulatorTwin(fast()), ManipulatorTwin(fast(surface_stiffness_N_per_m=20.0))
    for tw in (rigid, soft):
        tw.command(255)
        tw.advance(0.45)
        tw.command(0)
        tw.advance(0.3)
    assert rigid.insertion_m == pytest.approx(soft.insertion_m, rel=1e-6)
    assert rigid.force_magnitude_N > 0.05
    assert 0 < soft.force_magnitude_N < rigid.force_magnitude_N
    # series spring: the surface gave way by F_n / k along the normal
    n = soft.face.unit_normal
    retreat = (soft.insertion_m - soft.stage_m) * soft._dn
    assert retreat == pytest.approx(float(n @ soft.force_N) / 20.0, rel=1e-3)


def test_heartbeat_moves_surface_and_force():
    rig = open_manipulator_twin(fast())
    rig.motor.set_pwm(255)
    rig.clock.sleep(0.5)
    rig.motor.set_pwm(0)
    rig.clock.sleep(0.2)
    rig.heartbeat.start(0.001, 1.0)
    f = []
    for _ in range(30):
        rig.clock.sleep(1 / 30)
        f.append(rig.twin.force_magnitude_N)
    assert np.ptp(f) > 0.005
    assert np.max(np.abs(rig.twin.surface_m)) <= 0.001 + 1e-12
    rig.heartbeat.stop()
    rig.clock.sleep(0.1)
    assert rig.twin.surface_m == 0.0
    c = heartbeat_waveform("cardiac", np.linspace(0, 1, 101))
    assert c.min() >= 0 and c.max() == pytest.approx(1.0, abs=5e-3)


def test_camera_delivers_frame_one_frame_late_and_renders():
    rig = open_manipulator_twin(ManipulatorConfig())
    rig.clock.sleep(0.2)
    k_now = rig.twin._frame_k
    truth = rig.twin.delivered_frame()
    assert truth[0] == k_now - 1
    img = rig.camera.grab()
    assert img.shape == (480, 640) and img.dtype == np.uint8
    assert rig.camera.grab() is img  # same delivered frame: cached, not re-rendered


def test_link_loss_injection_raises():
    rig = open_manipulator_twin(fast())
    rig.motor.fail_after_commands = 1
    rig.motor.set_pwm(10)
    with pytest.raises(LinkLostError):
        rig.motor.set_pwm(10)
