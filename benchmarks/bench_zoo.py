"""Estimator zoo (issue 16): the fast forward solver (cold ≤ 0.3 ms), one `elastica` estimate
(≤ 2 ms per frame: the inverse fit alone, and image → force), every method's image → force."""

from __future__ import annotations

import numpy as np

from benchmarks.common import Result, measure


def run() -> list[Result]:
    from cflab.mechanics_model import solve_rod
    from cflab.models.zoo.physics import InverseElastica
    from cflab.sim.catheter import cantilever_shape

    out: list[Result] = []
    L, EI, A = 0.065, 4.3e-4, 0.0312
    rng = np.random.default_rng(0)
    ang = np.deg2rad(145 + rng.uniform(-6, 6, 200))
    mag = rng.uniform(0.02, 0.4, 200)
    forces = np.stack([mag * np.cos(ang), mag * np.sin(ang)], axis=1)
    solve_rod(L, EI, forces[0], stiffening_m=A)
    it = iter(np.tile(forces, (200, 1)))
    out.append(measure("zoo: cold solve_rod (64 RK4 steps + force sensitivities)",
                       lambda: solve_rod(L, EI, next(it), stiffening_m=A), n=300, warmup=5,
                       remark="target <= 0.3 ms"))
    twin = measure("twin: cold cantilever_shape (same loads, for comparison)",
                   lambda: cantilever_shape(L, EI, forces[1], 65, stiffening_m=A), n=30,
                   remark="the issue measured 1.8 ms on an idle machine: the run's load factor")
    out.append(twin)

    def ratio(r):  # side by side with the twin's solve, so a loaded machine can be read off
        r.remark += f"; {r.median_s / twin.median_s:.2f}x the twin's cold solve in this run"
        return r
    inv = InverseElastica(L, EI, A, 1.165e-3)
    shapes = []
    for f in forces[:20]:
        c = cantilever_shape(L, EI, f, 81, stiffening_m=A)
        t = c[-1] - c[-2]
        shapes.append((c[3:-1] + rng.normal(0, 5e-6, c[3:-1].shape),
                       c[-1] + 1.165e-3 * t / np.hypot(*t)))
    inv.fit(*shapes[0])
    k = iter(shapes * 1000)
    out.append(ratio(measure("zoo: one elastica estimate, inverse fit (cold, ~78 points)",
                             lambda: inv.fit(*next(k)), n=200, warmup=5,
                             remark="target <= 2 ms")))

    # image -> force for every method, fitted as notebook 09's table fits them: the 2000-sample
    # twin set, the same split, the full 1280-frame training split (elastica: zero training).
    # Training size sets the cost of some predictions (SVR support vectors, the kernel ridge
    # correction's training points); the networks' epochs do not, so they train 3 epochs here.
    import shutil
    import tempfile
    from pathlib import Path

    from cflab.exceptions import DatasetError
    from cflab.experiments import estimator_zoo as zoo
    from cflab.experiments.prepare import ensure_dataset
    from cflab.models.zoo import METHODS, make_estimator

    tmp = Path(tempfile.mkdtemp(prefix="bench_zoo_"))
    try:
        try:  # notebook 09's own set when `make reproduce` made it, else the same one afresh
            ds = ensure_dataset("data/uniplanar", 2000, seed=0, progress=False)
        except DatasetError:
            ds = ensure_dataset(tmp / "uniplanar", 2000, seed=0, progress=False)
        fr = zoo.load_frames(ds, tmp / "processed", n_jobs=2)
        order, val, test = zoo.zoo_split(len(ds), 0)
        geo = zoo.load_geometry(ds.path)
        imgs = [ds.read_image(int(i)) for i in test[:10]]
        y = ds.forces_N
        for m in METHODS:
            kw = {"epochs": 3} if m in ("ann", "cnn") else {}
            est = make_estimator(m, geometry=geo, seed=0, **kw)
            tr = order[:0] if m == "elastica" else order
            est.fit(fr.subset(tr), y[tr], val=(fr.subset(val), y[val]))
            est.predict_one(imgs[0])
            it = iter(imgs * 1000)
            out.append(ratio(measure(f"zoo: {m} image -> force (predict_one)",
                                     lambda e=est: e.predict_one(next(it)), n=100, warmup=3,
                                     remark=("target <= 10 ms" if m == "cnn" else "target <= 2 ms")
                                     + f"; fitted on {len(tr)} frames")))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out
