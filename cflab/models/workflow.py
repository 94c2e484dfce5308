"""From a data-set folder to a saved :class:`ForceEstimator`, and evaluation on any folder.

Used by notebook 05 and by ``python -m cflab train`` / ``python -m cflab evaluate``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cflab.models.configs import CH4_ESTIMATOR, ModelConfig
from cflab.models.estimator import ForceEstimator
from cflab.models.metrics import force_metrics
from cflab.models.splits import Split, make_split
from cflab.models.training import TrainedModel, train_config

__all__ = ["feature_settings_for", "EstimatorTraining", "train_estimator", "evaluate_estimator",
           "noise_floor"]

log = logging.getLogger(__name__)


def feature_settings_for(config: ModelConfig, **overrides):
    """Feature settings of a thesis configuration: Algorithm 1 (vectorised) at its skip,
    threshold 100, the count of the data set's full-length frame, tip repeated."""
    from cflab.vision.features import FeatureSettings

    kw = {"extractor": "algorithm1_fast", "skip_px": config.skip_px, "threshold": 100,
          "n_points": None, "fill": "repeat"}
    kw.update(overrides)
    return FeatureSettings(**kw)


def noise_floor(features) -> dict | None:
    """Metrics of the measured labels against the twin's truth: the error a perfect estimator
    would still show against measured labels (None without ground truth)."""
    if features.y_true_N is None:
        return None
    return force_metrics(features.y_true_N, features.y_N)


@dataclass
class EstimatorTraining:
    """A trained estimator with everything that produced it."""

    estimator: ForceEstimator
    trained: TrainedModel
    features: object
    split: Split

    def history_frame(self):
        import pandas as pd

        return pd.DataFrame(self.trained.history)


def train_estimator(dataset, config: ModelConfig = CH4_ESTIMATOR, *, seed: int = 0,
                    epochs: int | None = None, cache_dir: str | Path | None = "data/processed",
                    calibration=None, progress: bool = True, settings=None,
                    split: Split | None = None) -> EstimatorTraining:
    """Train ``config`` on a data set's train split (validation split for early stopping).

    Parameters
    ----------
    dataset : Dataset or path
    config : ModelConfig
        Default: the chapter-4 estimator (skip 10, one hidden layer, MSE, EarlyStopping).
    seed : int
        Seeds the split and the network.
    epochs : int, optional
        Override the configuration's epochs (quick runs).
    cache_dir : path or None
        Feature cache.
    calibration : CameraCalibration, optional
        Undistort feature points with it (stored with the estimator).
    settings : FeatureSettings, optional
        Override :func:`feature_settings_for` (e.g. the robust extractor).

    Examples
    --------
    Train the chapter-4 estimator on a small twin data set (a few epochs, to keep this quick):

    >>> from cflab import AcquisitionPlan, acquire, open_rig, train_estimator
    >>> with open_rig(seed=0) as rig:
    ...     _ = acquire(rig, "set", AcquisitionPlan(n_samples=60, microsteps_per_sample=100),
    ...                 progress=False)
    >>> out = train_estimator("set", epochs=3, cache_dir=None, progress=False)
    >>> sorted(out.trained.metrics["mae_N"])
    ['fx', 'fy', 'mean']
    >>> out.estimator.save("estimator")              # a folder, no pickle
    PosixPath('estimator')
    """
    from cflab.feature_cache import features_from_dataset

    settings = settings or feature_settings_for(config, undistort=calibration is not None)
    fs = features_from_dataset(dataset, settings, cache_dir=cache_dir, progress=progress,
                               calibration=calibration)
    split = split or make_split(len(fs.X), seed)
    trained = train_config(config, fs.X, fs.y_N, split, y_true_N=fs.y_true_N, epochs=epochs,
                           random_state=seed)
    meta = {"config": {"no": config.no, "method": config.method,
                       "configuration": config.configuration, "layers": list(config.layers),
                       "loss": config.loss, "epochs": epochs or config.epochs},
            "seed": seed, "split": split.to_dict(), "dataset_fingerprint": fs.fingerprint,
            "test_metrics": trained.metrics, "test_metrics_true": trained.metrics_true,
            "feature_dim": int(fs.X.shape[1])}
    est = ForceEstimator.from_pipeline(trained.pipeline, fs.settings, calibration=calibration,
                                       meta=meta)
    return EstimatorTraining(est, trained, fs, split)


def evaluate_estimator(estimator: ForceEstimator, dataset, *, progress: bool = True) -> dict:
    """Metrics of ``estimator`` on every sample of a data-set folder.

    Frames where no catheter is found are skipped and counted (``n_skipped``). Returns the
    :func:`force_metrics` dict (MAE/MSE/R² per axis and mean, ``n_samples``), plus
    ``metrics_true`` against the twin's truth when the folder has it.
    """
    from cflab.feature_cache import features_from_dataset

    fs = features_from_dataset(dataset, estimator.settings, cache_dir=None, progress=progress,
                               on_missing="skip", calibration=estimator.calibration)
    if len(fs.X) == 0:
        raise ValueError(f"{dataset}: no frame of the data set gave features "
                         f"({len(fs.skipped)} without a catheter)")
    pred = estimator.predict_features(fs.X)
    out = force_metrics(fs.y_N, pred)
    out["n_skipped"] = int(len(fs.skipped))
    if fs.y_true_N is not None:
        out["metrics_true"] = force_metrics(fs.y_true_N, pred)
    out["predictions_N"] = pred
    out["labels_N"] = fs.y_N
    out["index"] = np.asarray(fs.index)
    return out
