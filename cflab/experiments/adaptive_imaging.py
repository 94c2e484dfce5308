"""Adaptive-imaging experiments on the 3D twin (notebook 07): sweeps and a closed-loop roll.

* :func:`sweep` — frames across the force band at one roll/knob, fixed camera or tracked:
  true force, estimate, OOD score and flag per frame;
* :func:`roll_sweep`, :func:`knob_sweep` — those over a grid, as a ``pandas.DataFrame``;
* :func:`roll_run` — PD force control with the handle rolled mid-run (tracking on or off);
* :func:`summary_metrics` — the numbers of ``adaptive_imaging_metrics.json``.

Frames are taken quasi-statically (insertion increased in small steps from 0, the contact is
history dependent) after the servos and the arm have settled, at the first insertions where
the true |F| reaches evenly spaced targets in ``band_N`` (default 0.05–0.3 N, the clinical band
up to its top: the straight, unloaded shaft lies on the roll axis and looks the same at any roll,
so a zero-force frame carries no roll information and needs none).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from cflab.config.control_twins import AdaptiveImagingConfig, ManipulatorConfig
from cflab.rigs import open_manipulator_rig

__all__ = [
    "sweep",
    "roll_sweep",
    "knob_sweep",
    "roll_run",
    "summary_metrics",
    "ROLLS_DEG",
    "KNOBS_RAD",
    "sweep_table",
    "guard_sweep_summary",
]

log = logging.getLogger(__name__)

ROLLS_DEG = (0.0, 10.0, 20.0, 30.0, 45.0, 60.0)
KNOBS_RAD = (-0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3)
#: |knob| at or above this is "clearly off neutral" (tip pre-bent by >= 0.2 rad = 11.5°).
KNOB_OFF_NEUTRAL_RAD = 0.2


def sweep(
    estimator,
    *,
    roll_deg: float = 0.0,
    knob_rad: float = 0.0,
    tracking: bool = False,
    n_frames: int = 12,
    band_N: tuple[float, float] = (0.05, 0.3),
    seed: int = 0,
    dx_m: float = 1e-4,
    imaging: AdaptiveImagingConfig | None = None,
) -> dict:
    """Frames across the force band at one roll (deg) and knob (rad).

    Returns
    -------
    dict
        ``f_true_N`` (n, 2), ``f_est_N`` (n, 2; NaN where no catheter was found), ``score_px``,
        ``flagged`` (bool; True also where no catheter was found — the loop stops then too),
        ``found``, ``view_error_m``/``view_error_rad`` of the camera, and the inputs.
    """
    from cflab.vision import CatheterNotFoundError

    twin = open_manipulator_rig(
        ManipulatorConfig(),
        three_d=True,
        seed=seed,
        tracking=tracking,
        knob_rad=knob_rad,
        imaging=imaging,
    ).twin
    roll = math.radians(roll_deg)
    if roll != 0.0 or tracking:
        twin.set_roll(roll)
        twin.settle(abs(roll) / twin.imaging.roll_speed_rad_per_s + 1.0)
    targets = list(np.linspace(band_N[0], band_N[1], n_frames))
    f_true, f_est, score, flagged, found = [], [], [], [], []
    x, k = 0.0, 0
    travel = twin.config.travel_max_m
    while targets and x < travel - dx_m:
        x += dx_m
        f = twin.solve_static(x)
        mag = float(np.hypot(*f))
        if mag < targets[0]:
            continue
        while targets and mag >= targets[0]:
            targets.pop(0)
        img = twin.render_current(np.random.default_rng([seed, 71, k]))
        k += 1
        f_true.append(f)
        try:
            X = estimator.features(img)[None, :]
            f_est.append(estimator.predict_features(X)[0])
            s = float(estimator.ood.score(X)[0]) if getattr(estimator, "ood", None) else np.nan
            score.append(s)
            flagged.append(bool(estimator.ood is not None and s > estimator.ood.threshold_px))
            found.append(True)
        except CatheterNotFoundError:
            f_est.append(np.full(2, np.nan))
            score.append(np.inf)
            flagged.append(True)
            found.append(False)
    if targets:
        log.info(
            "sweep roll %.0f° knob %.2f: force band not reached (%d targets left)",
            roll_deg,
            knob_rad,
            len(targets),
        )
    err_m, err_rad = twin.view_error()
    return {
        "roll_deg": float(roll_deg),
        "knob_rad": float(knob_rad),
        "tracking": bool(tracking),
        "f_true_N": np.array(f_true).reshape(-1, 2),
        "f_est_N": np.array(f_est).reshape(-1, 2),
        "score_px": np.array(score),
        "flagged": np.array(flagged, bool),
        "found": np.array(found, bool),
        "view_error_m": err_m,
        "view_error_rad": err_rad,
    }


def _rows(res: dict) -> list[dict]:
    out = []
    for i in range(len(res["f_true_N"])):
        ft, fe = res["f_true_N"][i], res["f_est_N"][i]
        out.append(
            {
                "roll_deg": res["roll_deg"],
                "knob_rad": res["knob_rad"],
                "camera": "tracked" if res["tracking"] else "fixed",
                "fx_true_N": ft[0],
                "fy_true_N": ft[1],
                "fx_est_N": fe[0],
                "fy_est_N": fe[1],
                "f_true_N": float(np.hypot(*ft)),
                "f_est_N": float(np.hypot(*fe)),
                "abs_err_N": float(np.mean(np.abs(fe - ft))),
                "score_px": res["score_px"][i],
                "flagged": bool(res["flagged"][i]),
                "found": bool(res["found"][i]),
                "view_error_deg": math.degrees(res["view_error_rad"]),
            }
        )
    return out


def roll_sweep(
    estimator,
    rolls_deg=ROLLS_DEG,
    *,
    n_frames: int = 12,
    seed: int = 0,
    cameras=("fixed", "tracked"),
):
    """:func:`sweep` at each roll with the fixed and the tracked camera → DataFrame (one row
    per frame; ``abs_err_N`` is the per-axis mean absolute error against the true force)."""
    import pandas as pd

    rows = []
    for cam in cameras:
        for r in rolls_deg:
            rows += _rows(
                sweep(
                    estimator, roll_deg=r, tracking=cam == "tracked", n_frames=n_frames, seed=seed
                )
            )
    return pd.DataFrame(rows)


def knob_sweep(estimator, knobs_rad=KNOBS_RAD, *, n_frames: int = 12, seed: int = 0):
    """:func:`sweep` at each knob angle (roll 0, tracked camera) → DataFrame."""
    import pandas as pd

    rows = []
    for kn in knobs_rad:
        rows += _rows(sweep(estimator, knob_rad=kn, tracking=True, n_frames=n_frames, seed=seed))
    return pd.DataFrame(rows)


def roll_run(
    estimator,
    *,
    tracking: bool,
    roll_deg: float = 40.0,
    t_roll_s: float = 2.5,
    duration_s: float = 6.0,
    force_N: float = 0.2,
    pd=None,
    safety=None,
    seed: int = 0,
    name: str | None = None,
):
    """PD control to a constant ``force_N`` while the handle rolls to ``roll_deg`` at
    ``t_roll_s`` (servo speed limited). Returns ``(ControlResult, twin)``."""
    from cflab.control.loop import SafetyConfig, run_loop
    from cflab.control.pd import PDConfig
    from cflab.control.references import step_reference

    rig = open_manipulator_rig(three_d=True, seed=seed, tracking=tracking)
    rig.twin.schedule_roll(rig.twin.t_s + t_roll_s, math.radians(roll_deg))
    res = run_loop(
        rig,
        estimator,
        step_reference(force_N, duration_s),
        pd or PDConfig(),
        safety=safety or SafetyConfig(),
        seed=seed,
        name=name or f"roll_{'tracked' if tracking else 'fixed'}",
        trip_log_level=logging.INFO,  # a stop is this experiment's result (stop_reason)
    )
    return res, rig.twin


def _mae(df) -> float:
    d = df[df["found"]]
    return float(d["abs_err_N"].mean()) if len(d) else float("nan")


def summary_metrics(rolls, knobs, in_dist_flag_rate: float, runs: dict | None = None) -> dict:
    """Numbers for ``adaptive_imaging_metrics.json`` from :func:`roll_sweep` and
    :func:`knob_sweep` frames (MAE: per-axis mean absolute error against the true force, N)."""
    unrolled = rolls[(rolls.roll_deg == 0) & (rolls.camera == "fixed")]
    rolled_fixed = rolls[(rolls.roll_deg > 0) & (rolls.camera == "fixed")]
    rolled_tracked = rolls[(rolls.roll_deg > 0) & (rolls.camera == "tracked")]
    ood_roll = rolls[(rolls.roll_deg >= 20) & (rolls.camera == "fixed")]
    ood_knob = knobs[np.abs(knobs.knob_rad) >= KNOB_OFF_NEUTRAL_RAD - 1e-9]
    ood = np.concatenate([ood_roll.flagged.to_numpy(), ood_knob.flagged.to_numpy()])
    out = {
        "mae_unrolled_N": _mae(unrolled),
        "mae_tracked_N": _mae(rolled_tracked),
        "mae_fixed_N": _mae(rolled_fixed),
        "mae_by_roll_N": {
            cam: {f"{r:g}": _mae(g) for r, g in d.groupby("roll_deg")}
            for cam, d in rolls.groupby("camera")
        },
        "mae_by_knob_N": {f"{k:g}": _mae(g) for k, g in knobs.groupby("knob_rad")},
        "ood_flag_rate_in_distribution": float(in_dist_flag_rate),
        "ood_flag_rate_out_of_distribution": float(ood.mean()) if ood.size else float("nan"),
        "ood_flag_rate_roll_ge20_fixed": float(ood_roll.flagged.mean()),
        "ood_flag_rate_knob_off_neutral": float(ood_knob.flagged.mean()),
        "ood_flag_rate_tracked": float(rolled_tracked.flagged.mean()),
        "ood_flag_rate_unrolled": float(unrolled.flagged.mean()),
        "ood_flag_rate_by_roll": {
            cam: {f"{r:g}": float(g.flagged.mean()) for r, g in d.groupby("roll_deg")}
            for cam, d in rolls.groupby("camera")
        },
        "ood_flag_rate_by_knob": {
            f"{k:g}": float(g.flagged.mean()) for k, g in knobs.groupby("knob_rad")
        },
        "n_frames_roll_sweep": int(len(rolls)),
        "n_frames_knob_sweep": int(len(knobs)),
    }
    out["mae_tracked_over_unrolled"] = out["mae_tracked_N"] / out["mae_unrolled_N"]
    out.update(guard_sweep_summary(rolls, knobs))
    for label, (res, _tw) in (runs or {}).items():
        ok = res.controlled
        out[f"run_{label}"] = {
            "stop_reason": res.stop_reason,
            "t_stop_s": res.t_stop_s,
            "max_true_force_N": (
                float(np.nanmax(res.truth_f_N)) if res.truth_f_N.size else float("nan")
            ),
            "final_true_force_N": float(res.truth_f_N[-1]) if res.truth_f_N.size else float("nan"),
            "rms_error_true_N": float(
                np.sqrt(np.nanmean((res.f_true_N[ok] - res.f_desired_N[ok]) ** 2))
            ),
        }
    return out


#: Percentile of the in-distribution frames' errors above which a frame's estimate is worse than
#: anything the estimator showed in distribution: the level at which the guard should fire.
SHOULD_FIRE_PERCENTILE = 95.0


def sweep_table(rolls, knobs):
    """The whole sweep, one row per sweep point: ``sweep`` (``roll fixed``, ``roll tracked``,
    ``knob``), ``value`` (deg or rad), ``n``, ``mae_N`` (per-axis mean absolute error against
    the true force), ``mae_over_in_distribution`` (÷ the MAE at roll 0, fixed camera),
    ``flag_rate`` (OOD flagged, incl. catheter not found) and ``found_rate``."""
    import pandas as pd

    ref = _mae(rolls[(rolls.roll_deg == 0) & (rolls.camera == "fixed")])
    recs = []
    for label, df, col in (
        ("roll fixed", rolls[rolls.camera == "fixed"], "roll_deg"),
        ("roll tracked", rolls[rolls.camera == "tracked"], "roll_deg"),
        ("knob", knobs, "knob_rad"),
    ):
        for v, g in df.groupby(col):
            m = _mae(g)
            recs.append(
                {
                    "sweep": label,
                    "value": float(v),
                    "n": int(len(g)),
                    "mae_N": m,
                    "mae_over_in_distribution": m / ref if ref > 0 else float("nan"),
                    "flag_rate": float(g.flagged.mean()),
                    "found_rate": float(g.found.mean()),
                }
            )
    return pd.DataFrame.from_records(recs)


def guard_sweep_summary(rolls, knobs, percentile: float = SHOULD_FIRE_PERCENTILE) -> dict:
    """How the guard's flags follow the estimator's error, frame by frame, over the sweeps.

    The *should-fire level* is the ``percentile`` of the per-frame errors of the in-distribution
    frames (roll 0 with the fixed camera, and knob 0): a frame whose error exceeds it is worse
    than the estimator is in distribution, so the guard should flag it. Returns that level
    (``should_fire_error_N``), the share of frames above it that were flagged
    (``guard_detection_above_should_fire``) and of frames below it that were
    (``guard_flag_rate_below_should_fire``), the largest error among frames the guard let
    through (``largest_error_passed_N``, catheter found and not flagged), and the smallest error
    ``E`` with at least 95 % of the frames at or above ``E`` flagged (``error_flagged_95pc_N``).
    """
    import pandas as pd

    frames = pd.concat([rolls, knobs], ignore_index=True)
    found = frames[frames.found]
    ind = pd.concat(
        [rolls[(rolls.roll_deg == 0) & (rolls.camera == "fixed")], knobs[knobs.knob_rad == 0]]
    )
    ind = ind[ind.found]
    level = float(np.percentile(ind.abs_err_N, percentile)) if len(ind) else float("nan")
    above, below = found[found.abs_err_N > level], found[found.abs_err_N <= level]
    passed = found[~found.flagged]
    e95 = float("nan")
    errs = np.sort(found.abs_err_N.to_numpy())
    for e in errs:
        sel = found[found.abs_err_N >= e]
        if len(sel) and sel.flagged.mean() >= 0.95:
            e95 = float(e)
            break
    return {
        "should_fire_percentile": float(percentile),
        "should_fire_error_N": level,
        "guard_detection_above_should_fire": float(above.flagged.mean())
        if len(above)
        else float("nan"),
        "guard_flag_rate_below_should_fire": float(below.flagged.mean())
        if len(below)
        else float("nan"),
        "n_frames_above_should_fire": int(len(above)),
        "largest_error_passed_N": float(passed.abs_err_N.max()) if len(passed) else float("nan"),
        "error_flagged_95pc_N": e95,
    }


def plot_sweeps(rolls, knobs):
    """Estimator MAE and OOD flag rate against handle roll (fixed / tracked camera) and knob."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for cam, d in rolls.groupby("camera"):
        g = d.groupby("roll_deg")
        axes[0].plot(g.abs_err_N.mean().index, g.abs_err_N.mean().values, "o-", label=cam)
        axes[1].plot(g.flagged.mean().index, 100 * g.flagged.mean().values, "o-", label=cam)
    axes[0].set_yscale("log")
    axes[0].set_xlabel("handle roll (deg)")
    axes[0].set_ylabel("MAE vs true force (N)")
    axes[1].set_xlabel("handle roll (deg)")
    axes[1].set_ylabel("OOD flagged (%)")
    for ax in axes[:2]:
        ax.legend()
        ax.grid(alpha=0.3)
    g = knobs.groupby("knob_rad")
    axes[2].plot(g.abs_err_N.mean().index, g.abs_err_N.mean().values, "o-", label="MAE (N)")
    ax2 = axes[2].twinx()
    ax2.plot(
        g.flagged.mean().index,
        100 * g.flagged.mean().values,
        "s--",
        color="C3",
        label="flagged (%)",
    )
    axes[2].set_xlabel("knob (rad)")
    axes[2].set_ylabel("MAE (N)")
    ax2.set_ylabel("OOD flagged (%)")
    axes[2].grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_roll_runs(runs: dict, roll_deg: float, t_roll_s: float = 1.5, ceiling_N: float = 0.45):
    """The closed-loop roll runs side by side (``runs``: label → (ControlResult, twin))."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        1, len(runs), figsize=(6.5 * len(runs), 3.4), sharey=True, squeeze=False
    )
    for ax, (label, (res, _tw)) in zip(axes[0], runs.items()):
        res.plot(
            ax,
            title=f"roll to {roll_deg:.0f}° at {t_roll_s:g} s, camera {label}: {res.stop_reason}",
        )
        ax.axhline(ceiling_N, color="k", lw=0.6, ls=":")
    fig.tight_layout()
    return fig
