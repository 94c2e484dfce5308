"""Adaptive imaging on the 3D twin with a real (quick) estimator: sweeps and the roll run."""

from __future__ import annotations

import numpy as np
import pytest

from cflab.experiments import adaptive_imaging as ex


@pytest.fixture(scope="module")
def sweeps(guarded):
    est, _ = guarded
    rolls = ex.roll_sweep(est, (0.0, 20.0, 40.0), n_frames=14, seed=0)
    knobs = ex.knob_sweep(est, (-0.3, -0.2, 0.2, 0.3), n_frames=10, seed=0)
    return rolls, knobs


def test_tracking_keeps_the_estimate_and_fixed_camera_degrades(sweeps):
    rolls, _ = sweeps
    m = ex.summary_metrics(rolls, rolls.iloc[:0], 0.0)
    assert m["mae_tracked_N"] <= 1.5 * m["mae_unrolled_N"], m
    assert m["mae_fixed_N"] >= 2.0 * m["mae_unrolled_N"], m
    fixed = rolls[(rolls.camera == "fixed") & (rolls.roll_deg >= 20)]
    assert fixed.flagged.mean() >= 0.95
    tracked = rolls[rolls.camera == "tracked"]
    assert tracked.flagged.mean() <= 0.1


def test_knob_off_neutral_is_flagged(sweeps):
    _, knobs = sweeps
    assert len(knobs) >= 20
    assert knobs.flagged.mean() >= 0.95


def test_closed_loop_roll_run(guarded):
    est, _ = guarded
    tracked, _tw = ex.roll_run(est, tracking=True, roll_deg=40.0, t_roll_s=1.5, duration_s=5.0)
    fixed, _tw2 = ex.roll_run(est, tracking=False, roll_deg=40.0, t_roll_s=1.5, duration_s=5.0)
    for r in (tracked, fixed):
        assert np.nanmax(r.truth_f_N) < 0.45
    assert tracked.stop_reason == "completed", tracked.stop_reason
    assert fixed.stop_reason in ("out_of_distribution", "catheter_lost")
    assert fixed.t_stop_s > 1.5
    assert fixed.truth_f_N[-1] < 0.01  # retracted: no contact at the end
