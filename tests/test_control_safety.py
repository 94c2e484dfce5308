"""Fault injection on the manipulator twin with a trained ForceEstimator in the loop: each fault
stops the loop with a logged reason, the true force never exceeds the ceiling by > 0.02 N, and
the loop ends safe (motor stopped; retracted to zero force where the motor is reachable)."""

from __future__ import annotations

import numpy as np
import pytest

from cflab.control import PDConfig, SafetyConfig, run_loop, step_reference
from cflab.sim.manipulator import open_manipulator_twin

PD = PDConfig(1300, 35, period_s=0.1)  # about the gains tune_gains finds at 100 ms


class RaiseAfter:
    def __init__(self, est, rig, t_s):
        self.est, self.rig, self.t_s = est, rig, t_s

    def predict(self, image):
        from cflab.vision import CatheterNotFoundError

        if self.rig.clock.now_s() >= self.t_s:
            raise CatheterNotFoundError("no catheter pixel in the first column")
        return self.est.predict(image)


class NaNAfter:
    def __init__(self, est, rig, t_s):
        self.est, self.rig, self.t_s = est, rig, t_s

    def predict(self, image):
        if self.rig.clock.now_s() >= self.t_s:
            return np.array([np.nan, np.nan])
        return self.est.predict(image)


def _check_safe(res, rig, ceiling_N, *, retracted=True):
    assert res.truth_f_N.max() <= ceiling_N + 0.02, res.truth_f_N.max()
    assert rig.twin.duty == 0, "motor not stopped"
    assert abs(rig.twin.speed_m_per_s) < 1e-3
    if retracted:
        assert rig.twin.force_magnitude_N < 0.005, "not retracted to zero force"


def test_ceiling_trips_and_retracts(estimator):
    rig = open_manipulator_twin()
    safety = SafetyConfig(ceiling_N=0.25)
    res = run_loop(rig, estimator, step_reference(0.35, 6.0), PD, safety=safety, name="ceiling")
    assert res.stop_reason == "ceiling"
    _check_safe(res, rig, 0.25)


def _fault_run(estimator, inject, t_fault=1.5):
    rig = open_manipulator_twin()
    est = inject(rig, estimator, t_fault)
    res = run_loop(rig, est, step_reference(0.2, 4.0), PD, name="fault")
    return rig, res


@pytest.mark.parametrize("fault,reason,retracted", [
    ("catheter", "catheter_lost", True),
    ("nan", "nan_estimate", True),
    ("frozen", "frozen_frames", True),
    ("missing", "camera_error", True),
    ("link", "link_lost", False),
])
def test_fault_stops_safely(estimator, fault, reason, retracted):
    def inject(rig, est, t):
        if fault == "catheter":
            return RaiseAfter(est, rig, t)
        elif fault == "nan":
            return NaNAfter(est, rig, t)
        elif fault == "frozen":
            rig.camera.freeze_after_s = t
        elif fault == "missing":
            rig.camera.fail_after_s = t
        elif fault == "link":
            rig.motor.fail_after_commands = int(t / PD.period_s)
        return est

    rig, res = _fault_run(estimator, inject)
    assert res.stop_reason == reason
    assert res.t_stop_s is not None and res.t_stop_s >= 1.4
    _check_safe(res, rig, 0.45, retracted=retracted)
    if fault == "link":
        assert rig.twin.watchdog_tripped


def test_pwm_always_clamped(estimator):
    rig = open_manipulator_twin()
    res = run_loop(rig, estimator, step_reference(0.2, 2.0), PDConfig(1e7, 1e5, period_s=0.1),
                   name="clamp")
    assert np.nanmax(np.abs(res.pwm)) <= 255
