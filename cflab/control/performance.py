"""Control metrics: step response (python-control ``step_info``) and RMS tracking error."""

from __future__ import annotations

import numpy as np

__all__ = ["step_metrics", "rms_error"]


def step_metrics(t_s, y_N, final_N: float, *, t_step_s: float = 0.0,
                 settling_threshold: float = 0.05) -> dict:
    """Rise time, overshoot and settling time of a step response.

    Parameters
    ----------
    t_s, y_N : array_like
        Response samples (s, N) from the step on (samples before ``t_step_s`` are dropped).
    final_N : float
        The step's target (desired) force; overshoot and the 10–90 % rise are relative to it.
    settling_threshold : float
        Settling band as a fraction of ``final_N`` (5 %).

    Returns
    -------
    dict
        ``rise_time_s`` (10→90 % of ``final_N``), ``overshoot_N`` (peak − target, >= 0),
        ``overshoot_percent``, ``settling_time_s``, ``peak_N``, ``steady_state_N`` (mean of the
        last 20 %), from :func:`control.step_info` with ``yfinal=final_N``; rise and settling
        are NaN when the response never reaches 90 % of the target.
    """
    import control

    t = np.asarray(t_s, float)
    y = np.asarray(y_N, float)
    keep = (t >= t_step_s) & np.isfinite(y)
    t, y = t[keep] - t_step_s, y[keep]
    peak = float(np.max(y)) if y.size else float("nan")
    tail = y[int(0.8 * len(y)):]
    if not y.size or peak < 0.9 * final_N:  # never reached 90 %: no rise / settling time
        return {"rise_time_s": float("nan"), "overshoot_N": 0.0, "overshoot_percent": 0.0,
                "settling_time_s": float("nan"), "peak_N": peak,
                "steady_state_N": float(np.mean(tail)) if tail.size else float("nan")}
    info = control.step_info(y, T=t, yfinal=float(final_N),
                             SettlingTimeThreshold=settling_threshold, RiseTimeLimits=(0.1, 0.9))
    return {"rise_time_s": float(info["RiseTime"]), "overshoot_N": max(peak - final_N, 0.0),
            "overshoot_percent": float(info["Overshoot"]),
            "settling_time_s": float(info["SettlingTime"]), "peak_N": peak,
            "steady_state_N": float(np.mean(tail)) if tail.size else float("nan")}


def rms_error(desired_N, actual_N) -> dict:
    """RMS of ``desired − actual`` and the std of ``|desired − actual|`` (the thesis's ±), N."""
    e = np.asarray(desired_N, float) - np.asarray(actual_N, float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"rms_N": float("nan"), "std_N": float("nan"), "n": 0}
    return {"rms_N": float(np.sqrt(np.mean(e ** 2))), "std_N": float(np.std(np.abs(e))),
            "n": int(e.size)}
