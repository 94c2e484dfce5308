"""``ForceEstimator``: image → (undistort) → features → scaler → network → (fx_N, fy_N).

Saved as a folder, no pickle::

    <folder>/model.keras        the trained Keras network (absent for the SVR configurations)
    <folder>/weights.npz        the same network as numpy arrays (what inference runs)
    <folder>/scaler.json        feature standardisation (mean, scale) fitted on the train split
    <folder>/features.json      FeatureSettings (extractor, skip, threshold, length rule, ...)
    <folder>/calibration.json   camera calibration used for undistortion (optional)
    <folder>/meta.json          model config, seed, split, metrics, training data fingerprint
    <folder>/ood.json, ood.npz  out-of-distribution guard (optional, :mod:`cflab.models.ood`)

Single-frame inference runs the network as a numpy forward pass (:class:`NumpyNet`), because
Keras ``predict`` costs tens of milliseconds per call; loading does not import TensorFlow.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict
from pathlib import Path

import numpy as np

from cflab import __version__
from cflab._io import atomic_write_text
from cflab.models.numpy_net import NumpyNet

__all__ = ["ForceEstimator"]

log = logging.getLogger(__name__)


class ForceEstimator:
    """Estimate the tip force from a camera frame.

    Parameters
    ----------
    settings : cflab.vision.features.FeatureSettings
        How a frame becomes a feature vector.
    mean, scale : ndarray (d,)
        Feature standardisation: ``(x − mean) / scale``.
    net : NumpyNet
        The regressor (a dense network, or a single linear layer for the SVRs).
    calibration : CameraCalibration, optional
        Undistortion applied by the feature extractor.
    meta : dict, optional
        Provenance: config, seed, split, metrics, data set fingerprint.
    keras_model : keras.Model, optional
        Kept for saving as ``model.keras`` and for checks against Keras.
    ood : cflab.models.ood.OODGuard, optional
        Out-of-distribution guard (:meth:`predict_with_ood`); saved/loaded with the folder.

    Examples
    --------
    Train a small estimator, save it, reload it in numpy only and estimate the force of a frame:

    >>> from cflab import AcquisitionPlan, ForceEstimator, acquire, open_rig, train_estimator
    >>> with open_rig(seed=0) as rig:
    ...     _ = acquire(rig, "set", AcquisitionPlan(n_samples=60, microsteps_per_sample=100),
    ...                 progress=False)
    ...     rig.stage.move_steps(-3000)
    ...     frame = rig.camera.grab()
    >>> _ = train_estimator("set", epochs=3, cache_dir=None, progress=False).estimator.save("est")
    >>> est = ForceEstimator.load("est")
    >>> est.predict(frame).shape                     # (fx, fy) in newtons
    (2,)
    """

    def __init__(self, settings, mean, scale, net: NumpyNet, *, calibration=None, meta=None,
                 keras_model=None, ood=None) -> None:
        self.ood = ood
        self.settings = settings
        self.mean = np.asarray(mean, dtype=np.float64)
        self.scale = np.asarray(scale, dtype=np.float64)
        self.net = net
        self.calibration = calibration
        self.meta = dict(meta or {})
        self.keras_model = keras_model
        if self.mean.shape != (net.n_inputs,) or self.scale.shape != (net.n_inputs,):
            raise ValueError(f"scaler has {self.mean.shape} means for a network of "
                             f"{net.n_inputs} inputs")
        # fold the standardisation into the first layer: one matrix product less per frame
        w0 = net.weights[0] / self.scale[:, None]
        b0 = net.biases[0] - (self.mean / self.scale) @ net.weights[0]
        self._net = NumpyNet([w0, *net.weights[1:]], [b0, *net.biases[1:]], net.relu)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_pipeline(cls, pipeline, settings, *, calibration=None, meta=None) -> "ForceEstimator":
        """Build from a fitted ``StandardScaler → model`` pipeline (network or per-axis SVR)."""
        scaler = pipeline.named_steps["scale"]
        model = pipeline.named_steps["model"]
        keras_model = None
        if hasattr(model, "net_"):
            net, keras_model = model.net_, model.model_
        elif hasattr(model, "estimators_"):  # MultiOutputRegressor of linear SVRs
            w = np.stack([e.coef_.ravel() for e in model.estimators_], axis=1)
            b = np.array([float(np.ravel(e.intercept_)[0]) for e in model.estimators_])
            net = NumpyNet([w], [b], [False])
        else:
            raise ValueError(f"cannot turn {type(model).__name__} into a ForceEstimator")
        return cls(settings, scaler.mean_, scaler.scale_, net, calibration=calibration,
                   meta=meta, keras_model=keras_model)

    # ------------------------------------------------------------------ inference
    @property
    def n_features(self) -> int:
        return self.net.n_inputs

    def features(self, image: np.ndarray) -> np.ndarray:
        """Feature vector of one frame (raises ``CatheterNotFoundError`` if none is found)."""
        return self.settings.extract(image, calibration=self.calibration)

    def predict_features(self, X: np.ndarray) -> np.ndarray:
        """(n, 2) forces in N from (n, d) unscaled features."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        if X.shape[1] != self.n_features:
            raise ValueError(f"expected {self.n_features} features, got {X.shape[1]}")
        return self._net(X)

    def predict(self, image: np.ndarray) -> np.ndarray:
        """Force (fx_N, fy_N) from one frame, shape (2,)."""
        return self._net(self.features(image)[None, :])[0]

    def predict_with_ood(self, image: np.ndarray) -> tuple[np.ndarray, bool, float]:
        """Force (2,) N, OOD flag and OOD score (px) of one frame (one feature extraction).

        Without a guard (``ood is None``) the flag is False and the score NaN.
        """
        x = self.features(image)[None, :]
        f = self._net(x)[0]
        if self.ood is None:
            return f, False, float("nan")
        s = float(self.ood.score(x)[0])
        flagged = (s > self.ood.threshold_px
                   and float(np.hypot(*f)) >= self.ood.config.abstain_below_N)
        return f, bool(flagged), s

    def predict_batch(self, images) -> np.ndarray:
        """(n, 2) forces from an iterable of frames."""
        X = np.stack([self.features(im) for im in images])
        return self.predict_features(X)

    def predict_keras(self, X: np.ndarray) -> np.ndarray:
        """The same through Keras (slow; for verification). Needs ``model.keras``."""
        if self.keras_model is None:
            path = self.meta.get("_path")
            if not path or not (Path(path) / "model.keras").exists():
                raise ValueError("no Keras model available for this estimator")
            from cflab.models._keras import keras

            self.keras_model = keras().models.load_model(Path(path) / "model.keras")
        Xs = (np.atleast_2d(X) - self.mean) / self.scale
        return np.asarray(self.keras_model.predict(Xs.astype(np.float32), verbose=0), float)

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | Path) -> Path:
        """Write the estimator folder (see the module docstring)."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        self.net.save(path / "weights.npz")
        _write_json(path / "scaler.json",
                    {"mean": self.mean.tolist(), "scale": self.scale.tolist()})
        _write_json(path / "features.json", self.settings.to_dict())
        if self.calibration is not None:
            self.calibration.save(path / "calibration.json")
        meta = {k: v for k, v in self.meta.items() if not k.startswith("_")}
        meta.setdefault("cflab_version", __version__)
        _write_json(path / "meta.json", meta)
        if self.keras_model is not None:
            self.keras_model.save(path / "model.keras")
        if self.ood is not None:
            self.ood.save(path)
        log.info("saved ForceEstimator to %s", path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> "ForceEstimator":
        """Load a folder written by :meth:`save`; errors name the missing or bad file."""
        from cflab.vision.features import FeatureSettings

        path = Path(path)
        if not path.is_dir():
            raise FileNotFoundError(f"{path}: no such estimator folder")
        for name in ("weights.npz", "scaler.json", "features.json"):
            if not (path / name).is_file():
                raise FileNotFoundError(f"{path / name}: missing (not a ForceEstimator folder?)")
        try:
            scaler = json.loads((path / "scaler.json").read_text())
            settings = FeatureSettings.from_dict(json.loads((path / "features.json").read_text()))
            meta = (json.loads((path / "meta.json").read_text())
                    if (path / "meta.json").exists() else {})
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise ValueError(f"{path}: corrupt estimator file ({exc})") from None
        calibration = None
        if (path / "calibration.json").exists():
            from cflab.vision.calibration import CameraCalibration

            calibration = CameraCalibration.load(path / "calibration.json")
        meta["_path"] = str(path)
        ood = None
        from cflab.models.ood import OODGuard

        if OODGuard.exists(path):
            ood = OODGuard.load(path)
        return cls(settings, scaler["mean"], scaler["scale"], NumpyNet.load(path / "weights.npz"),
                   calibration=calibration, meta=meta, ood=ood)


def _write_json(path: Path, data) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, default=_json_default) + "\n")


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if hasattr(o, "__dataclass_fields__"):
        return asdict(o)
    raise TypeError(f"cannot serialise {type(o).__name__}")
