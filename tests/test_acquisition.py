"""Acquisition on the twin: the protocol, the plan, crash safety under SIGKILL, resume identity."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from cflab.acquisition import AcquisitionPlan, acquire
from cflab.config import StageConfig
from cflab.dataset import DatasetError, load_dataset
from cflab.rigs import open_rig

N = 36
SEED = 3


def _acquire_ref(path, n=N, seed=SEED, **kw):
    with open_rig(seed=seed) as rig:
        return acquire(rig, path, AcquisitionPlan(n_samples=n), seed=seed, progress=False, **kw)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    path = tmp_path_factory.mktemp("acq") / "ref"
    _acquire_ref(path)
    return path


def test_plan_steps():
    assert AcquisitionPlan(n_samples=5).step_deltas().tolist() == [3] * 5
    d = AcquisitionPlan(n_samples=8, cycles=2).step_deltas().tolist()
    assert d == [3, 3, -3, -3, 3, 3, -3, -3]
    with pytest.raises(ValueError, match="plan.n_samples"):
        AcquisitionPlan(n_samples=0)
    with pytest.raises(ValueError, match="too small"):
        AcquisitionPlan(n_samples=3, cycles=2)


def test_reference_dataset_layout(reference):
    ds = load_dataset(reference)
    assert len(ds) == N and ds.image_size == (640, 480)
    t = ds.table
    assert t["stage_steps"].tolist() == [3 * (i + 1) for i in range(N)]
    # the rig's documented stage (README, thesis §2.3): 1600 micro-steps per revolution on a
    # 10 mm lead, i.e. 6.25 µm per micro-step, written out here rather than taken from StageConfig
    stage = ds.meta["identity"]["rig"]["stage"]
    assert (stage["microsteps_per_rev"], stage["lead_m"]) == (1600, 0.010), stage
    np.testing.assert_allclose(t["stage_m"], t["stage_steps"] * 6.25e-6, rtol=1e-12)
    assert np.all(np.diff(t["t_s"]) > 0)
    assert set(t["contact"]) <= {"free", "stick", "slip"}
    meta = ds.meta
    assert meta["seed"] == SEED and meta["planned_samples"] == N and meta["backend"] == "twin"
    assert len(meta["tare"]) == 6 and "cflab_version" in meta and "created" in meta
    # measured forces follow the twin's truth within the sensor's noise and drift
    err = ds.forces_N - ds.true_forces_N
    assert np.abs(err).max() < 0.02
    # the load grows from first contact: the last sample pushes harder than the first
    assert np.linalg.norm(ds.true_forces_N[-1]) > np.linalg.norm(ds.true_forces_N[0]) + 0.001


def test_refuses_different_configuration(reference, tmp_path):
    import shutil

    path = tmp_path / "copy"
    shutil.copytree(reference, path)
    with pytest.raises(DatasetError, match="different configuration"):
        _acquire_ref(path, seed=SEED + 1, resume=True)
    res = _acquire_ref(path, n=4, seed=SEED + 1, overwrite=True)
    assert res.n_samples == 4 and len(load_dataset(path)) == 4


def test_travel_limit_stops_acquisition_cleanly(tmp_path):
    """A plan that runs past the stage's limit is refused before the first move (issue 21:
    it used to fail only after the samples within the travel), and nothing is created; a move
    the stage refuses during the run still leaves what was stored loadable."""
    from cflab.config import RigConfig
    from cflab.devices import TravelLimitError
    from cflab.sim.twin import open_twin_rig

    rig = open_twin_rig(RigConfig(stage=StageConfig(max_m=10 * StageConfig().step_m)))
    with pytest.raises(TravelLimitError, match="leaves the stage travel at sample 3"):
        acquire(rig, tmp_path / "lim", AcquisitionPlan(n_samples=5), progress=False)
    assert rig.stage.position_steps == 0 and not (tmp_path / "lim").exists()
    rig = open_twin_rig(RigConfig(stage=StageConfig(max_m=10 * StageConfig().step_m)))
    real_move = rig.stage.move_steps
    calls = []

    def move(n):  # the stage refuses the 4th move itself (e.g. a limit switch)
        calls.append(n)
        if len(calls) == 4:
            raise TravelLimitError("outside the travel limits (limit switch)")
        real_move(n)

    rig.stage.move_steps = move
    with pytest.raises(TravelLimitError, match="outside the travel limits"):
        acquire(rig, tmp_path / "lim2", AcquisitionPlan(n_samples=5, microsteps_per_sample=2),
                progress=False)
    assert len(load_dataset(tmp_path / "lim2")) == 3


def _cli(out, *extra):
    return [sys.executable, "-m", "cflab", "acquire", "--backend", "sim", "--n-samples", str(N),
            "--seed", str(SEED), "--out", str(out), "--no-progress", *extra]


def _rows(path):
    try:
        return max(0, (path / "forces.csv").read_bytes().count(b"\n") - 1)
    except FileNotFoundError:
        return 0


def test_sigkill_and_resume_is_identical_to_uninterrupted(reference, tmp_path):
    """Kill a real acquisition process (SIGKILL) at random moments; resume; compare bytes."""
    rng = np.random.default_rng(20221)
    out = tmp_path / "killed"
    kills = 0
    targets = sorted(rng.choice(np.arange(1, N - 2), size=4, replace=False).tolist())
    for k in targets:
        args = _cli(out, "--resume") if out.exists() else _cli(out)
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 60
        while _rows(out) < k and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.0005)
        time.sleep(float(rng.uniform(0, 0.02)))  # land anywhere inside a sample's write
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            kills += 1
        proc.wait()
        # after every kill the folder is a loadable data set (or has no sample yet)
        if _rows(out):
            assert len(load_dataset(out)) == _rows(out)
    assert kills >= 3
    done = subprocess.run(_cli(out, "--resume"), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    ds, ref = load_dataset(out), load_dataset(reference)
    assert len(ds) == N and ds.table["index"].tolist() == list(range(N))
    assert (out / "forces.csv").read_bytes() == (reference / "forces.csv").read_bytes()
    for i in range(N):
        assert ds.image_path(i).read_bytes() == ref.image_path(i).read_bytes(), f"image {i}"
    assert sorted(p.name for p in (out / "images").iterdir()) == \
        sorted(p.name for p in (reference / "images").iterdir())


def test_cli_reports_bad_folder_clearly(reference, tmp_path):
    r = subprocess.run(_cli(reference), capture_output=True, text=True)  # no --resume
    assert r.returncode == 2 and "already holds a data set" in r.stderr
