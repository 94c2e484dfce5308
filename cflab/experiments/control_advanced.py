"""Control beyond the thesis (notebook 10): feed-forward and repetitive control on the vision
estimate, with the plant identified on the rig, and the auto-tuner.

Runs (names are part of the issue): ``sine_0p5hz_33ms``, ``sine_1hz_33ms``, ``sine_1hz_100ms``,
``levels_33ms``, ``levels_33ms_beating``, ``sine_1hz_33ms_beating`` — the chapter-4 references
of :mod:`cflab.experiments.force_control` (same durations, heartbeat ``HEARTBEAT``), scored
the same way (:func:`cflab.experiments.force_control.run_metrics`: the sines from when the
reference starts to move, against the twin's true force).

Outputs: ``control_advanced_metrics.json`` (one object per run with ``controller``,
``rms_error_true_N``, ``max_true_N``, ``stop_reason`` and the rest of the run metrics, plus the
``autotune`` and ``hybrid`` objects when given) and ``control_advanced_<run>.csv``
(``t_s,f_desired_N,f_estimated_N,f_true_N,pwm``).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from pathlib import Path

from cflab.config.control_twins import ManipulatorConfig
from cflab.control.controllers import (
    FeedForwardConfig,
    PlantModel,
    RepetitiveConfig,
    make_controller,
)
from cflab.control.identification import identify_plant
from cflab.control.loop import COLUMNS, ControlResult, SafetyConfig, run_loop
from cflab.control.pd import PDConfig
from cflab.experiments.force_control import HEARTBEAT, make_reference, run_metrics
from cflab.rigs import open_manipulator_rig

__all__ = ["RUNS", "identify_on_twin", "run_advanced", "run_suite", "write_advanced_metrics",
           "summary_rows"]

log = logging.getLogger(__name__)

#: run name -> (experiment, period_s, beating)
RUNS = {
    "sine_0p5hz_33ms": ("sine_0p5hz", 1 / 30, False),
    "sine_1hz_33ms": ("sine_1hz", 1 / 30, False),
    "sine_1hz_100ms": ("sine_1hz", 0.1, False),
    "levels_33ms": ("levels", 1 / 30, False),
    "levels_33ms_beating": ("levels", 1 / 30, True),
    "sine_1hz_33ms_beating": ("sine_1hz", 1 / 30, True),
}


def _rig(manip_config, seed: int, render: bool):
    cfg = manip_config or ManipulatorConfig()
    if cfg.render != render:
        cfg = dataclasses.replace(cfg, render=render)
    return open_manipulator_rig(cfg, seed=seed)


def identify_on_twin(estimator, period_s: float, *, seed: int = 0, manip_config=None,
                     safety: SafetyConfig | None = None) -> tuple[PlantModel, ControlResult]:
    """:func:`cflab.control.identification.identify_plant` on a fresh twin with ``estimator``
    in the loop (None: the surrogate's truth frames plus 0.005 N noise, unrendered)."""
    from cflab.control.loop import TruthFrameEstimator

    rig = _rig(manip_config, seed + 1000, render=estimator is not None)
    est = estimator if estimator is not None else TruthFrameEstimator(0.005, seed + 1000)
    return identify_plant(rig, est, period_s=period_s, safety=safety, seed=seed + 1000)


def run_advanced(estimator, run: str, controller: str, pd: PDConfig, model: PlantModel | None,
                 *, quick: bool = False, seed: int = 0, manip_config=None,
                 safety: SafetyConfig | None = None, ff: FeedForwardConfig | None = None,
                 rc: RepetitiveConfig | None = None, progress: bool = False) -> ControlResult:
    """One run of :data:`RUNS` with the named controller on a fresh twin."""
    if run not in RUNS:
        raise ValueError(f"run must be one of {tuple(RUNS)}, got {run!r}")
    exp, period_s, beating = RUNS[run]
    if abs(pd.period_s - period_s) > 1e-9:
        pd = dataclasses.replace(pd, period_s=period_s)
    ctrl = make_controller(controller, pd, model=model, ff=ff, rc=rc)
    ref = make_reference(exp, quick=quick)
    rig = _rig(manip_config, seed, render=estimator is not None)
    if estimator is None:
        from cflab.control.loop import TruthFrameEstimator

        estimator = TruthFrameEstimator(0.005, seed)
    res = run_loop(rig, estimator, ref, ctrl, safety=safety, name=run, seed=seed,
                   heartbeat=HEARTBEAT if beating else None, progress=progress)
    res.metrics = {"controller": controller, **run_metrics(res, ref)}
    return res


def run_suite(estimator, controllers: dict, gains: dict, models: dict, *, quick: bool = False,
              seed: int = 0, manip_config=None, safety: SafetyConfig | None = None,
              runs=tuple(RUNS), progress: bool = False, **kw) -> dict:
    """Every run of ``runs``; ``controllers``/``gains``/``models`` map a run's period label
    (``"33ms"``, ``"100ms"``) to the controller name, the PDConfig and the plant model."""
    out = {}
    for run in runs:
        label = run.split("_")[-2] if run.endswith("_beating") else run.split("_")[-1]
        res = run_advanced(estimator, run, controllers[label], gains[label], models.get(label),
                           quick=quick, seed=seed, manip_config=manip_config, safety=safety,
                           progress=progress, **kw)
        out[run] = res
        log.info("%s (%s): RMS true %.4f N, max %.3f N (%s)", run, controllers[label],
                 res.metrics["rms_error_true_N"], res.metrics["max_true_N"], res.stop_reason)
    return out


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def write_advanced_metrics(results: dict, figures_dir: str | Path, *, autotune: dict | None = None,
                           hybrid: dict | None = None, extra: dict | None = None) -> Path:
    """``control_advanced_metrics.json`` and ``control_advanced_<run>.csv`` per run."""
    figures_dir = Path(figures_dir)
    figures_dir.mkdir(parents=True, exist_ok=True)
    for name, r in results.items():
        r.to_pandas()[list(COLUMNS)].to_csv(figures_dir / f"control_advanced_{name}.csv",
                                            index=False, float_format="%.6g")
    data = {n: _clean(r.metrics) for n, r in results.items()}
    if autotune is not None:
        data["autotune"] = _clean(autotune)
    if hybrid is not None:
        data["hybrid"] = _clean(hybrid)
    if extra:
        data.update(_clean(extra))
    path = figures_dir / "control_advanced_metrics.json"
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    log.info("wrote %s (%d runs)", path, len(results))
    return path


def summary_rows(results: dict) -> list[dict]:
    """One row per run: controller, RMS true/estimated, estimator error, max, stop reason."""
    keys = ("controller", "rms_error_true_N", "rms_error_estimated_N", "estimator_error_rms_N",
            "max_true_N", "stop_reason")
    return [{"run": n, **{k: r.metrics.get(k) for k in keys}} for n, r in results.items()]
