"""features_from_dataset: shapes, n_points resolution, content-keyed NPZ+JSON cache, missing
frames."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from cflab.acquisition import AcquisitionPlan, acquire
from cflab.dataset import load_dataset
from cflab.feature_cache import FeatureSet, features_from_dataset
from cflab.rigs import open_rig
from cflab.vision import CatheterNotFoundError, FeatureSettings, algorithm1_points


@pytest.fixture(scope="module")
def ds_path(tmp_path_factory):
    out = tmp_path_factory.mktemp("fd") / "ds"
    acquire(open_rig(seed=1), out, AcquisitionPlan(n_samples=30, microsteps_per_sample=200),
            seed=1, progress=False)
    return out


def test_features_and_cache(ds_path, tmp_path):
    ds = load_dataset(ds_path)
    s = FeatureSettings(skip_px=15)
    fs = features_from_dataset(ds, s, cache_dir=tmp_path, progress=False)
    assert isinstance(fs, FeatureSet) and not fs.from_cache
    counts = [len(algorithm1_points(ds.read_image(i), 15, 100)) for i in range(len(ds))]
    assert fs.settings.n_points == max(counts) and fs.X.shape == (30, 2 * max(counts))
    assert np.array_equal(fs.y_N, ds.forces_N) and np.array_equal(fs.y_true_N, ds.true_forces_N)
    assert np.array_equal(fs.index, np.arange(30)) and fs.fingerprint == ds.fingerprint()
    assert np.array_equal(fs.X[5, : 2 * counts[5]],
                          algorithm1_points(ds.read_image(5), 15, 100).ravel())
    df = fs.to_pandas()
    assert list(df.columns[:3]) == ["index", "x0", "y0"] and "fx_true_N" in df and len(df) == 30
    files = sorted(p.name for p in tmp_path.iterdir())
    assert len(files) == 2 and files[0].endswith(".json") and files[1].endswith(".npz")
    meta = json.loads((tmp_path / files[0]).read_text())
    assert meta["settings"]["n_points"] == max(counts) and meta["fingerprint"] == fs.fingerprint
    with np.load(tmp_path / files[1], allow_pickle=False) as z:
        assert np.array_equal(z["X"], fs.X)
    again = features_from_dataset(ds, s, cache_dir=tmp_path, progress=False)
    assert again.from_cache and np.array_equal(again.X, fs.X) and again.settings == fs.settings
    other = features_from_dataset(ds, FeatureSettings(skip_px=24), cache_dir=tmp_path,
                                  progress=False)
    assert not other.from_cache and len(list(tmp_path.glob("*.npz"))) == 2
    fixed = features_from_dataset(ds_path, FeatureSettings(n_points=40, fill="resample"),
                                  cache_dir=None, progress=False)
    assert fixed.X.shape == (30, 80)


def test_content_change_and_missing_frames(ds_path, tmp_path):
    import cv2

    copy = tmp_path / "copy"
    shutil.copytree(ds_path, copy)
    cache = tmp_path / "cache"
    s = FeatureSettings()
    first = features_from_dataset(copy, s, cache_dir=cache, progress=False)
    cv2.imwrite(str(copy / "images" / "000003.png"), np.full((480, 640), 190, np.uint8))
    with pytest.raises(CatheterNotFoundError, match="index 3"):
        features_from_dataset(copy, s, cache_dir=cache, progress=False)
    fs = features_from_dataset(copy, s, cache_dir=cache, progress=False, on_missing="skip")
    assert not fs.from_cache and fs.skipped.tolist() == [3] and len(fs) == 29
    assert 3 not in fs.index.tolist() and np.array_equal(fs.X, np.delete(first.X, 3, axis=0))
    assert features_from_dataset(copy, s, cache_dir=cache, progress=False,
                                 on_missing="skip").skipped.tolist() == [3]
    with pytest.raises(ValueError, match="on_missing"):
        features_from_dataset(copy, s, cache_dir=cache, progress=False, on_missing="ignore")
