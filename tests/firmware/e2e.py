"""End-to-end helper: the acquisition loop with the stage moved through a SerialLink."""

from __future__ import annotations

from pathlib import Path

from cflab.acquisition import AcquisitionPlan, AcquisitionResult, acquire
from cflab.config import RigConfig
from cflab.devices import LinkLostError, Rig, WallClock
from cflab.hardware.serial_link import SerialLink


class TwinFollowingStage:
    """A Stage that moves the serial stage and then puts the twin's physics where it is."""

    def __init__(self, link: SerialLink, twin, fail_after: int | None = None) -> None:
        self._link, self._twin = link, twin
        self.moves: list[int] = []
        self._fail_after = fail_after

    @property
    def position_steps(self) -> int:
        return self._link.stage.position_steps

    @property
    def step_m(self) -> float:
        return self._link.stage.step_m

    @property
    def limits_m(self) -> tuple[float, float]:
        return self._link.stage.limits_m

    def move_steps(self, n: int) -> None:
        if self._fail_after is not None and len(self.moves) >= self._fail_after:
            raise LinkLostError("simulated link loss (test)")
        self._link.stage.move_steps(n)
        p = self._link.stage.position_steps
        self._twin.stage.set_position_steps(p)
        self._twin._on_move(p)
        self.moves.append(n)


def run_acquisition(link: SerialLink, out: Path, n_samples: int, resume: bool = False,
                    fail_after: int | None = None) -> tuple[AcquisitionResult, object]:
    """``acquire`` a small data set on a hardware Rig whose stage is ``link``'s; return (result,
    twin).

    ``fail_after`` makes the stage raise :class:`LinkLostError` after that many moves.
    """
    from cflab.sim.twin import UniplanarTwin

    twin = UniplanarTwin(RigConfig(), seed=0)
    stage = TwinFollowingStage(link, twin, fail_after)
    rig = Rig(backend="hardware", camera=twin.camera, sensor=twin.sensor, stage=stage,
              clock=WallClock(), config=RigConfig(), twin=None)
    result = acquire(rig, out, AcquisitionPlan(n_samples=n_samples), progress=False, resume=resume)
    return result, twin
