"""Training and evaluation: one configuration, the whole Table 3.1, the chapter-4 estimator.

Normalisation (``StandardScaler``) is fitted on the training split only (it is the first step
of the pipeline). Metrics are computed on the test split against the measured labels and, on
the twin, against the true force as well. Table 3.1's rows are independent, so they train in
parallel worker processes (TensorFlow restricted to one thread each), which halves the wall
time on two cores; results do not depend on the number of workers.
"""

from __future__ import annotations

import logging
import os
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from sklearn.exceptions import ConvergenceWarning

from cflab.exceptions import SmallTrainingSetWarning
from cflab.models.configs import TABLE_3_1, ModelConfig
from cflab.models.metrics import force_metrics
from cflab.models.regressors import make_scaled_model
from cflab.models.splits import Split

__all__ = ["TrainedModel", "train_config", "Table31Result", "run_table_3_1", "table_3_1_findings"]

log = logging.getLogger(__name__)

#: Fewer training samples than this (or than the features) warn (SmallTrainingSetWarning).
MIN_TRAIN_SAMPLES = 30


@dataclass
class TrainedModel:
    """A trained configuration and its test-split evaluation.

    Attributes
    ----------
    config : ModelConfig
    pipeline : sklearn.pipeline.Pipeline or None
        Scaler + model (``None`` when returned from a worker process).
    split : Split
    metrics : dict
        Test metrics against the measured labels (:func:`force_metrics`).
    metrics_true : dict or None
        Test metrics against the twin's true force.
    history : dict
        Per-epoch losses (networks only).
    y_test_N, y_test_pred_N, y_test_true_N : ndarray
        Test labels, predictions and (twin) truth.
    wall_s : float
        Training wall time.
    seed : int
    """

    config: ModelConfig
    pipeline: object
    split: Split
    metrics: dict
    metrics_true: dict | None
    history: dict
    y_test_N: np.ndarray
    y_test_pred_N: np.ndarray
    y_test_true_N: np.ndarray | None
    wall_s: float
    seed: int
    feature_dim: int = 0
    notes: list = field(default_factory=list)


def train_config(config: ModelConfig, X: np.ndarray, y_N: np.ndarray, split: Split, *,
                 y_true_N: np.ndarray | None = None, epochs: int | None = None,
                 random_state: int = 0, dropout_reading: str = "keep") -> TrainedModel:
    """Train ``config`` on ``X[split.train]`` (validation ``X[split.val]``), test on
    ``split.test``."""
    X = np.asarray(X, float)
    y_N = np.asarray(y_N, float)
    t0 = time.perf_counter()
    pipe = make_scaled_model(config, random_state=random_state, epochs=epochs,
                             dropout_reading=dropout_reading)
    tr, va, te = split.train, split.val, split.test
    notes = []
    need = max(MIN_TRAIN_SAMPLES, X.shape[1])
    if len(tr) < need:
        msg = (f"{config.name}: {len(tr)} training samples for {X.shape[1]} features — too few "
               f"for the network (at least {need}: no fewer than the features, nor than "
               f"{MIN_TRAIN_SAMPLES}); expect a meaningless fit and test metrics")
        warnings.warn(SmallTrainingSetWarning(msg), stacklevel=2)
        log.warning("%s", msg)
        notes.append(f"only {len(tr)} training samples for {X.shape[1]} features")
    if config.method == "SVR":
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            pipe.fit(X[tr], y_N[tr])
        if any(issubclass(w.category, ConvergenceWarning) for w in caught):
            it = pipe.named_steps["model"].estimator.max_iter
            notes.append(f"liblinear did not converge within {it} iterations")
        history = {}
    else:
        scaler = pipe.named_steps["scale"].fit(X[tr])
        pipe.fit(X[tr], y_N[tr], model__validation_data=(scaler.transform(X[va]), y_N[va]))
        history = pipe.named_steps["model"].history_
    pred = pipe.predict(X[te])
    wall = time.perf_counter() - t0
    truth = None if y_true_N is None else np.asarray(y_true_N, float)[te]
    res = TrainedModel(config, pipe, split, force_metrics(y_N[te], pred),
                       None if truth is None else force_metrics(truth, pred), history,
                       y_N[te], pred, truth, wall, int(random_state), X.shape[1], notes)
    log.info("%s: test MAE %.4f N, R2 %.3f (%.1f s)", config.name, res.metrics["mae_N"]["mean"],
             res.metrics["r2"]["mean"], wall)
    return res


def _worker(args):
    config, X, y, split, y_true, epochs, seed, reading = args
    os.environ["TF_NUM_INTRAOP_THREADS"] = "1"
    os.environ["TF_NUM_INTEROP_THREADS"] = "1"
    res = train_config(config, X, y, split, y_true_N=y_true, epochs=epochs, random_state=seed,
                       dropout_reading=reading)
    res.pipeline = None  # Keras models stay in the worker; the table needs numbers only
    return res


@dataclass
class Table31Result:
    """Table 3.1 reproduced: one :class:`TrainedModel` per row, plus the thesis's quoted values."""

    rows: list
    seed: int
    epochs: int | None
    dataset_fingerprint: str = ""
    notes: list = field(default_factory=list)

    def to_pandas(self):
        """One row per configuration: ours (measured labels and twin truth) and the thesis's."""
        import pandas as pd

        recs = []
        for r in self.rows:
            c = r.config
            rec = {"no": c.no, "method": c.method, "configuration": c.configuration,
                   "layers": ",".join(map(str, c.layers)) or "–", "skip_px": c.skip_px,
                   "feature_dim": r.feature_dim, "thesis_feature_dim": c.feature_dim,
                   "mae_N": r.metrics["mae_N"]["mean"], "mse_N2": r.metrics["mse_N2"]["mean"],
                   "r2": r.metrics["r2"]["mean"],
                   "thesis_mae_N": c.thesis.get("mae_N"), "thesis_mse_N2": c.thesis.get("mse_N2"),
                   "thesis_r2": c.thesis.get("r2"), "train_s": r.wall_s,
                   "epochs_run": len(r.history.get("loss", [])) or None,
                   "notes": "; ".join(r.notes)}
            if r.metrics_true is not None:
                rec["mae_true_N"] = r.metrics_true["mae_N"]["mean"]
                rec["r2_true"] = r.metrics_true["r2"]["mean"]
            recs.append(rec)
        return pd.DataFrame.from_records(recs)

    def to_markdown(self) -> str:
        """Markdown table: ours beside the thesis's values (labelled as quoted)."""
        df = self.to_pandas()
        head = ("| No. | method | configuration | layers | feature dim | skip | MAE (N) | MSE (N²) "
                "| R² | MAE vs truth (N) | thesis MAE (quoted) | thesis MSE (quoted) "
                "| thesis R² (quoted) |\n|" + "---|" * 13)
        lines = [head]
        for _, r in df.iterrows():
            truth = (f"{r['mae_true_N']:.4f}"
                     if "mae_true_N" in r and r["mae_true_N"] == r["mae_true_N"] else "–")
            lines.append(
                f"| {r['no']} | {r['method']} | {r['configuration']} | {r['layers']} | "
                f"{r['feature_dim']} | {r['skip_px']} | {r['mae_N']:.4f} | {r['mse_N2']:.3e} | "
                f"{r['r2']:.3f} | {truth} | {r['thesis_mae_N']} | {r['thesis_mse_N2']} | "
                f"{r['thesis_r2']} |")
        return "\n".join(lines) + "\n"

    def save(self, figures_dir: str | Path = "figures",
             name: str = "table_3_1") -> tuple[Path, Path]:
        """Write ``<name>.csv`` and ``<name>.md`` into ``figures_dir``."""
        out = Path(figures_dir)
        out.mkdir(parents=True, exist_ok=True)
        csv_path, md_path = out / f"{name}.csv", out / f"{name}.md"
        self.to_pandas().to_csv(csv_path, index=False)
        md = ("Table 3.1 reproduced on "
              f"{'the digital twin' if self.dataset_fingerprint else 'data'}"
              f" (seed {self.seed}{'' if self.epochs is None else f', {self.epochs} epochs'}). "
              "Thesis columns are quoted from the thesis.\n\n" + self.to_markdown())
        notes = [f"- row {r.config.no}: {n}" for r in self.rows for n in r.notes]
        if notes:
            md += "\nNotes:\n" + "\n".join(notes) + "\n"
        md_path.write_text(md, encoding="utf-8")
        return csv_path, md_path

    def row(self, no: int) -> TrainedModel:
        return next(r for r in self.rows if r.config.no == no)


def run_table_3_1(feature_sets: dict, split: Split, *, configs=TABLE_3_1, epochs: int | None = None,
                  seed: int = 0, n_jobs: int = 2, dropout_reading: str = "keep",
                  progress: bool = True, fingerprint: str = "") -> Table31Result:
    """Train every configuration of Table 3.1.

    Parameters
    ----------
    feature_sets : dict
        ``skip_px → FeatureSet`` (objects with ``X``, ``y_N`` and ``y_true_N``), one per skip used.
    split : Split
        Shared by all rows.
    epochs : int, optional
        Override the thesis's 200 (quick runs).
    n_jobs : int
        Worker processes (1 trains in this process).
    """
    from tqdm.auto import tqdm

    jobs = []
    for c in configs:
        fs = feature_sets[c.skip_px]
        jobs.append((c, fs.X, fs.y_N, split, getattr(fs, "y_true_N", None), epochs, seed,
                     dropout_reading))
    # heavy rows first so two workers finish together
    order = sorted(range(len(jobs)), key=lambda i: -(sum(jobs[i][0].layers) + 1))
    results: dict[int, TrainedModel] = {}
    bar = tqdm(total=len(jobs), desc="Table 3.1", unit="model", disable=not progress)
    if n_jobs <= 1:
        for i in order:
            results[i] = train_config(*jobs[i][:4], y_true_N=jobs[i][4], epochs=epochs,
                                      random_state=seed, dropout_reading=dropout_reading)
            bar.update(1)
    else:
        with ProcessPoolExecutor(max_workers=n_jobs, mp_context=get_context("spawn")) as ex:
            futs = {i: ex.submit(_worker, jobs[i]) for i in order}
            for i, f in futs.items():
                results[i] = f.result()
                bar.update(1)
    bar.close()
    return Table31Result([results[i] for i in range(len(jobs))], seed, epochs, fingerprint)


def table_3_1_findings(result: Table31Result) -> list[str]:
    """The thesis's three findings, each checked against our numbers (text for the notebook).

    1. the shallow ANN (row 2) matches or beats the 9-layer DNN (row 1);
    2. the dropout variants (rows 5, 7) fail to converge (R² far below the plain ANN's);
    3. the linear SVR improves with feature dimension (rows 8 → 9 → 10: 22 → 36 → 106).
    """
    df = result.to_pandas().set_index("no")
    out = []

    def have(*nos):
        return all(n in df.index for n in nos)

    if have(1, 2):
        ratio = df.loc[2, "mae_N"] / df.loc[1, "mae_N"]
        holds = ratio <= 1.10
        out.append(f"{'HOLDS' if holds else 'DOES NOT HOLD'}: shallow ANN (MAE "
                   f"{df.loc[2, 'mae_N']:.4f} N) matches or beats the 9-layer DNN "
                   f"({df.loc[1, 'mae_N']:.4f} N): ratio {ratio:.2f} (rule: 'matches' = within "
                   "10 %; the thesis's own rows differ by 9 %).")
    if have(2, 5, 7):
        r2 = df.loc[[5, 7], "r2"]
        mae_ratio = (df.loc[[5, 7], "mae_N"] / df.loc[2, "mae_N"]).to_numpy()
        if bool((r2 < 0.5 * df.loc[2, "r2"]).all()):
            verdict = "HOLDS"
        elif bool((mae_ratio >= 3).all()):
            verdict = "PARTLY HOLDS (they degrade badly but still learn)"
        else:
            verdict = "DOES NOT HOLD"
        out.append(f"{verdict}: dropout variants fail to converge (R² rows 5, 7: "
                   f"{r2.iloc[0]:.3f}, {r2.iloc[1]:.3f} vs plain ANN {df.loc[2, 'r2']:.3f}; MAE "
                   f"{mae_ratio[0]:.1f}x and {mae_ratio[1]:.1f}x the plain ANN's; rule: 'fail' = "
                   "R² below half the plain ANN's).")
    if have(8, 9, 10):
        m = df.loc[[8, 9, 10], "mae_N"].to_numpy()
        holds = bool(m[0] >= m[1] >= m[2])
        out.append(f"{'HOLDS' if holds else 'DOES NOT HOLD'}: linear SVR improves with feature "
                   f"dimension (MAE at {df.loc[8, 'feature_dim']}/{df.loc[9, 'feature_dim']}/"
                   f"{df.loc[10, 'feature_dim']} features: {m[0]:.4f}/{m[1]:.4f}/{m[2]:.4f} N).")
    return out
