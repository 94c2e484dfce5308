"""Out-of-distribution guard: is this frame's feature vector like the training data?

Why this score
--------------
The data set is a one-parameter family of shapes (one stage position → one bent shaft), so its
feature vectors lie near a *curve* in the ``d``-dimensional pixel space (``x0, y0, x1, …``,
px). A global low-rank model (PCA residual) does not separate a rolled or pre-bent shaft from
the family: those shapes are smooth too and lie in the span of the family's first few
components (measured: roll 20° and knob 0.2 rad frames have PCA-residuals inside the
in-distribution range). A plain k-nearest-neighbour distance is dominated by the spacing of the
training samples *along* the curve. The score used here is the **local-tangent residual**: the
``k`` nearest training vectors (Euclidean, px) are centred on their mean ``m`` and their first
``q`` principal directions ``V`` (the local tangent of the family) are removed,

.. math::

   s(x) = \\sqrt{\\tfrac{1}{d}\\,\\lVert (I - V V^T)(x - m) \\rVert^2}\\quad(\\text{px, RMS}),

so what remains is the frame's distance *off* the family, at the level of Algorithm 1's
one-pixel quantisation for in-distribution frames. Pixels are used unscaled (all features
are pixels; per-feature standardisation would inflate the near-constant points at the base).

The threshold is ``margin ×`` the ``quantile`` of the scores of held-out frames (the
validation split; the training frames themselves are the reference set, so their own scores
are biased low). Defaults ``k = 8``, ``q = 2``, 99.5 % quantile, margin 1.2.
"""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cflab._validation import NONNEG, Integer, Real, Validated, check
from cflab.exceptions import OutOfDistributionError  # noqa: F401

__all__ = ["OODConfig", "OODGuard", "OutOfDistributionError", "fit_guard_for_estimator"]

log = logging.getLogger(__name__)

JSON_NAME = "ood.json"
NPZ_NAME = "ood.npz"


@dataclass(frozen=True)
class OODConfig(Validated):
    """Parameters of the local-tangent guard.

    Parameters
    ----------
    k : int
        Nearest training vectors per query (>= q + 2).
    q : int
        Local tangent dimensions removed (1-D family: 1–2).
    quantile : float
        Quantile of the held-out scores that sets the threshold, in (0.5, 1].
    margin : float
        Threshold = margin × that quantile (>= 1).
    floor_px : float
        Lower bound of the threshold (0: none).
    abstain_below_N : float
        When the estimated |F| is given (:meth:`OODGuard.flags` with ``forces_N``, and
        :meth:`ForceEstimator.predict_with_ood`), frames estimated below this force are not
        flagged. A nearly straight shaft lies on the roll axis, so its view does not depend on
        roll, and it sits at the end of the data set's family, where the local tangent is
        fitted from one side only and Algorithm 1's whole-pixel features give residuals above
        the threshold from single-pixel flips alone (a free, unloaded shaft at the start of
        every control run scores like that). A bent shaft from a non-neutral knob is estimated
        at a large force, so it is still checked.
    """

    k: int = 8
    q: int = 2
    quantile: float = 0.995
    margin: float = 1.2
    floor_px: float = 0.0
    abstain_below_N: float = 0.03

    _prefix = "OODConfig"
    _constraints = {"k": Integer(0), "q": Integer(0), "quantile": Real(0.5, 1.0, lo_open=True),
                    "margin": Real(1.0), "floor_px": NONNEG, "abstain_below_N": NONNEG}

    def _check_relations(self) -> None:
        check(self.k >= self.q + 2, "OODConfig.k", f"must be >= q + 2 (q={self.q})", self.k)


class OODGuard:
    """Local-tangent residual guard fitted on the training features (see module docstring).

    Parameters
    ----------
    reference : (n, d) ndarray
        Training-split feature vectors, px.
    threshold_px : float
        Scores above it are flagged, px (RMS).
    config : OODConfig
    meta : dict, optional
        Provenance (split sizes, quantiles).
    """

    def __init__(self, reference, threshold_px: float, config: OODConfig | None = None,
                 meta: dict | None = None) -> None:
        self.reference = np.asarray(reference, dtype=np.float64)
        if self.reference.ndim != 2 or len(self.reference) < 3:
            raise ValueError(f"reference must be (n >= 3, d), got {self.reference.shape}")
        self.config = config or OODConfig()
        if len(self.reference) <= self.config.k:
            raise ValueError(f"need more than k={self.config.k} reference vectors, "
                             f"got {len(self.reference)}")
        self.threshold_px = float(threshold_px)
        if not (math.isfinite(self.threshold_px) and self.threshold_px > 0):
            raise ValueError(f"threshold_px must be > 0, got {threshold_px!r}")
        self.meta = dict(meta or {})
        self._sq = np.einsum("ij,ij->i", self.reference, self.reference)

    @property
    def n_features(self) -> int:
        return int(self.reference.shape[1])

    # ------------------------------------------------------------------ fitting
    @classmethod
    def fit(cls, X_train, X_holdout, config: OODConfig | None = None) -> "OODGuard":
        """Fit on training vectors, threshold from held-out in-distribution vectors.

        Parameters
        ----------
        X_train : (n, d) array
            Training-split features, px (the reference set).
        X_holdout : (m, d) array
            Held-out in-distribution features (validation split), px.
        config : OODConfig, optional
        """
        config = config or OODConfig()
        X_train = np.asarray(X_train, float)
        X_holdout = np.asarray(X_holdout, float)
        guard = cls(X_train, 1.0, config)
        s_hold = guard.score(X_holdout)
        s_train = guard.score(X_train, leave_one_out=True)
        q = float(np.quantile(s_hold, config.quantile))
        guard.threshold_px = max(config.margin * q, config.floor_px)
        guard.meta = {"n_reference": int(len(X_train)), "n_holdout": int(len(X_holdout)),
                      "holdout_quantile_px": q, "holdout_median_px": float(np.median(s_hold)),
                      "holdout_max_px": float(s_hold.max()),
                      "train_loo_q99_px": float(np.quantile(s_train, 0.99)),
                      "train_loo_flag_rate": float(np.mean(s_train > guard.threshold_px))}
        log.info("OOD guard: threshold %.3f px (%.1f %% held-out quantile %.3f px x %.2f), "
                 "held-out median %.3f px", guard.threshold_px, 100 * config.quantile, q,
                 config.margin, guard.meta["holdout_median_px"])
        return guard

    # ------------------------------------------------------------------ scoring
    def score(self, X, *, leave_one_out: bool = False) -> np.ndarray:
        """Local-tangent residual (RMS px) of each row of ``X`` (n, d) or one vector (d,).

        ``leave_one_out`` drops each query's nearest reference (for scoring the reference
        set itself)."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        if X.shape[1] != self.n_features:
            raise ValueError(f"expected {self.n_features} features, got {X.shape[1]}")
        k, q = self.config.k, self.config.q
        out = np.empty(len(X))
        for start in range(0, len(X), 256):
            xb = X[start:start + 256]
            d2 = (self._sq[None, :] - 2.0 * xb @ self.reference.T
                  + np.einsum("ij,ij->i", xb, xb)[:, None])
            kk = k + 1 if leave_one_out else k
            idx = np.argpartition(d2, kk - 1, axis=1)[:, :kk]
            if leave_one_out:
                order = np.take_along_axis(d2, idx, axis=1).argsort(axis=1)
                idx = np.take_along_axis(idx, order, axis=1)[:, 1:]
            nb = self.reference[idx]  # (b, k, d)
            m = nb.mean(axis=1)
            r = xb - m
            if q > 0:
                _, _, vt = np.linalg.svd(nb - m[:, None, :], full_matrices=False)
                v = vt[:, :q, :]  # (b, q, d)
                r = r - np.einsum("bqd,bq->bd", v, np.einsum("bqd,bd->bq", v, r))
            out[start:start + 256] = np.sqrt(np.mean(r * r, axis=1))
        return out

    def flags(self, X, forces_N=None) -> np.ndarray:
        """Boolean flag per row: score above the threshold (and, when the estimated forces
        ``forces_N`` (n, 2) are given, |F| at least ``config.abstain_below_N``)."""
        flagged = self.score(X) > self.threshold_px
        if forces_N is not None:
            f = np.hypot(*np.asarray(forces_N, dtype=float).reshape(-1, 2).T)
            flagged &= f >= self.config.abstain_below_N
        return flagged

    # ------------------------------------------------------------------ persistence
    def save(self, folder: str | Path) -> Path:
        """Write ``ood.json`` (config, threshold, meta) and ``ood.npz`` (reference) in
        ``folder``."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(folder / NPZ_NAME, reference=self.reference)
        data = {"method": "local_tangent_residual", "threshold_px": self.threshold_px,
                "config": asdict(self.config), "meta": self.meta}
        tmp = folder / (JSON_NAME + ".tmp")
        tmp.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
        os.replace(tmp, folder / JSON_NAME)
        log.info("saved OOD guard to %s", folder)
        return folder / JSON_NAME

    @classmethod
    def load(cls, folder: str | Path) -> "OODGuard":
        folder = Path(folder)
        try:
            data = json.loads((folder / JSON_NAME).read_text(encoding="utf-8"))
            with np.load(folder / NPZ_NAME, allow_pickle=False) as z:
                ref = z["reference"]
        except FileNotFoundError as exc:
            raise FileNotFoundError(f"{folder}: OOD guard file missing ({exc.filename})") from None
        except (json.JSONDecodeError, KeyError) as exc:
            raise ValueError(f"{folder}: corrupt OOD guard ({exc})") from None
        return cls(ref, data["threshold_px"], OODConfig(**data["config"]), data.get("meta"))

    @staticmethod
    def exists(folder: str | Path) -> bool:
        folder = Path(folder)
        return (folder / JSON_NAME).is_file() and (folder / NPZ_NAME).is_file()


def fit_guard_for_estimator(estimator, dataset, *, cache_dir=None, config: OODConfig | None = None,
                            seed: int = 0, progress: bool = False) -> OODGuard:
    """Fit an :class:`OODGuard` on the estimator's training split of ``dataset``.

    The split is the one stored in ``estimator.meta["split"]`` (written by
    :func:`cflab.models.workflow.train_estimator`), else :func:`make_split` with ``seed``
    (the chapter-4 set-up's split). Features use the estimator's own settings. The guard is
    attached as ``estimator.ood`` and returned (save it with ``estimator.save`` or
    ``guard.save(folder)``).
    """
    from cflab.feature_cache import features_from_dataset
    from cflab.models.splits import Split, make_split

    fs = features_from_dataset(dataset, estimator.settings, cache_dir=cache_dir,
                               progress=progress, on_missing="skip",
                               calibration=getattr(estimator, "calibration", None))
    split_d = estimator.meta.get("split")
    split = Split.from_dict(split_d) if split_d else make_split(len(fs.X), seed)
    if max(split.train.max(), split.val.max()) >= len(fs.X):
        log.warning("stored split does not match the data set (%d rows); re-splitting", len(fs.X))
        split = make_split(len(fs.X), seed)
    guard = OODGuard.fit(fs.X[split.train], fs.X[split.val], config)
    guard.meta["test_flag_rate"] = float(np.mean(guard.flags(fs.X[split.test])))
    guard.meta["dataset_fingerprint"] = fs.fingerprint
    estimator.ood = guard
    return guard
