"""Estimator speed: per-frame estimate (features + network) on the numpy path vs Keras predict."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.common import Result, measure


def run() -> list[Result]:
    from cflab.experiments.prepare import ensure_dataset
    from cflab.models import CH4_ESTIMATOR
    from cflab.models.workflow import train_estimator

    tmp = Path(tempfile.mkdtemp(prefix="cflab-bench-models-"))
    try:
        ds = ensure_dataset(tmp / "ds", 200, seed=0)
        res = train_estimator(ds, CH4_ESTIMATOR, seed=0, epochs=30, cache_dir=None, progress=False)
        est = res.estimator
        frames = [ds.read_image(i) for i in range(0, len(ds), 10)]
        it = iter(range(10 ** 9))

        def frame():
            return frames[next(it) % len(frames)]

        x = est.features(frames[0])[None, :]
        out = [
            measure("estimator: features only (Algorithm 1 fast, skip 10)",
                    lambda: est.features(frame()), n=300),
            measure("estimator: network only, numpy path", lambda: est.predict_features(x), n=1000),
            measure("estimator: per frame, features + numpy network",
                    lambda: est.predict(frame()), n=300, remark="target < 1 ms"),
        ]
        keras_row = measure("estimator: network only, Keras predict",
                            lambda: est.predict_keras(x), n=30)
        ratio = keras_row.median_s / out[1].median_s
        keras_row.remark = f"Keras predict / numpy = {ratio:.0f}x"
        out.append(keras_row)
        diff = float(np.abs(est.predict_keras(x) - est.predict_features(x)).max())
        out.append(Result("estimator: |numpy - Keras| max", diff, diff, 1, "check < 1e-5 N",
                          unit="N"))
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
