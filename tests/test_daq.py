"""NI DAQ force-sensor driver against a stand-in at the nidaqmx API surface (no NI runtime here)."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from cflab.config import DaqConfig
from cflab.devices import ForceSensor, LinkLostError
from cflab.devices.ftsensor import gauges_to_wrench, synthetic_mini40_calibration
from cflab.hardware.daq import DaqDriverError, DaqForceSensor, DaqNotInstalledError, DaqTimeoutError
from cflab.hardware.emulators.fake_nidaqmx import FakeNidaqmx, FakeTask, twin_backed_volts

CAL = synthetic_mini40_calibration()
CFG = DaqConfig(calibration_file="x.cal", samples_per_read=5)


def test_stand_in_matches_the_real_nidaqmx_signatures():
    nidaqmx = pytest.importorskip("nidaqmx")
    from nidaqmx.task import Task, Timing
    from nidaqmx.task.collections import AIChannelCollection

    def names(f):
        return [p for p in inspect.signature(f).parameters][:4]

    assert names(FakeTask.read) == names(Task.read)
    fake_chan = inspect.signature(FakeNidaqmx().Task().ai_channels.add_ai_voltage_chan).parameters
    for p in ("physical_channel", "terminal_config", "min_val", "max_val"):
        assert (p in inspect.signature(AIChannelCollection.add_ai_voltage_chan).parameters
                and p in fake_chan)
    real_t = inspect.signature(Timing.cfg_samp_clk_timing).parameters
    fake_t = inspect.signature(FakeNidaqmx().Task().timing.cfg_samp_clk_timing).parameters
    assert list(real_t)[1:] == list(fake_t)
    assert FakeNidaqmx().errors.DaqReadError is nidaqmx.errors.DaqReadError


def test_real_nidaqmx_without_runtime_says_so_in_one_sentence():
    pytest.importorskip("nidaqmx")
    with pytest.raises(DaqNotInstalledError) as exc:
        DaqForceSensor(CFG, CAL)  # the real package: NI-DAQmx is not installed on this machine
    msg = str(exc.value)
    assert "NI-DAQmx runtime is not installed" in msg and "Dev1" in msg and "\n" not in msg


def test_stand_in_without_runtime_gives_the_same_error():
    with pytest.raises(DaqNotInstalledError, match="NI-DAQmx runtime is not installed"):
        DaqForceSensor(CFG, CAL, nidaqmx_module=FakeNidaqmx(runtime_installed=False))


def test_channels_timing_and_averaged_conversion():
    rng = np.random.default_rng(0)
    samples = rng.uniform(-1, 1, (5, 6))
    fake = FakeNidaqmx(lambda n: samples[:n])
    s = DaqForceSensor(CFG, CAL, nidaqmx_module=fake)
    assert isinstance(s, ForceSensor)
    task = fake.tasks[0]
    assert [c["physical_channel"] for c in task.channels] == [f"Dev1/ai{i}" for i in range(6)]
    assert all(c["terminal_config"] == fake.constants.TerminalConfiguration.DIFF
               and (c["min_val"], c["max_val"]) == (-10.0, 10.0) for c in task.channels)
    assert task.rate_hz == 1000.0 and task.samps_per_chan == 5
    assert task.sample_mode == fake.constants.AcquisitionType.FINITE
    r = s.read()
    w = gauges_to_wrench(samples.mean(axis=0), CAL)
    assert (r.fx_N, r.fy_N, r.fz_N) == pytest.approx(tuple(w[:3]), abs=1e-12)
    s.close()
    assert task.closed


def test_read_returns_list_of_lists_like_nidaqmx():
    fake = FakeNidaqmx(lambda n: np.arange(n * 6, dtype=float).reshape(n, 6))
    t = fake.Task()
    for i in range(2):
        t.ai_channels.add_ai_voltage_chan(f"Dev1/ai{i}")
    t.timing.cfg_samp_clk_timing(1000.0, samps_per_chan=3)
    assert t.read(number_of_samples_per_channel=3) == [[0.0, 6.0, 12.0], [1.0, 7.0, 13.0]]
    assert t.read() == [0.0, 1.0]


def test_tare_removes_the_offsets_and_set_tare_restores_them():
    bias = np.array([0.3, -0.2, 0.1, 0.05, -0.4, 0.25])
    fake = FakeNidaqmx(lambda n: np.tile(bias, (n, 1)))
    s = DaqForceSensor(CFG, CAL, nidaqmx_module=fake)
    offsets = s.tare()
    assert offsets == pytest.approx(bias.tolist())
    r = s.read()
    assert abs(r.fx_N) < 1e-9 and abs(r.fy_N) < 1e-9
    s.set_tare([0.0] * 6)
    assert s.read().fx_N == pytest.approx(gauges_to_wrench(bias, CAL)[0])
    with pytest.raises(ValueError, match="6 finite"):
        s.set_tare([0.0] * 5)


def test_twin_backed_stand_in_recovers_the_wrench():
    wrench = np.array([0.2, -0.15, 0.5, 0.01, -0.02, 0.003])
    fake = FakeNidaqmx(twin_backed_volts(lambda: wrench, CAL, seed=1, noise_V=0.0))
    s = DaqForceSensor(CFG, CAL, nidaqmx_module=fake)
    zero = np.zeros(6)
    src = {"w": zero}
    fake.volts_source = twin_backed_volts(lambda: src["w"], CAL, seed=1, noise_V=0.0)
    s.tare()
    src["w"] = wrench
    r = s.read()
    assert (r.fx_N, r.fy_N, r.fz_N) == pytest.approx(tuple(wrench[:3]), abs=2e-3)  # 16-bit LSB


@pytest.mark.parametrize("cfg, match", [
    (DaqConfig(calibration_file="x", channels=("ai0", "ai1", "ai2", "ai3", "ai4", "ai9")),
     r"add input Dev1/ai9: Physical channel specified does not exist.*-200170"),
    (DaqConfig(calibration_file="x", device="Dev7"),
     r"add input Dev7/ai0: Device identifier is invalid.*-200220"),
])
def test_bad_physical_channel_is_a_named_error(cfg, match):
    fake = FakeNidaqmx()
    with pytest.raises(DaqDriverError, match=match):
        DaqForceSensor(cfg, CAL, nidaqmx_module=fake)
    assert fake.tasks[0].closed


def test_read_timeout_is_a_link_lost_error():
    fake = FakeNidaqmx()
    s = DaqForceSensor(CFG, CAL, nidaqmx_module=fake)
    fake.fail_reads = 1
    with pytest.raises(DaqTimeoutError, match=r"read 5 samples.*-200284") as exc:
        s.read()
    assert isinstance(exc.value, LinkLostError)
    s.read()  # the next read works again


def test_wrong_channel_count_in_the_data_is_a_named_error():
    fake = FakeNidaqmx(lambda n: np.zeros((n, 6)))
    s = DaqForceSensor(CFG, CAL, nidaqmx_module=fake)
    fake.tasks[0].channels.pop()  # the task now reads 5 channels
    with pytest.raises(DaqDriverError,
                       match=r"expected 6 channels x 5 samples, got data of shape \(5, 5\)"):
        s.read()


def test_continuous_timing_reads_the_most_recent_samples():
    fake = FakeNidaqmx()
    DaqForceSensor(DaqConfig(calibration_file="x", timing="continuous", samples_per_read=20), CAL,
                   nidaqmx_module=fake)
    t = fake.tasks[0]
    assert t.started and t.sample_mode == fake.constants.AcquisitionType.CONTINUOUS
    assert t.in_stream.relative_to == fake.constants.ReadRelativeTo.MOST_RECENT_SAMPLE
    assert t.in_stream.offset == -20


def test_saturated_gauge_is_logged(caplog):
    fake = FakeNidaqmx(lambda n: np.full((n, 6), 10.0))
    s = DaqForceSensor(CFG, CAL, nidaqmx_module=fake)
    s.raw_volts()
    assert "overloaded or unplugged" in caplog.text
