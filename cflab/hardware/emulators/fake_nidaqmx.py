"""A fake ``nidaqmx`` with the API surface the DAQ driver uses (``Task()`` as a context manager,
``ai_channels.add_ai_voltage_chan``, ``timing.cfg_samp_clk_timing``, ``in_stream``,
``read(number_of_samples_per_channel=...)`` returning list-of-lists, the ``constants`` and
``errors`` modules, :class:`DaqError`/:class:`DaqReadError` with NI's codes). Its volts come from
a callback, or — *twin-backed* — from a wrench callback through the inverse calibration, with
bridge offsets, noise and 16-bit quantisation like the twin.
"""

from __future__ import annotations

import logging
import time
import types
from typing import Callable

import numpy as np

from cflab.devices.ftsensor import FTCalibration, quantize_volts

__all__ = ["FakeNidaqmx", "FakeTask", "twin_backed_volts"]

log = logging.getLogger(__name__)


# ============================================================================================
# nidaqmx stand-in


def _real_or_fallback():
    """The real ``nidaqmx.constants``/``nidaqmx.errors`` if importable (no runtime needed)."""
    try:
        import nidaqmx.constants as constants
        import nidaqmx.errors as errors
        return constants, errors
    except ImportError:  # pragma: no cover - nidaqmx is a dependency of the bench extras
        import enum

        class Error(Exception):
            pass

        class DaqError(Error):
            def __init__(self, message, error_code, task_name=""):
                super().__init__(f"{message}\n\nStatus Code: {error_code}")
                self.error_code = int(error_code)

        class DaqReadError(DaqError):
            def __init__(self, message, error_code, samps_per_chan_read, task_name=""):
                super().__init__(message, error_code, task_name)
                self.samps_per_chan_read = samps_per_chan_read

        class DaqNotFoundError(Error):
            pass

        constants = types.SimpleNamespace(
            TerminalConfiguration=enum.Enum("TerminalConfiguration",
                                            {"RSE": 10083, "NRSE": 10078, "DIFF": 10106,
                                             "PSEUDO_DIFF": 12529, "DEFAULT": -1}),
            AcquisitionType=enum.Enum("AcquisitionType", {"FINITE": 10178, "CONTINUOUS": 10123}),
            ReadRelativeTo=enum.Enum("ReadRelativeTo", {"MOST_RECENT_SAMPLE": 10428,
                                                        "CURRENT_READ_POSITION": 10425}))
        errors = types.SimpleNamespace(Error=Error, DaqError=DaqError, DaqReadError=DaqReadError,
                                       DaqNotFoundError=DaqNotFoundError)
        return constants, errors


_CONSTANTS, _ERRORS = _real_or_fallback()

#: NI-DAQmx error codes used by the stand-in (as the real library reports them).
ERR_PHYSICAL_CHAN_DOES_NOT_EXIST = -200170
ERR_INVALID_DEVICE_ID = -200220
ERR_SAMPLES_NOT_YET_AVAILABLE = -200284
ERR_INVALID_ATTRIBUTE_VALUE = -200077


def twin_backed_volts(wrench_source: Callable[[], np.ndarray], calibration: FTCalibration, *,
                      seed: int = 0, noise_V: float = 0.0015, bits: int = 16,
                      range_V: float = 10.0) -> Callable[[int], np.ndarray]:
    """A volts source for :class:`FakeNidaqmx` that inverts ``calibration``.

    Parameters
    ----------
    wrench_source : callable() -> ndarray (6,)
        True wrench on the transducer (N, N·m), e.g. ``UniplanarTwin.sensor_wrench``.
    calibration : FTCalibration
        The matrix the driver will apply (so the driver recovers the wrench).
    seed : int
        Seeds the fixed bridge offsets and the noise.
    noise_V : float
        White noise per sample, in volts.

    Returns
    -------
    callable(n) -> ndarray (n, 6)
        ``n`` quantised samples of the six gauge voltages.
    """
    sens = np.linalg.inv(calibration.matrix)
    rng = np.random.default_rng([seed, 11])
    bias = rng.uniform(-0.5, 0.5, 6)

    def volts(n: int) -> np.ndarray:
        clean = sens @ np.asarray(wrench_source(), dtype=float) + bias
        return quantize_volts(clean + rng.normal(0.0, noise_V, (n, 6)), bits, range_V)

    return volts


class _Channels:
    def __init__(self, task: "FakeTask") -> None:
        self._task = task

    def add_ai_voltage_chan(self, physical_channel, name_to_assign_to_channel="",
                            terminal_config=_CONSTANTS.TerminalConfiguration.DEFAULT,
                            min_val=-5.0, max_val=5.0, units=None, custom_scale_name=""):
        """As ``nidaqmx``: raises ``DaqError`` for an unknown device or channel, or a bad range."""
        t = self._task
        t._check_open()
        fake = t._module
        dev, _, ch = str(physical_channel).partition("/")
        if dev not in fake.devices:
            raise _ERRORS.DaqError(f"Device identifier is invalid.\n\nDevice Specified: {dev}",
                                   ERR_INVALID_DEVICE_ID, t.name)
        n_ai = fake.devices[dev]
        limit = n_ai // 2 if terminal_config == _CONSTANTS.TerminalConfiguration.DIFF else n_ai
        valid = {f"ai{i}" for i in range(limit)}
        if ch not in valid:
            raise _ERRORS.DaqError(
                "Physical channel specified does not exist on this device.\n\n"
                f"Physical Channel Name: {ch}\nDevice: {dev}", ERR_PHYSICAL_CHAN_DOES_NOT_EXIST,
                t.name)
        if not (-10.0 <= min_val < max_val <= 10.0):
            raise _ERRORS.DaqError(f"Requested value is not a supported value for this property "
                                   f"(min_val={min_val}, max_val={max_val}).",
                                   ERR_INVALID_ATTRIBUTE_VALUE, t.name)
        t.channels.append({"physical_channel": physical_channel, "terminal_config": terminal_config,
                           "min_val": min_val, "max_val": max_val})


class _Timing:
    def __init__(self, task: "FakeTask") -> None:
        self._task = task

    def cfg_samp_clk_timing(self, rate, source="", active_edge=None,
                            sample_mode=_CONSTANTS.AcquisitionType.FINITE, samps_per_chan=1000):
        t = self._task
        t._check_open()
        if not rate > 0 or rate * len(t.channels) > t._module.max_aggregate_rate_hz:
            raise _ERRORS.DaqError(f"Sample rate {rate} Hz x {len(t.channels)} channels exceeds "
                                   "the device's maximum.", ERR_INVALID_ATTRIBUTE_VALUE, t.name)
        t.rate_hz, t.sample_mode, t.samps_per_chan = float(rate), sample_mode, int(samps_per_chan)


class FakeTask:
    """A ``nidaqmx.Task`` stand-in (see :class:`FakeNidaqmx`)."""

    def __init__(self, module: "FakeNidaqmx", new_task_name: str = "") -> None:
        self._module = module
        self.name = new_task_name or f"_unnamedTask<{len(module.tasks)}>"
        self.channels: list[dict] = []
        self.ai_channels = _Channels(self)
        self.timing = _Timing(self)
        self.in_stream = types.SimpleNamespace(relative_to=None, offset=0)
        self.rate_hz: float | None = None
        self.sample_mode = None
        self.samps_per_chan = 0
        self.started = False
        self.closed = False
        self.reads = 0
        module.tasks.append(self)

    def _check_open(self) -> None:
        if self.closed:
            raise _ERRORS.DaqError("Task specified is invalid or does not exist.", -200088,
                                   self.name)

    def __enter__(self) -> "FakeTask":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        self._check_open()
        self.started = True

    def stop(self) -> None:
        self.started = False

    def close(self) -> None:
        self.closed = True
        self.started = False

    def read(self, number_of_samples_per_channel=None, timeout=10.0):
        """As ``nidaqmx``: a list per channel when ``number_of_samples_per_channel`` is given,
        else one float per channel (a scalar for one channel)."""
        self._check_open()
        m = self._module
        n = 1 if number_of_samples_per_channel is None else int(number_of_samples_per_channel)
        if m.fail_after_reads is not None and m.reads_total >= m.fail_after_reads:
            m.fail_reads = max(m.fail_reads, 1)
        m.reads_total += 1
        if m.fail_reads > 0 or (self.sample_mode == _CONSTANTS.AcquisitionType.FINITE
                                and n > self.samps_per_chan) or m.timeout_reads:
            if m.fail_reads > 0:
                m.fail_reads -= 1
            raise _ERRORS.DaqReadError(
                "Some or all of the samples requested have not yet been acquired.\n\n"
                f"Attempted to read samples: {n}", ERR_SAMPLES_NOT_YET_AVAILABLE, 0, self.name)
        if m.realtime and self.rate_hz:
            time.sleep(n / self.rate_hz)
        self.reads += 1
        samples = np.asarray(m.volts_source(n), dtype=float).reshape(n, -1)
        k = len(self.channels)
        if samples.shape[1] < k:
            raise _ERRORS.DaqError("volts source has fewer columns than channels", -200000,
                                   self.name)
        data = samples[:, :k].T
        if number_of_samples_per_channel is None:
            return float(data[0, 0]) if k == 1 else [float(v) for v in data[:, 0]]
        return data[0].tolist() if k == 1 else [row.tolist() for row in data]


class FakeNidaqmx:
    """A module-like stand-in for ``nidaqmx`` (inject it as ``nidaqmx_module``).

    Parameters
    ----------
    volts_source : callable(n) -> array (n, channels)
        Voltages of the next ``n`` samples (see :func:`twin_backed_volts`); default zeros.
    devices : dict
        Device name → number of single-ended analog inputs (the USB-6211: 16, i.e. 8
        differential pairs ai0…ai7).
    realtime : bool
        Sleep ``n / rate`` per read, like a real acquisition.
    runtime_installed : bool
        ``False`` makes ``Task()`` raise ``DaqNotFoundError`` like ``nidaqmx`` without NI-DAQmx.

    Attributes
    ----------
    constants, errors
        The real ``nidaqmx.constants``/``nidaqmx.errors`` (importable without the runtime).
    tasks : list of FakeTask
    fail_reads : int
        Make this many upcoming reads raise ``DaqReadError`` (timeout, code −200284).
    timeout_reads : bool
        Make every read time out.
    fail_after_reads : int or None
        Every read after this many (over all tasks) raises ``DaqReadError`` (a DAQ that stops
        delivering samples mid-run).
    reads_total : int
        Reads attempted so far, over all tasks.
    """

    def __init__(self, volts_source: Callable[[int], np.ndarray] | None = None, *,
                 devices: dict | None = None, realtime: bool = False,
                 runtime_installed: bool = True, max_aggregate_rate_hz: float = 250_000.0) -> None:
        self.volts_source = volts_source or (lambda n: np.zeros((n, 6)))
        self.devices = dict(devices) if devices is not None else {"Dev1": 16}
        self.realtime = realtime
        self.runtime_installed = runtime_installed
        self.max_aggregate_rate_hz = max_aggregate_rate_hz
        self.constants = _CONSTANTS
        self.errors = _ERRORS
        self.tasks: list[FakeTask] = []
        self.fail_reads = 0
        self.timeout_reads = False
        self.fail_after_reads: int | None = None
        self.reads_total = 0

    def Task(self, new_task_name: str = "") -> FakeTask:  # noqa: N802 - the nidaqmx name
        if not self.runtime_installed:
            raise _ERRORS.DaqNotFoundError(
                "Could not find an installation of NI-DAQmx. Please ensure that NI-DAQmx is "
                "installed on this machine or contact National Instruments for support.")
        return FakeTask(self, new_task_name)


