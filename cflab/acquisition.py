"""The thesis's acquisition protocol (Fig 2.3), one hardware-agnostic loop.

For each sample: command the stage (micro-steps), block until the move is acknowledged (the
firmware or twin settles before acknowledging), optionally settle more on the host, grab a
frame, read the forces, store image and forces atomically. The same code drives the twin and
a real rig: it only talks to the :class:`cflab.devices.Rig` protocols.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cflab._validation import Integer, Real, Validated
from cflab.config import config_to_dict
from cflab.dataset import DatasetWriter, load_dataset
from cflab.devices import ResumePoint, Rig
from cflab.exceptions import DatasetError, TravelLimitError

__all__ = ["AcquisitionPlan", "AcquisitionResult", "acquire", "iter_samples", "QUICK_SAMPLES",
           "QUICK_ESTIMATOR_PLAN", "FULL_TRAVEL_MICROSTEPS"]

#: Samples of the notebooks' quick mode (the tests): the same travel, coarser.
QUICK_SAMPLES = 120
#: The thesis's travel from first contact to full deflection: 2000 samples × 3 micro-steps.
FULL_TRAVEL_MICROSTEPS = 6000

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AcquisitionPlan(Validated):
    """Which stage moves to make.

    Parameters
    ----------
    n_samples : int
        Samples to take (the thesis: 2000).
    microsteps_per_sample : int
        Stage micro-steps per sample (the thesis: 3).
    cycles : int
        0: one monotonic loading from first contact to full deflection. ``c > 0``: ``c``
        loading/unloading cycles (each half of a cycle is ``n_samples / (2c)`` samples), which
        shows the friction hysteresis.
    settle_s : float
        Extra host-side wait after the acknowledge, before the frame.
    """

    _prefix = "plan"
    _constraints = {
        "n_samples": Integer(1, 10_000_000),
        "microsteps_per_sample": Integer(1, 1_000_000),
        "cycles": Integer(0, 100_000),
        "settle_s": Real(0.0, 3600.0),
    }

    n_samples: int = 2000
    microsteps_per_sample: int = 3
    cycles: int = 0
    settle_s: float = 0.0

    def _check_relations(self) -> None:
        if self.cycles and self.n_samples < 2 * self.cycles:
            raise ValueError(f"plan.n_samples={self.n_samples} is too small for "
                             f"{self.cycles} loading/unloading cycles")

    def check_travel(self, stage, start_steps: int = 0) -> None:
        """Raise :class:`TravelLimitError` (before anything moves) when the plan, started at
        ``start_steps``, would take ``stage`` (a :class:`cflab.devices.Stage`) past its travel
        limits; the message names the first sample that would."""
        lo_m, hi_m = stage.limits_m
        step_m = stage.step_m
        lo, hi = math.ceil(lo_m / step_m - 1e-9), math.floor(hi_m / step_m + 1e-9)
        pos = int(start_steps) + np.cumsum(self.step_deltas())
        out = np.flatnonzero((pos < lo) | (pos > hi))
        if out.size:
            k = int(out[0])
            raise TravelLimitError(
                f"the plan ({self.n_samples} samples x {self.microsteps_per_sample} micro-steps"
                f"{f', {self.cycles} cycle(s)' if self.cycles else ''}) leaves the stage travel "
                f"at sample {k}: {int(pos[k])} micro-steps ({pos[k] * step_m * 1e3:.3f} mm) is "
                f"outside [{lo_m * 1e3:.3f}, {hi_m * 1e3:.3f}] mm; it reaches "
                f"{pos.max() * step_m * 1e3:.3f} mm. Use fewer samples or micro-steps per "
                "sample; nothing was moved")

    def step_deltas(self) -> np.ndarray:
        """Signed micro-steps commanded before each sample, shape (n_samples,)."""
        m = self.microsteps_per_sample
        if self.cycles == 0:
            return np.full(self.n_samples, m, dtype=np.int64)
        i = np.arange(self.n_samples)
        half = self.n_samples / (2 * self.cycles)
        leg = np.floor(i / half).astype(np.int64)
        return np.where(leg % 2 == 0, m, -m).astype(np.int64)


@dataclass
class AcquisitionResult:
    """What :func:`acquire` did.

    Attributes
    ----------
    path : Path
        Data-set folder.
    n_samples : int
        Samples stored in total.
    n_new : int
        Samples taken by this call (fewer than ``n_samples`` after a resume).
    wall_s : float
        Wall-clock duration of this call.
    seed : int
    plan : AcquisitionPlan
    """

    path: Path
    n_samples: int
    n_new: int
    wall_s: float
    seed: int
    plan: AcquisitionPlan

    def to_pandas(self):
        """The stored ``forces.csv`` as a DataFrame (checked by :func:`load_dataset`)."""
        return load_dataset(self.path).table


def _grab_after_move(camera):
    """A frame from after the move: a live camera driver's ``grab_new`` (the first frame that
    arrives after the call) where it has one, else ``grab`` (the twin renders the state at the
    grab; files and folders serve their next image)."""
    return getattr(camera, "grab_new", camera.grab)()


def iter_samples(rig: Rig, plan: AcquisitionPlan, start: int = 0):
    """The protocol's loop (Fig 2.3) from sample ``start``: move (blocks until acknowledged),
    settle, grab a frame (and the second view's, on a two-view rig: ``rig.extras["camera_2"]``,
    as ``values["image_2"]``, an array), read the forces. Yields ``(i, frame, values)``,
    ``values`` holding the ``forces.csv`` columns. :func:`acquire` stores what it yields;
    the error budget (:mod:`cflab.experiments.error_budget`) keeps it in memory."""
    deltas = plan.step_deltas()
    camera_2 = rig.extras.get("camera_2")
    for i in range(start, plan.n_samples):
        rig.stage.move_steps(int(deltas[i]))  # blocks until acknowledged
        if plan.settle_s:
            rig.clock.sleep(plan.settle_s)
        frame = _grab_after_move(rig.camera)
        views = {"image_2": _grab_after_move(camera_2)} if camera_2 is not None else {}
        f = rig.sensor.read()
        values = {**views, "fx_N": f.fx_N, "fy_N": f.fy_N, "fz_N": f.fz_N,
                  "stage_m": rig.stage.position_steps * rig.stage.step_m,
                  "stage_steps": rig.stage.position_steps, "t_s": rig.clock.now_s(),
                  **rig.ground_truth()}
        yield i, frame, values


def acquire(rig: Rig, out: str | Path, plan: AcquisitionPlan | None = None, *, seed: int = 0,
            resume: bool = False, overwrite: bool = False,
            progress: bool = True, on_sample=None) -> AcquisitionResult:
    """Run the acquisition protocol on ``rig`` and store a data set in ``out``.

    Parameters
    ----------
    rig : Rig
        Twin or hardware.
    out : path
        Data-set folder (see :mod:`cflab.dataset` for the layout).
    plan : AcquisitionPlan
    seed : int
        Recorded in ``meta.json`` (the twin was opened with it).
    resume : bool
        Continue an interrupted run in ``out`` (same configuration required).
    overwrite : bool
        Replace a data set of a different configuration in ``out``.
    progress : bool
        Show a ``tqdm`` progress bar (``False`` for scripts and logs).
    on_sample : callable, optional
        ``on_sample(index, frame, values)`` after each sample is stored (``values``: the row's
        columns, e.g. ``fx_N``); a live plot, e.g.
        :class:`cflab.reporting.panels.AcquisitionPanel`. It must not modify ``frame``.

    Returns
    -------
    AcquisitionResult

    Examples
    --------
    >>> from cflab import AcquisitionPlan, acquire, load_dataset, open_rig
    >>> with open_rig(seed=0) as rig:
    ...     result = acquire(rig, "demo_set", AcquisitionPlan(n_samples=3), progress=False)
    >>> result.n_samples, len(load_dataset("demo_set"))
    (3, 3)
    """
    from tqdm.auto import tqdm

    plan = plan or AcquisitionPlan()
    t0 = time.perf_counter()
    truth_cols = list(rig.ground_truth().keys())
    two_view = rig.extras.get("camera_2") is not None
    columns = [*(["image_2"] if two_view else []), "fx_N", "fy_N", "fz_N", "stage_m",
               "stage_steps", "t_s", *truth_cols]
    identity = {"backend": rig.backend, "seed": int(seed), "plan": asdict(plan),
                "rig": config_to_dict(rig.config) if rig.config is not None else None}
    meta = {"identity": identity, "planned_samples": plan.n_samples, "columns": columns,
            "camera": config_to_dict(rig.config.camera) if rig.config is not None else None,
            "seed": int(seed), "backend": rig.backend,
            "force_frame": "force on the catheter tip, bending-plane axes (x along the clamped "
                           "tangent, y toward the bending side), N"}
    if two_view:  # both calibrations, and the look of the frames
        meta.update(views=rig.extras.get("views"), look=rig.extras.get("look"),
                    force_frame="force on the catheter tip, clamp axes (x along the clamped "
                                "tangent, y toward the bending side, z out of the bending "
                                "plane), N")
        identity["views"] = 2
        identity["look"] = rig.extras.get("look")
    plan.check_travel(rig.stage, rig.stage.position_steps)
    writer = DatasetWriter(out, meta, columns, overwrite=overwrite)
    done = writer.open(resume)
    deltas = plan.step_deltas()
    if done > plan.n_samples:
        writer.close()
        raise DatasetError(f"{out}: holds {done} samples, more than the planned {plan.n_samples}")
    if done == plan.n_samples:
        writer.close()
        log.info("%s is complete (%d samples); nothing to acquire", out, done)
        return AcquisitionResult(Path(out), done, 0, time.perf_counter() - t0, int(seed), plan)
    if done:
        try:
            writer.verify(done, full=True)  # never append to a broken set
        except BaseException:
            writer.close()
            raise
        rows = writer.stored_rows()
        expected = np.cumsum(deltas[:done])
        stored = np.array([int(r["stage_steps"]) for r in rows], dtype=np.int64)
        if not np.array_equal(stored, expected):
            writer.close()
            bad = np.flatnonzero(stored != expected)[:5].tolist()
            raise DatasetError(f"{out}/forces.csv: stage_steps at rows {bad} do not follow the "
                               "plan (a set repaired with gaps keeps its samples but cannot be "
                               "resumed: acquire into another folder)")
        point = ResumePoint(stage_steps=stored.tolist(), samples_done=done,
                            t_s=float(rows[-1]["t_s"]), tare=writer.meta["tare"])
        rig.resume(point)
        log.info("resuming %s at sample %d of %d", out, done, plan.n_samples)
    else:
        writer.update_meta(tare=rig.sensor.tare())
    try:
        bar = tqdm(total=plan.n_samples, initial=done, desc="acquire", unit="sample",
                   disable=not progress)
        for i, frame, values in iter_samples(rig, plan, done):
            writer.append(i, frame, values, image_2=values.pop("image_2", None))
            bar.update(1)
            if on_sample is not None:
                on_sample(i, frame, values)
        bar.close()
    finally:
        writer.close()
    wall = time.perf_counter() - t0
    log.info("acquired %d new samples into %s in %.1f s", plan.n_samples - done, out, wall)
    return AcquisitionResult(Path(out), plan.n_samples, plan.n_samples - done, wall, int(seed),
                             plan)


#: The twin data set the control notebooks train their estimator on in quick mode: 400 samples
#: of 15 micro-steps, the same 0…37.5 mm travel as the thesis's 2000 × 3 at the 10 mm lead.
QUICK_ESTIMATOR_PLAN = AcquisitionPlan(n_samples=400, microsteps_per_sample=15)
