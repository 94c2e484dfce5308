"""The ATI Mini40 read through a NI USB-6211 with ``nidaqmx``: a :class:`cflab.devices.ForceSensor`.

Six differential analog inputs (one per strain gauge, ±10 V) are sampled at ``rate_hz``; each
:meth:`DaqForceSensor.read` averages ``samples_per_read`` samples per channel and converts the
bias-free volts with the transducer's calibration matrix
(:func:`cflab.devices.ftsensor.gauges_to_wrench`, the same arithmetic as the twin's sensor). Timing:

* ``finite`` (default): every reading acquires ``samples_per_read`` new samples (the task
  starts and stops on each read), so a reading never contains samples from before the call;
* ``continuous``: the task runs from :meth:`open` and every reading averages the *most recent*
  ``samples_per_read`` samples (``in_stream.relative_to = MOST_RECENT_SAMPLE``), so no stale
  buffered samples reach the loops either.

The ``nidaqmx`` package needs NI's NI-DAQmx runtime; without it the driver raises
:class:`DaqNotInstalledError`. Tests and the virtual bench inject a stand-in module with the same
API surface (:class:`cflab.hardware.emulators.fake_nidaqmx.FakeNidaqmx`) through ``nidaqmx_module``.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from cflab.config import DaqConfig
from cflab.devices import ForceReading
from cflab.devices.ftsensor import FTCalibration, gauges_to_wrench
from cflab.exceptions import DaqDriverError, DaqNotInstalledError, DaqTimeoutError  # noqa: F401

__all__ = ["DaqDriverError", "DaqNotInstalledError", "DaqTimeoutError", "DaqForceSensor",
           "import_nidaqmx"]

log = logging.getLogger(__name__)

#: NI-DAQmx error codes that mean "no samples in time".
_TIMEOUT_CODES = (-200284, -200474)


def import_nidaqmx() -> Any:
    """Import the real ``nidaqmx`` package, or raise :class:`DaqNotInstalledError`."""
    try:
        import nidaqmx  # noqa: F401
        import nidaqmx.constants  # noqa: F401
        import nidaqmx.errors  # noqa: F401
    except ImportError as exc:
        raise DaqNotInstalledError(
            f"the 'nidaqmx' Python package is not installed ({exc}); pip install nidaqmx and "
            "NI's NI-DAQmx runtime to read the force sensor") from None
    return nidaqmx


class DaqForceSensor:
    """Six-gauge force/torque sensor on an NI DAQ.

    Parameters
    ----------
    config : DaqConfig
    calibration : FTCalibration
        Gauge volts → wrench (N, N·m), e.g. from :func:`cflab.hardware.ati.load_ati_calibration`.
    clock : object with ``now_s()``
        Time stamps of the readings (the rig's wall clock).
    nidaqmx_module : module, optional
        The ``nidaqmx`` package or a stand-in with its API; default: import the real one.
    open : bool
        Create the task now.

    Attributes
    ----------
    last_volts : ndarray (6,) or None
        The last averaged gauge voltages (V), before the tare.
    """

    def __init__(self, config: DaqConfig, calibration: FTCalibration,
                 clock: Any = None, *, nidaqmx_module: Any = None, open: bool = True) -> None:
        self.config = config
        self.calibration = calibration
        self.clock = clock
        self._t0 = time.monotonic()
        self._nidaqmx = nidaqmx_module
        self._task = None
        self._tare = np.zeros(6)
        self._signs = np.asarray(config.force_signs, dtype=float)
        self.last_volts: np.ndarray | None = None
        if open:
            self.open()

    # ------------------------------------------------------------------ task
    @property
    def physical_channels(self) -> list[str]:
        """``device/channel`` names of the six gauge inputs, in gauge order."""
        return [f"{self.config.device}/{ch}" for ch in self.config.channels]

    def _describe(self) -> str:
        return f"DAQ {self.config.device} ({', '.join(self.config.channels)})"

    def open(self) -> None:
        """Create the task: six voltage channels, the sample clock; start it when continuous.

        Raises
        ------
        DaqNotInstalledError
            No NI-DAQmx runtime (or no ``nidaqmx`` package).
        DaqDriverError
            The device or a channel does not exist, or the settings are refused.
        """
        nidaqmx = self._nidaqmx if self._nidaqmx is not None else import_nidaqmx()
        self._nidaqmx = nidaqmx
        C, E = nidaqmx.constants, nidaqmx.errors
        cfg = self.config
        not_found = getattr(E, "DaqNotFoundError", ())
        try:
            task = nidaqmx.Task()
        except not_found as exc:  # type: ignore[misc]
            raise DaqNotInstalledError(
                f"cannot read the force sensor on {self._describe()}: the NI-DAQmx runtime is not "
                f"installed on this machine (install NI-DAQmx from ni.com; nidaqmx says: {exc})"
            ) from None
        except E.DaqError as exc:
            raise self._wrap(exc, "create a task") from None
        try:
            term = getattr(C.TerminalConfiguration, cfg.terminal)
            for phys in self.physical_channels:
                try:
                    task.ai_channels.add_ai_voltage_chan(phys, terminal_config=term,
                                                         min_val=cfg.min_V, max_val=cfg.max_V)
                except E.DaqError as exc:
                    raise self._wrap(exc, f"add input {phys}") from None
            mode = (C.AcquisitionType.FINITE if cfg.timing == "finite"
                    else C.AcquisitionType.CONTINUOUS)
            # continuous: buffer a few readings' worth so the most recent samples are available
            n = (cfg.samples_per_read if cfg.timing == "finite"
                 else max(1000, 10 * cfg.samples_per_read))
            try:
                task.timing.cfg_samp_clk_timing(cfg.rate_hz, sample_mode=mode, samps_per_chan=n)
                if cfg.timing == "continuous":
                    task.in_stream.relative_to = C.ReadRelativeTo.MOST_RECENT_SAMPLE
                    task.in_stream.offset = -cfg.samples_per_read
                    task.start()
            except E.DaqError as exc:
                raise self._wrap(exc, f"configure {cfg.rate_hz:g} Hz {cfg.timing} timing") from None
        except BaseException:
            task.close()
            raise
        self._task = task
        log.info("%s: %d gauges, %s, %g..%g V, %g Hz, %d samples per reading (%s)",
                 self._describe(), len(self.physical_channels), cfg.terminal, cfg.min_V, cfg.max_V,
                 cfg.rate_hz, cfg.samples_per_read, cfg.timing)

    def _wrap(self, exc: Exception, doing: str) -> DaqDriverError:
        code = getattr(exc, "error_code", None)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        cls = DaqTimeoutError if code in _TIMEOUT_CODES else DaqDriverError
        return cls(f"{self._describe()}: could not {doing}: {first} (NI-DAQmx error {code})")

    def close(self) -> None:
        """Stop and release the task."""
        if self._task is not None:
            try:
                self._task.close()
            finally:
                self._task = None

    def __enter__(self) -> "DaqForceSensor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ readings
    def raw_volts(self) -> np.ndarray:
        """One reading: each gauge's voltage averaged over ``samples_per_read`` samples, (6,) V.

        Raises
        ------
        DaqTimeoutError
            No samples within ``timeout_s``.
        DaqDriverError
            Any other read failure, or data that are not six channels of the requested length.
        """
        if self._task is None:
            raise DaqDriverError(f"{self._describe()}: the task is closed")
        cfg = self.config
        try:
            data = self._task.read(number_of_samples_per_channel=cfg.samples_per_read,
                                   timeout=cfg.timeout_s)
        except self._nidaqmx.errors.DaqError as exc:
            raise self._wrap(exc, f"read {cfg.samples_per_read} samples") from None
        arr = np.asarray(data, dtype=float)
        if arr.ndim != 2 or arr.shape[0] != 6 or arr.shape[1] < 1:
            raise DaqDriverError(f"{self._describe()}: expected 6 channels x "
                                 f"{cfg.samples_per_read} "
                                 f"samples, got data of shape {arr.shape}")
        volts = arr.mean(axis=1)
        lim = 0.995 * max(abs(cfg.min_V), abs(cfg.max_V))
        if np.any(np.abs(arr) >= lim):
            bad = [cfg.channels[i] for i in np.flatnonzero(np.abs(arr).max(axis=1) >= lim)]
            log.warning("%s: gauge input(s) %s at the end of the +-%g V range: the transducer is "
                        "overloaded or unplugged; forces are not valid", self._describe(), bad, lim)
        self.last_volts = volts
        return volts

    def _now(self) -> float:
        return self.clock.now_s() if self.clock is not None else time.monotonic() - self._t0

    def read_wrench(self) -> np.ndarray:
        """Tare-free wrench [Fx, Fy, Fz (N), Tx, Ty, Tz (N·m)] in the transducer's axes, (6,)."""
        return gauges_to_wrench(self.raw_volts(), self.calibration, self._tare)

    def read(self) -> ForceReading:
        """Read Fx, Fy, Fz in N (tare removed, ``force_signs`` applied), stamped on the rig
        clock."""
        w = self.read_wrench()
        f = w[:3] * self._signs
        return ForceReading(float(f[0]), float(f[1]), float(f[2]), self._now())

    def tare(self) -> list[float]:
        """Average ``tare_reads`` readings as the zero; return the offsets (6 gauge volts)."""
        self._tare = np.mean([self.raw_volts() for _ in range(self.config.tare_reads)], axis=0)
        log.info("%s: tare %s V", self._describe(), np.round(self._tare, 5).tolist())
        return [float(x) for x in self._tare]

    def set_tare(self, offsets: list[float]) -> None:
        """Restore offsets returned by :meth:`tare` (6 gauge volts)."""
        t = np.asarray(offsets, dtype=float)
        if t.shape != (6,) or not np.all(np.isfinite(t)):
            raise ValueError(f"tare offsets must be 6 finite gauge voltages, got {offsets!r}")
        self._tare = t
