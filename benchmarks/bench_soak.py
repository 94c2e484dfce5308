"""Soak: a long 0.5 Hz sine at 33 ms on the live-twin virtual bench (real drivers, wall clock).

Reports the missed deadlines, the p50/p99 period error, the RSS growth of the host process
(drivers, loop, estimator) and of the bench's helper processes, and the max true force over the
run. ``CFLAB_SOAK_S`` sets the duration (default 600 s, the issue's 10 minutes);
``CFLAB_SOAK_FIRMWARE`` picks the board (``simavr``, the compiled sketch, when its tools are
installed; else ``python``). The estimator is ``data/estimator_ch4`` (what ``make reproduce``
trains), else a quick one trained into a temporary folder.
"""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path

from benchmarks.common import Result

REPO = Path(__file__).resolve().parents[1]


def _estimator():
    from cflab.experiments.prepare import load_or_train_estimator

    data = REPO / "data"
    if (data / "estimator_ch4").is_dir():
        return load_or_train_estimator(data)
    tmp = Path(tempfile.mkdtemp(prefix="bench-soak-"))
    return load_or_train_estimator(tmp, quick=True, seed=0)


def run() -> list[Result]:
    from cflab.control import PDConfig
    from cflab.experiments.bench_control import soak
    from cflab.hardware.emulators.live_twin import firmware_available

    logging.getLogger("cflab").setLevel(logging.WARNING)
    duration = float(os.environ.get("CFLAB_SOAK_S", "600"))
    firmware = os.environ.get("CFLAB_SOAK_FIRMWARE", "simavr")
    why = ""
    if firmware == "simavr" and not firmware_available():
        why = "; simavr tools missing: Python board"
        firmware = "python"
    # Gentle gains: the soak measures timing, memory and the force bound over a long run, so the
    # loop must keep running when the machine adds delays (tracking is scored in notebook 06).
    pd = PDConfig(kp_pwm_per_N=600.0, kd_pwm_s_per_N=10.0, period_s=1 / 30)
    m = soak(_estimator(), pd, duration, bench_kwargs={"firmware": firmware})
    tag = (f"{duration:g} s, 33 ms, {m['firmware']} firmware{why}, stop: {m['stop_reason']} "
           f"after {m['n_ticks_timed'] * pd.period_s:.0f} s")
    return [
        Result("soak: missed deadlines", float(m["missed_deadlines"]), float("nan"),
               m["n_ticks_timed"], tag, unit="ticks"),
        Result("soak: period error (median, p99)", m["period_p50_error_s"],
               m["period_p99_error_s"], m["n_ticks_timed"], "target p99 <= 5 ms"),
        Result("soak: frame age at use (median, p99)", m["frame_age_p50_s"],
               m["frame_age_p99_s"], m["n_ticks_timed"], "exposure to grab"),
        Result("soak: command to actuation (median, p99)", m["actuation_latency_p50_s"],
               m["actuation_latency_p99_s"], m["n_ticks_timed"], "host call to H-bridge"),
        Result("soak: RSS growth, host process", m["rss_growth_host_MB"], float("nan"), 1,
               "drivers, loop, estimator", unit="MB"),
        Result("soak: RSS growth, bench processes", m["rss_growth_bench_MB"], float("nan"), 1,
               "plant (twin + board) and camera", unit="MB"),
        Result("soak: max true force", m["max_true_N"], float("nan"), 1, "ceiling 0.45 N",
               unit="N"),
    ]
