"""Twin speed: 2000 sequential contact solves (target < 2 s), rendering, full data set (< 60 s)."""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import Result, measure


def run() -> list[Result]:
    from cflab.acquisition import AcquisitionPlan, acquire
    from cflab.config import RigConfig
    from cflab.rigs import open_rig
    from cflab.sim.catheter import cantilever_shape
    from cflab.sim.twin import UniplanarTwin

    out: list[Result] = []
    cfg = RigConfig()

    def sweep():
        tw = UniplanarTwin(cfg, seed=0)
        state = tw.solver.initial_state()
        for k in range(1, 2001):
            state = tw.solver.step(k * 3 * cfg.stage.step_m, state).state

    out.append(measure("twin: 2000 sequential rod+contact solves", sweep, n=5, warmup=1,
                       remark="target < 2 s"))
    out.append(measure("twin: cantilever_shape (F L^2/EI = 5, 101 pts)",
                       lambda: cantilever_shape(0.065, 4.3e-4, (0.0, 5 * 4.3e-4 / 0.065 ** 2)),
                       n=30))
    tw = UniplanarTwin(cfg, seed=0)
    tw.stage.move_steps(3000)
    rng = np.random.default_rng(0)
    out.append(measure("twin: render one 640x480 frame", lambda: tw.render(rng), n=200))

    tmp = Path(tempfile.mkdtemp(prefix="cflab-bench-"))
    try:
        t0 = time.perf_counter()
        with open_rig(cfg, seed=0) as rig:
            acquire(rig, tmp / "ds", AcquisitionPlan(n_samples=2000), progress=False)
        wall = time.perf_counter() - t0
        out.append(Result("twin: full 2000-sample data set (PNG + CSV, fsync)", wall, wall, 1,
                          "target < 60 s"))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out
