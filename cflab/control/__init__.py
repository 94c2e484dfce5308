"""Closed-loop contact-force control (thesis chapter 4): PD law, loop runner, experiments; and
beyond the thesis: ``pd_ff``/``repetitive`` controllers (:mod:`cflab.control.controllers`), plant
identification, safe auto-tuning (:mod:`cflab.control.autotune`), hybrid position–force control
(:mod:`cflab.control.hybrid`), the direction-aware estimate (:mod:`cflab.control.direction`).

The controlled contact force is the magnitude ``|F| = hypot(fx, fy)`` of the vision estimate.
"""

from cflab.control.controllers import CONTROLLERS, ForceController, make_controller
from cflab.control.loop import (
    COLUMNS,
    ControlResult,
    SafetyConfig,
    TruthFrameEstimator,
    WallClock,
    run_loop,
)
from cflab.control.pd import PDConfig, PDForceController
from cflab.control.references import Reference, levels_reference, sine_reference, step_reference

__all__ = ["PDConfig", "PDForceController", "SafetyConfig", "ControlResult", "run_loop",
           "WallClock", "TruthFrameEstimator", "COLUMNS", "Reference", "step_reference",
           "levels_reference", "sine_reference", "CONTROLLERS", "ForceController",
           "make_controller"]
