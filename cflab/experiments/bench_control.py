"""Chapter 4 through the whole hardware stack: the live-twin virtual bench on the wall clock.

Each run opens a fresh :class:`~cflab.hardware.emulators.live_twin.LiveTwinBench` (the
manipulator twin at insertion 0, as the simulated runs start), opens its rig file with
``open_rig(..., backend="hardware")`` — serial link, DAQ driver, OpenCV camera, servos: the
real drivers — and runs :func:`cflab.experiments.force_control.run_experiment` on it, with the
loop paced by the bench's wall clock. The true force is the live twin's, attached for the log
only (:meth:`LiveTwinBench.evaluation_rig`). Then the same run on the simulated clock (same
seed, gains, estimator, plant) gives ``twin_rms_error_true_N``.

Outputs (names fixed by the issue): ``bench_control_metrics.json`` (one object per run name,
each with ``rms_error_true_N``, ``rms_error_estimated_N``, ``period_p99_error_s``,
``missed_deadlines``, ``stop_reason``, ``twin_rms_error_true_N`` and the rest of the timing and
metrics) and ``bench_control_<run>.csv`` (columns ``t_s,f_desired_N,f_estimated_N,f_true_N,pwm``).
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import time
from pathlib import Path

from cflab.config.control_twins import ManipulatorConfig
from cflab.control.loop import SafetyConfig
from cflab.control.timing import TimedRig, latency_stats, timing_stats
from cflab.experiments.force_control import EXPERIMENTS, run_experiment
from cflab.rigs import open_rig

__all__ = ["warm_up", "run_bench_run", "run_bench_control", "write_bench_metrics", "bench_summary"]

log = logging.getLogger(__name__)


def warm_up(estimator, rig, n: int = 5) -> None:
    """Run the estimator on a few live frames before a timed run: the first calls of a Keras
    model build and trace it (seconds), which a bench user does once, before the experiment."""
    from cflab.exceptions import CflabError

    for _ in range(n):
        frame = rig.camera.grab()
        try:
            (estimator.predict_with_ood(frame) if hasattr(estimator, "predict_with_ood")
             else estimator.predict(frame))
        except (CflabError, ValueError) as exc:  # e.g. no catheter found: still warmed up
            log.debug("warm-up frame not estimated (%s)", exc)


def run_bench_run(estimator, experiment: str, pd, *, quick: bool = False, seed: int = 0,
                  manip_config: ManipulatorConfig | None = None,
                  safety: SafetyConfig | None = None, twin: bool = True, fault=None,
                  bench_kwargs: dict | None = None):
    """One experiment on a fresh live-twin bench (and, with ``twin``, on the simulated clock).

    Parameters
    ----------
    fault : callable(bench, rig) -> None, optional
        Called in a thread-free way before the run, e.g. to arm a timer that injects a fault
        (tests).

    Returns
    -------
    ControlResult
        ``metrics`` hold the run metrics, the timing (:func:`~cflab.control.timing.timing_stats`,
        :func:`~cflab.control.timing.latency_stats`) and ``twin_rms_error_true_N``.
    """
    from cflab.hardware.emulators.live_twin import LiveTwinBench

    manip = manip_config or ManipulatorConfig()
    with LiveTwinBench(seed=seed, manip_config=manip, **(bench_kwargs or {})) as lb:
        with open_rig(lb.rig_file, backend="hardware", seed=seed) as rig:
            warm_up(estimator, rig)
            timed = TimedRig(lb.evaluation_rig(rig))
            if fault is not None:
                fault(lb, rig)
            t_perf0 = time.perf_counter()
            res = run_experiment(estimator, experiment, pd, quick=quick, rig=timed, seed=seed,
                                 safety=safety)
            exposures = [(e, p) for _k, e, p in lb.published_since(t_perf0 - 1.0)]
            actuations = lb.applied_since(t_perf0 - 1.0)
            res.metrics.update(timing_stats(res, timed))
            res.metrics.update(latency_stats(res, timed, exposures=exposures,
                                             actuations=actuations))
            res.metrics["board_after"] = lb.board_state()
    res.metrics["backend"] = "hardware (live-twin virtual bench)"
    if twin:
        ref = run_experiment(estimator, experiment, pd, quick=quick, manip_config=manip,
                             seed=seed, safety=safety)
        tw = ref.metrics["rms_error_true_N"]
        res.metrics["twin_rms_error_true_N"] = tw
        res.metrics["twin_rms_error_estimated_N"] = ref.metrics["rms_error_estimated_N"]
        res.metrics["twin_stop_reason"] = ref.stop_reason
        b = res.metrics["rms_error_true_N"]
        res.metrics["rms_ratio_bench_to_twin"] = (b / tw if tw and math.isfinite(b)
                                                  else float("nan"))
    log.info("%s on the live-twin bench: RMS true %.4f N (twin %.4f N), p99 period error "
             "%.2f ms, %d missed deadlines, %s", res.name, res.metrics["rms_error_true_N"],
             res.metrics.get("twin_rms_error_true_N", float("nan")),
             1e3 * res.metrics["period_p99_error_s"], res.metrics["missed_deadlines"],
             res.stop_reason)
    return res


def run_bench_control(estimator, gains: dict, *, quick: bool = False, seed: int = 0,
                      manip_config: ManipulatorConfig | None = None,
                      safety: SafetyConfig | None = None, experiments=EXPERIMENTS) -> dict:
    """Every experiment for every ``{period_label: PDConfig}`` on the live-twin bench."""
    out = {}
    for (_label, pd), exp in itertools.product(gains.items(), experiments):
        res = run_bench_run(estimator, exp, pd, quick=quick, seed=seed,
                            manip_config=manip_config, safety=safety)
        out[res.name] = res
    return out


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if hasattr(v, "item"):
        return _clean(v.item())
    return v


def write_bench_metrics(results: dict, figures_dir: str | Path) -> Path:
    """``bench_control_metrics.json`` and ``bench_control_<run>.csv`` per run."""
    figures_dir = Path(figures_dir)
    figures_dir.mkdir(parents=True, exist_ok=True)
    for r in results.values():
        r.to_pandas().to_csv(figures_dir / f"bench_control_{r.name}.csv", index=False,
                             float_format="%.6g")
    path = figures_dir / "bench_control_metrics.json"
    data = {n: _clean(dict(r.metrics)) for n, r in results.items()}
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    log.info("wrote %s (%d runs)", path, len(data))
    return path


def bench_summary(results: dict) -> dict:
    """The issue's checks, computed: max bench/twin RMS ratio, the 33 ms / 100 ms sine ratios,
    the worst p99 period error at 33 ms and the total missed deadlines."""
    m = {n: r.metrics for n, r in results.items()}
    ratios = [v.get("rms_ratio_bench_to_twin", float("nan")) for v in m.values()]
    sine = {}
    for exp in ("sine_0p5hz", "sine_1hz"):
        a, b = m.get(f"{exp}_33ms"), m.get(f"{exp}_100ms")
        if a and b:
            sine[exp] = a["rms_error_true_N"] / b["rms_error_true_N"]
    p99_33 = [v["period_p99_error_s"] for n, v in m.items() if n.endswith("_33ms")]
    return {"max_rms_ratio_bench_to_twin": max(ratios) if ratios else float("nan"),
            "sine_rms_ratio_33_to_100": sine,
            "max_period_p99_error_33ms_s": max(p99_33) if p99_33 else float("nan"),
            "missed_deadlines_total": int(sum(v["missed_deadlines"] for v in m.values())),
            "stop_reasons": {n: v["stop_reason"] for n, v in m.items()}}
