"""Notebook 11: the 3D tip force from two views (issue 18) — data sets, estimators, metrics.

* :func:`acquire_biplane_sets` — one two-view data set per look (X-ray-like, webcam-like) on
  the biplane twin (``open_rig(views=2, look=...)``), acquired in parallel (joblib);
* :func:`run_force3d` — every two-view method (and the single-view baseline) trained on the
  same seeded split of each set and tested on the rest: MAE per axis against the sensor's
  labels and against the twin's true force, per-pair latency of ``predict_one``, parameters;
* :func:`write_metrics` — ``figures/force3d_metrics.json`` (one object per method);
* :meth:`Force3DResult.plot_views`, :meth:`Force3DResult.plot_pred_vs_true` — figures.

Every number is a twin result.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cflab._io import atomic_write_text
from cflab.models.metrics import force3d_metrics

__all__ = ["METHOD_ORDER", "LOOKS", "acquire_biplane_sets", "run_force3d", "Force3DResult",
           "write_metrics", "METRICS_NAME", "split_3d", "PRIMARY_LOOK", "TARGETS", "done_when"]

log = logging.getLogger(__name__)

METHOD_ORDER = ("stereo_ann", "elastica3d", "biplane_cnn", "ann")
LOOKS = ("xray", "webcam")
#: The look whose numbers stand first in ``force3d_metrics.json`` (the operating room's).
PRIMARY_LOOK = "xray"
METRICS_NAME = "force3d_metrics.json"
#: Fraction of each data set used for training (the rest is the test set).
TRAIN_FRACTION = 0.75


def _acquire_one(look, path, n_samples, seed):
    from cflab.acquisition import AcquisitionPlan, acquire
    from cflab.rigs import open_rig

    with open_rig(seed=seed, views=2, look=look) as rig:
        res = acquire(rig, path, AcquisitionPlan(n_samples=n_samples, microsteps_per_sample=1),
                      seed=seed, resume=Path(path, "forces.csv").is_file(), progress=False)
    return str(res.path), res.wall_s, res.n_new


def acquire_biplane_sets(data_dir, n_samples: int, *, seed: int = 0, looks=LOOKS,
                         n_jobs: int = 2) -> dict:
    """Acquire (or complete) ``data_dir/biplane_<look>_<n>`` for each look; returns
    ``{look: {"path", "wall_s", "n_new"}}``. The sets share the seed, hence the same sweep of
    contact states: they differ only in how the frames look."""
    from joblib import Parallel, delayed

    paths = {lk: str(Path(data_dir) / f"biplane_{lk}_{n_samples}") for lk in looks}
    res = Parallel(n_jobs=min(n_jobs, len(looks)))(
        delayed(_acquire_one)(lk, paths[lk], n_samples, seed) for lk in looks)
    return {lk: {"path": p, "wall_s": w, "n_new": n} for lk, (p, w, n) in zip(looks, res)}


def split_3d(n: int, seed: int = 0, train_fraction: float = TRAIN_FRACTION):
    """(train rows, test rows) of a seeded permutation."""
    perm = np.random.default_rng(seed).permutation(n)
    k = int(round(train_fraction * n))
    return np.sort(perm[:k]), np.sort(perm[k:])


@dataclass
class Force3DResult:
    """Rows (one per look and method) and what the figures need.

    ``rows``: dicts with ``look``, ``method``, ``mae_N`` (vs the sensor's labels, fx/fy/fz/
    mean), ``mae_true_N`` (vs the twin's true force), ``rmse_N``, ``r2``, ``n_train``,
    ``n_test``, ``n_failed`` (test pairs without an estimate), ``latency_ms_per_frame``
    (median ``predict_one`` over ``n_latency`` test pairs, each estimator reloaded from its
    saved folder and timed alone after the training; ``make bench`` measures it too),
    ``n_params``, ``fit_s``.
    """

    rows: list = field(default_factory=list)
    predictions: dict = field(default_factory=dict)  # (look, method) -> (n_test, 3)
    truth: dict = field(default_factory=dict)        # look -> (n_test, 3) true forces
    labels: dict = field(default_factory=dict)       # look -> (n_test, 3) sensor labels
    examples: dict = field(default_factory=dict)     # look -> what plot_views shows
    settings: dict = field(default_factory=dict)

    def to_pandas(self):
        import pandas as pd

        flat = []
        for r in self.rows:
            flat.append({"look": r["look"], "method": r["method"],
                         **{f"mae_{k}_N": v for k, v in r["mae_N"].items()},
                         **{f"mae_true_{k}_N": v for k, v in r["mae_true_N"].items()},
                         "n_train": r["n_train"], "n_test": r["n_test"],
                         "n_failed": r["n_failed"],
                         "latency_ms_per_frame": r["latency_ms_per_frame"],
                         "n_params": r["n_params"], "fit_s": r["fit_s"]})
        return pd.DataFrame(flat)

    def row(self, look, method) -> dict:
        return next(r for r in self.rows if r["look"] == look and r["method"] == method)

    # ------------------------------------------------------------------ figures
    def plot_views(self, look: str = PRIMARY_LOOK):
        """Both views of one test pair with the detected 2D centrelines, the reprojection of
        the triangulated 3D centreline, and that 3D centreline (y and z against x)."""
        import matplotlib.pyplot as plt

        ex = self.examples[look]
        fig, axes = plt.subplots(1, 3, figsize=(14, 3.8),
                                 gridspec_kw={"width_ratios": [1, 1, 0.8]})
        for k, ax in enumerate(axes[:2]):
            ax.imshow(ex["images"][k], cmap="gray", vmin=0, vmax=255)
            ax.plot(*ex["detected_px"][k].T, "-", color="tab:orange", lw=1, label="detected")
            if ex["reprojected_px"] is not None:
                ax.plot(*ex["reprojected_px"][k].T, ".", color="tab:cyan", ms=3,
                        label="triangulated, reprojected")
            ax.set_title(f"{ex['view_names'][k]} view ({look})")
            ax.set_axis_off()
        axes[0].legend(loc="lower right", fontsize=7)
        ax = axes[2]
        if ex["triangulated_m"] is not None:
            p = ex["triangulated_m"] * 1e3
            ax.plot(p[:, 0], p[:, 1], ".", color="tab:blue", ms=3, label="y (triangulated)")
            ax.plot(p[:, 0], p[:, 2], ".", color="tab:red", ms=3, label="z (triangulated)")
        f = ex["force_true_N"]
        ax.set_title(f"3D centreline; true F = ({f[0]:.3f}, {f[1]:.3f}, {f[2]:.3f}) N",
                     fontsize=9)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y, z (mm)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        return fig

    def plot_pred_vs_true(self, look: str = PRIMARY_LOOK, methods=METHOD_ORDER):
        """Predicted vs true force per axis (columns) for each method (rows), test set."""
        import matplotlib.pyplot as plt

        methods = [m for m in methods if (look, m) in self.predictions]
        fig, axes = plt.subplots(len(methods), 3, figsize=(11, 2.9 * len(methods)),
                                 squeeze=False)
        yt = self.truth[look]
        lims = np.nanmax(np.abs(yt), axis=0) * 1.15  # per axis: fz and fy are smaller than fx
        for i, m in enumerate(methods):
            yp = self.predictions[(look, m)]
            mae = self.row(look, m)["mae_true_N"]
            for j, ax_name in enumerate(("fx", "fy", "fz")):
                ax = axes[i, j]
                lim = float(lims[j])
                ax.plot(yt[:, j], yp[:, j], ".", ms=3)
                ax.plot([-lim, lim], [-lim, lim], "k-", lw=0.6)
                ax.set_xlim(-lim, lim)
                ax.set_ylim(-lim, lim)
                ax.set_title(f"{m}: {ax_name}, MAE {mae[ax_name] * 1e3:.1f} mN", fontsize=9)
                if i == len(methods) - 1:
                    ax.set_xlabel("true (N)")
                if j == 0:
                    ax.set_ylabel("predicted (N)")
        fig.suptitle(f"two-view estimators, {look}-like test frames (twin)", fontsize=10)
        fig.tight_layout()
        return fig


def _latency_ms(est, images, images_2, n: int) -> float:
    """Median wall time of ``predict_one`` over ``n`` pairs (after one warm-up call)."""
    times = []
    k = 0
    for i in range(min(n + 1, len(images))):
        t0 = time.perf_counter()
        try:
            est.predict_one(images[i], images_2[i])
        except Exception:  # a refused pair still costs its time, but is not a latency sample
            continue
        if k:
            times.append(time.perf_counter() - t0)
        k += 1
    return float(np.median(times) * 1e3) if times else float("nan")


def _run_look(look, path, seed, methods, params, n_latency, n_jobs, save_dir):
    """One look's rows, predictions, truth, labels and example (see :func:`run_force3d`).

    Each fitted estimator is saved to ``save_dir/<look>/<method>`` so that the parent process
    can time it alone, once no worker is training any more (``latency_ms_per_frame``)."""
    from cflab.dataset import load_dataset
    from cflab.models.zoo.biplane import (
        StereoFrames,
        StereoGeometry,
        make_biplane_estimator,
        triangulate_centreline,
    )

    ds = load_dataset(path)
    geo = StereoGeometry.load(ds)
    frames = StereoFrames.from_dataset(ds, n_jobs=n_jobs)
    y, y_true = ds.forces3d_N, ds.true_forces3d_N
    tr, te = split_3d(len(ds), seed)
    ftr, fte = frames.subset(tr), frames.subset(te)
    rows, preds = [], {}
    for m in methods:
        est = make_biplane_estimator(m, geometry=geo, **params.get(m, {}))
        t0 = time.perf_counter()
        est.fit(ftr, y[tr])
        fit_s = time.perf_counter() - t0
        pred = est.predict(fte)
        ok = np.all(np.isfinite(pred), axis=1)
        preds[m] = pred
        if not ok.any():
            raise RuntimeError(f"{m} on {path}: no test pair gave an estimate")
        mm = force3d_metrics(y[te][ok], pred[ok])
        mt = force3d_metrics(y_true[te][ok], pred[ok])
        rows.append({"look": look, "method": m, "mae_N": mm["mae_N"],
                     "mae_true_N": mt["mae_N"], "rmse_true_N": mt["rmse_N"],
                     "r2_true": mt["r2"], "n_train": int(est.meta.get("n_train", 0)),
                     "n_test": int(len(te)), "n_failed": int((~ok).sum()),
                     "latency_ms_per_frame": float("nan"),  # timed by the parent, alone
                     "n_params": est.n_params, "fit_s": round(fit_s, 2),
                     "data_set": str(path)})
        est.save(Path(save_dir) / look / m)
        log.info("%s %s: MAE true %s", look, m, mt["mae_N"])
    # the example pair for plot_views: the test pair with the largest |fz|
    i = int(te[np.argmax(np.abs(y_true[te, 2]))])
    a, b = ds.read_image(i), ds.read_image(i, view=2)
    c1, c2 = frames.f1.centre[i], frames.f2.centre[i]
    tri = triangulate_centreline(geo, c1, c2) if c1 is not None and c2 is not None else None
    example = {
        "images": (a, b), "detected_px": (c1, c2), "triangulated_m": tri,
        "reprojected_px": None if tri is None else (geo.project(0, tri), geo.project(1, tri)),
        "view_names": [v[0] for v in geo.views], "force_true_N": y_true[i], "index": i}
    return rows, preds, y_true[te], y[te], example, te[:n_latency + 1]


def run_force3d(paths: dict, *, seed: int = 0, methods=METHOD_ORDER, params: dict | None = None,
                n_latency: int = 30, n_jobs: int = 2) -> Force3DResult:
    """Train and test every method on each look's data set (the looks in parallel, joblib).

    Parameters
    ----------
    paths : dict
        ``{look: data-set folder}`` (two-view sets).
    seed : int
        The split's and the estimators' seed.
    methods : sequence of str
    params : dict, optional
        ``{method: {param: value}}`` (e.g. epochs for quick mode).
    n_latency : int
        Test pairs timed through ``predict_one`` (after a warm-up pair), in this process once
        every worker has finished: each estimator is saved by its worker, reloaded here and
        timed alone, so the number is not loaded by the other look's training.
    n_jobs : int
        Workers (one look each).
    """
    import tempfile

    from joblib import Parallel, delayed

    from cflab.dataset import load_dataset
    from cflab.models.zoo.biplane import load_biplane_estimator

    params = params or {}
    out = Force3DResult(settings={"seed": seed, "train_fraction": TRAIN_FRACTION,
                                  "methods": list(methods), "params": params})
    looks = list(paths)
    workers = min(n_jobs, len(looks))
    with tempfile.TemporaryDirectory(prefix="cflab_force3d_") as save_dir:
        res = Parallel(n_jobs=workers)(
            delayed(_run_look)(lk, paths[lk], seed, tuple(methods), params, n_latency,
                               1 if workers > 1 else n_jobs, save_dir) for lk in looks)
        for lk, (rows, preds, truth, labels, example, lat_idx) in zip(looks, res):
            ds = load_dataset(paths[lk])
            imgs = [ds.read_image(int(i)) for i in lat_idx]
            imgs2 = [ds.read_image(int(i), view=2) for i in lat_idx]
            for r in rows:
                est = load_biplane_estimator(Path(save_dir) / lk / r["method"])
                r["latency_ms_per_frame"] = _latency_ms(est, imgs, imgs2, n_latency)
            out.rows.extend(rows)
            out.predictions.update({(lk, m): p for m, p in preds.items()})
            out.truth[lk], out.labels[lk], out.examples[lk] = truth, labels, example
    return out


def write_metrics(result: Force3DResult, figures_dir, *, primary_look: str = PRIMARY_LOOK,
                  extra: dict | None = None) -> Path:
    """``figures_dir/force3d_metrics.json``: one object per method — ``mae_N`` {fx, fy, fz,
    mean} (vs the sensor's labels), ``n_train``, ``latency_ms_per_frame``, ``n_params`` on the
    ``primary_look`` set, plus ``mae_true_N`` and ``by_look`` (every look's numbers)."""
    from cflab.experiments.force_control import _json_clean

    looks = sorted({r["look"] for r in result.rows}, key=lambda lk: lk != primary_look)
    obj = {}
    for m in dict.fromkeys(r["method"] for r in result.rows):
        rows = {r["look"]: r for r in result.rows if r["method"] == m}
        first = rows.get(primary_look) or rows[looks[0]]
        obj[m] = {"mae_N": first["mae_N"], "n_train": first["n_train"],
                  "latency_ms_per_frame": first["latency_ms_per_frame"],
                  "n_params": first["n_params"], "look": first["look"],
                  "mae_true_N": first["mae_true_N"],
                  "by_look": {lk: {k: v for k, v in r.items() if k not in ("look", "method")}
                              for lk, r in rows.items()},
                  "settings": {**result.settings, **(extra or {})}}
    path = Path(figures_dir) / METRICS_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(_json_clean(obj), indent=2) + "\n")
    log.info("wrote %s", path)
    return path


#: The issue's targets (fixed before any run): the best two-view estimator's fz MAE, its fz
#: MAE over the mean of its own fx and fy MAEs, the single-view baseline's fz MAE over the
#: best's, and the per-pair latencies (measured in ``make bench``).
TARGETS = {"best_fz_mae_N": 0.015, "fz_over_fxfy": 1.5, "baseline_fz_ratio": 2.0,
           "latency_ms": 5.0, "latency_cnn_ms": 20.0}


def done_when(result: Force3DResult, look: str = PRIMARY_LOOK, key: str = "mae_N") -> dict:
    """The issue's accuracy targets on one look's rows (``key``: ``mae_N`` against the sensor's
    labels, ``mae_true_N`` against the twin's truth). "Best" is the two-view method of lowest
    fz MAE; "its own fx/fy MAE" is the mean of its fx and fy MAEs."""
    rows = [r for r in result.rows if r["look"] == look]
    two = [r for r in rows if r["method"] != "ann"]
    best = min(two, key=lambda r: r[key]["fz"])
    base = next((r for r in rows if r["method"] == "ann"), None)
    fz = best[key]["fz"]
    fxfy = 0.5 * (best[key]["fx"] + best[key]["fy"])
    out = {"look": look, "against": key, "best_method": best["method"], "best_fz_mae_N": fz,
           "best_fxfy_mae_N": fxfy, "fz_over_fxfy": fz / fxfy,
           "best_fz_ok": fz <= TARGETS["best_fz_mae_N"],
           "fz_over_fxfy_ok": fz / fxfy <= TARGETS["fz_over_fxfy"]}
    if base is not None:
        out["baseline_fz_mae_N"] = base[key]["fz"]
        out["baseline_fz_ratio"] = base[key]["fz"] / fz
        out["baseline_ok"] = base[key]["fz"] / fz >= TARGETS["baseline_fz_ratio"]
    return out
