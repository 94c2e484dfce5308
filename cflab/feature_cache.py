"""Data-set level feature extraction with a content-keyed cache (thesis §3.3.1 → Table 3.1).

:func:`features_from_dataset` turns every frame of a :class:`cflab.dataset.Dataset` into the
fixed-length vector of :class:`cflab.vision.features.FeatureSettings` and pairs it with the
measured (and, on the twin, true) forces. Results are cached under ``cache_dir`` as
``features_<key>.npz`` (arrays, loaded with ``allow_pickle=False``) plus ``features_<key>.json``
(settings, fingerprint, skipped frames); the key hashes the settings, the ``on_missing`` policy
and the data set's content (:meth:`Dataset.fingerprint`: ``forces.csv`` and every image's
bytes), so a changed image or setting never returns stale features.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cflab import __version__
from cflab._io import atomic_write_bytes as _atomic_write_bytes
from cflab.dataset import Dataset, load_dataset
from cflab.vision.algorithm1 import CatheterNotFoundError
from cflab.vision.features import FeatureSettings, points_to_vector

__all__ = ["FeatureSet", "features_from_dataset", "features_from_points", "CACHE_FORMAT"]

log = logging.getLogger(__name__)

#: Bumped whenever the extractors' output changes, so old caches are not reused.
CACHE_FORMAT = 1


@dataclass
class FeatureSet:
    """Features and targets of one data set.

    Attributes
    ----------
    X : (n, d) ndarray of float
        Feature vectors ``(x0, y0, x1, y1, …)``, px.
    y_N : (n, 2) ndarray of float
        Measured forces [fx_N, fy_N], N.
    y_true_N : (n, 2) ndarray of float or None
        Twin ground-truth forces, N (None for data without ground truth).
    index : (n,) ndarray of int
        Data-set ``index`` of each row.
    settings : FeatureSettings
        The settings used, with ``n_points`` resolved.
    fingerprint : str
        Content hash of the data set (:meth:`Dataset.fingerprint`).
    skipped : (m,) ndarray of int
        Indices of frames dropped because no catheter was found (``on_missing="skip"``).
    from_cache : bool
        Whether this result was read from the cache.
    """

    X: np.ndarray
    y_N: np.ndarray
    y_true_N: np.ndarray | None
    index: np.ndarray
    settings: FeatureSettings
    fingerprint: str
    skipped: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    from_cache: bool = False

    def __len__(self) -> int:
        return len(self.X)

    @property
    def dimension(self) -> int:
        return int(self.X.shape[1])

    def to_pandas(self):
        """One row per frame: ``index``, ``x0, y0, x1, y1, …`` (px), ``fx_N, fy_N`` and the
        true forces when present."""
        import pandas as pd

        cols = {"index": self.index}
        for k in range(self.X.shape[1] // 2):
            cols[f"x{k}"] = self.X[:, 2 * k]
            cols[f"y{k}"] = self.X[:, 2 * k + 1]
        cols["fx_N"], cols["fy_N"] = self.y_N[:, 0], self.y_N[:, 1]
        if self.y_true_N is not None:
            cols["fx_true_N"], cols["fy_true_N"] = self.y_true_N[:, 0], self.y_true_N[:, 1]
        return pd.DataFrame(cols)


def _cache_key(settings: FeatureSettings, fingerprint: str, on_missing: str) -> str:
    material = json.dumps({"settings": settings.to_dict(), "fingerprint": fingerprint,
                           "on_missing": on_missing, "format": CACHE_FORMAT}, sort_keys=True)
    return hashlib.sha256(material.encode()).hexdigest()[:20]


def _load_cached(npz_path: Path, json_path: Path, fingerprint: str) -> FeatureSet | None:
    try:
        meta = json.loads(json_path.read_text(encoding="utf-8"))
        with np.load(npz_path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, json.JSONDecodeError) as exc:
        log.warning("ignoring unreadable feature cache %s (%s)", npz_path, exc)
        return None
    if meta.get("fingerprint") != fingerprint:
        return None
    return FeatureSet(X=arrays["X"], y_N=arrays["y_N"],
                      y_true_N=arrays["y_true_N"] if "y_true_N" in arrays else None,
                      index=arrays["index"], settings=FeatureSettings.from_dict(meta["settings"]),
                      fingerprint=fingerprint, skipped=arrays["skipped"], from_cache=True)


def _stack_points(points: list, settings: FeatureSettings):
    """Settings with ``n_points`` resolved (from the longest frame when None) and the
    stacked feature vectors."""
    resolved = settings
    if settings.n_points is None:
        resolved = settings.with_n_points(max(len(p) for p in points))
        log.info("n_points resolved to %d (dimension %d) from the longest frame",
                 resolved.n_points, resolved.dimension)
    X = np.stack([points_to_vector(p, resolved.n_points, resolved.fill) for p in points])
    return resolved, X


def features_from_points(points: list, y_N: np.ndarray, y_true_N: np.ndarray | None,
                         settings: FeatureSettings, index: np.ndarray | None = None,
                         skipped: np.ndarray | None = None) -> FeatureSet:
    """A :class:`FeatureSet` from per-frame points already extracted (``settings.points``)
    from frames held in memory, e.g. the error budget's (no data-set folder, no cache; the
    fingerprint hashes the features and labels)."""
    if not points:
        raise CatheterNotFoundError("no frame holds a catheter")
    resolved, X = _stack_points(points, settings)
    y = np.asarray(y_N, float)
    h = hashlib.sha256(X.tobytes())
    h.update(y.tobytes())
    true = None if y_true_N is None else np.asarray(y_true_N, float)
    return FeatureSet(X=X, y_N=y, y_true_N=true,
                      index=np.arange(len(X)) if index is None else np.asarray(index, np.int64),
                      settings=resolved, fingerprint=h.hexdigest(),
                      skipped=np.zeros(0, np.int64) if skipped is None else np.asarray(skipped))


def features_from_dataset(dataset: Dataset | str | Path, settings: FeatureSettings | None = None, *,
                          cache_dir: str | Path | None = "data/processed", progress: bool = True,
                          on_missing: str = "raise", calibration: Any = None) -> FeatureSet:
    """Feature vectors of every frame of a data set, cached by content.

    Parameters
    ----------
    dataset : Dataset or path
        The data set (a folder path is loaded with :func:`cflab.dataset.load_dataset`).
    settings : FeatureSettings
        Extractor and vector rules (default ``FeatureSettings()``). With ``n_points=None``
        the count is the largest over the data set's frames (the full-length frame's
        ``floor(span/skip)+1`` — the thesis's rule); the result's ``settings`` holds it.
    cache_dir : path or None
        Cache folder (created if needed); None disables the cache.
    progress : bool
        Show a ``tqdm.auto`` progress bar.
    on_missing : {"raise", "skip"}
        A frame with no catheter raises :class:`CatheterNotFoundError` (naming the frame), or
        is dropped and its index recorded in ``FeatureSet.skipped``.
    calibration : CameraCalibration, optional
        For ``settings.undistort`` (default: loaded from ``settings.calibration_path``).

    Returns
    -------
    FeatureSet
    """
    from tqdm.auto import tqdm

    settings = settings or FeatureSettings()
    if not isinstance(settings, FeatureSettings):
        raise ValueError(f"settings must be a FeatureSettings, got {type(settings).__name__}")
    if on_missing not in ("raise", "skip"):
        raise ValueError(f"on_missing must be 'raise' or 'skip', got {on_missing!r}")
    if not isinstance(dataset, Dataset):
        dataset = load_dataset(dataset)
    fingerprint = dataset.fingerprint()
    npz_path = json_path = None
    if cache_dir is not None:
        cache = Path(cache_dir)
        key = _cache_key(settings, fingerprint, on_missing)
        npz_path, json_path = cache / f"features_{key}.npz", cache / f"features_{key}.json"
        if npz_path.exists() and json_path.exists():
            hit = _load_cached(npz_path, json_path, fingerprint)
            if hit is not None:
                log.info("features of %s from cache %s", dataset.path, npz_path)
                return hit
    table = dataset.table
    points: list[np.ndarray] = []
    keep: list[int] = []
    skipped: list[int] = []
    for i in tqdm(range(len(dataset)), desc="features", unit="frame", disable=not progress):
        img = dataset.read_image(i)
        try:
            pts = settings.points(img, calibration)
        except CatheterNotFoundError as exc:
            idx = int(table["index"].iloc[i])
            if on_missing == "raise":
                raise CatheterNotFoundError(f"{dataset.image_path(i)} (index {idx}): "
                                            f"{exc}") from None
            skipped.append(idx)
            continue
        points.append(pts)
        keep.append(i)
    if not points:
        raise CatheterNotFoundError(f"{dataset.path}: no frame holds a catheter")
    if skipped:
        log.warning("%s: %d frame(s) without catheter skipped: %s", dataset.path, len(skipped),
                    skipped[:10])
    resolved, X = _stack_points(points, settings)
    rows = np.asarray(keep, dtype=np.int64)
    true = dataset.true_forces_N
    fs = FeatureSet(X=X, y_N=dataset.forces_N[rows], y_true_N=None if true is None else true[rows],
                    index=table["index"].to_numpy(dtype=np.int64)[rows], settings=resolved,
                    fingerprint=fingerprint, skipped=np.asarray(skipped, dtype=np.int64))
    if npz_path is not None:
        npz_path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {"X": fs.X, "y_N": fs.y_N, "index": fs.index, "skipped": fs.skipped}
        if fs.y_true_N is not None:
            arrays["y_true_N"] = fs.y_true_N
        import io

        buf = io.BytesIO()
        np.savez(buf, **arrays)
        _atomic_write_bytes(npz_path, buf.getvalue())
        meta = {"settings": resolved.to_dict(), "requested_settings": settings.to_dict(),
                "fingerprint": fingerprint, "dataset": str(dataset.path), "n": len(fs),
                "dimension": fs.dimension, "on_missing": on_missing,
                "skipped": fs.skipped.tolist(), "cflab_version": __version__,
                "format": CACHE_FORMAT,
                "created": _dt.datetime.now(_dt.timezone.utc).isoformat()}
        _atomic_write_bytes(json_path, (json.dumps(meta, indent=2) + "\n").encode())
        log.info("cached features of %s in %s", dataset.path, npz_path)
    return fs
