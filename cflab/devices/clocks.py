"""Clocks: the bench's :class:`WallClock` and the twin's :class:`SimClock` (both
:class:`cflab.devices.Clock`)."""

from __future__ import annotations

import time
from typing import Callable

__all__ = ["WallClock", "SimClock"]


class WallClock:
    """The bench's :class:`Clock`: seconds since creation; :meth:`sleep` really waits.

    Sleeps end within about a millisecond of the target (a coarse ``time.sleep`` and a short
    fine wait), so a control loop paced by it keeps its period.
    """

    def __init__(self) -> None:
        self._t0 = time.perf_counter()

    def now_s(self) -> float:
        """Seconds since the clock was created."""
        return time.perf_counter() - self._t0

    def sleep(self, dt_s: float) -> None:
        """Wait ``dt_s`` seconds."""
        if dt_s < 0:
            raise ValueError(f"sleep duration must be >= 0, got {dt_s}")
        end = time.perf_counter() + dt_s
        while True:
            left = end - time.perf_counter()
            if left <= 0:
                return
            time.sleep(min(left, 0.002) if left < 0.004 else left - 0.002)


class SimClock:
    """Simulated time: :meth:`sleep` advances it at once.

    Parameters
    ----------
    t_s : float
        Start time.
    advance : callable, optional
        ``advance(dt_s)`` integrates a simulator over each sleep (the manipulator twin's
        physics); with it, ``now`` reads the simulator's own time.
    now : callable, optional
        Time source used with ``advance`` (e.g. ``lambda: twin.t_s``).
    """

    def __init__(self, t_s: float = 0.0, *, advance: Callable[[float], None] | None = None,
                 now: Callable[[], float] | None = None) -> None:
        self.t_s = float(t_s)
        self._advance = advance
        self._now = now

    def now_s(self) -> float:
        """Simulated seconds."""
        return self._now() if self._now is not None else self.t_s

    def sleep(self, dt_s: float) -> None:
        """Advance simulated time by ``dt_s`` (>= 0) seconds."""
        if dt_s < 0:
            raise ValueError(f"sleep duration must be >= 0, got {dt_s}")
        if self._advance is not None:
            self._advance(dt_s)
        self.t_s += dt_s
