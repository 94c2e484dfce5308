"""Make what a notebook needs when it is missing: a data set, a trained chapter-4 estimator.

* :func:`ensure_dataset` — load a data set, acquiring or completing it first (on the twin, or
  on a bench rig file);
* :func:`load_or_train_estimator` — load the estimator notebook 05 saved, or train one through
  :func:`cflab.models.workflow.train_estimator` (chapter-4 configuration ``CH4_ESTIMATOR``:
  Algorithm 1 skip 10, one hidden layer, MSE, EarlyStopping) on ``data_dir/uniplanar``,
  acquiring that data set on the twin first if it is missing (quick: the
  :data:`~cflab.acquisition.QUICK_ESTIMATOR_PLAN`).

Lets every notebook rerun on its own. Nothing here deletes data: a folder that holds a data set
of another configuration is an error naming both configurations (pass ``overwrite=True`` to
replace it), and quick runs use their own folders (:func:`run_data_dir`).
"""

from __future__ import annotations

import logging
from pathlib import Path

from cflab.acquisition import FULL_TRAVEL_MICROSTEPS, QUICK_ESTIMATOR_PLAN, AcquisitionPlan, acquire
from cflab.dataset import load_dataset
from cflab.models.estimator import ForceEstimator
from cflab.models.workflow import train_estimator
from cflab.rigs import open_rig

__all__ = ["ensure_dataset", "estimator_epochs", "load_or_train_estimator", "run_data_dir",
           "run_figures_dir", "QUICK_SUBDIR"]

log = logging.getLogger(__name__)

#: Sub-folder of the data folder that the notebooks' quick mode uses.
QUICK_SUBDIR = "quick"


def run_data_dir(data_dir: str | Path, quick: bool) -> str:
    """The data folder of a notebook run: ``data_dir`` itself, or ``data_dir/quick`` in quick
    mode, so a quick run (the tests, a first look) never touches the full-mode data sets,
    estimator or calibration.

    >>> run_data_dir("../data", quick=True)
    '../data/quick'
    """
    return str(Path(data_dir) / QUICK_SUBDIR) if quick else str(data_dir)


def run_figures_dir(figures_dir: str | Path, quick: bool) -> str:
    """The figures folder of a notebook run: ``figures_dir``, or ``figures_dir/quick`` in quick
    mode (its own REPORT.md fragments too), so a quick run never overwrites full results.

    >>> run_figures_dir("../figures", quick=True)
    '../figures/quick'
    """
    return run_data_dir(figures_dir, quick)


def ensure_dataset(path: str | Path, n_samples: int = 2000, *, seed: int = 0,
                   backend: str = "twin", rig_file: str | Path | None = None,
                   travel_microsteps: int = FULL_TRAVEL_MICROSTEPS, cycles: int = 0,
                   progress: bool = True, overwrite: bool = False):
    """Load the data set at ``path``, acquiring or completing it first when needed.

    The plan spreads ``travel_microsteps`` over ``n_samples`` (3 per sample for the thesis's
    2000), so a quick run covers the same deflection range with fewer samples. Lets every
    notebook rerun on its own.

    Parameters
    ----------
    overwrite : bool
        Only with ``True`` is a folder holding a data set of another configuration (other
        size, seed, rig or backend) deleted and acquired anew; otherwise that is an error.

    Returns
    -------
    cflab.dataset.Dataset

    Raises
    ------
    DatasetError
        The folder holds a data set of another configuration (the message names both), or is
        broken (:class:`~cflab.exceptions.BrokenDatasetError`).
    """
    plan = AcquisitionPlan(n_samples=n_samples,
                           microsteps_per_sample=max(1, travel_microsteps // n_samples),
                           cycles=cycles)
    with open_rig(rig_file, backend=backend, seed=seed) as rig:
        acquire(rig, path, plan, seed=seed, resume=True, overwrite=overwrite, progress=progress)
    return load_dataset(path)


def estimator_epochs(quick: bool, epochs: int | None = None) -> int:
    """Training epochs of the chapter-4 estimator: ``epochs``, else 60 (quick 40);
    EarlyStopping usually ends sooner."""
    return epochs or (40 if quick else 60)


def load_or_train_estimator(data_dir: str | Path = "data", name: str = "estimator_ch4", *,
                            quick: bool = False, seed: int = 0, epochs: int | None = None,
                            progress: bool = True, preset: str = "ideal") -> ForceEstimator:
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
    preset : str
        Rig preset of the data set (:func:`cflab.config.realism.rig_preset`): ``"ideal"``, or
        e.g. ``"bench_realistic"``, whose data set (``uniplanar_<preset>/``) is acquired with
        its error sources on and whose estimator is ``<name>_<preset>/``.
    """
    from cflab.config.realism import rig_preset

    config = rig_preset(preset)  # refuses an unknown preset, naming the known ones
    suffix = "" if preset == "ideal" else f"_{preset}"
    data_dir = Path(data_dir)
    folder = data_dir / f"{name}{suffix}"
    if folder.is_dir():
        log.info("loading estimator %s", folder)
        return ForceEstimator.load(folder)
    ds_path = data_dir / f"uniplanar{suffix}"
    if not (ds_path / "forces.csv").exists():
        plan = QUICK_ESTIMATOR_PLAN if quick else AcquisitionPlan()
        log.info("acquiring the twin data set %s (%d samples)", ds_path, plan.n_samples)
        with open_rig(config if suffix else None, seed=seed) as rig:
            acquire(rig, ds_path, plan, seed=seed, progress=progress)
    ep = estimator_epochs(quick, epochs)
    log.info("training %s through cflab.models.workflow.train_estimator", folder)
    out = train_estimator(ds_path, seed=seed, epochs=ep, cache_dir=data_dir / "processed",
                          progress=progress)
    out.estimator.save(folder)
    return out.estimator
