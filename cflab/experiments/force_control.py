"""The chapter-4 experiments on the manipulator twin, their metrics, and the gain tuning.

Run names: ``step``, ``levels``, ``sine_0p5hz``, ``sine_1hz`` + ``_<period>ms`` (``_100ms``:
the thesis's Python loop; ``_33ms``: one camera frame) + ``_beating`` when the heartbeat
simulator moves the surface (``HEARTBEAT``: 1 mm zero-to-peak at 1.2 Hz, 72 beats/min).

Metrics per run (:func:`run_metrics`), against the true force (twin) and against the estimate:
RMS error ± std of ``|error|`` (the thesis's "0.01 ± 0.01 N"), and for steps the 10–90 % rise
time, overshoot and 5 % settling time (:func:`cflab.control.performance.step_metrics`, i.e.
:func:`control.step_info`). The step metrics of the true force are measured on the finest
record the run has: on the twin the true |F| at every camera frame (30 frames/s: resolution
1/30 s, ``step_resolution_s``), not the controller ticks (100 ms: a rise time there can only be
a multiple of 0.1 s; kept as ``rise_time_ticks_s`` for comparison); on hardware, without a
truth, the ticks. The estimate exists only at the ticks, so its step metrics are on the ticks.

Gain tuning (:func:`tune_gains`) — repeatable, no hand editing: a log-spaced grid over
``(Kp, Kd)`` evaluated on the fast surrogate twin (``ManipulatorConfig(render=False)``: same
motor, latency and rod mechanics; the estimator replaced by the true force of the delivered,
one-frame-old frame plus seeded Gaussian noise of the trained estimator's size), minimising

.. math:: J = \\mathrm{RMS}_{step} + 2\\,\\mathrm{overshoot}_{step}
              + \\mathrm{RMS}_{0.5 Hz} + \\mathrm{RMS}_{1 Hz}

(all against the true force, N; a safety trip adds 1 N), then a Nelder–Mead refinement from the
best grid point (in log-gain space, at most ``refine_evals`` evaluations). Each controller
period is tuned separately with the same procedure and seed.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cflab.config.control_twins import ManipulatorConfig
from cflab.control.loop import ControlResult, SafetyConfig, TruthFrameEstimator, run_loop
from cflab.control.pd import PDConfig
from cflab.control.performance import rms_error, step_metrics
from cflab.control.references import Reference, levels_reference, sine_reference, step_reference
from cflab.rigs import open_manipulator_rig

__all__ = ["EXPERIMENTS", "HEARTBEAT", "PERIODS_S", "run_name", "make_reference", "gain_explorer",
           "run_experiment", "run_metrics", "run_suite", "write_metrics", "tune_gains",
           "tune_gains_all",
           "TuningResult", "plant_limits", "plot_fig_4_7", "plot_fig_4_8", "THESIS"]

log = logging.getLogger(__name__)

EXPERIMENTS = ("step", "levels", "sine_0p5hz", "sine_1hz")
#: Controller periods: the thesis's 100 ms and one camera frame (1/30 s, "33 ms").
PERIODS_S = {"100ms": 0.1, "33ms": 1 / 30}
#: Heartbeat simulator setting of the ``_beating`` runs: (amplitude_m, rate_hz).
HEARTBEAT = (0.001, 1.2)

#: Values quoted from the thesis (DIGEST.md, chapter 4), N and s.
THESIS = {"step": {"overshoot_N": 0.02, "rise_time_s": 0.2},
          "levels": {"rms_N": 0.01, "std_N": 0.01},
          "sine_0p5hz": {"rms_N": 0.04, "std_N": 0.03},
          "sine_1hz": {"rms_N": 0.06, "std_N": 0.03}}


def run_name(experiment: str, period_s: float, beating: bool = False) -> str:
    """``sine_1hz_33ms_beating`` etc."""
    if experiment not in EXPERIMENTS:
        raise ValueError(f"experiment must be one of {EXPERIMENTS}, got {experiment!r}")
    ms = int(round(period_s * 1e3))
    return f"{experiment}_{ms}ms" + ("_beating" if beating else "")


def make_reference(experiment: str, *, quick: bool = False) -> Reference:
    """The experiment's reference (QUICK: shorter holds and sine records)."""
    if experiment == "step":
        return step_reference(0.2, 2.5 if quick else 5.0)
    if experiment == "levels":
        return levels_reference(hold_s=1.0 if quick else 5.0)
    f = 0.5 if experiment == "sine_0p5hz" else 1.0
    return sine_reference(f, 0.2, 0.2, duration_s=4.0 if quick else 10.0,
                          ramp_s=1.5 if quick else 3.0)


def run_metrics(res: ControlResult, reference: Reference) -> dict:
    """RMS errors (true and estimated) and, for steps, step metrics; see the module notes."""
    ok = res.controlled & reference.evaluation_mask(res.t_s)
    tr = rms_error(res.f_desired_N[ok], res.f_true_N[ok])
    es = rms_error(res.f_desired_N[ok], res.f_estimated_N[ok])
    m = {"rms_error_true_N": tr["rms_N"], "std_error_true_N": tr["std_N"],
         "rms_error_estimated_N": es["rms_N"], "std_error_estimated_N": es["std_N"],
         "period_s": res.config["pd"]["period_s"], "kp_pwm_per_N": res.config["pd"]["kp_pwm_per_N"],
         "kd_pwm_s_per_N": res.config["pd"]["kd_pwm_s_per_N"], "stop_reason": res.stop_reason,
         "beating": res.config["heartbeat"] is not None, "n_ticks": int(ok.sum()),
         "estimator_error_rms_N": rms_error(res.f_true_N[ok], res.f_estimated_N[ok])["rms_N"],
         "estimator_bias_N": float(np.nanmean(res.f_estimated_N[ok] - res.f_true_N[ok]))
         if ok.any() else float("nan"),
         "max_true_N": float(np.nanmax(res.truth_f_N)) if res.truth_f_N.size else float("nan"),
         "wall_s": res.wall_s}
    if res.ood_flagged.size:  # the estimator's guard scored every tick (acting on it or not)
        fl = res.ood_flagged.astype(bool)
        longest, cur = 0, 0
        for v in fl:
            cur = cur + 1 if v else 0
            longest = max(longest, cur)
        m.update({"ood_flag_rate": float(fl.mean()), "ood_longest_flagged_run": int(longest),
                  "ood_ticks": int(fl.size)})
    if reference.kind == "step":
        f = reference.params["force_N"]
        t_step = float(reference.params.get("t_step_s", 0.0))
        period = float(res.config["pd"]["period_s"])
        if res.truth_t_s.size > 1:  # twin: the true |F| at every camera frame (the finest record)
            tt, ft = res.truth_t_s, res.truth_f_N
            keep = np.ones(tt.shape, bool) if res.t_stop_s is None else tt <= res.t_stop_s + 1e-9
            st_true = step_metrics(tt[keep], ft[keep], f, t_step_s=t_step)
            resolution, record = float(np.median(np.diff(tt))), "camera frames (true |F|)"
        else:  # hardware: no truth; the ticks are all there is
            st_true = step_metrics(res.t_s[ok], res.f_true_N[ok], f, t_step_s=t_step)
            resolution, record = period, "controller ticks"
        st_ticks = step_metrics(res.t_s[ok], res.f_true_N[ok], f, t_step_s=t_step)
        st_est = step_metrics(res.t_s[ok], res.f_estimated_N[ok], f, t_step_s=t_step)
        m.update({"overshoot_N": st_true["overshoot_N"], "rise_time_s": st_true["rise_time_s"],
                  "settling_time_s": st_true["settling_time_s"],
                  "step_resolution_s": resolution, "step_record": record,
                  "rise_time_ticks_s": st_ticks["rise_time_s"],
                  "overshoot_ticks_N": st_ticks["overshoot_N"],
                  "overshoot_estimated_N": st_est["overshoot_N"],
                  "rise_time_estimated_s": st_est["rise_time_s"],
                  "settling_time_estimated_s": st_est["settling_time_s"]})
    return m


def _open(manip_config, seed: int, render: bool, rig_config=None):
    cfg = manip_config or ManipulatorConfig()
    if cfg.render != render:
        cfg = dataclasses.replace(cfg, render=render)
    return open_manipulator_rig(cfg, rig_config=rig_config, seed=seed)


def run_experiment(estimator, experiment: str, pd: PDConfig, *, beating: bool = False,
                   quick: bool = False, manip_config=None, safety: SafetyConfig | None = None,
                   seed: int = 0, progress: bool = False, rig=None,
                   trip_log_level: int = logging.WARNING, rig_config=None) -> ControlResult:
    """One experiment on a fresh twin (or on ``rig``); metrics in ``result.metrics``.

    ``rig_config``: the plant's catheter, camera, contact and bench error sources (e.g.
    ``rig_preset("bench_realistic")``; default the ideal twin's).

    ``estimator=None`` runs the fast surrogate (:class:`TruthFrameEstimator`, unrendered twin).
    ``trip_log_level``: level of the line saying why a run stopped early (see
    :func:`cflab.control.loop.run_loop`); the suites pass INFO, since their result tables carry
    every run's ``stop_reason``.
    """
    ref = make_reference(experiment, quick=quick)
    if rig is None:
        rig = _open(manip_config, seed, render=estimator is not None, rig_config=rig_config)
    est = estimator if estimator is not None else TruthFrameEstimator(0.01, seed)
    res = run_loop(rig, est, ref, pd, safety=safety,
                   name=run_name(experiment, pd.period_s, beating),
                   seed=seed, heartbeat=HEARTBEAT if beating else None, progress=progress,
                   trip_log_level=trip_log_level)
    res.metrics = run_metrics(res, ref)
    return res


def run_suite(estimator, gains: dict, *, quick: bool = False, manip_config=None, seed: int = 0,
              beating=(False, True), experiments=EXPERIMENTS, progress: bool = True,
              safety: SafetyConfig | None = None, rig_config=None) -> dict:
    """All experiments for every ``{period_label: PDConfig}`` and heartbeat setting
    (``progress``: one ``tqdm.auto`` bar over the runs). A run stopped by a safety trip is a
    result (its ``metrics["stop_reason"]``), logged at INFO."""
    from tqdm.auto import tqdm

    out = {}
    runs = list(itertools.product(gains.items(), beating, experiments))
    for (label, pd), beat, exp in tqdm(runs, desc="closed-loop suite", unit="run",
                                       disable=not progress):
        res = run_experiment(estimator, exp, pd, beating=beat, quick=quick,
                             manip_config=manip_config, seed=seed, safety=safety,
                             trip_log_level=logging.INFO,  # stop_reason is in the metrics
                             rig_config=rig_config)
        out[res.name] = res
        log.info("%s: RMS true %.4f N, est %.4f N (%s, %.1f s wall)", res.name,
                 res.metrics["rms_error_true_N"], res.metrics["rms_error_estimated_N"],
                 res.stop_reason, res.wall_s)
    return out


def run_bench_suite(rig, estimator, gains: dict, *, quick: bool = False,
                    experiments=EXPERIMENTS, seed: int = 0, progress: bool = True,
                    safety: SafetyConfig | None = None) -> dict:
    """The experiments on a given rig (e.g. the bench from ``open_rig(..., backend="hardware")``),
    one after the other, without the heartbeat; names as :func:`run_suite`'s (``progress``: one
    ``tqdm.auto`` bar over the runs)."""
    from tqdm.auto import tqdm

    out = {}
    runs = list(itertools.product(gains.items(), experiments))
    for (label, pd), exp in tqdm(runs, desc="bench suite", unit="run", disable=not progress):
        res = run_experiment(estimator, exp, pd, quick=quick, rig=rig, seed=seed,
                             safety=safety, trip_log_level=logging.INFO)
        out[res.name] = res
        log.info("%s on %s: RMS est %.4f N (%s)", res.name, getattr(rig, "backend", "?"),
                 res.metrics["rms_error_estimated_N"], res.stop_reason)
    return out


def _json_clean(v):
    """A metrics value as JSON: non-finite floats as null, numpy scalars as Python, nested."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_clean(x) for x in v]
    if hasattr(v, "item"):
        return _json_clean(v.item())
    return v


def write_metrics(results: dict, figures_dir: str | Path, *, prefix: str = "control") -> Path:
    """``<prefix>_metrics.json`` (one object per run) and ``<prefix>_<run>.csv`` per run
    (``control`` here; the virtual bench's runs use ``bench_control``)."""
    figures_dir = Path(figures_dir)
    figures_dir.mkdir(parents=True, exist_ok=True)
    for r in results.values():
        r.to_pandas().to_csv(figures_dir / f"{prefix}_{r.name}.csv", index=False,
                             float_format="%.6g")
    path = figures_dir / f"{prefix}_metrics.json"
    data = {n: _json_clean(dict(r.metrics)) for n, r in results.items()}
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    log.info("wrote %s (%d runs)", path, len(data))
    return path


# ------------------------------------------------------------------------------ tuning
@dataclass
class TuningResult:
    """Outcome of :func:`tune_gains`.

    Attributes
    ----------
    best : PDConfig
    cost : float
        Cost ``J`` of ``best`` (N).
    table : list of dict
        Every evaluation: ``kp_pwm_per_N``, ``kd_pwm_s_per_N``, ``cost`` and its terms, ``stage``.
    period_s : float
    seed : int
    """

    best: PDConfig
    cost: float
    table: list
    period_s: float
    seed: int

    def to_pandas(self):
        import pandas as pd

        return pd.DataFrame(self.table)


def _cost(kp: float, kd: float, period_s: float, *, quick: bool, seed: int, manip_config,
          noise_std_N: float, derivative_filter_s: float, rig_config=None) -> dict:
    pd = PDConfig(kp, kd, period_s=period_s, derivative_filter_s=derivative_filter_s)
    terms = {}
    penalty = 0.0
    for exp in ("step", "sine_0p5hz", "sine_1hz"):
        ref = make_reference(exp, quick=quick)
        rig = _open(manip_config, seed, render=False, rig_config=rig_config)
        res = run_loop(rig, TruthFrameEstimator(noise_std_N, seed), ref, pd,
                       name=run_name(exp, period_s), seed=seed,
                       trip_log_level=logging.DEBUG)  # a trial hitting the ceiling: expected
        m = run_metrics(res, ref)
        terms[f"rms_{exp}_N"] = m["rms_error_true_N"]
        if exp == "step":
            terms["overshoot_step_N"] = m["overshoot_N"]
        if res.stop_reason != "completed":
            penalty += 1.0
    cost = (terms["rms_step_N"] + 2 * terms["overshoot_step_N"] + terms["rms_sine_0p5hz_N"]
            + terms["rms_sine_1hz_N"] + penalty)
    return {"kp_pwm_per_N": kp, "kd_pwm_s_per_N": kd, "cost": cost, "penalty": penalty, **terms}


def tune_gains(period_s: float, *, quick: bool = False, seed: int = 0, manip_config=None,
               noise_std_N: float = 0.01, kp_grid=None, kd_grid=None, refine_evals: int = 20,
               derivative_filter_s: float = 0.05, progress: bool = True,
               rig_config=None) -> TuningResult:
    """Grid + Nelder–Mead search of ``(Kp, Kd)`` minimising ``J`` (module notes) on the twin.

    Parameters
    ----------
    period_s : float
        Controller period to tune for.
    quick : bool
        Short runs, 3×3 grid, no refinement.
    noise_std_N : float
        Per-axis noise of the surrogate estimator (use the trained estimator's test error).
    kp_grid, kd_grid : sequence of float, optional
        PWM/N and PWM·s/N grids (default log-spaced 500…16000 and 0, 10…300).
    refine_evals : int
        Nelder–Mead evaluations after the grid (0: none).
    progress : bool
        ``tqdm.auto`` bar over the evaluations (widget in JupyterLab, one line in a log).
    rig_config : RigConfig, optional
        The plant's rig (its bench error sources act on the surrogate too); default ideal.

    Trials that trip the safety stop (e.g. the force ceiling) are expected in a gain search:
    they are penalised in ``J`` and logged at DEBUG with their cause, not as warnings.
    """
    from scipy.optimize import minimize
    from tqdm.auto import tqdm

    if kp_grid is None:
        kp_grid = np.geomspace(1000, 8000, 3) if quick else np.geomspace(500, 16000, 6)
    if kd_grid is None:
        kd_grid = [0.0, 30.0, 150.0] if quick else [0.0, 10.0, 30.0, 100.0, 300.0]
    if quick:
        refine_evals = 0
    kw = dict(quick=quick, seed=seed, manip_config=manip_config, noise_std_N=noise_std_N,
              derivative_filter_s=derivative_filter_s, rig_config=rig_config)
    table = []
    grid = list(itertools.product(kp_grid, kd_grid))
    bar = tqdm(total=len(grid) + max(refine_evals, 0), desc=f"tune {period_s * 1e3:.0f} ms",
               unit="trial", disable=not progress)
    for kp, kd in grid:
        row = _cost(float(kp), float(kd), period_s, **kw)
        row["stage"] = "grid"
        table.append(row)
        bar.update(1)
    best = min(table, key=lambda r: r["cost"])
    if refine_evals > 0:
        def f(z):
            kp, kd = math.exp(z[0]), max(math.exp(z[1]) - 1.0, 0.0)
            row = _cost(kp, kd, period_s, **kw)
            row["stage"] = "nelder-mead"
            table.append(row)
            bar.update(1)
            return row["cost"]

        z0 = [math.log(best["kp_pwm_per_N"]), math.log(best["kd_pwm_s_per_N"] + 1.0)]
        minimize(f, z0, method="Nelder-Mead",
                 options={"maxfev": refine_evals, "xatol": 0.05, "fatol": 1e-4,
                          "initial_simplex": [z0, [z0[0] + 0.3, z0[1]], [z0[0], z0[1] + 0.7]]})
        best = min(table, key=lambda r: r["cost"])
    bar.close()
    pd = PDConfig(best["kp_pwm_per_N"], best["kd_pwm_s_per_N"], period_s=period_s,
                  derivative_filter_s=derivative_filter_s)
    log.info("tuned %.0f ms: Kp=%.0f PWM/N, Kd=%.1f PWM s/N, J=%.4f N (%d evaluations)",
             period_s * 1e3, pd.kp_pwm_per_N, pd.kd_pwm_s_per_N, best["cost"], len(table))
    return TuningResult(pd, best["cost"], table, period_s, seed)


def tune_gains_all(periods: dict | None = None, *, n_jobs: int = 2, progress: bool = True,
                   **kw) -> dict:
    """:func:`tune_gains` for every period (``label → TuningResult``, default
    :data:`PERIODS_S`), the periods searched side by side in ``n_jobs`` worker processes
    (joblib); each search is seeded as alone, so the results equal one-after-the-other's.
    ``progress``: one ``tqdm.auto`` bar over the periods."""
    from joblib import Parallel, delayed
    from tqdm.auto import tqdm

    periods = dict(PERIODS_S if periods is None else periods)
    labels = list(periods)
    bar = tqdm(total=len(labels), desc="tuning gains", unit="period", disable=not progress)
    out = {}
    if n_jobs <= 1:
        for label in labels:
            out[label] = tune_gains(periods[label], progress=False, **kw)
            bar.update(1)
    else:
        runs = Parallel(n_jobs=min(n_jobs, len(labels)), backend="loky",
                        return_as="generator_unordered")(
            delayed(_tune_one)(label, periods[label], kw) for label in labels)
        for label, res in runs:
            out[label] = res
            bar.update(1)
    bar.close()
    return {label: out[label] for label in labels}


def _tune_one(label: str, period_s: float, kw: dict):
    return label, tune_gains(period_s, progress=False, **kw)


def gain_explorer(estimator, gains: dict, *, manip_config=None, seed: int = 0,
                  period_label: str = "100ms", rig_config=None):
    """Notebook 06's panel (:func:`cflab.reporting.panels.gain_panel`): Kp, Kd, period and
    reference → one quick closed-loop run on a fresh twin (``rig_config``: its rig and error
    sources) with ``estimator``, starting from the tuned ``gains[period_label]``; its plots
    are tagged as twin results."""
    from cflab.reporting.panels import gain_panel

    def run(kp, kd, period_s, reference):
        return run_experiment(estimator, reference, PDConfig(kp, kd, period_s=period_s),
                              quick=True, manip_config=manip_config, seed=seed,
                              trip_log_level=logging.INFO,  # the panel shows stop_reason
                              rig_config=rig_config)

    g = gains[period_label]
    return gain_panel(run, kp=g.kp_pwm_per_N, kd=g.kd_pwm_s_per_N, periods=PERIODS_S,
                      references=EXPERIMENTS, twin=True)


# ------------------------------------------------------------------------------ plant limits
def plant_limits(manip_config=None, *, forces_N=(0.05, 0.1, 0.2, 0.3)) -> dict:
    """What the motor allows (twin): max |F| rate (N/s) at several forces, the fastest possible
    0→0.2 N rise (10–90 %, full duty from rest, s) and each sinusoid's required peak rate (N/s);
    see :meth:`cflab.sim.manipulator.ManipulatorTwin.plant_limits`."""
    cfg = dataclasses.replace(manip_config or ManipulatorConfig(), render=False)
    with open_manipulator_rig(cfg) as rig:
        return rig.twin.plant_limits(forces_N)


# ------------------------------------------------------------------------------ figures
def plot_fig_4_7(results: dict, period_label: str = "100ms", ax=None):
    """Fig 4.7: the 0.2 N step (still surface and beating), desired/estimated/true."""
    import matplotlib.pyplot as plt

    names = [n for n in (f"step_{period_label}", f"step_{period_label}_beating") if n in results]
    if ax is None:
        fig, axes = plt.subplots(1, len(names), figsize=(6 * len(names), 3.3), squeeze=False)
        axes = axes[0]
    else:
        axes = [ax]
    for a, n in zip(axes, names):
        r = results[n]
        m = r.metrics
        results[n].plot(a, title=f"{n}: rise {m['rise_time_s']:.2f} s, overshoot "
                                 f"{m['overshoot_N']:.3f} N (true)")
    return axes[0].figure


def plot_fig_4_8(results: dict, period_label: str = "100ms", beating: bool = False):
    """Fig 4.8 a–c: levels, 0.5 Hz and 1 Hz sinusoids."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 8.5))
    sfx = f"_{period_label}" + ("_beating" if beating else "")
    for a, exp, letter in zip(axes, ("levels", "sine_0p5hz", "sine_1hz"), "abc"):
        n = exp + sfx
        if n not in results:
            a.set_axis_off()
            continue
        m = results[n].metrics
        results[n].plot(a, title=f"({letter}) {n}: RMS error {m['rms_error_true_N']:.3f} ± "
                                 f"{m['std_error_true_N']:.3f} N (true), "
                                 f"{m['rms_error_estimated_N']:.3f} N (estimate)")
    fig.tight_layout()
    return fig
