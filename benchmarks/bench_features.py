"""Per-frame feature extraction on 640x480 twin frames: Algorithm 1 (reference and fast) and the
robust centreline, measured side by side in one run (ratios in the remarks)."""

from __future__ import annotations

import numpy as np

from benchmarks.common import Result, measure


def _frames(n: int = 8) -> list[np.ndarray]:
    from cflab.acquisition import FULL_TRAVEL_MICROSTEPS
    from cflab.config import RigConfig
    from cflab.sim.twin import UniplanarTwin

    twin = UniplanarTwin(RigConfig(), seed=0)
    rng = np.random.default_rng(0)
    out = []
    for pos in np.linspace(0, FULL_TRAVEL_MICROSTEPS, n).astype(int):  # straight to fully deflected
        twin.stage.move_steps(int(pos) - twin.stage.position_steps)
        out.append(twin.render(rng))
    return out


def run() -> list[Result]:
    from cflab.vision import algorithm1_points, algorithm1_points_fast, centreline_points

    frames = _frames()
    k = [0]

    def cycle(fn, **kw):
        def call():
            k[0] = (k[0] + 1) % len(frames)
            return fn(frames[k[0]], **kw)
        return call

    res = []
    for skip in (15, 5):
        ref = measure(f"features: algorithm1 reference skip {skip}",
                      cycle(algorithm1_points, skip_px=skip, threshold=100), n=200)
        fast = measure(f"features: algorithm1 fast skip {skip}",
                       cycle(algorithm1_points_fast, skip_px=skip, threshold=100), n=2000)
        fast.remark = (f"{ref.median_s / fast.median_s:.1f}x the reference, numba-compiled scan "
                       f"(target: >= 10x and < 0.1 ms)")
        vec = measure(f"features: algorithm1 fast numpy skip {skip}",
                      cycle(algorithm1_points_fast, skip_px=skip, threshold=100, engine="numpy"),
                      n=2000)
        vec.remark = (f"{ref.median_s / vec.median_s:.1f}x the reference "
                      f"(vectorised, engine='numpy')")
        res += [ref, fast, vec]
    rob = measure("features: robust centreline", cycle(centreline_points), n=300)
    rob.remark = (f"{rob.median_s / res[1].median_s:.0f}x fast algorithm1 (skip 15), "
                  f"{rob.median_s / res[0].median_s:.1f}x the reference")
    res.append(rob)
    return res
