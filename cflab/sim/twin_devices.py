"""Twin devices: simulated clock, stepper stage, Mini40-like force sensor and camera.

Each implements the matching protocol of :mod:`cflab.devices`. Randomness is keyed, not
streamed: the noise of the k-th frame or reading comes from ``default_rng([seed, stream, k])``,
so a resumed run that restores the counters reproduces an uninterrupted one bit for bit.
"""

from __future__ import annotations

import logging
from typing import Callable

import numpy as np

from cflab.config import RealismConfig, SensorConfig, StageConfig
from cflab.devices import ForceReading, TravelLimitError
from cflab.devices.ftsensor import (
    FTCalibration,
    gauges_to_wrench,
    quantize_volts,
    synthetic_mini40_calibration,
)

__all__ = ["SimClock", "TwinStage", "TwinForceSensor", "TwinCamera"]

log = logging.getLogger(__name__)

STREAM_SENSOR = 1
STREAM_CAMERA = 2
STREAM_DRIFT = 3
STREAM_TARE = 4
STREAM_VIBRATION = 6


class SimClock:
    """Simulated time: :meth:`sleep` advances it instantly."""

    def __init__(self, t_s: float = 0.0) -> None:
        self.t_s = float(t_s)

    def now_s(self) -> float:
        return self.t_s

    def sleep(self, dt_s: float) -> None:
        if dt_s < 0:
            raise ValueError(f"sleep duration must be >= 0, got {dt_s}")
        self.t_s += dt_s


class TwinStage:
    """Stepper stage: integer micro-step position, travel limits, move time and settle delay.

    Parameters
    ----------
    config : StageConfig
    clock : SimClock
    on_move : callable(position_steps) -> None
        Called after every completed move (the twin updates its mechanics there).
    """

    def __init__(self, config: StageConfig, clock: SimClock,
                 on_move: Callable[[int], None] | None = None) -> None:
        self.config = config
        self.clock = clock
        self.on_move = on_move
        self._steps = 0

    @property
    def position_steps(self) -> int:
        return self._steps

    @property
    def position_m(self) -> float:
        return self._steps * self.config.step_m

    @property
    def step_m(self) -> float:
        return self.config.step_m

    @property
    def limits_m(self) -> tuple[float, float]:
        return (self.config.min_m, self.config.max_m)

    def move_steps(self, n: int) -> None:
        if not isinstance(n, (int, np.integer)):
            raise ValueError(f"micro-steps must be an integer, got {n!r}")
        target = self._steps + int(n)
        target_m = target * self.config.step_m
        lo, hi = self.limits_m
        if not (lo - 1e-12 <= target_m <= hi + 1e-12):
            raise TravelLimitError(
                f"stage move of {n} micro-steps refused: target {target_m * 1e3:.3f} mm is "
                f"outside the travel limits [{lo * 1e3:.3f}, {hi * 1e3:.3f}] mm")
        self.clock.sleep(abs(int(n)) / self.config.step_rate_hz + self.config.settle_s)
        self._steps = target
        if self.on_move is not None:
            self.on_move(self._steps)

    def set_position_steps(self, steps: int) -> None:
        """Twin only: place the stage (used when resuming); no time passes."""
        self._steps = int(steps)


class TwinForceSensor:
    """Mini40-like six-axis sensor on a 16-bit DAQ.

    True wrench → gauge volts (inverse calibration) + slowly drifting bias + white noise →
    ±10 V 16-bit quantisation → average of ``samples_per_read`` → ``C · (v − tare)``.

    Parameters
    ----------
    config : SensorConfig
    clock : SimClock
    wrench_source : callable() -> ndarray (6,)
        True wrench on the sensor, in its frame (N, N·m).
    seed : int
    calibration : FTCalibration, optional
        Defaults to :func:`cflab.devices.ftsensor.synthetic_mini40_calibration`.
    realism : RealismConfig, optional
        Bench error sources (:mod:`cflab.config.realism`): ``sensor_noise`` adds white force
        noise to every DAQ sample (as gauge volts, before quantisation and averaging);
        ``sensor_drift`` adds the thermal zero drift; ``stage_vibration`` adds, per read, an
        inertial force along ``vibration_axis``. Default: none.
    vibration_axis : (3,) array_like, optional
        Unit vector of the stage's travel in the sensor's frame (for ``stage_vibration``).
    """

    def __init__(self, config: SensorConfig, clock: SimClock,
                 wrench_source: Callable[[], np.ndarray], seed: int,
                 calibration: FTCalibration | None = None,
                 realism: RealismConfig | None = None, vibration_axis=None) -> None:
        self.config = config
        self.clock = clock
        self.wrench_source = wrench_source
        self.seed = int(seed)
        self.calibration = calibration or synthetic_mini40_calibration()
        self._sens = np.linalg.inv(self.calibration.matrix)  # volts per wrench unit
        drng = np.random.default_rng([self.seed, STREAM_DRIFT])
        self._bias0 = drng.uniform(-0.5, 0.5, 6)  # volts: unloaded offsets of the bridges
        self._drift_amp = config.drift_V * drng.uniform(0.5, 1.0, (3, 6))
        self._drift_phase = drng.uniform(0, 2 * np.pi, (3, 6))
        self._drift_period = config.drift_period_s * np.array([1.0, 0.37, 2.3])
        self._tare = np.zeros(6)
        self.reads = 0
        self.tares = 0
        self.realism = realism
        self._vib_axis = None
        if realism is not None and realism.stage_vibration:
            if vibration_axis is None:
                raise ValueError("stage_vibration needs the sensor's vibration_axis")
            ax = np.asarray(vibration_axis, float)
            self._vib_axis = ax / np.linalg.norm(ax)
        if realism is not None and realism.sensor_drift:
            a = np.random.default_rng([self.seed, STREAM_DRIFT, 1]).uniform(0, 2 * np.pi)
            self._drift_dir = np.array([np.cos(a), np.sin(a), 0.0, 0.0, 0.0, 0.0])

    def bias_V(self, t_s: float) -> np.ndarray:
        """Bridge offsets (V) at time ``t_s``: fixed offsets plus the slow drift."""
        w = 2 * np.pi * t_s / self._drift_period[:, None]
        bias = self._bias0 + (self._drift_amp * np.sin(w + self._drift_phase)).sum(axis=0)
        r = self.realism
        if r is not None and r.sensor_drift:  # thermal drift of the zero, in force units
            f = r.sensor_drift_N * (1.0 - np.exp(-t_s / r.sensor_drift_tau_s))
            bias = bias + self._sens @ (f * self._drift_dir)
        return bias

    def raw_volts(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """One averaged, quantised six-channel reading in volts.

        Without ``rng`` the noise is keyed by the read counter, which advances.
        """
        cfg = self.config
        read_k = None
        if rng is None:
            rng = np.random.default_rng([self.seed, STREAM_SENSOR, self.reads])
            read_k = self.reads
            self.reads += 1
        clean = self._sens @ np.asarray(self.wrench_source(), dtype=float)
        if self._vib_axis is not None and read_k is not None:  # a sample read (not a tare)
            vr = np.random.default_rng([self.seed, STREAM_VIBRATION, read_k])
            f_vib = vr.normal(0.0, self.realism.stage_vibration_N) * self._vib_axis
            clean = clean + self._sens[:, :3] @ f_vib
        v = clean + self.bias_V(self.clock.now_s())
        samples = v + rng.normal(0.0, cfg.gauge_noise_V, (cfg.samples_per_read, 6))
        r = self.realism
        if r is not None and r.sensor_noise:  # Mini40 force noise per DAQ sample, as volts
            f_noise = rng.normal(0.0, r.sensor_noise_N, (cfg.samples_per_read, 3))
            samples = samples + f_noise @ self._sens[:, :3].T
        volts = quantize_volts(samples, cfg.adc_bits, cfg.adc_range_V).mean(axis=0)
        self.clock.sleep(cfg.samples_per_read / 1000.0)  # 1 kS/s per channel
        return volts

    def read(self) -> ForceReading:
        w = gauges_to_wrench(self.raw_volts(), self.calibration, self._tare)
        return ForceReading(float(w[0]), float(w[1]), float(w[2]), self.clock.now_s())

    def tare(self) -> list[float]:
        # Tare readings draw their noise from their own stream, so the read counter (which
        # keys the readings stored in a data set) counts samples only.
        rng = np.random.default_rng([self.seed, STREAM_TARE, self.tares])
        self.tares += 1
        self._tare = np.mean([self.raw_volts(rng) for _ in range(8)], axis=0)
        return [float(x) for x in self._tare]

    def set_tare(self, offsets: list[float]) -> None:
        t = np.asarray(offsets, dtype=float)
        if t.shape != (6,):
            raise ValueError(f"tare offsets must be 6 values, got {t.shape}")
        self._tare = t


class TwinCamera:
    """The rig camera: renders the twin's current state; per-frame noise keyed by frame number."""

    def __init__(self, render: Callable[[np.random.Generator], np.ndarray], size: tuple[int, int],
                 seed: int, clock: SimClock, fps: float = 30.0) -> None:
        self._render = render
        self._size = size
        self.seed = int(seed)
        self.clock = clock
        self.fps = fps
        self.frames = 0

    @property
    def frame_size(self) -> tuple[int, int]:
        return self._size

    def grab(self) -> np.ndarray:
        rng = np.random.default_rng([self.seed, STREAM_CAMERA, self.frames])
        self.frames += 1
        self.clock.sleep(1.0 / self.fps)  # wait for the next frame
        return self._render(rng)
