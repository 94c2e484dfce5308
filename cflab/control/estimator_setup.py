"""Get the chapter-4 force estimator for the loop: load it, or train one on a twin data set.

Order: ``data_dir/name`` written by notebook 05 (:meth:`ForceEstimator.load`); otherwise the
training workflow :func:`cflab.models.workflow.train_estimator` when it is available; otherwise
a minimal built-in path with the same recipe (chapter-4 configuration ``CH4_ESTIMATOR``:
Algorithm 1 skip 10, one hidden layer, MSE, EarlyStopping) on ``data_dir/uniplanar``,
acquiring that data set on the twin first if it is missing (``quick``: 400 samples at 15
micro-steps each, same 0…37.5 mm travel as the thesis's 2000 × 3 at 10 mm lead).
"""

from __future__ import annotations

import logging
from pathlib import Path

__all__ = ["load_or_train_estimator"]

log = logging.getLogger(__name__)


def load_or_train_estimator(data_dir: str | Path = "data", name: str = "estimator_ch4", *,
                            quick: bool = False, seed: int = 0, epochs: int | None = None,
                            progress: bool = False):
    """Return a :class:`cflab.models.estimator.ForceEstimator` (loaded or freshly trained).

    Parameters
    ----------
    data_dir : path
        Holds ``<name>/`` (the estimator folder) and ``uniplanar/`` (the data set).
    name : str
        Estimator folder name (notebook 05 writes ``estimator_ch4``).
    quick : bool
        Small data set and few epochs when something must be made.
    seed : int
    epochs : int, optional
        Training epochs (default 60, quick 40; EarlyStopping ends sooner).
    """
    from ..models.estimator import ForceEstimator

    data_dir = Path(data_dir)
    folder = data_dir / name
    if folder.is_dir():
        log.info("loading estimator %s", folder)
        return ForceEstimator.load(folder)
    return _train(data_dir, folder, quick=quick, seed=seed, epochs=epochs, progress=progress)


def _train(data_dir: Path, folder: Path, *, quick: bool, seed: int, epochs, progress):
    from ..acquisition import AcquisitionPlan, acquire
    from ..dataset import load_dataset
    from ..features import features_from_dataset
    from ..models.configs import CH4_ESTIMATOR
    from ..models.estimator import ForceEstimator
    from ..models.splits import make_split
    from ..models.training import train_config
    from ..rigs import open_rig
    from ..vision.features import FeatureSettings

    ds_path = data_dir / "uniplanar"
    if not (ds_path / "forces.csv").exists():
        plan = AcquisitionPlan(n_samples=400, microsteps_per_sample=15) if quick \
            else AcquisitionPlan()
        log.info("acquiring the twin data set %s (%d samples)", ds_path, plan.n_samples)
        with open_rig(seed=seed) as rig:
            acquire(rig, ds_path, plan, seed=seed, progress=progress)
    ep = epochs or (40 if quick else 60)
    try:
        from ..models import workflow  # the training workflow (notebook 05's path)
    except ImportError:
        workflow = None
    if workflow is not None and hasattr(workflow, "train_estimator"):
        log.info("training %s through cflab.models.workflow.train_estimator", folder)
        out = workflow.train_estimator(ds_path, seed=seed, epochs=ep,
                                       cache_dir=data_dir / "processed", progress=progress)
        est = out.estimator
        est.save(folder)
        return est
    ds = load_dataset(ds_path)
    settings = FeatureSettings(extractor="algorithm1_fast", skip_px=CH4_ESTIMATOR.skip_px)
    fs = features_from_dataset(ds, settings, cache_dir=data_dir / "processed", progress=progress,
                               on_missing="skip")
    split = make_split(len(fs), seed=seed)
    tm = train_config(CH4_ESTIMATOR, fs.X, fs.y_N, split, y_true_N=fs.y_true_N, epochs=ep,
                      random_state=seed)
    meta = {"config": CH4_ESTIMATOR.name, "seed": seed, "epochs": ep, "n_samples": len(fs),
            "metrics": tm.metrics, "metrics_true": tm.metrics_true, "dataset": str(ds_path),
            "fingerprint": fs.fingerprint, "trained_by": "cflab.control.estimator_setup"}
    est = ForceEstimator.from_pipeline(tm.pipeline, fs.settings, meta=meta)
    est.save(folder)
    log.info("trained estimator: test MAE %.4f N -> %s", tm.metrics["mae_N"]["mean"], folder)
    return est
