"""The twin rig: protocols, stage limits, sensor arithmetic/noise/tare, camera determinism,
published stiffening, friction hysteresis."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from cflab.config import CatheterConfig, ContactConfig, RigConfig, SensorConfig
from cflab.devices import Camera, ForceSensor, Stage, TravelLimitError
from cflab.devices.ftsensor import gauges_to_wrench, quantize_volts, synthetic_mini40_calibration
from cflab.rigs import open_rig
from cflab.sim.catheter import cantilever_shape
from cflab.sim.twin import UniplanarTwin


def test_devices_implement_protocols():
    rig = open_rig()
    assert isinstance(rig.camera, Camera)
    assert isinstance(rig.sensor, ForceSensor)
    assert isinstance(rig.stage, Stage)
    assert rig.backend == "twin" and rig.camera.frame_size == (640, 480)


def test_stage_steps_and_limits():
    rig = open_rig()
    st = rig.stage
    assert st.step_m == pytest.approx(0.010 / 1600)
    t0 = rig.clock.now_s()
    st.move_steps(3)
    assert st.position_steps == 3 and rig.clock.now_s() > t0
    with pytest.raises(TravelLimitError, match="outside the travel limits"):
        st.move_steps(10 ** 6)
    assert st.position_steps == 3  # refused move did not move
    with pytest.raises(ValueError, match="integer"):
        st.move_steps(1.5)


def test_published_stiffening_default():
    """stiffening_m=0.0312 gives EI_eff = 6.8e-4 N·m² at a 1 rad tip angle (DIGEST.md)."""
    cat = CatheterConfig()
    L, EI, a = cat.length_m, cat.ei_Nm2, cat.stiffening_m

    def tip_angle(P, stiff):
        c = cantilever_shape(L, EI, (0.0, P), n_points=201, stiffening_m=stiff)
        d = c[-1] - c[-2]
        return np.arctan2(d[1], d[0])

    p_lin = brentq(lambda P: tip_angle(P, 0.0) - 1.0, 0.01, 5.0)
    p_stiff = brentq(lambda P: tip_angle(P, a) - 1.0, 0.01, 5.0)
    ei_eff = EI * p_stiff / p_lin
    assert ei_eff == pytest.approx(6.8e-4, rel=0.01)


def test_sensor_arithmetic_round_trip():
    cal = synthetic_mini40_calibration()
    w = np.array([0.3, -0.2, 0.1, 0.001, -0.002, 0.003])
    v = np.linalg.solve(cal.matrix, w)
    np.testing.assert_allclose(gauges_to_wrench(v + 0.5, cal, bias_V=np.full(6, 0.5)), w,
                               atol=1e-12)
    q = quantize_volts(np.array([0.0001, 9.9999, -12.0]), 16, 10.0)
    lsb = 20.0 / 65536
    np.testing.assert_allclose(q / lsb, np.round(q / lsb))
    assert q[2] == -10.0 and q[1] <= 10.0 - lsb
    with pytest.raises(ValueError, match="6 gauge channels"):
        gauges_to_wrench(np.zeros(5), cal)


def test_sensor_noise_tare_and_resolution():
    rig = open_rig(seed=5)
    raw0 = rig.sensor.read()  # before tare: bridge offsets dominate
    assert abs(raw0.fx_N) + abs(raw0.fy_N) > 0.05
    rig.sensor.tare()
    r = np.array([[f.fx_N, f.fy_N] for f in (rig.sensor.read() for _ in range(400))])
    assert np.abs(r.mean(axis=0)).max() < 0.002          # tare removed the bias
    std = r.std(axis=0)
    assert np.all((std > 0.0005) & (std < 0.005))         # about 1/200 N resolution


def test_sensor_drift_is_slow_and_tare_removes_it():
    cfg = RigConfig(sensor=SensorConfig(drift_V=0.01, gauge_noise_V=0.0))
    tw = UniplanarTwin(cfg, seed=1)
    tw.sensor.tare()
    f0 = tw.sensor.read()
    tw.clock.sleep(300.0)
    f1 = tw.sensor.read()
    assert abs(f1.fx_N - f0.fx_N) + abs(f1.fy_N - f0.fy_N) > 0.003  # it drifts
    tw.sensor.tare()
    f2 = tw.sensor.read()
    assert abs(f2.fx_N) < 0.002 and abs(f2.fy_N) < 0.002


def test_measured_force_follows_true_force_under_load():
    rig = open_rig(seed=2)
    rig.sensor.tare()
    rig.stage.move_steps(3000)
    truth = rig.twin.tip_force_N
    assert np.linalg.norm(truth) > 0.1
    meas = np.mean([[f.fx_N, f.fy_N] for f in (rig.sensor.read() for _ in range(50))], axis=0)
    np.testing.assert_allclose(meas, truth, atol=0.004)


def test_camera_frames_keyed_by_seed_and_frame_number():
    a, b, c = open_rig(seed=1), open_rig(seed=1), open_rig(seed=2)
    fa, fb, fc = a.camera.grab(), b.camera.grab(), c.camera.grab()
    assert fa.dtype == np.uint8 and fa.shape == (480, 640)
    assert np.array_equal(fa, fb) and not np.array_equal(fa, fc)
    assert not np.array_equal(a.camera.grab(), fa)  # next frame: new noise


def test_frame_shows_bending():
    rig = open_rig(seed=0)
    straight = rig.twin.centreline_px()
    rig.stage.move_steps(4000)
    bent = rig.twin.centreline_px()
    assert bent[-1, 1] < straight[-1, 1] - 50  # the tip rose in the image (y down)
    frame = rig.camera.grab()
    u, v = np.round(bent[len(bent) // 2]).astype(int)
    assert frame[v, u] < 100  # the shaft is where the mechanics put it


def test_friction_hysteresis_and_contact_states():
    """Loading then unloading at the same stage positions: forces differ with friction, not
    without."""

    def cycle(mu):
        tw = UniplanarTwin(RigConfig(contact=ContactConfig(mu=mu)), seed=0)
        up, down, modes = [], [], set()
        for _ in range(300):
            tw.stage.move_steps(10)
            up.append(tw.tip_force_N.copy())
            modes.add(tw.state.mode)
        for _ in range(300):
            down.append(tw.tip_force_N.copy())
            tw.stage.move_steps(-10)
            modes.add(tw.state.mode)
        return np.array(up), np.array(down[::-1]), modes

    up, down, modes = cycle(0.3)
    gap = np.linalg.norm(up - down, axis=1).max()
    assert gap > 0.01 and "stick" in modes and "slip" in modes
    up0, down0, _ = cycle(0.0)
    assert np.linalg.norm(up0 - down0, axis=1).max() < 1e-6


def test_resume_replays_contact_history():
    from cflab.devices import ResumePoint

    a = UniplanarTwin(RigConfig(), seed=4)
    steps = []
    for d in [3] * 50 + [-3] * 20:
        a.stage.move_steps(d)
        steps.append(a.stage.position_steps)
    b = UniplanarTwin(RigConfig(), seed=4)
    b.resume(ResumePoint(stage_steps=steps, samples_done=len(steps), t_s=a.clock.now_s(),
                         tare=[0.0] * 6))
    assert b.state == a.state and np.array_equal(b.tip_force_N, a.tip_force_N)
    a.stage.move_steps(-3)
    b.stage.move_steps(-3)
    assert np.array_equal(b.tip_force_N, a.tip_force_N)
