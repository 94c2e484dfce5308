"""Desired-force references of the chapter-4 experiments (forces in N, time in s)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Reference", "step_reference", "levels_reference", "sine_reference",
           "THESIS_LEVELS_N"]

#: The thesis's static levels (Fig 4.8a), N, 5 s each.
THESIS_LEVELS_N = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3)


@dataclass(frozen=True)
class Reference:
    """A desired-force signal.

    Attributes
    ----------
    kind : {"step", "levels", "sine"}
    duration_s : float
        Length of the experiment.
    params : dict
        ``step``: ``force_N``, ``t_step_s``; ``levels``: ``levels_N``, ``hold_s``;
        ``sine``: ``mean_N``, ``peak_to_peak_N``, ``frequency_hz``, ``ramp_s``.
    """

    kind: str
    duration_s: float
    params: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in ("step", "levels", "sine"):
            raise ValueError(f"Reference.kind must be step, levels or sine, got {self.kind!r}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"Reference.duration_s must be > 0, got {self.duration_s!r}")

    def __call__(self, t_s: float) -> float:
        """Desired force at time ``t_s`` from the start, N."""
        p = self.params
        if self.kind == "step":
            return float(p["force_N"]) if t_s >= p.get("t_step_s", 0.0) else 0.0
        if self.kind == "levels":
            lv = p["levels_N"]
            i = min(int(t_s // p["hold_s"]), len(lv) - 1)
            return float(lv[max(i, 0)])
        ramp = p.get("ramp_s", 0.0)
        mean = float(p["mean_N"])
        if t_s < ramp:  # approach the mean before the oscillation starts
            return mean
        a = 0.5 * p["peak_to_peak_N"]
        return mean + a * math.sin(2 * math.pi * p["frequency_hz"] * (t_s - ramp))

    def evaluation_mask(self, t_s: np.ndarray) -> np.ndarray:
        """Samples that count for the RMS metrics (after the sine's approach phase)."""
        t_s = np.asarray(t_s)
        if self.kind == "sine":
            return t_s >= self.params.get("ramp_s", 0.0)
        return np.ones(t_s.shape, bool)


def step_reference(force_N: float = 0.2, duration_s: float = 4.0, t_step_s: float = 0.0
                   ) -> Reference:
    """0 → ``force_N`` at ``t_step_s`` (Fig 4.7: 0.2 N)."""
    return Reference("step", duration_s, {"force_N": force_N, "t_step_s": t_step_s})


def levels_reference(levels_N=THESIS_LEVELS_N, hold_s: float = 5.0) -> Reference:
    """Static levels held ``hold_s`` each (Fig 4.8a: 0.05 → 0.3 N, 5 s)."""
    return Reference("levels", hold_s * len(levels_N), {"levels_N": list(levels_N),
                                                        "hold_s": hold_s})


def sine_reference(frequency_hz: float, peak_to_peak_N: float = 0.2, mean_N: float = 0.2,
                   duration_s: float = 10.0, ramp_s: float = 3.0) -> Reference:
    """``mean + pp/2 · sin(2π f (t − ramp))`` after ``ramp_s`` s at the mean (Fig 4.8b, c)."""
    return Reference("sine", duration_s + ramp_s, {"mean_N": mean_N,
                                                   "peak_to_peak_N": peak_to_peak_N,
                                                   "frequency_hz": frequency_hz,
                                                   "ramp_s": ramp_s})
