"""Notebook 09: the estimator zoo on one data set — accuracy, learning curves, transfer.

* :func:`zoo_table` — every method on the thesis split (``figures/estimator_zoo.csv``);
* :func:`learning_curves` — test MAE vs n_train (``figures/estimator_learning_curves.csv``);
* :func:`transfer` — trained on the nominal rig, tested on shifted rigs
  (``figures/estimator_transfer.csv``).

The sweeps run through joblib (``n_jobs`` workers, the active joblib backend: a cluster user
wraps the call in ``with joblib.parallel_config(backend="dask"):`` or ``"ray"``).

Shifted rigs. *Catheter 5 mm longer* and *EI +20 %* are new twin acquisitions (the rig
configuration changed; the estimators keep the nominal geometry: nobody told them).
*Camera moved 5 px and rolled 2°* and *lighting fall-off ×4* are applied to the nominal test
frames in image space (an affine warp about the principal point — lens distortion is not
re-applied, a sub-pixel approximation at this roll —; the twin's vignetting gain 1 − 0.12 r²
replaced by 1 − 0.48 r²); for the camera move the physics methods get the updated
calibration (clamp pixel and roll), as the issue asks.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from pathlib import Path

import cv2
import numpy as np

from cflab.models.metrics import force_metrics
from cflab.models.zoo import Frames, load_geometry, make_estimator
from cflab.models.zoo.observe import A1_SKIPS

__all__ = ["METHOD_ORDER", "LEARNING_SIZES", "TRANSFER_CONDITIONS", "zoo_split", "load_frames",
           "zoo_table", "learning_curves", "table_fits", "transfer", "QUOTED"]

log = logging.getLogger(__name__)

METHOD_ORDER = ("ann", "svr", "poly_svr", "bezier_ann", "elastica", "elastica_residual", "cnn")
LEARNING_SIZES = (0, 25, 50, 100, 200, 400, 800, 1280)
TRANSFER_CONDITIONS = ("nominal", "camera_moved_5px_rolled_2deg", "catheter_5mm_longer",
                       "ei_plus_20pct", "lighting_falloff_x4")

#: Literature numbers the issue cites (quoted, each on its own private data).
QUOTED = [("ResNet-like CNN on raw pixels", "RMSE 0.028 N (x) / 0.023 N (y) (quoted)"),
          ("thesis ch. 4 estimator (Algorithm 1 + ANN)", "MAE 0.012 N (quoted)"),
          ("thesis Table 3.1 best SVR (row 10)", "MAE 0.024 N (quoted)")]


def zoo_split(n: int, seed: int = 0):
    """(train order, val, test): the thesis's seeded split, training rows in shuffle order (so
    ``order[:N]`` is "the first N of the training split after the seeded shuffle")."""
    from cflab.models.splits import make_split

    sp = make_split(n, seed)
    perm = np.random.default_rng(seed).permutation(n)
    n_tr, n_va = len(sp.train), len(sp.val)
    return perm[:n_tr], perm[n_tr:n_tr + n_va], perm[n_tr + n_va:]


# ---------------------------------------------------------------------------- frame cache
def _cache_path(ds, cache_dir) -> Path:
    return Path(cache_dir) / f"zoo_frames_v2_{ds.fingerprint()[:16]}.npz"


def load_frames(ds, cache_dir=None, n_jobs: int = 2) -> Frames:
    """:class:`Frames` of a data set, cached as NPZ (no pickle) under ``cache_dir``."""
    path = None if cache_dir is None else _cache_path(ds, cache_dir)
    if path is not None and path.is_file():
        with np.load(path, allow_pickle=False) as z:
            # each z[key] reads (and decompresses) the whole array: read every one once
            small, size, width = z["small"], tuple(int(v) for v in z["size"]), z["width"]
            lists = {k: _split_ragged(z[f"{k}_pts"], z[f"{k}_len"])
                     for k in ("centre", *[f"a1_{s}" for s in A1_SKIPS])}
        obs = [{"small": small[i], "width": width[i], **{k: v[i] for k, v in lists.items()}}
               for i in range(len(small))]
        return Frames(obs, size)
    fr = Frames.from_dataset(ds, n_jobs=n_jobs)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {"small": fr.small, "size": np.array(fr.image_size), "width": fr.width_px}
        for k, lst in (("centre", fr.centre), *[(f"a1_{s}", fr.a1[s]) for s in A1_SKIPS]):
            arrays[f"{k}_pts"], arrays[f"{k}_len"] = _join_ragged(lst)
        np.savez(path, **arrays)
    return fr


def _join_ragged(lst):
    lens = np.array([-1 if p is None else len(p) for p in lst])
    pts = [p for p in lst if p is not None]
    return (np.vstack(pts) if pts else np.zeros((0, 2))), lens


def _split_ragged(pts, lens):
    out, k = [], 0
    for n in lens:
        if n < 0:
            out.append(None)
        else:
            out.append(pts[k:k + n])
            k += n
    return out


# ---------------------------------------------------------------------------- one fit
def _params(method, quick):
    if quick and method in ("ann", "svr"):
        return {"epochs": 15} if method == "ann" else {}
    if quick and method == "cnn":
        return {"epochs": 4}
    return {}


def fit_one(method, frames, y, order, val, n_train, geometry, *, seed=0, quick=False):
    """Fit ``method`` on the first ``n_train`` training rows; returns the estimator (None if
    the method cannot train on so few)."""
    if n_train == 0 and method != "elastica":
        return None
    if n_train < 5 and method not in ("elastica",):
        return None
    est = make_estimator(method, geometry=geometry, seed=seed, **_params(method, quick))
    tr = order[:n_train]
    est.fit(frames.subset(tr), y[tr], val=(frames.subset(val), y[val]))
    return est


def _score(est, frames, idx, y, y_true):
    pred = est.predict(frames.subset(idx))
    ok = np.all(np.isfinite(pred), axis=1)
    m = force_metrics(y[idx][ok], pred[ok])
    mt = force_metrics(y_true[idx][ok], pred[ok]) if y_true is not None else None
    return m, mt, pred


def _latency_ms(est, images, repeats: int = 3) -> float:
    est.predict_one(images[0])  # warm (JIT, graph)
    ts = []
    for _ in range(repeats):
        for im in images:
            t = time.perf_counter()
            est.predict_one(im)
            ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts))


# ---------------------------------------------------------------------------- experiments
def zoo_table(ds, frames, *, methods=METHOD_ORDER, seed=0, quick=False, n_latency=10,
              geometry=None):
    """One row per method on the thesis split (``elastica`` with zero training samples, the
    others with the full training split). Returns (DataFrame, {method: estimator}, predictions)."""
    import pandas as pd

    geometry = geometry or load_geometry(ds.path)
    y, yt = ds.forces_N, ds.true_forces_N
    order, val, test = zoo_split(len(ds), seed)
    images = [ds.read_image(int(i)) for i in test[:n_latency]]
    rows, ests, preds = [], {}, {}
    for m in methods:
        n_train = 0 if m == "elastica" else len(order)
        est = fit_one(m, frames, y, order, val, n_train, geometry, seed=seed, quick=quick)
        met, mt, pred = _score(est, frames, test, y, yt)
        rows.append({"method": m, "n_train": n_train, "mae_N": met["mae_N"]["mean"],
                     "mae_true_N": mt["mae_N"]["mean"] if mt else float("nan"),
                     "rmse_N": math.sqrt(met["mse_N2"]["mean"]), "r2": met["r2"]["mean"],
                     "latency_ms_per_frame": _latency_ms(est, images), "n_params": est.n_params,
                     "mae_fx_true_N": mt["mae_N"]["fx"] if mt else float("nan"),
                     "mae_fy_true_N": mt["mae_N"]["fy"] if mt else float("nan")})
        ests[m], preds[m] = est, pred
        log.info("zoo %s: MAE %.4f N", m, met["mae_N"]["mean"])
    return pd.DataFrame(rows), ests, preds


def table_fits(table, estimators, seed=0) -> dict:
    """:func:`zoo_table`'s estimators keyed as :func:`learning_curves` ``fitted`` (same split,
    same model seed, the table's n_train)."""
    return {(r.method, int(r.n_train), int(seed), int(seed)): estimators[r.method]
            for r in table.itertuples() if r.method in estimators}


def _curve_job(method, n_train, seed, frames, y, yt, geometry, split_seed, quick):
    import os

    os.environ.setdefault("TF_NUM_INTRAOP_THREADS", "1")
    os.environ.setdefault("TF_NUM_INTEROP_THREADS", "1")
    order, val, test = zoo_split(len(y), split_seed)
    est = fit_one(method, frames, y, order, val, n_train, geometry, seed=seed, quick=quick)
    if est is None:
        return None
    met, mt, _ = _score(est, frames, test, y, yt)
    return {"method": method, "n_train": n_train, "seed": seed, "mae_N": met["mae_N"]["mean"],
            "mae_true_N": mt["mae_N"]["mean"] if mt else float("nan")}


def learning_curves(ds, frames, *, methods=METHOD_ORDER, sizes=LEARNING_SIZES, seeds=(0,),
                    split_seed=0, n_jobs=2, quick=False, geometry=None, fitted=None):
    """Test MAE vs n_train per method (and seed) through joblib (both cores by default).

    ``fitted``: ``{(method, n_train, seed, split_seed): estimator}`` already trained exactly as
    a point of the sweep would be (e.g. :func:`zoo_table`'s, see :func:`table_fits`); those
    points are scored, not trained again.
    """
    import pandas as pd
    from joblib import Parallel, delayed

    geometry = geometry or load_geometry(ds.path)
    order, _, test = zoo_split(len(ds), split_seed)
    sizes = [s for s in sizes if s <= len(order)]
    fitted = fitted or {}
    jobs = [(m, s, sd) for m in methods for s in sizes for sd in seeds
            if (m, s, sd, split_seed) not in fitted]
    jobs.sort(key=lambda j: -(j[1] * (10 if j[0] in ("cnn", "ann") else 1)))  # heavy first
    res = Parallel(n_jobs=n_jobs)(
        delayed(_curve_job)(m, s, sd, frames, ds.forces_N, ds.true_forces_N, geometry,
                            split_seed, quick) for m, s, sd in jobs)
    for (m, s, sd, sp), est in fitted.items():
        if sp == split_seed and m in methods and s in sizes and sd in seeds:
            met, mt, _ = _score(est, frames, test, ds.forces_N, ds.true_forces_N)
            res.append({"method": m, "n_train": s, "seed": sd, "mae_N": met["mae_N"]["mean"],
                        "mae_true_N": mt["mae_N"]["mean"] if mt else float("nan")})
    df = pd.DataFrame([r for r in res if r is not None])
    return df.sort_values(["method", "n_train", "seed"]).reset_index(drop=True)


# ---------------------------------------------------------------------------- transfer
def _warp_camera(images, geometry, shift_px=(0.0, 5.0), roll_deg=2.0):
    cam = geometry.camera
    A = cv2.getRotationMatrix2D((cam.cx_px, cam.cy_px), roll_deg, 1.0)
    A[:, 2] += shift_px
    out = [cv2.warpAffine(im, A, im.shape[1::-1], flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE) for im in images]
    b = A @ np.array([*geometry.base_px, 1.0])
    return out, geometry.replace(base_px=(float(b[0]), float(b[1])),
                                 roll_rad=math.radians(roll_deg))


def _relight(images, camera, vignetting_from=0.12, factor=4.0):
    h, w = images[0].shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    r2 = ((u - camera.cx_px) / (w / 2)) ** 2 + ((v - camera.cy_px) / (h / 2)) ** 2
    r2 /= r2.max()
    gain = (1 - factor * vignetting_from * r2) / (1 - vignetting_from * r2)
    return [np.clip(im * gain + 0.5, 0, 255).astype(np.uint8) for im in images]


def shifted_dataset(kind, out, n_samples, *, seed=0):
    """A twin acquisition on a changed rig (``catheter_5mm_longer`` or ``ei_plus_20pct``)."""
    from cflab.acquisition import FULL_TRAVEL_MICROSTEPS, AcquisitionPlan, acquire
    from cflab.config import RigConfig
    from cflab.dataset import load_dataset
    from cflab.rigs import open_rig

    cfg = RigConfig()
    cat = cfg.catheter
    if kind == "catheter_5mm_longer":
        cat = dataclasses.replace(cat, length_m=cat.length_m + 0.005)
    elif kind == "ei_plus_20pct":
        cat = dataclasses.replace(cat, ei_Nm2=cat.ei_Nm2 * 1.2)
    else:
        raise ValueError(kind)
    cfg = dataclasses.replace(cfg, catheter=cat)
    plan = AcquisitionPlan(n_samples=n_samples,
                           microsteps_per_sample=max(1, FULL_TRAVEL_MICROSTEPS // n_samples))
    with open_rig(cfg, seed=seed) as rig:
        acquire(rig, out, plan, seed=seed, resume=True, overwrite=True, progress=False)
    return load_dataset(out)


def transfer(ds, frames, estimators, data_dir, *, n_samples=400, seed=0, n_jobs=2,
             cache_dir=None):
    """MAE per (method, condition) of estimators trained on the nominal rig."""
    import pandas as pd

    _, _, test = zoo_split(len(ds), seed)
    geometry = load_geometry(ds.path)
    y, yt = ds.forces_N, ds.true_forces_N
    images = [ds.read_image(int(i)) for i in test]
    sets = {"nominal": (frames.subset(test), y[test], yt[test], None)}
    warped, geom_cam = _warp_camera(images, geometry)
    sets["camera_moved_5px_rolled_2deg"] = (Frames.from_images(warped, n_jobs=n_jobs), y[test],
                                            yt[test], geom_cam)
    for kind in ("catheter_5mm_longer", "ei_plus_20pct"):
        sd = shifted_dataset(kind, Path(data_dir) / f"zoo_{kind}", n_samples, seed=seed)
        sets[kind] = (load_frames(sd, cache_dir, n_jobs), sd.forces_N, sd.true_forces_N, None)
    sets["lighting_falloff_x4"] = (Frames.from_images(_relight(images, geometry.camera),
                                                      n_jobs=n_jobs), y[test], yt[test], None)
    rows = []
    for cond in TRANSFER_CONDITIONS:
        fr, yy, yyt, geom = sets[cond]
        for m, est in estimators.items():
            old = est.geometry
            if geom is not None and est.geometry is not None:
                est.geometry = geom  # the calibration was updated: physics methods use it
            pred = est.predict(fr)
            est.geometry = old
            ok = np.all(np.isfinite(pred), axis=1)
            if ok.sum() < 2:
                rows.append({"method": m, "condition": cond, "mae_N": float("nan"),
                             "mae_true_N": float("nan"), "n_test": int(ok.sum())})
                continue
            rows.append({"method": m, "condition": cond,
                         "mae_N": force_metrics(yy[ok], pred[ok])["mae_N"]["mean"],
                         "mae_true_N": force_metrics(yyt[ok], pred[ok])["mae_N"]["mean"],
                         "n_test": int(ok.sum())})
    return pd.DataFrame(rows)
