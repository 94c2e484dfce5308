"""Two-view (biplane) force estimators: the 3D tip force (fx, fy, fz) from two calibrated views.

The zoo's interface (:mod:`cflab.models.zoo.methods`) for frame *pairs*: ``fit(data, y=None)``
(``data``: a two-view data-set folder or :class:`cflab.dataset.Dataset`, a
:class:`StereoFrames`, or a list of ``(image, image_2)`` pairs; ``y`` the (n, 3) forces in N,
read from the data set when omitted), ``predict(data) -> (n, 3)``,
``predict_one(image, image_2) -> (3,)``, ``save(folder)`` / :func:`load_biplane_estimator`
(JSON/NPZ/``.keras``, no pickle).

===============  ========================================================================
``stereo_ann``   sub-pixel centreline in each view → triangulated 3D centreline
                 (``cv2.triangulatePoints``, epipolar matching) → a small dense network
``elastica3d``   zero training: the spatial rod's tip force that best explains the
                 triangulated centreline (Gauss–Newton, Jacobian-based uncertainty)
``biplane_cnn``  two-branch CNN with shared weights on both views' regions of interest
``ann``          the single-view baseline: the zoo's ``ann`` on the first view (fx, fy); it
                 cannot see fz and predicts the training set's mean fz
===============  ========================================================================

The geometry (:class:`StereoGeometry`) comes from a two-view data set's ``meta.json``: both
views' calibrations (intrinsics, distortion, pose in the clamp frame) and the catheter.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cflab import __version__
from cflab._io import atomic_write_text
from cflab._validation import as_grey
from cflab.camera import CameraModel
from cflab.models.zoo.geometry import _bilinear
from cflab.models.zoo.methods import (
    ZOO_FILE,
    _jsonable,
    _ScaledNetFolder,
    _Standardiser,
    _TracedKeras,
    _val_split,
    roi_box,
    roi_inputs,
)
from cflab.models.zoo.observe import Frames

__all__ = ["StereoGeometry", "StereoFrames", "BIPLANE_METHODS", "make_biplane_estimator",
           "load_biplane_estimator", "is_biplane_folder", "triangulate_centreline"]

log = logging.getLogger(__name__)

_PARTS = ("centre", "small")
#: Triangulated points closer than this to the clamp (along x) belong to the sheath, m.
X_MIN_M = 0.002
#: Points of the 3D centreline the stereo network sees (uniform in arc length).
N_POINTS_3D = 16


# ---------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class StereoGeometry:
    """Both views' calibrations and the catheter.

    ``views``: per view ``(name, CameraModel, rotation (3, 3), origin_m (3,))`` with camera
    point = ``origin_m + rotation @ p`` for a clamp-frame point ``p``.
    """

    views: tuple
    length_m: float
    ei_Nm2: float
    stiffening_m: float = 0.0
    diameter_m: float = 2.33e-3

    @classmethod
    def from_dict(cls, d: dict) -> StereoGeometry:
        try:
            views = tuple((v["name"], CameraModel(**{k: (tuple(x) if k == "dist" else x)
                                                     for k, x in v["camera"].items()}),
                           np.asarray(v["pose"]["rotation"], float),
                           np.asarray(v["pose"]["origin_m"], float)) for v in d["views"])
            cat = d["catheter"]
            geo = cls(views, float(cat["length_m"]), float(cat["ei_Nm2"]),
                      float(cat.get("stiffening_m", 0.0)), float(cat.get("diameter_m", 2.33e-3)))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"stereo geometry: missing or malformed field {exc}") from None
        if len(geo.views) != 2:
            raise ValueError(f"stereo geometry: needs 2 views, got {len(geo.views)}")
        return geo

    @classmethod
    def load(cls, source) -> StereoGeometry:
        """From a ``stereo_geometry.json``, a two-view data-set folder (its ``meta.json``), a
        :class:`~cflab.dataset.Dataset` or a dict."""
        if isinstance(source, StereoGeometry):
            return source
        if isinstance(source, dict):
            return cls.from_dict(source)
        meta = getattr(source, "meta", None)
        if meta is None:
            p = Path(source)
            f = p / "meta.json" if p.is_dir() else p
            if not f.is_file():
                raise ValueError(f"{f}: missing (need a two-view data set or geometry file)")
            meta = json.loads(f.read_text())
        if "views" in meta and "catheter" in meta:  # a stereo_geometry.json
            return cls.from_dict(meta)
        rig = (meta.get("identity") or {}).get("rig") or {}
        if not meta.get("views") or "catheter" not in rig:
            raise ValueError(f"{source}: meta.json has no 'views' (not a two-view data set)")
        return cls.from_dict({"views": meta["views"], "catheter": rig["catheter"]})

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return {"views": [{"name": n, "camera": asdict(c), "pose": {"rotation": r.tolist(),
                                                                     "origin_m": t.tolist()}}
                          for n, c, r, t in self.views],
                "catheter": {"length_m": self.length_m, "ei_Nm2": self.ei_Nm2,
                             "stiffening_m": self.stiffening_m, "diameter_m": self.diameter_m}}

    def save(self, path) -> Path:
        path = Path(path)
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    def project(self, k: int, points_m) -> np.ndarray:
        """Distorted pixels of clamp-frame points in view ``k`` (0 or 1)."""
        _, cam, r, t = self.views[k]
        return cam.project(np.asarray(points_m, float) @ r.T + t)


def _essential(geo: StereoGeometry) -> np.ndarray:
    """Essential matrix of view 2 relative to view 1 (normalized coordinates)."""
    _, _, r1, t1 = geo.views[0]
    _, _, r2, t2 = geo.views[1]
    r = r2 @ r1.T
    t = t2 - r @ t1
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return tx @ r


def _arc(p):
    return np.concatenate([[0.0], np.cumsum(np.sqrt((np.diff(p, axis=0) ** 2).sum(axis=1)))])


def triangulate_centreline(geo: StereoGeometry, c1_px, c2_px, step_px: float = 4.0):
    """The 3D centreline (m, 3) in the clamp frame from both views' centrelines (px).

    Points of view 1 (resampled every ``step_px`` of arc length; its last point, the visible
    tip, kept) are matched to view 2 along their epipolar lines (the crossing with view 2's
    centreline, in undistorted normalized coordinates; the crossing nearest in relative arc
    length when there are several) and triangulated with ``cv2.triangulatePoints``. Points
    whose epipolar line misses view 2's centreline are dropped. The last returned point is the
    triangulated visible tip (both centrelines' last points). Returns None with fewer than 3
    points.
    """
    import cv2

    from cflab.vision.features import _arc_resample

    (_, cam1, r1, t1), (_, cam2, r2, t2) = geo.views
    c1 = np.asarray(c1_px, float)
    c2 = np.asarray(c2_px, float)
    if len(c1) < 2 or len(c2) < 2:
        return None
    n1 = max(3, int(round(_arc(c1)[-1] / step_px)) + 1)
    q1 = _arc_resample(c1, n1)
    # undistortion by bilinear interpolation in each camera's cached grid of pixel rays (the
    # distortion is smooth: exact to ~1e-6 px, as RigGeometry.to_plane does)
    x1 = _bilinear(cam1.pixel_rays(), q1)
    x2 = _bilinear(cam2.pixel_rays(), c2)
    if not (np.all(np.isfinite(x1)) and np.all(np.isfinite(x2))):
        return None
    lines = np.column_stack([x1, np.ones(len(x1))]) @ _essential(geo).T  # (m, 3) in view 2
    lines /= np.hypot(lines[:, 0], lines[:, 1])[:, None]
    d = lines[:, :2] @ x2.T + lines[:, 2:3]  # signed distances (m, k)
    cross = d[:, :-1] * d[:, 1:] <= 0
    s2 = _arc(x2)
    frac2 = 0.5 * (s2[:-1] + s2[1:]) / max(s2[-1], 1e-12)
    s1 = _arc(x1)
    frac1 = s1 / max(s1[-1], 1e-12)
    cost = np.where(cross, np.abs(frac2[None, :] - frac1[:, None]), np.inf)
    j = np.argmin(cost, axis=1)
    rows = np.arange(len(x1))
    ok = np.isfinite(cost[rows, j])
    ok[-1] = False  # the tip is matched to the tip below
    if ok.sum() < 2:
        return None
    i = rows[ok]
    j = j[ok]
    da, db = d[i, j], d[i, j + 1]
    u = np.where(np.abs(da - db) > 1e-15, da / (da - db), 0.5)
    m2 = x2[j] + u[:, None] * (x2[j + 1] - x2[j])
    a = np.vstack([x1[i], x1[-1:]])
    b = np.vstack([m2, x2[-1:]])
    p1 = np.hstack([r1, t1[:, None]])
    p2 = np.hstack([r2, t2[:, None]])
    h = cv2.triangulatePoints(p1, p2, a.T.astype(np.float64), b.T.astype(np.float64))
    pts = (h[:3] / h[3]).T
    body = pts[:-1]
    body = body[body[:, 0] >= X_MIN_M]
    if len(body) < 2:
        return None
    return np.vstack([body, pts[-1:]])


# ---------------------------------------------------------------------------- observations
class StereoFrames:
    """Per-frame observations of both views (:class:`~cflab.models.zoo.observe.Frames`, the
    centreline and the 4×-down-sampled frame) and, once a geometry is known, the triangulated
    3D centrelines (cached)."""

    def __init__(self, f1: Frames, f2: Frames):
        if len(f1) != len(f2):
            raise ValueError(f"views hold {len(f1)} and {len(f2)} frames")
        self.f1, self.f2 = f1, f2
        self._tri: dict = {}

    def __len__(self) -> int:
        return len(self.f1)

    @classmethod
    def from_dataset(cls, dataset, *, n_jobs: int = 2) -> StereoFrames:
        from cflab.dataset import load_dataset

        ds = dataset if hasattr(dataset, "image_path") else load_dataset(dataset)
        if ds.n_views != 2:
            raise ValueError(f"{ds.path}: a single-view data set (no image_2 column); the "
                             "two-view estimators need `acquire --views 2` data")
        return cls(Frames.from_dataset(ds, n_jobs=n_jobs, view=1, parts=_PARTS),
                   Frames.from_dataset(ds, n_jobs=n_jobs, view=2, parts=_PARTS))

    @classmethod
    def from_images(cls, pairs, *, n_jobs: int = 1) -> StereoFrames:
        pairs = list(pairs)
        return cls(Frames.from_images([p[0] for p in pairs], n_jobs=n_jobs, parts=_PARTS),
                   Frames.from_images([p[1] for p in pairs], n_jobs=n_jobs, parts=_PARTS))

    def subset(self, idx) -> StereoFrames:
        idx = np.asarray(idx, dtype=int)
        out = StereoFrames(self.f1.subset(idx), self.f2.subset(idx))
        for key, tri in self._tri.items():
            out._tri[key] = [tri[i] for i in idx]
        return out

    def found(self) -> np.ndarray:
        """Frames where both views show the catheter."""
        return np.array([a is not None and b is not None
                         for a, b in zip(self.f1.centre, self.f2.centre)], dtype=bool)

    def triangulated(self, geo: StereoGeometry) -> list:
        key = id(geo)
        if key not in self._tri:
            self._tri[key] = [None if a is None or b is None else
                              triangulate_centreline(geo, a, b)
                              for a, b in zip(self.f1.centre, self.f2.centre)]
        return self._tri[key]


def as_stereo_frames(data, *, n_jobs: int = 2):
    """``(StereoFrames, y (n, 3) or None, y_true (n, 3) or None, geometry or None)``."""
    if isinstance(data, StereoFrames):
        return data, None, None, None
    if isinstance(data, (str, Path)) or hasattr(data, "image_path"):
        from cflab.dataset import load_dataset

        ds = data if hasattr(data, "image_path") else load_dataset(data)
        return (StereoFrames.from_dataset(ds, n_jobs=n_jobs), ds.forces3d_N, ds.true_forces3d_N,
                StereoGeometry.load(ds))
    return StereoFrames.from_images(data, n_jobs=n_jobs), None, None, None


def _resample3d(p: np.ndarray, n: int) -> np.ndarray:
    """``n`` points uniform in arc length along the clamp (origin) + ``p`` polyline."""
    q = np.vstack([np.zeros((1, 3)), p])
    s = _arc(q)
    t = np.linspace(0.0, s[-1], n + 1)[1:]
    return np.column_stack([np.interp(t, s, q[:, k]) for k in range(3)])


# ---------------------------------------------------------------------------- base class
class BiplaneEstimator:
    """Common interface of the two-view estimators (see the module docstring)."""

    method = ""
    needs_geometry = True
    _param_defaults: dict = {}

    def __init__(self, geometry=None, **params):
        unknown = sorted(set(params) - set(self._param_defaults))
        if unknown:
            raise ValueError(f"{self.method}: unknown parameter(s) {unknown}; expected some of "
                             f"{sorted(self._param_defaults)}")
        self.geometry = None if geometry is None else StereoGeometry.load(geometry)
        self.params = {**self._param_defaults, **params}
        self.meta: dict = {}

    def get_params(self, deep: bool = True) -> dict:
        return {"geometry": self.geometry, **self.params}

    @property
    def n_params(self) -> int:
        return int(getattr(self, "n_params_", 0))

    def fit(self, data, y=None, *, n_jobs: int = 2):
        frames, y_ds, _, geo = as_stereo_frames(data, n_jobs=n_jobs)
        if self.geometry is None:
            self.geometry = geo
        if self.geometry is None and self.needs_geometry:
            raise ValueError(f"{self.method} needs the stereo geometry: pass geometry= (a "
                             "two-view data-set folder or stereo_geometry.json)")
        y = y_ds if y is None else y
        if y is None:
            raise ValueError(f"{self.method}: no forces (pass y or a data set)")
        y = np.asarray(y, float).reshape(-1, 3)
        if len(y) != len(frames):
            raise ValueError(f"{len(frames)} frame pairs but {len(y)} force rows")
        ok = self._usable(frames)
        if (~ok).any():
            log.warning("%s: %d frame pair(s) without a catheter (or a triangulation) left out "
                        "of the fit", self.method, int((~ok).sum()))
        idx = np.flatnonzero(ok)
        t0 = time.perf_counter()
        self._fit(frames.subset(idx), y[idx])
        self.meta.update(method=self.method, views=2, n_train=int(len(idx)),
                         fit_s=round(time.perf_counter() - t0, 3), cflab_version=__version__)
        return self

    def _usable(self, frames) -> np.ndarray:
        ok = frames.found()
        if self.needs_geometry and self.geometry is not None:
            tri = frames.triangulated(self.geometry)
            ok &= np.array([t is not None for t in tri])
        return ok

    def predict(self, data, *, n_jobs: int = 2) -> np.ndarray:
        """(n, 3) forces, N (NaN rows where a view does not show the catheter)."""
        frames, *_ = as_stereo_frames(data, n_jobs=n_jobs)
        out = np.full((len(frames), 3), np.nan)
        ok = self._usable(frames)
        if ok.any():
            out[ok] = self._predict_frames(frames.subset(np.flatnonzero(ok)))
        return out

    def predict_one(self, image, image_2) -> np.ndarray:
        """Force (fx, fy, fz) of one frame pair, (3,) N — the per-pair latency path.

        Raises
        ------
        CatheterNotFoundError
            A view does not show the catheter, or its centrelines do not triangulate.
        """
        from cflab.exceptions import CatheterNotFoundError
        from cflab.models.zoo.observe import observe_frame

        obs = [observe_frame(as_grey(im, colour_channels=(3,)), self._parts_one)
               for im in (image, image_2)]
        if any(o.get("centre", 0) is None for o in obs):
            raise CatheterNotFoundError("no catheter in a view (centreline not found)")
        frames = StereoFrames(Frames([obs[0]], image.shape[1::-1]),
                              Frames([obs[1]], image_2.shape[1::-1]))
        if not self._usable(frames)[0]:
            raise CatheterNotFoundError("the two views' centrelines do not triangulate")
        return self._predict_frames(frames)[0]

    _parts_one = ("centre",)

    # persistence
    def save(self, path) -> Path:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        self._save(path)
        if self.geometry is not None:
            self.geometry.save(path / "stereo_geometry.json")
        info = {"method": self.method, "views": 2, "params": self.params,
                "n_params": self.n_params, "meta": self.meta, "cflab_version": __version__}
        atomic_write_text(path / ZOO_FILE, json.dumps(info, indent=2, default=_jsonable) + "\n")
        return path

    @classmethod
    def _from_folder(cls, path: Path, info: dict):
        g = path / "stereo_geometry.json"
        est = cls(geometry=g if g.is_file() else None, **info.get("params", {}))
        est.meta = dict(info.get("meta", {}))
        est.n_params_ = int(info.get("n_params", 0))
        est._load(path)
        return est

    def _fit(self, frames, y):  # pragma: no cover - interface
        raise NotImplementedError

    def _predict_frames(self, frames):  # pragma: no cover - interface
        raise NotImplementedError

    def _save(self, path):
        pass

    def _load(self, path):
        pass


# ---------------------------------------------------------------------------- stereo ANN
class StereoAnnEstimator(_ScaledNetFolder, BiplaneEstimator):
    """Triangulated 3D centreline (``N_POINTS_3D`` points uniform in arc length from the clamp,
    the last the visible tip), standardised → dense network (``hidden`` ReLU layers, 3 linear
    outputs) trained on standardised forces with MSE and early stopping (the zoo's compiled
    epoch loop, :class:`cflab.models.regressors.DenseForceRegressor`); predicts with the
    numpy forward pass (equal to Keras: ``tests/test_biplane.py``)."""

    method = "stereo_ann"
    _param_defaults = {"hidden": [128, 64], "epochs": 300, "batch_size": 16, "seed": 0,
                       "patience": 30, "learning_rate": 1e-3, "engine": "compiled"}

    def features(self, frames) -> np.ndarray:
        tri = frames.triangulated(self.geometry)
        return np.stack([_resample3d(p, N_POINTS_3D).ravel() / self.geometry.length_m
                         for p in tri])

    def _fit(self, frames, y):
        from cflab.models.regressors import DenseForceRegressor

        X = self.features(frames)
        self.xs_, self.ys_ = _Standardiser(X), _Standardiser(y)
        tr, va = _val_split(len(y), self.params["seed"])
        Z, Y = self.xs_(X), self.ys_(y)
        reg = DenseForceRegressor(layers=(*self.params["hidden"], 3), loss="mse",
                                  epochs=self.params["epochs"],
                                  batch_size=self.params["batch_size"],
                                  learning_rate=self.params["learning_rate"],
                                  early_stopping=len(va) > 0, patience=self.params["patience"],
                                  random_state=self.params["seed"], engine=self.params["engine"])
        reg.fit(Z[tr], Y[tr], validation_data=(Z[va], Y[va]) if len(va) else None)
        self.regressor_ = reg
        self.net_ = reg.net_
        self.n_params_ = int(sum(w.size + b.size for w, b in zip(self.net_.weights,
                                                                    self.net_.biases)))

    def _predict_frames(self, frames):
        return self.ys_.inverse(self.net_(self.xs_(self.features(frames))))


# ---------------------------------------------------------------------------- inverse rod
@dataclass
class Fit3D:
    """One frame's inverse fit: ``force_N`` (3,), ``std_N`` (3,) from ``s² (JᵀJ)⁻¹``,
    ``rms_m`` (shape residual RMS), ``iterations``, ``converged``."""

    force_N: np.ndarray
    std_N: np.ndarray
    rms_m: float
    iterations: int
    converged: bool


class Elastica3dEstimator(BiplaneEstimator):
    """Zero-training inverse spatial rod (:mod:`cflab.mechanics_model3d`, the estimators' own
    fast model — not the twin's solver).

    Per frame pair, the triangulated centreline gives points ``P_k`` on the shaft and the
    visible tip ``T``. For a trial force ``F`` the model centreline ``C(s; F)`` gives the
    residuals: each point's offset from its foot on the model curve, perpendicular to the
    curve (2 components), and ``T − (C(L) + r·t(L))`` (the rounded cap of radius ``r``), all over
    the point noise ``sigma_m`` (at most ``max_points`` points, evenly thinned; ``n_steps`` RK4
    steps: fewer than 32 visibly worsen the axial force on the twin's frames). Gauss–Newton
    with Levenberg damping on ``F`` (Jacobian of the model nodes by finite differences,
    warm-started solves), from the linear small-deflection
    estimate of the tip displacement; a fit whose residual RMS exceeds ``refit_rms · sigma_m``
    is restarted from compressive axial forces (the post-buckled shapes of a shaft pushed
    along its axis) and the lowest residual kept. Uncertainty ``cov(F) = s² (JᵀJ)⁻¹`` with
    ``s²`` the reduced χ². The axial component is weakly identified by the shape (as in 2D: see
    :mod:`cflab.models.zoo.physics`). ``fit`` only records the geometry (no parameters).
    """

    method = "elastica3d"
    _param_defaults = {"sigma_m": 5e-5, "n_steps": 32, "max_iter": 25, "max_points": 200,
                       "refit_rms": 2.0}

    def _fit(self, frames, y):
        self.n_params_ = 0

    def fit_one(self, pts, uncertainty: bool = True) -> Fit3D:
        """The inverse fit of one triangulated centreline (m, 3; the last point the visible
        tip), compiled (:func:`cflab.models.zoo.physics3d.fit_force3d`); ``uncertainty=False``
        (the prediction path) skips the covariance (``std_N`` NaN)."""
        from cflab.models.zoo.physics3d import fit_force3d

        g = self.geometry
        P, T = pts[:-1], pts[-1]
        if len(P) > self.params["max_points"]:  # evenly thinned: the cost is per point
            P = P[np.linspace(0, len(P) - 1, int(self.params["max_points"])).round().astype(int)]
        args = (P, T, g.length_m, g.ei_Nm2, g.stiffening_m, 0.5 * g.diameter_m,
                float(self.params["sigma_m"]), int(self.params["n_steps"]),
                int(self.params["max_iter"]))
        best = fit_force3d(*args, uncertainty=uncertainty)
        if best[2] > self.params["refit_rms"] * self.params["sigma_m"]:
            # No fit from the small-deflection start (a shaft pushed along its axis past
            # buckling, F·L²/EI > π²/4, bends with almost no lateral force): restart from
            # compressive axial forces up to 3× the buckling load, keep the lowest residual.
            f_cr = math.pi ** 2 * g.ei_Nm2 / (4 * g.length_m ** 2)
            lateral = np.array([0.0, T[1], T[2]]) * 3 * g.ei_Nm2 / g.length_m ** 3
            for k in (0.6, 1.2, 2.0, 3.0):
                f0 = lateral * 0.2 + np.array([-k * f_cr, 0.0, 0.0])
                cand = fit_force3d(*args, force0_N=f0, uncertainty=uncertainty)
                if cand[2] < best[2]:
                    best = cand
        F, std, rms, it, conv = best
        return Fit3D(F, std, rms, it, conv)

    def fit_frames(self, frames, uncertainty: bool = True) -> list:
        return [self.fit_one(p, uncertainty) for p in frames.triangulated(self.geometry)]

    def _predict_frames(self, frames):
        return np.array([f.force_N for f in self.fit_frames(frames, uncertainty=False)])

    def predict_with_uncertainty(self, data):
        """(forces (n, 3), std (n, 3)) in N."""
        frames, *_ = as_stereo_frames(data)
        fits = self.fit_frames(frames)
        return np.array([f.force_N for f in fits]), np.array([f.std_N for f in fits])


# ---------------------------------------------------------------------------- biplane CNN
class BiplaneCnnEstimator(_TracedKeras, BiplaneEstimator):
    """Two-branch CNN with shared weights (Y-Net / H-Net spirit): one convolutional encoder
    (3 × [Conv 3×3 + ReLU + max-pool], 16-32-64 filters, then global average and max pooling
    of the last map) applied to each view's region of interest (the training frames'
    centreline bounding box in the 4×-down-sampled frame, resized to ``input_hw``); the two
    feature vectors are concatenated → Dense(64, ReLU) → Dense(3) on standardised forces (MSE,
    Adam, early stopping). Inference calls ``model(x)`` (not ``predict``), traced once into a
    ``tf.function``."""

    method = "biplane_cnn"
    needs_geometry = False
    _n_inputs = 2  # the two views (``_call(x1, x2)``)
    _param_defaults = {"input_hw": [48, 64], "epochs": 60, "batch_size": 32, "seed": 0,
                       "patience": 10, "margin_px": 16}
    _parts_one = ("centre", "small")

    def _usable(self, frames):
        return frames.found()

    def _inputs(self, frames):
        hw = self.params["input_hw"]
        return (roi_inputs(frames.f1.small, self.roi_[0], hw),
                roi_inputs(frames.f2.small, self.roi_[1], hw))

    def _build(self):
        from cflab.models._keras import keras

        k = keras()
        k.utils.set_random_seed(int(self.params["seed"]))
        hh, ww = self.params["input_hw"]
        L = k.layers
        x_in = k.Input((hh, ww, 1))
        z = x_in
        for filters in (16, 32, 64):
            z = L.Conv2D(filters, 3, padding="same", activation="relu")(z)
            z = L.MaxPooling2D(2)(z)
        z = L.Concatenate()([L.GlobalAveragePooling2D()(z), L.GlobalMaxPooling2D()(z)])
        encoder = k.Model(x_in, z, name="shared_encoder")
        a, b = k.Input((hh, ww, 1), name="view_1"), k.Input((hh, ww, 1), name="view_2")
        h = L.Concatenate()([encoder(a), encoder(b)])  # the same weights for both views
        h = L.Dense(64, activation="relu")(h)
        return k.Model([a, b], L.Dense(3)(h))

    def _fit(self, frames, y):
        from cflab.models._keras import keras

        k = keras()
        m = self.params["margin_px"]
        self.roi_ = [roi_box(frames.f1, m), roi_box(frames.f2, m)]
        X1, X2 = self._inputs(frames)
        self.ys_ = _Standardiser(y)
        Y = self.ys_(y).astype(np.float32)
        tr, va = _val_split(len(y), self.params["seed"])
        model = self._build()
        model.compile(optimizer=k.optimizers.Adam(1e-3), loss="mse")
        cb = [k.callbacks.EarlyStopping(patience=self.params["patience"],
                                        restore_best_weights=True)] if len(va) else []
        model.fit([X1[tr], X2[tr]], Y[tr],
                  validation_data=([X1[va], X2[va]], Y[va]) if len(va) else None,
                  epochs=self.params["epochs"], batch_size=self.params["batch_size"],
                  verbose=0, callbacks=cb)
        self.model_ = model
        self._traced = None
        self.n_params_ = int(model.count_params())

    def _predict_frames(self, frames):
        X1, X2 = self._inputs(frames)
        out = [self._call(X1[i:i + 256], X2[i:i + 256]) for i in range(0, len(X1), 256)]
        return self.ys_.inverse(np.vstack(out).astype(float))

    def _save(self, path):
        self.model_.save(path / "model.keras")
        np.savez(path / "cnn.npz", roi=np.array(self.roi_), **self.ys_.arrays("y"))

    def _load(self, path):
        from cflab.models._keras import keras

        self.model_ = keras().models.load_model(path / "model.keras")
        with np.load(path / "cnn.npz", allow_pickle=False) as z:
            self.roi_ = [[int(v) for v in r] for r in z["roi"]]
            self.ys_ = _Standardiser.from_arrays(z, "y")


# ---------------------------------------------------------------------------- baseline
class SingleViewAnnEstimator(BiplaneEstimator):
    """The single-view baseline: the zoo's ``ann`` (:class:`~cflab.models.zoo.methods.
    AnnEstimator`, the chapter-4 network on the first view's sub-pixel centreline) for fx, fy;
    one view cannot see fz, so it predicts the training set's mean fz."""

    method = "ann"
    needs_geometry = False
    _param_defaults = {"seed": 0, "epochs": None}

    def _usable(self, frames):
        return np.array([c is not None for c in frames.f1.centre], dtype=bool)

    def _fit(self, frames, y):
        from cflab.models.zoo.methods import AnnEstimator

        ann = AnnEstimator(seed=self.params["seed"], epochs=self.params["epochs"])
        ann._fit(frames.f1, y[:, :2], None)
        self.ann_ = ann
        self.fz_mean_ = float(y[:, 2].mean())
        self.n_params_ = ann.n_params + 1

    def _predict_frames(self, frames):
        f = self.ann_._predict_frames(frames.f1)
        return np.column_stack([f, np.full(len(f), self.fz_mean_)])

    def predict_one(self, image, image_2=None) -> np.ndarray:
        """Force of one frame (the first view; ``image_2`` is ignored), (3,) N."""
        return np.append(self.ann_.predict_one(image), self.fz_mean_)

    def _save(self, path):
        self.ann_.estimator_.save(path / "ann")
        atomic_write_text(path / "baseline.json", json.dumps({"fz_mean_N": self.fz_mean_}) + "\n")

    def _load(self, path):
        from cflab.models.estimator import ForceEstimator
        from cflab.models.zoo.methods import AnnEstimator

        self.ann_ = AnnEstimator()
        self.ann_.estimator_ = ForceEstimator.load(path / "ann")
        self.fz_mean_ = float(json.loads((path / "baseline.json").read_text())["fz_mean_N"])


# ---------------------------------------------------------------------------- registry
BIPLANE_METHODS = {c.method: c for c in (StereoAnnEstimator, Elastica3dEstimator,
                                          BiplaneCnnEstimator, SingleViewAnnEstimator)}


def make_biplane_estimator(method: str, geometry=None, **params) -> BiplaneEstimator:
    """A fresh two-view estimator by name (one of :data:`BIPLANE_METHODS`)."""
    try:
        cls = BIPLANE_METHODS[method]
    except KeyError:
        raise ValueError(f"unknown two-view method {method!r}; choose one of "
                         f"{list(BIPLANE_METHODS)}") from None
    return cls(geometry=geometry, **params)


def is_biplane_folder(path) -> bool:
    f = Path(path) / ZOO_FILE
    return f.is_file() and json.loads(f.read_text()).get("views") == 2


def load_biplane_estimator(path) -> BiplaneEstimator:
    """Load a folder written by :meth:`BiplaneEstimator.save` (TensorFlow only for the CNN)."""
    from cflab.models.zoo.methods import load_registered

    return load_registered(path, BIPLANE_METHODS, is_folder=is_biplane_folder,
                           missing="missing or not a two-view estimator", kind="two-view method")
